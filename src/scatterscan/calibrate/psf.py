"""A camera lens's point-spread function from an image of a point source.

The image (a small bright source on a dark field: the lit spot in clear water, a pinhole
in front of a lamp) is the source convolved with the lens's PSF
(:class:`scatterscan.physics.psf.PSF`) plus a constant background and noise.
:func:`fit_psf` reads it in two parts, so that the source's own size and shape do not
enter the tail:

* **the source**: the brightest blob, its centroid and its rms width ``w`` (the core,
  the source's size and the pixel together); everything within ``r_in = max(6 px, 6 w)``
  of the centroid is summed (its shape does not matter);
* **the tail**: the pixels beyond ``r_in``, averaged in rings (the data's mean over all
  of a ring's pixels; its standard error from the scatter about the model), are fitted
  by ``A T(r) + b``: the unit tail ``T`` averaged over each pixel's square and blurred by
  the source's size (to second order), an amplitude ``A`` and the background ``b``
  solved linearly for every ``(tail_px, tail_power)`` that the search tries.

The source's light is the sum within ``r_in`` less the background, plus the tail's light
beyond ``r_in`` (``A (1 - T_in)``), and ``tail_fraction = A / flux``. ``core_px`` is the
rms width less the pixel's box, an upper bound of the lens's core: the source's size is
in it (the reconstruction removes only the tail: ``docs/lens-psf.md``). Where the image
cannot constrain the tail (too faint, too small an image, the scale or the power not
determined) :class:`~scatterscan.calibrate.errors.CalibrationError` says which and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..io.hdr import HDRError
from ..io.imageio import ImageError
from ..io.scan import ScanError, load_scan
from ..physics.psf import MAX_TAIL_FRACTION, PSF
from ..shot.images import camera_radiance
from .errors import CalibrationError

__all__ = ["PSFCalibration", "PSFFitSettings", "calibrate_psf", "fit_psf", "point_source_image"]


@dataclass(frozen=True)
class PSFFitSettings:
    """How :func:`fit_psf` reads the image.

    Parameters
    ----------
    tail_power : float, optional
        Hold the tail's power at this value (> 1) instead of fitting it.
    inner_px : float, optional
        Radius that holds the source, px (default ``max(6, 6 w)``, ``w`` its rms width).
    n_rings : int
        Rings (geometric radii) between ``inner_px`` and the farthest pixel.
    min_significance : float
        The tail's amplitude must exceed this many of its standard errors.
    max_relative_error : float
        Largest relative 1σ error of ``tail_px`` and of ``tail_power - 1`` accepted.
    max_source_px : float
        Largest rms width of the source, px (a wider blob is not a point source).
    max_chi2 : float
        Largest reduced χ² of the rings about the fitted tail (more: other light around
        the source, such as a halo or a trail).
    """

    tail_power: float | None = None
    inner_px: float | None = None
    n_rings: int = 48
    min_significance: float = 5.0
    max_relative_error: float = 0.3
    max_source_px: float = 5.0
    max_chi2: float = 10.0


@dataclass(frozen=True)
class PSFCalibration:
    """A fitted lens PSF and what the image said about it.

    Attributes
    ----------
    psf : PSF
    errors : dict
        1σ errors of ``tail_fraction``, ``tail_px`` and ``tail_power`` (0 when held).
    centre : (float, float)
        The source's centroid ``(u, v)``, px.
    flux, background : float
        The source's light (the image's units times px²) and the background level.
    inner_px, outer_px : float
        The rings fitted lie between these radii, px.
    chi2 : float
        Reduced χ² of the rings.
    """

    psf: PSF
    errors: dict[str, float]
    centre: tuple[float, float]
    flux: float
    background: float
    inner_px: float
    outer_px: float
    chi2: float

    def summary(self) -> dict[str, object]:
        """Plain values for ``--json``."""
        return {"psf": self.psf.as_dict(),
                "errors": dict(self.errors), "centre": list(self.centre), "flux": self.flux,
                "background": self.background, "inner_px": self.inner_px,
                "outer_px": self.outer_px, "chi2": self.chi2}


@dataclass
class _Rings:
    """The image beyond ``r_in`` in rings: per ring the data's mean and its pixels
    (``idx``, flat), with a subsample (``sub``, ``ring_of_sub``) where the model is
    averaged; and the inner disc's sum and pixel count."""

    r: NDArray
    data: NDArray
    idx: list[NDArray]
    sub: NDArray
    ring_of_sub: NDArray
    mean: NDArray
    inner_sum: float
    inner_n: int
    smooth: float  # the source's variance per axis with the pixel's box (w², at least 1/12), px²
    sigma: NDArray = field(default_factory=lambda: np.zeros(0))


