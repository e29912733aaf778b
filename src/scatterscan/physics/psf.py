"""A camera lens's point-spread function (PSF): a Gaussian core and a wide power-law tail.

The light of a point that the lens focuses lands as

.. math::

    h(r) = (1 - \\varepsilon)\\, \\frac{e^{-r^2 / 2\\sigma^2}}{2\\pi\\sigma^2}
         + \\varepsilon\\, \\frac{p - 1}{\\pi s^2} \\left(1 + \\frac{r^2}{s^2}\\right)^{-p}

per unit area (px⁻², ``r`` in px from the point's image): a core of standard deviation
``sigma = core_px`` (defocus, aberrations, the sensor's crosstalk) and a fraction
``epsilon = tail_fraction`` of the light in a tail of scale ``s = tail_px`` and power
``p = tail_power`` (glare: scattering in the glass, reflections between the lens's
surfaces). Both parts integrate to one over the plane (``p > 1``), so the PSF conserves
energy; the tail falls as ``r^-2p`` far out, and a fraction ``(1 + R^2/s^2)^(1 - p)`` of
its light lands beyond ``R``.

An image through the lens is the image that reaches it convolved with ``h``, and a
pixel averages that over its square (box filter): :func:`psf_kernel` gives ``h``
averaged over the unit square about each integer offset, :func:`convolve` the
convolution of a whole image (FFT, the light beyond the frame lost and none coming in),
:func:`remove_tail` undoes the tail (the core is left: see ``docs/lens-psf.md``).
The simulator and the reconstruction both use this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
import scipy.fft
from numpy.typing import NDArray
from scipy.special import ndtr

__all__ = ["MAX_TAIL_FRACTION", "PSF", "Part", "convolve", "psf_kernel", "remove_tail",
           "tail_iterations"]

#: The correction :func:`remove_tail` converges while the tail holds less light than the
#: core (each iteration shrinks the error by ``epsilon / (1 - epsilon)``).
MAX_TAIL_FRACTION = 0.5
#: Relative accuracy of :func:`remove_tail` (the error left of the tail's light).
TAIL_TOLERANCE = 1e-4
#: Sub-pixel samples per axis for the box filter of the tail near its centre.
SUBSAMPLES = 8

Part = Literal["all", "tail"]


@dataclass(frozen=True)
class PSF:
    """A lens's point-spread function (see the module docstring).

    Parameters
    ----------
    core_px : float
        Standard deviation of the Gaussian core, px (``0``: a point; the pixel's box
        alone spreads it).
    tail_fraction : float
        Share of the light in the tail, ``0 <= epsilon < 0.5``.
    tail_px : float
        Scale ``s`` of the tail, px (> 0).
    tail_power : float
        Power ``p`` of the tail, > 1 (finite energy).

    Raises
    ------
    ValueError
        A parameter out of its range (the message names it).
    """

    core_px: float = 0.0
    tail_fraction: float = 0.0
    tail_px: float = 10.0
    tail_power: float = 1.5

    def __post_init__(self) -> None:
        checks = (
            ("core_px", self.core_px >= 0, ">= 0"),
            ("tail_fraction", 0 <= self.tail_fraction < MAX_TAIL_FRACTION, f"in [0, {MAX_TAIL_FRACTION})"),
            ("tail_px", self.tail_px > 0, "> 0"),
            ("tail_power", self.tail_power > 1, "> 1 (the tail's light must be finite)"),
        )
        for name, ok, want in checks:
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise ValueError(f"psf.{name}: must be {want}, got {value!r}")

    def as_dict(self) -> dict[str, float]:
        """The four parameters by name (the manifest's ``[[cameras]] psf`` table)."""
        return {"core_px": self.core_px, "tail_fraction": self.tail_fraction,
                "tail_px": self.tail_px, "tail_power": self.tail_power}

    @property
    def has_tail(self) -> bool:
        """The tail holds some light."""
        return self.tail_fraction > 0

    def tail_density(self, r: NDArray | float) -> NDArray:
        """The tail's unit-energy density at ``r`` px, px⁻²."""
        q = 1.0 + np.square(np.asarray(r, np.float64) / self.tail_px)
        return (self.tail_power - 1.0) / (math.pi * self.tail_px**2) * q ** (-self.tail_power)

    def core_density(self, r: NDArray | float) -> NDArray:
        """The core's unit-energy density at ``r`` px, px⁻² (``core_px > 0``)."""
        s2 = self.core_px**2
        return np.exp(-0.5 * np.square(np.asarray(r, np.float64)) / s2) / (2 * math.pi * s2)

    def density(self, r: NDArray | float) -> NDArray:
        """:math:`h(r)`, px⁻² (``core_px > 0``)."""
        eps = self.tail_fraction
        return (1 - eps) * self.core_density(r) + eps * self.tail_density(r)

    def tail_within(self, r: NDArray | float) -> NDArray:
        """Share of the tail's light within ``r`` px of its centre."""
        q = 1.0 + np.square(np.asarray(r, np.float64) / self.tail_px)
        return 1.0 - q ** (1.0 - self.tail_power)


# ------------------------------------------------------------------- kernels
def _box_tail(psf: PSF, dy: NDArray, dx: NDArray) -> NDArray:
    """The tail averaged over the unit squares about offsets ``(dy, dx)`` (broadcast).

    Far from the centre the mean of a smooth function over a square is its value plus
    ``laplacian / 24``; near it (within ``3 s`` and 8 px) the square is sampled on a
    ``SUBSAMPLES``-fold (finer for a tail narrower than 2 px) grid.
    """
    s, p = psf.tail_px, psf.tail_power
    r2 = np.square(dy, dtype=np.float64) + np.square(dx, dtype=np.float64)
    x2 = r2 / s**2
    q = 1.0 + x2
    c = (p - 1.0) / (math.pi * s**2)
    val = c * q ** (-p) * (1.0 - p / (6.0 * s**2) * (1.0 - p * x2) / q**2)
    near = np.abs(dy) + np.zeros_like(dx) <= _near_px(psf)
    near &= np.abs(dx) + np.zeros_like(dy) <= _near_px(psf)
    if near.any():
        yy, xx = np.broadcast_arrays(dy, dx)
        val[near] = _sampled_tail(psf, yy[near].astype(np.float64), xx[near].astype(np.float64))
    return val


def _near_px(psf: PSF) -> int:
    return int(max(8, math.ceil(3 * psf.tail_px)))


def _sampled_tail(psf: PSF, dy: NDArray, dx: NDArray) -> NDArray:
    n = SUBSAMPLES * max(1, math.ceil(2.0 / psf.tail_px))
    g = (np.arange(n) + 0.5) / n - 0.5
    out = np.zeros(dy.shape)
    for oy in g:
        out += psf.tail_density(np.hypot(dy[:, None] + oy, dx[:, None] + g[None, :])).sum(axis=1)
    return out / n**2


def _box_core_1d(sigma: float, k: NDArray) -> NDArray:
    """The unit Gaussian of ``sigma`` px integrated over ``[k - 1/2, k + 1/2]``."""
    k = np.asarray(k, np.float64)
    if sigma == 0:
        return (k == 0).astype(np.float64)
    with np.errstate(over="ignore"):  # a core of 1e-300 px: the steps of a point
        return ndtr((k + 0.5) / sigma) - ndtr((k - 0.5) / sigma)


def psf_kernel(psf: PSF, half: tuple[int, int], part: Part = "all") -> NDArray[np.float64]:
    """The PSF averaged over each pixel's square, at offsets ``-half .. half``.

    Parameters
    ----------
    psf : PSF
    half : (int, int)
        Largest offsets ``(rows, columns)``; the kernel is ``(2 half + 1)``-sized, its
        centre the offset 0.
    part : {"all", "tail"}
        The whole PSF, or its tail alone (of unit energy, not scaled by ``epsilon``).

    Returns
    -------
    ndarray
        ``K[half[0] + dy, half[1] + dx]``; it sums to 1 less the light beyond ``half``.
    """
    dy = np.arange(-half[0], half[0] + 1, dtype=np.float64)[:, None]
    dx = np.arange(-half[1], half[1] + 1, dtype=np.float64)[None, :]
    return _kernel_at(psf, dy, dx, part)


def _kernel_at(psf: PSF, dy: NDArray, dx: NDArray, part: Part) -> NDArray[np.float64]:
    """The kernel at the offsets of the broadcast column ``dy`` and row ``dx``."""
    tail = _box_tail(psf, dy, dx) if psf.has_tail or part == "tail" else 0.0
    if part == "tail":
        return np.asarray(tail, np.float64)
    core = _box_core_1d(psf.core_px, dy) * _box_core_1d(psf.core_px, dx)
    eps = psf.tail_fraction
    return (1.0 - eps) * core + eps * tail


# --------------------------------------------------------------- convolution
def _fft_shape(shape: tuple[int, int]) -> tuple[int, int]:
    """FFT sizes for a linear convolution of an ``(H, W)`` image whose output is
    the frame: at least ``2H - 1`` by ``2W - 1`` (offsets up to ``H - 1``, ``W - 1``
    either way, without wrapping onto each other)."""
    return (scipy.fft.next_fast_len(2 * shape[0] - 1, real=True),
            scipy.fft.next_fast_len(2 * shape[1] - 1, real=True))


@lru_cache(maxsize=4)
def _spectrum(psf: PSF, part: Part, shape: tuple[int, int], single: bool) -> NDArray[np.complexfloating]:
    """The real FFT of the kernel of every offset within the frame ``shape``, laid out
    circularly (offset ``d`` at index ``d mod N``) on the :func:`_fft_shape` grid;
    complex64 when ``single``."""
    n = _fft_shape(shape)
    circ = []
    for size, length in zip(shape, n, strict=True):
        i = np.arange(length)
        d = np.where(i < size, i, i - length).astype(np.float64)
        d[np.abs(d) > size - 1] = np.nan  # offsets beyond the frame: no kernel
        circ.append(d)
    k = _kernel_at(psf, circ[0][:, None], circ[1][None, :], part)
    spec = scipy.fft.rfft2(np.nan_to_num(k, nan=0.0))
    return spec.astype(np.complex64) if single else spec


def convolve(image: NDArray, psf: PSF, part: Part = "all") -> NDArray:
    """``image`` convolved with the PSF (or its unit tail), the frame's size and dtype.

    The convolution is linear (FFT on a grid of twice the frame): light that the lens
    sends beyond the frame is lost and none comes in from beyond it. A float32 image is
    transformed in single precision (about half the time of float64; the result differs
    by ~1e-7 of its largest value: ``docs/lens-psf.md``), any other in float64.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {img.shape}")
    shape = (int(img.shape[0]), int(img.shape[1]))
    single = img.dtype == np.float32
    spec = _spectrum(psf, part, shape, single)
    n = _fft_shape(shape)
    out = scipy.fft.irfft2(scipy.fft.rfft2(img.astype(np.float32 if single else np.float64), s=n) * spec, s=n)
    return out[: shape[0], : shape[1]].astype(img.dtype if img.dtype.kind == "f" else np.float64)


def tail_iterations(tail_fraction: float, tol: float = TAIL_TOLERANCE) -> int:
    """Iterations of :func:`remove_tail` that leave at most ``tol`` of the tail's light."""
    if tail_fraction <= 0:
        return 0
    ratio = tail_fraction / (1.0 - tail_fraction)
    return max(1, math.ceil(math.log(tol) / math.log(ratio)))


def remove_tail(image: NDArray, psf: PSF, tol: float = TAIL_TOLERANCE) -> NDArray:
    """The image without the PSF's tail: ``I`` with ``(1 - e) I + e T * I = J``.

    A lens makes ``J = (1 - e) C * I0 + e T * I0`` of the image ``I0``; ``I = C * I0``
    (the core left in) solves the equation above to the core's blur of the tail
    (``T * C = T`` to ``(core_px / tail_px)^2``). It is found by the fixed point
    ``I <- (J - e T * I) / (1 - e)`` from ``I = J``, each step shrinking the error by
    ``e / (1 - e)`` (:func:`tail_iterations`). The result may dip below zero where
    the noise of a dark pixel is less than the glare removed from it.

    Parameters
    ----------
    image : (H, W) ndarray
        The image through the lens, linear.
    psf : PSF
    tol : float
        Share of the tail's light that may be left.

    Returns
    -------
    ndarray
        The corrected image, ``image``'s dtype (float64 when it is not float32 or
        float64; a float32 image is computed in single precision, :func:`convolve`);
        ``image`` itself when the PSF has no tail.
    """
    eps = psf.tail_fraction
    if eps == 0:
        return image
    j = np.asarray(image)
    j = j if j.dtype in (np.float32, np.float64) else j.astype(np.float64)
    est = j
    for _ in range(tail_iterations(eps, tol)):
        est = (j - eps * convolve(est, psf, "tail")) / (1.0 - eps)
    return est.astype(j.dtype)