#: Most pixels of a ring at which the model is averaged (every pixel's data is used).
RING_SAMPLE = 1024


# ------------------------------------------------------------------ the source
def _source(img: NDArray, where: str, settings: PSFFitSettings) -> tuple[float, float, float]:
    """Centroid ``(u, v)`` and rms width ``w`` (px) of the brightest blob."""
    if img.ndim != 2 or img.size < 64:
        raise CalibrationError(f"{where}: not a 2-D image of at least 8 x 8 pixels")
    if not np.all(np.isfinite(img)):
        raise CalibrationError(f"{where}: NaN or infinite values")
    bg = float(np.median(img))
    noise = 1.4826 * float(np.median(np.abs(img - bg)))
    sm = cv2.GaussianBlur(img - bg, (0, 0), 1.0)
    v0, u0 = np.unravel_index(int(np.argmax(sm)), sm.shape)
    if not sm[v0, u0] > 50 * max(noise, 1e-300) / 2.5:  # the blur's noise is ~noise / 2.5
        raise CalibrationError(f"{where}: no point source stands out of the noise "
                               f"(peak {sm[v0, u0]:.3g} above the median, noise {noise:.3g})")
    u, v, w = float(u0), float(v0), 1.0
    for _ in range(3):  # the window follows the width
        rad = max(3.0, 4.0 * w)
        uu, vv, val = _window(img - bg, u, v, rad)
        tot = float(val.sum())
        if not tot > 0:
            break
        u, v = float((uu * val).sum() / tot), float((vv * val).sum() / tot)
        m2 = float((((uu - u) ** 2 + (vv - v) ** 2) * val).sum() / tot)
        w = math.sqrt(max(m2 / 2.0, 1e-6))
    if w > settings.max_source_px:
        raise CalibrationError(f"{where}: the brightest blob at ({u:.0f}, {v:.0f}) is {w:.1f} px wide "
                               f"(rms), not a point source (at most {settings.max_source_px:g} px)")
    return u, v, w


def _window(img: NDArray, u: float, v: float, rad: float) -> tuple[NDArray, NDArray, NDArray]:
    """Pixel coordinates and values within ``rad`` of ``(u, v)``."""
    H, W = img.shape
    r0, r1 = max(0, int(v - rad)), min(H, int(v + rad) + 2)
    c0, c1 = max(0, int(u - rad)), min(W, int(u + rad) + 2)
    vv, uu = np.mgrid[r0:r1, c0:c1].astype(np.float64)
    keep = np.hypot(uu - u, vv - v) <= rad
    return uu[keep], vv[keep], img[r0:r1, c0:c1][keep]


def _rings(img: NDArray, u: float, v: float, w: float, r_in: float, n_rings: int, where: str) -> _Rings:
    """The image in rings about ``(u, v)`` beyond ``r_in`` (see :class:`_Rings`)."""
    H, W = img.shape
    vv, uu = np.mgrid[0:H, 0:W]
    r = np.hypot(uu - u, vv - v).ravel()
    data = img.ravel()
    inner = r < r_in
    r_max = float(r.max())
    if r_max < 3 * r_in:
        raise CalibrationError(f"{where}: the image reaches only {r_max:.0f} px from the source, "
                               f"too little beyond its {r_in:.0f} px to see a tail")
    edges = np.geomspace(r_in, r_max + 1e-9, n_rings + 1)
    ring = np.searchsorted(edges, r, side="right") - 1
    order = np.argsort(ring, kind="stable")
    bounds = np.searchsorted(ring[order], np.arange(n_rings + 1))
    idx = [order[bounds[k]:bounds[k + 1]] for k in range(n_rings)]
    idx = [i for i in idx if i.size >= 16]
    subs = [i[:: max(1, i.size // RING_SAMPLE)] for i in idx]
    return _Rings(r=r, data=data, idx=idx, sub=np.concatenate(subs),
                  ring_of_sub=np.repeat(np.arange(len(subs)), [s.size for s in subs]),
                  mean=np.array([data[i].mean() for i in idx]),
                  inner_sum=float(data[inner].sum()), inner_n=int(inner.sum()),
                  smooth=max(w * w, 1.0 / 12.0))


# --------------------------------------------------------------------- the fit
def _unit_tail(r: NDArray, s: float, p: float, smooth: float) -> NDArray:
    """The unit tail at ``r`` blurred by a variance ``smooth`` per axis (to second order:
    ``T + smooth / 2 * laplacian T``)."""
    x2 = np.square(r / s)
    q = 1.0 + x2
    c = (p - 1.0) / (math.pi * s * s)
    return c * q ** (-p) * (1.0 - 2.0 * p * smooth / (s * s) * (1.0 - p * x2) / (q * q))


def _ring_model(rings: _Rings, s: float, p: float) -> NDArray:
    t = _unit_tail(rings.r[rings.sub], s, p, rings.smooth)
    return np.bincount(rings.ring_of_sub, t) / np.bincount(rings.ring_of_sub)


def _linear(rings: _Rings, t: NDArray) -> tuple[float, float, NDArray]:
    """Amplitude and background solving the weighted rings ``mean = A t + b``; residuals."""
    wt = 1.0 / rings.sigma
    M = np.stack([t, np.ones_like(t)], axis=1) * wt[:, None]
    (a, b), *_ = np.linalg.lstsq(M, rings.mean * wt, rcond=None)
    return float(a), float(b), (rings.mean - a * t - b) * wt


def _shape(x: NDArray, p_fixed: float | None) -> tuple[float, float]:
    """``(tail_px, tail_power)`` of the search's variables."""
    s = math.exp(x[0])
    p = p_fixed if p_fixed is not None else 1.0 + math.exp(x[1])
    return s, p


def _search(rings: _Rings, p_fixed: float | None, x0: NDArray | None = None) -> NDArray:
    """Best ``(log s[, log(p - 1)])``: least squares on the rings from ``x0``, or from the
    best point of a grid of scales and powers."""
    if x0 is None:
        ss = np.geomspace(0.5, float(rings.r.max()), 20)
        ps = [p_fixed] if p_fixed is not None else [1.15, 1.3, 1.5, 1.8, 2.2, 3.0, 4.5]
        best = math.inf
        for sc in ss:
            for pw in ps:
                res = _linear(rings, _ring_model(rings, sc, pw))[2]
                if float(res @ res) < best:
                    best = float(res @ res)
                    x0 = np.array([math.log(sc)] + ([] if p_fixed is not None else [math.log(pw - 1.0)]))
    fit = least_squares(lambda x: _linear(rings, _ring_model(rings, *_shape(x, p_fixed)))[2],
                        np.asarray(x0), diff_step=1e-4)
    return np.asarray(fit.x)


def _covariance(rings: _Rings, x: NDArray, p_fixed: float | None) -> tuple[NDArray, NDArray, float]:
    """Parameters ``(A, b, log s[, log(p - 1)])``, their covariance (scaled by the reduced
    χ² where it exceeds 1) and the reduced χ²."""
    t = _ring_model(rings, *_shape(x, p_fixed))
    a, b, res = _linear(rings, t)
    cols = [-t / rings.sigma, -1.0 / rings.sigma]  # the residuals are linear in A and b
    for k in range(x.size):
        h = 1e-5
        up, dn = x.copy(), x.copy()
        up[k] += h
        dn[k] -= h
        t_up, t_dn = _ring_model(rings, *_shape(up, p_fixed)), _ring_model(rings, *_shape(dn, p_fixed))
        cols.append(-a * (t_up - t_dn) / (2 * h) / rings.sigma)
    J = np.stack(cols, axis=1)
    scale = np.maximum(np.linalg.norm(J, axis=0), 1e-300)  # columns of unit norm: a well-scaled inverse
    chi2 = float(res @ res) / max(res.size - J.shape[1], 1)
    Js = J / scale
    cov = np.linalg.pinv(Js.T @ Js) / np.outer(scale, scale) * max(chi2, 1.0)
    return np.concatenate([[a, b], x]), cov, chi2


def _weights(rings: _Rings, s: float, p: float, a: float, b: float) -> None:
    """Each ring's standard error: the scatter of its pixels about the model ``a T + b``."""
    sig = np.empty(len(rings.idx))
    for k, i in enumerate(rings.idx):
        res = rings.data[i] - a * _unit_tail(rings.r[i], s, p, rings.smooth) - b
        sig[k] = np.std(res) / math.sqrt(i.size)
    rings.sigma = np.maximum(sig, 1e-12 * max(float(np.abs(rings.mean).max()), 1e-300))


def fit_psf(image: NDArray, saturated: NDArray | None = None,
            settings: PSFFitSettings = PSFFitSettings(), where: str = "image") -> PSFCalibration:
    """Fit the lens PSF to a linear image of a point source (see the module docstring).

    Parameters
    ----------
    image : (H, W) array
        Linear radiance of the source on a dark field.
    saturated : (H, W) bool array, optional
        Pixels saturated in every exposure (none may lie within the source's disc).
    settings : PSFFitSettings
    where : str
        The image's name in error messages.

    Raises
    ------
    CalibrationError
        No point source, a saturated or too wide source, too small an image, or a tail
        that the image does not constrain (each message says which).
    """
    img = np.asarray(image, np.float64)
    if settings.tail_power is not None and not settings.tail_power > 1:
        raise CalibrationError(f"tail_power: must be > 1, got {settings.tail_power!r}")
    u, v, w = _source(img, where, settings)
    r_in = settings.inner_px if settings.inner_px is not None else max(6.0, 6.0 * w)
    _check_placement(img.shape, u, v, r_in, saturated, where)
    rings = _rings(img, u, v, w, r_in, settings.n_rings, where)
    _weights(rings, 1.0, 2.0, 0.0, 0.0)  # first: the rings' own scatter
    x = _search(rings, settings.tail_power)
    a, b, _ = _linear(rings, _ring_model(rings, *_shape(x, settings.tail_power)))
    _weights(rings, *_shape(x, settings.tail_power), a, b)
    x = _search(rings, settings.tail_power, x)
    theta, cov, chi2 = _covariance(rings, x, settings.tail_power)
    return _result(rings, theta, cov, chi2, (u, v), w, r_in, settings, where)


def _check_placement(shape: tuple[int, ...], u: float, v: float, r_in: float,
                     saturated: NDArray | None, where: str) -> None:
    H, W = shape
    if min(u, v, W - 1 - u, H - 1 - v) < r_in:
        raise CalibrationError(f"{where}: the source at ({u:.0f}, {v:.0f}) lies within {r_in:.0f} px "
                               "of the image's edge: its light is not all in the image")
    if saturated is not None and np.any(saturated):
        val = _window(np.asarray(saturated, np.float64), u, v, r_in)[2]
        if val.any():
            raise CalibrationError(f"{where}: the source saturates ({int(val.sum())} pixels): "
                                   "take a shorter exposure or a bracket")


def _result(rings: _Rings, theta: NDArray, cov: NDArray, chi2: float, centre: tuple[float, float],
            w: float, r_in: float, settings: PSFFitSettings, where: str) -> PSFCalibration:
    """The PSF of the fitted parameters, after the checks that they are constrained."""
    a, b = float(theta[0]), float(theta[1])
    s = math.exp(theta[2])
    p = settings.tail_power if settings.tail_power is not None else 1.0 + math.exp(theta[3])
    t_in = PSF(0.0, 0.0, s, p).tail_within(r_in)  # the tail's light within r_in (a disc)
    flux = rings.inner_sum - b * rings.inner_n + a * (1.0 - float(t_in))
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    eps, eps_sd = a / flux, float(sd[0]) / flux
    r_max = float(rings.r.max())
    if chi2 > settings.max_chi2:
        raise CalibrationError(
            f"{where}: the light {r_in:.0f}-{r_max:.0f} px from the source does not fall as a lens's tail "
            f"(reduced chi2 {chi2:.3g}, at most {settings.max_chi2:g}): the field around the source must be "
            "dark (no halo, trail or other light: a source in clear water or air)")
    if not (a > settings.min_significance * sd[0]):
        raise CalibrationError(
            f"{where}: the image does not constrain the tail: the light {r_in:.0f}-{r_max:.0f} px from "
            f"the source is {eps:.2g} ± {eps_sd:.1g} of its light, within {settings.min_significance:g} "
            f"standard errors of none (tail_fraction < {max(eps, 0) + 3 * eps_sd:.2g}); use a brighter "
            "source or a longer exposure")
    if not eps < MAX_TAIL_FRACTION:
        raise CalibrationError(f"{where}: the tail holds {eps:.2g} of the light (at most "
                               f"{MAX_TAIL_FRACTION:g} can be corrected): is the source a point?")
    s_rel = float(sd[2])  # the error of log s
    if s_rel > settings.max_relative_error or s > r_max / 3:
        raise CalibrationError(
            f"{where}: the tail's scale is not constrained (tail_px = {s:.3g}, ±{100 * s_rel:.0f} %): the "
            f"image reaches {r_max:.0f} px from the source; a larger field around it is needed")
    errors = {"tail_fraction": eps_sd, "tail_px": s * s_rel, "tail_power": 0.0}
    if settings.tail_power is None:
        p_rel = float(sd[3])
        if p_rel > settings.max_relative_error:
            raise CalibrationError(
                f"{where}: the tail's power is not constrained (tail_power = {p:.3g} ± "
                f"{(p - 1) * p_rel:.2g}, trading off with tail_px = {s:.3g}): hold it with --tail-power")
        errors["tail_power"] = (p - 1.0) * p_rel
    core = math.sqrt(max(w * w - 1.0 / 12.0, 0.0))
    psf = PSF(core_px=core, tail_fraction=eps, tail_px=s, tail_power=p)
    return PSFCalibration(psf, errors, centre, flux, b, r_in, r_max, chi2)


# ----------------------------------------------------------------- from a scan
def point_source_image(scan_path: str | Path, camera: str, images: list[tuple[Path, float | None]] | None = None,
                       shot: str | None = None) -> tuple[NDArray, NDArray, str]:
    """A camera's linear image of a point source: files (one image, or a bracket with
    exposure times) read with the camera's channel and response, or a shot of the scan
    (its spot seen in clear water or air); with its saturated pixels and its name.

    Raises
    ------
    CalibrationError
        An unknown camera or shot, both or neither of ``images`` and ``shot``, or an
        unreadable image.
    """
    try:
        scan = load_scan(scan_path)
    except ScanError as e:
        raise CalibrationError(str(e)) from None
    cams = {c.name: c for c in scan.cameras(refraction=False)}
    if camera not in cams:
        raise CalibrationError(f"{scan.manifest_path}: no camera {camera!r} (cameras: {', '.join(cams)})")
    if (images is None) == (shot is None):
        raise CalibrationError("give the point source as image files or as a shot of the scan, not both")
    if shot is not None:
        if shot not in scan.shot_ids:
            raise CalibrationError(f"{scan.manifest_path}: no shot {shot!r}")
        files = scan.shot_files(shot).get(camera)
        if not files:
            raise CalibrationError(f"{scan.manifest_path}: shot {shot!r} has no image of camera {camera!r}")
        images = files
    assert images is not None
    try:
        hdr = camera_radiance(scan, images, cams[camera])
    except (ImageError, HDRError) as e:
        raise CalibrationError(str(e)) from None
    return np.asarray(hdr.radiance, np.float64), np.asarray(hdr.saturated, bool), images[0][0].name


def calibrate_psf(scan_path: str | Path, camera: str, images: list[tuple[Path, float | None]] | None = None,
                  shot: str | None = None, settings: PSFFitSettings = PSFFitSettings()) -> PSFCalibration:
    """:func:`fit_psf` of a camera's point-source image (:func:`point_source_image`)."""
    img, sat, name = point_source_image(scan_path, camera, images, shot)
    return fit_psf(img, sat, settings, where=f"{camera}: {name}")
