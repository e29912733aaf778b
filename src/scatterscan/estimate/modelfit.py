"""The default estimator: analysis by synthesis with the single-scattering forward model.

Model (see ``docs/estimator-fit.md``). For a hypothesised reflecting point
``P(t) = B + t b`` on the 3D beam, the spot is a one-sided Lambertian point
source of unknown intensity vector ``m = E rho / pi * n`` (W/sr; its direction
is the surface normal). The radiance of pixel ``i`` of camera ``c`` is

    y_i ~ G_i(t) . m + c_c,     G_i(t) = int_{near}^{far} sigma_s p(theta) e^{-sigma(d_s + s - s_n)} / d_s^2 omega(s) ds

(:func:`scatterscan.physics.halo.halo_basis`, the simulator's own kernel),
integrated along the view ray between the tank walls, clamped to ``m . omega > 0``,
plus a constant ``c_c`` per camera (dark level, stray light). With ``m`` the model
is linear, so for each ``t`` the unknowns ``(m, c)`` are solved by weighted least
squares; the clamp is an active set, started from the previous candidate's
solution and from a surface facing the beam, the better kept.

Residual: ``chi2(t) = sum_i (y_i - yhat_i)^2 / var_i`` with the noise model
``var_i = a (yhat_i + y0) + (r yhat_i)^2``: Poisson with gain ``a`` measured from the
image itself per 32 px tile (local residual variance against the local mean), a relative floor
``r`` for model error, and a Poisson floor ``y0`` (10 % of the median pixel); the
weights are iterated (IRLS) with the prediction, and the loss is Huber's
(``k = 3`` sigma: a few pixels the model cannot explain, e.g. at the edge of an
occluder's shadow, cannot dominate the fit); ``chi2`` reports ``2 sum rho(r_i)``,
which equals the chi-square when no pixel is an outlier. The lowest ``chi2`` along the beam wins: a 1 mm scan,
then 0.25 mm around the best, then a parabola through the neighbourhood of the
minimum.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import cv2
import numba as nb
import numpy as np
from numpy.typing import NDArray

from ..detect.trail import Trail2D
from ..geometry.camera import HALO_SUBPIXELS, Camera, subpixel_offsets
from ..geometry.lines import Line3D
from ..geometry.primitives import Surfaces, box_intervals, empty_surfaces
from ..physics.halo import halo_basis, halo_basis_footprint
from ..physics.medium import Medium
from ..threads import per_camera_or_raise

__all__ = ["FitView", "FitSettings", "FitResult", "TrailLine", "fit_point", "noise_gain",
           "SIGMA_CALIBRATION", "SIGMA_FLOOR_PX", "sigma_floor_mm", "with_sigma_floor"]

#: Factor on the statistical width of the chi-square minimum that, with the floor
#: :data:`SIGMA_FLOOR_PX`, makes the 1-sigma interval hold the truth 68 % of the time;
#: both set on simulated scans (``benchmarks/bench_uncertainty.py``,
#: ``benchmarks/uncertainty.md``: 206 points of the `sweep`, `white-plate` (also
#: bracketed) and `glossy-plate` at two sizes, none of them the scans that check it)
#: and checked on the other built-in scenes by ``benchmarks/bench_accuracy.py``; never
#: on the Mitsuba sample. The statistical width alone is a little too narrow because
#: the fit's residual error is not only photon noise (quadrature and sampling of the
#: model, the beam's own error). It was 1.5 without a floor, set on the `sweep` alone
#: before later changes to the fit made its errors smaller: then the calibration sets'
#: intervals held the truth in 79 % of the points (46-88 % per set). Then 1.1 with a
#: floor of 0.02 px (68 %, 61-72 %); after the 1024 x 768 trail search moved to the
#: pyramid level those gave 65 % (54-75 %: the bracketed set 54 %), and the grid's best
#: became 1.0 with 0.03 px: 68 % (64-69 %).
SIGMA_CALIBRATION = 1.0

#: A floor on the 1-sigma width, in pixels of the beam's image at the point (the
#: cameras combined, :func:`sigma_floor_mm`), added in quadrature: errors of the model on
#: the scale of a pixel that no number of photons averages away. A bracketed HDR shot has
#: so many photons that its statistical width is 3-4 um, while its errors are 5-6 um
#: (without a floor, with the former factor 1.5, its interval held the truth in 25-42 %
#: of the shots of three 12-shot scans). Set with
#: ``SIGMA_CALIBRATION`` (``benchmarks/bench_uncertainty.py``): 0.03 px is 7 um at 1024 x
#: 768 (3 px/mm; it was 0.02 px).
SIGMA_FLOOR_PX = 0.03


def sigma_floor_mm(cameras: list[Camera], P: NDArray, direction: NDArray) -> float:
    """:data:`SIGMA_FLOOR_PX` in mm along the beam at ``P``: ``SIGMA_FLOOR_PX / L``, with
    ``L = sqrt(sum_c L_c^2)`` the cameras' pixels per mm of the beam's image there (each
    camera's information adds); 0 when no camera sees ``P``."""
    P = np.asarray(P, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    L2 = 0.0
    for cam in cameras:
        uv = cam.project(np.stack([P - 0.5 * d, P + 0.5 * d]))
        step = float(np.sum((uv[1] - uv[0]) ** 2))
        if np.isfinite(step):
            L2 += step
    return SIGMA_FLOOR_PX / float(np.sqrt(L2)) if L2 > 0 else 0.0


def with_sigma_floor(res: FitResult, cameras: list[Camera], direction: NDArray) -> FitResult:
    """``res`` with its ``t_sigma`` and :func:`sigma_floor_mm` at its point added in
    quadrature (a NaN width stays NaN)."""
    if not np.isfinite(res.t_sigma):
        return res
    return replace(res, t_sigma=float(np.hypot(res.t_sigma, sigma_floor_mm(cameras, res.point,
                                                                          direction))))


@dataclass
class FitView:
    """One camera's data for the fit.

    Parameters
    ----------
    camera : Camera
    image : (H, W) ndarray
        Linear radiance, float32 (an HDR's, not copied) or float64; its values are read
        as float64.
    excluded : (H, W) bool ndarray
        Pixels not to fit (object mask, trail band, invalid pixels).
    """

    camera: Camera
    image: NDArray[np.floating]
    excluded: NDArray[np.bool_]


@dataclass(frozen=True)
class FitSettings:
    """Settings of the model fit (defaults documented in ``docs/estimator-fit.md``)."""

    coarse_step_mm: float = 2.0
    #: pixels per camera of the coarse scan (a seeded subset of the fit's pixels; the fine
    #: scan and the parabola use all): it only has to find the minimum's basin
    coarse_pixels: int = 1000
    #: Gauss-Legendre nodes per ray of the coarse scan (0: ``n_nodes``); the fine scan
    #: and the parabola use ``n_nodes``
    coarse_nodes: int = 8
    fine_step_mm: float = 0.25
    fine_halfwidth_mm: float = 3.0
    n_pixels: int = 3000
    radius_mm: float = 90.0
    n_nodes: int = 12
    rel_floor: float = 0.03
    huber: float = 3.0
    irls: int = 3
    #: at most this many passes of the clamp's active set (:meth:`_Problem.evaluate_point`)
    clamp_passes: int = 12
    #: the clamp's active set is settled when the direction of ``m`` moves by less than
    #: this in ``1 - cos`` between passes (1e-7: 0.026 deg). Where a camera sees the
    #: surface edge-on, the clamp's plane is a sharp edge of the halo and 1e-3 (2.6 deg,
    #: at most 4 passes, as before) stopped 1.9 deg off: the point went up to 0.9 mm off
    #: on the `sweep` (``docs/estimator-fit.md``, "When the clamp has settled")
    clamp_tol: float = 1e-7
    #: ``clamp_tol`` and ``clamp_passes`` of the coarse scan, which only finds the basin
    coarse_clamp_tol: float = 1e-3
    coarse_clamp_passes: int = 4
    #: a start of the active set stops when its ``m`` comes this close (``1 - cos``) to the
    #: direction another start settled on (:meth:`_Problem.evaluate`)
    clamp_stop_tol: float = 1e-3
    #: the glossy model's starting exponents (the best at the Lambertian point starts the
    #: fit of the exponent; :mod:`scatterscan.estimate.glossy`); ``()``: no glossy model
    gloss_exponents: tuple[float, ...] = (10.0, 50.0, 200.0)
    #: the Lambertian fit's reduced chi-square above which the glossy model is tried
    gloss_trigger: float = 3.0
    seed: int = 0
    #: add light scattered twice to the model (``docs/estimator-fit.md``, "Double
    #: scattering"): its basis is computed at the single-scattering fit's point on
    #: ``double_pixels`` pixels per camera (interpolated to the others), held fixed in a
    #: new search within ``double_halfwidth_mm``, recomputed at the new point up to
    #: ``double_rounds`` times while the point moves more than ``fine_step_mm``
    double_scattering: bool = False
    #: refine the point off the beam, jointly with the beam (``docs/estimator-fit.md``,
    #: "Joint refinement"): the halo's chi-square (rescaled to a reduced chi-square of 1)
    #: plus each camera's trail-line term, minimised over the point in 3D from the fit's
    #: point (Nelder-Mead, at most ``joint_evals`` evaluations); needs the trails. Off by
    #: default: measured, it helps only where the halo model is off (``benchmarks/joint.md``)
    joint_beam: bool = False
    joint_evals: int = 40
    double_pixels: int = 400
    double_halfwidth_mm: float = 10.0
    double_rounds: int = 2

    def with_coarse_clamp(self) -> FitSettings:
        """These settings with the coarse scan's clamp (``coarse_clamp_tol``,
        ``coarse_clamp_passes``): for searches that only screen, the coarse scan's and
        the short joint fits that rank several beams' trail pairings."""
        return replace(self, clamp_tol=self.coarse_clamp_tol, clamp_passes=self.coarse_clamp_passes)


@dataclass
class FitResult:
    """Outcome of :func:`fit_point`.

    ``t_sigma`` is the 1-sigma uncertainty of ``t`` (mm along the beam): the width of the
    chi-square parabola at its minimum (``Delta chi2 = 1``) with the noise model rescaled
    to a reduced chi-square of 1; NaN when the minimum lies at the end of the search.
    """

    t: float
    point: NDArray[np.float64]
    m: NDArray[np.float64]
    normal: NDArray[np.float64]
    chi2: float
    dof: int
    t_grid: NDArray[np.float64]
    chi2_grid: NDArray[np.float64]
    per_camera_t: dict[str, float] = field(default_factory=dict)
    n_pixels: dict[str, int] = field(default_factory=dict)
    noise_gain: dict[str, float] = field(default_factory=dict)
    glossy: bool = False
    t_sigma: float = float("nan")
    #: the glossy model's fitted lobe (``normal``, ``exponent``, ``amplitude``, ``beam``,
    #: ``sigma_inflation``; :mod:`scatterscan.estimate.glossy`) when it won; None otherwise
    lobe: dict | None = None
    #: the joint refinement: the point's distance from the beam (mm), its move from the
    #: fit's point on the beam (mm), the objective before and after; empty when not run
    joint: dict = field(default_factory=dict)

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / max(self.dof, 1)


def noise_gain(image: NDArray, valid: NDArray, block: int = 32, reach: int = 2) -> NDArray:
    """Poisson gain map ``a`` (variance = a * mean), measured from the image itself.

    The residual of the image against its local mean (normalised Gaussian
    convolution over valid pixels, sigma 1.5 px) has variance ``a * I * c`` for a
    Poisson image, ``c`` the kernel's variance factor; ``a`` is the median of
    ``r^2 / (c I)`` divided by the median of a chi-square with one degree of
    freedom (0.455), taken per ``block x block`` tile (an HDR merge of a bracket
    has a different gain wherever another exposure was used). A tile with fewer than
    64 measured pixels (cut by a mask or a trail's band) takes the median of the
    tiles within ``reach`` tiles of it (a ``2 reach + 1`` square of tiles), and when
    those too have fewer than 64, the image's median.

    Returns
    -------
    (H, W) ndarray
        The gain of every pixel (0 where nothing could be measured).
    """
    ratio, good = _noise_ratio(image, valid)
    H, W = image.shape
    if good.sum() < 50:
        return np.zeros((H, W))
    overall = float(np.nanmedian(ratio)) / 0.455
    nb_r, nb_c = -(-H // block), -(-W // block)
    pad = np.full((nb_r * block, nb_c * block), np.nan)
    pad[:H, :W] = ratio
    tiles = pad.reshape(nb_r, block, nb_c, block).transpose(0, 2, 1, 3).reshape(nb_r, nb_c, -1)
    count = np.sum(np.isfinite(tiles), axis=-1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # tiles without valid pixels
        med = np.nanmedian(np.where(count[..., None] >= 64, tiles, np.nan), axis=-1) / 0.455
        for i, j in zip(*np.nonzero(count < 64), strict=True):  # the tiles around
            near = tiles[max(i - reach, 0) : i + reach + 1, max(j - reach, 0) : j + reach + 1]
            if np.isfinite(near).sum() >= 64:
                med[i, j] = np.nanmedian(near) / 0.455
    med = np.where(np.isfinite(med), med, overall)
    return np.repeat(np.repeat(med, block, 0), block, 1)[:H, :W]


def _noise_ratio(image: NDArray, valid: NDArray) -> tuple[NDArray, NDArray]:
    """``r^2 / (c I)`` of :func:`noise_gain` (NaN where not measurable) and where it is measured."""
    img = np.where(valid, image, 0.0).astype(np.float64)
    w = valid.astype(np.float64)
    k = cv2.getGaussianKernel(9, 1.5)
    k2 = k @ k.T
    num = cv2.sepFilter2D(img, -1, k, k, borderType=cv2.BORDER_REFLECT)
    den = cv2.sepFilter2D(w, -1, k, k, borderType=cv2.BORDER_REFLECT)
    mean = num / np.maximum(den, 1e-12)
    c = 1.0 - 2.0 * k2[4, 4] + np.sum(k2**2)
    good = valid & (den > 0.9) & (mean > 0)
    ratio = np.full(image.shape, np.nan)
    ratio[good] = (img - mean)[good] ** 2 / (c * mean[good])
    return ratio, good


def _noise_gain_at(image: NDArray, excluded: NDArray, rows: NDArray, cols: NDArray,
                   block: int = 32, reach: int = 2) -> NDArray:
    """``noise_gain(image, ~excluded, block, reach)[rows, cols]``, computed only on the
    tiles of those pixels (and, for those with too few values, the tiles within ``reach``
    of them), the image's median only when needed.

    The ratios are those of :func:`noise_gain` up to the rounding of the convolution
    (a Numba kernel instead of OpenCV's: relative differences ~1e-16).
    """
    H, W = image.shape
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    if rows.size == 0:
        return np.zeros(0)
    if min(H, W) < 9:
        return noise_gain(image, ~excluded, block, reach)[rows, cols]
    tr, tc = rows // block, cols // block
    nbc = -(-W // block)
    uniq, inv = np.unique(tr * nbc + tc, return_inverse=True)
    ur, uc = uniq // nbc, uniq % nbc
    img = np.ascontiguousarray(image)
    ex = np.ascontiguousarray(excluded, bool).view(np.uint8)
    k, c = _gain_kernel()
    # the pixels' tiles only; a tile with too few values: the tiles within reach of it
    med, n = _tile_ratio_medians(img, ex, k, c, ur, uc, block, 0, 64)
    if int(n.sum()) < 50:
        return noise_gain(image, ~excluded, block, reach)[rows, cols]  # maybe too few in the image
    cut = np.flatnonzero(~np.isfinite(med))
    if cut.size:
        med[cut] = _tile_ratio_medians(img, ex, k, c, ur[cut], uc[cut], block, reach, 64)[0]
    med = med / 0.455
    if not np.isfinite(med).all():
        ratio, n_all = _ratio_values(img, ex, k, c, 0, H, 0, W)
        overall = _median_nonneg(ratio.reshape(-1), n_all) / 0.455
        med = np.where(np.isfinite(med), med, overall)
    return med[inv.reshape(-1)]


def _gain_kernel() -> tuple[NDArray, float]:
    """The 9-tap Gaussian (sigma 1.5) of :func:`noise_gain` and its variance factor ``c``."""
    k = cv2.getGaussianKernel(9, 1.5)
    k2 = k @ k.T
    return np.ascontiguousarray(k[:, 0], np.float64), float(1.0 - 2.0 * k2[4, 4] + np.sum(k2**2))


@nb.njit(cache=True)
def _ratio_row(image: NDArray, excluded: NDArray, k: NDArray, c: float, r: int, c0: int,
               c1: int, out: NDArray, src: NDArray, pn: NDArray, pd: NDArray, hn: NDArray,
               hd: NDArray) -> int:  # pragma: no cover - compiled
    """:func:`_noise_ratio`'s values of row ``r`` on columns ``[c0, c1)`` into ``out``
    (NaN where not measured; 9 x 9 separable Gaussian over the whole image, reflected at
    its borders) and how many there are; ``excluded`` as uint8 (0 or 1). Every value is
    computed from its own neighbourhood in one fixed order: the same wherever the
    segment lies. ``src`` (int), ``pn``, ``pd`` (at least ``c1 - c0 + 8`` long), ``hn``,
    ``hd`` (at least ``c1 - c0``): work buffers."""
    H, W = image.shape
    w = c1 - c0
    for p in range(w + 8):
        col = c0 - 4 + p
        src[p] = -col - 1 if col < 0 else (2 * W - col - 1 if col >= W else col)
    p_lo, p_hi = max(0, 4 - c0), min(w + 8, W - c0 + 4)  # the columns inside the image
    pn[: w + 8] = 0.0  # the vertical pass, columns c0 - 4 ... c1 + 3 (reflected)
    pd[: w + 8] = 0.0
    for i in range(9):
        rr = r + i - 4
        rr = -rr - 1 if rr < 0 else (2 * H - rr - 1 if rr >= H else rr)
        ki = k[i]
        for q in range(p_lo + (w + 8 - p_hi)):  # the reflected columns
            p = q if q < p_lo else p_hi + q - p_lo
            e = excluded[rr, src[p]]
            pn[p] += ki * (image[rr, src[p]] if e == 0 else 0.0)
            pd[p] += ki * (1.0 - e)
        for q in range(p_hi - p_lo):
            e = excluded[rr, c0 - 4 + p_lo + q]
            pn[p_lo + q] += ki * (image[rr, c0 - 4 + p_lo + q] if e == 0 else 0.0)
            pd[p_lo + q] += ki * (1.0 - e)
    hn[:w] = 0.0
    hd[:w] = 0.0
    for j in range(9):  # the horizontal pass
        kj = k[j]
        for q in range(w):
            hn[q] += kj * pn[q + j]
            hd[q] += kj * pd[q + j]
    m = 0
    for q in range(w):
        den = hd[q]
        mean = hn[q] / max(den, 1e-12)
        if excluded[r, c0 + q] == 0 and den > 0.9 and mean > 0:
            d = image[r, c0 + q] - mean
            out[q] = d * d / (c * mean)
            m += 1
        else:
            out[q] = np.nan
    return m


@nb.njit(cache=True, parallel=True)
def _ratio_values(image: NDArray, excluded: NDArray, k: NDArray, c: float, r0: int, r1: int,
                  c0: int, c1: int) -> tuple[NDArray, int]:  # pragma: no cover - compiled
    """:func:`_ratio_row` on ``[r0, r1) x [c0, c1)`` (rows in parallel) and how many
    values there are."""
    out = np.empty((r1 - r0, c1 - c0))
    counts = np.zeros(r1 - r0, np.int64)
    w = c1 - c0
    for r in nb.prange(r0, r1):
        counts[r - r0] = _ratio_row(image, excluded, k, c, r, c0, c1, out[r - r0],
                                    np.empty(w + 8, np.int64), np.empty(w + 8),
                                    np.empty(w + 8), np.empty(w), np.empty(w))
    return out, int(counts.sum())


@nb.njit(cache=True, parallel=True)
def _tile_ratio_medians(image: NDArray, excluded: NDArray, k: NDArray, c: float,
                        tile_r: NDArray, tile_c: NDArray, block: int, rad: int,
                        min_count: int) -> tuple[NDArray, NDArray]:  # pragma: no cover
    """For each tile ``(tile_r, tile_c)``: the median of the ratios (:func:`_ratio_row`)
    over the tiles within ``rad`` of it (clipped to the image; NaN with fewer than
    ``min_count`` finite values, as ``nanmedian`` else) and how many finite values there
    are. Tiles in parallel."""
    H, W = image.shape
    n = tile_r.size
    out = np.full(n, np.nan)
    counts = np.zeros(n, np.int64)
    for i in nb.prange(n):
        r_lo, r_hi = max((tile_r[i] - rad) * block, 0), min((tile_r[i] + 1 + rad) * block, H)
        c_lo, c_hi = max((tile_c[i] - rad) * block, 0), min((tile_c[i] + 1 + rad) * block, W)
        w = max(c_hi - c_lo, 0)
        buf = np.empty(max(r_hi - r_lo, 0) * w)
        row = np.empty(w)
        src = np.empty(w + 8, np.int64)
        pn, pd = np.empty(w + 8), np.empty(w + 8)
        hn, hd = np.empty(w), np.empty(w)
        m = 0
        n_finite = 0
        for r in range(r_lo, r_hi):
            _ratio_row(image, excluded, k, c, r, c_lo, c_hi, row, src, pn, pd, hn, hd)
            for q in range(w):
                x = row[q]
                if not math.isnan(x):
                    buf[m] = x
                    m += 1
                    if math.isfinite(x):
                        n_finite += 1
        counts[i] = n_finite
        if n_finite >= min_count:
            out[i] = np.median(buf[:m])
    return out, counts


@nb.njit(cache=True)
def _median_nonneg(x: NDArray, n: int) -> float:  # pragma: no cover - compiled
    """``np.median`` of the ``n`` non-NaN values of ``x``, all >= 0: a radix select on the
    leading 20 bits (non-negative floats order as their bit patterns)."""
    if n == 0:
        return np.nan
    bits = x.view(np.uint64)
    hist = np.zeros(1 << 20, np.int64)
    for i in range(x.size):
        if not np.isnan(x[i]):
            hist[bits[i] >> np.uint64(44)] += 1
    lo_k, hi_k = (n - 1) // 2, n // 2
    acc = 0
    b_lo, b_hi, base_lo, base_hi = -1, -1, 0, 0
    for b in range(hist.size):
        if b_lo < 0 and acc + hist[b] > lo_k:
            b_lo, base_lo = b, acc
        if acc + hist[b] > hi_k:
            b_hi, base_hi = b, acc
            break
        acc += hist[b]
    sel_lo = np.empty(hist[b_lo])
    sel_hi = np.empty(hist[b_hi])
    i_lo, i_hi = 0, 0
    for i in range(x.size):
        if not np.isnan(x[i]):
            b = bits[i] >> np.uint64(44)
            if b == b_lo:
                sel_lo[i_lo] = x[i]
                i_lo += 1
            if b == b_hi:
                sel_hi[i_hi] = x[i]
                i_hi += 1
    a = np.sort(sel_lo)[lo_k - base_lo]
    b2 = np.sort(sel_hi)[hi_k - base_hi]
    return (a + b2) / 2.0


@nb.njit(cache=True, inline="always")
def _within(pu: float, pv: float, a0: float, a1: float, ab0: float, ab1: float, L2: float,
            r_px: float, r2_lo: float, r2_hi: float) -> bool:  # pragma: no cover - compiled
    """``hypot(p - closest point of the segment) <= r_px``, decided by the squares away from
    the boundary (``r2_lo``, ``r2_hi``: r_px^2 -/+ 1e-9 relative) and by ``hypot`` near it."""
    tt = min(max(((pu - a0) * ab0 + (pv - a1) * ab1) / L2, 0.0), 1.0)
    dx, dy = pu - (a0 + tt * ab0), pv - (a1 + tt * ab1)
    d2 = dx * dx + dy * dy
    if d2 < r2_lo:
        return True
    if d2 > r2_hi:
        return False
    return math.hypot(dx, dy) <= r_px


def _near_segment(a0: float, a1: float, ab0: float, ab1: float, L2: float, r_px: float,
                  u0: int, u1: int, v0: int, v1: int, excluded: NDArray,
                  image: NDArray) -> NDArray:
    """Row-major indices of the pixels of ``[v0, v1] x [u0, u1]`` within ``r_px`` of the
    segment ``a + s ab`` (``s`` in [0, 1]), not excluded, finite (ascending).

    One pass over the rows' spans into a NumPy array as long as the spans (millions
    of pixels at full size: NumPy's allocation gets huge pages, a Numba one faults in
    each 4 KiB page); the result is its first part."""
    spans = _stadium_spans(a0, a1, ab0, ab1, L2, r_px, u0, u1, v0, v1)
    out = np.empty(int(np.maximum(spans[:, 1] - spans[:, 0] + 1, 0).sum()), np.int64)
    n = _fill_near_segment(a0, a1, ab0, ab1, L2, r_px, v0, spans, excluded, image, out)
    return out[:n]


@nb.njit(cache=True, nogil=True)
def _stadium_spans(a0: float, a1: float, ab0: float, ab1: float, L2: float, r_px: float,
                   u0: int, u1: int, v0: int, v1: int) -> NDArray:  # pragma: no cover - compiled
    """:func:`_stadium_span` of each row ``v0 ... v1``, as ``(rows, 2)``."""
    nr = v1 - v0 + 1
    spans = np.empty((nr, 2), np.int64)
    for i in range(nr):
        spans[i, 0], spans[i, 1] = _stadium_span(float(v0 + i), a0, a1, ab0, ab1, L2, r_px, u0, u1)
    return spans


@nb.njit(cache=True, nogil=True)
def _fill_near_segment(a0: float, a1: float, ab0: float, ab1: float, L2: float, r_px: float,
                       v0: int, spans: NDArray, excluded: NDArray, image: NDArray,
                       out: NDArray) -> int:  # pragma: no cover - compiled
    """:func:`_near_segment`'s pixels of the rows' ``spans`` into ``out``; how many."""
    W = image.shape[1]
    r2_lo, r2_hi = r_px * r_px * (1.0 - 1e-9), r_px * r_px * (1.0 + 1e-9)
    k = 0
    for i in range(spans.shape[0]):
        v = v0 + i
        pv = float(v)
        for u in range(spans[i, 0], spans[i, 1] + 1):
            if _within(float(u), pv, a0, a1, ab0, ab1, L2, r_px, r2_lo, r2_hi) and \
                    not excluded[v, u] and math.isfinite(image[v, u]):
                out[k] = v * W + u
                k += 1
    return k


@nb.njit(cache=True, inline="always")
def _stadium_span(pv: float, a0: float, a1: float, ab0: float, ab1: float, L2: float,
                  r_px: float, u0: int, u1: int) -> tuple[int, int]:  # pragma: no cover
    """Columns ``[c0, c1]`` (within ``[u0, u1]``) of row ``pv`` that may lie within ``r_px``
    of the segment ``a + s ab``: the row's chord of the two end discs and of the band
    between them (the region is convex, so their union is one interval), 2 px wider
    (the exact test is :func:`_within`). ``c0 > c1``: none."""
    lo, hi = np.inf, -np.inf
    for e0, e1 in ((a0, a1), (a0 + ab0, a1 + ab1)):  # the end discs
        dv = pv - e1
        if abs(dv) <= r_px:
            h = math.sqrt(max(r_px * r_px - dv * dv, 0.0))
            lo, hi = min(lo, e0 - h), max(hi, e0 + h)
    L = math.sqrt(L2)
    # the band: 0 <= (p - a) . ab <= L2 and |(p - a) x ab| <= r L, each linear in u
    b_lo, b_hi = -np.inf, np.inf
    for cu, rest, c_min, c_max in ((ab0, (pv - a1) * ab1, 0.0, L2),
                                   (-ab1, (pv - a1) * ab0, -r_px * L, r_px * L)):
        # c_min <= cu (u - a0) + rest <= c_max
        if abs(cu) < 1e-12:
            if rest < c_min - 1e-9 * max(abs(c_min), 1.0) or rest > c_max + 1e-9 * max(abs(c_max), 1.0):
                b_lo, b_hi = np.inf, -np.inf
            continue
        x1, x2 = (c_min - rest) / cu + a0, (c_max - rest) / cu + a0
        b_lo, b_hi = max(b_lo, min(x1, x2)), min(b_hi, max(x1, x2))
    b_lo, b_hi = max(b_lo, float(u0)), min(b_hi, float(u1))  # (unbounded: a level constraint)
    if b_lo <= b_hi:
        lo, hi = min(lo, b_lo), max(hi, b_hi)
    if not lo <= hi:
        return u0, u0 - 1
    c0 = max(u0, int(math.floor(lo)) - 2)
    c1 = min(u1, int(math.ceil(hi)) + 2)
    return c0, c1


def _select_pixels(view: FitView, seg: NDArray, radius_mm: float, n: int,
                   rng: np.random.Generator) -> NDArray:
    """At most ``n`` pixels ``(u, v)`` drawn (without replacement, ``rng``) from those of
    :func:`_candidate_pixels`, in row-major order."""
    return _draw_pixels(_candidate_pixels(view, seg, radius_mm), view.image.shape[1], n, rng)


def _candidate_pixels(view: FitView, seg: NDArray, radius_mm: float) -> NDArray:
    """Row-major indices of the pixels within the image of ``radius_mm`` of the segment
    ``seg`` (at its mean point), not excluded, finite."""
    cam = view.camera
    uv = cam.project(seg)
    if not np.isfinite(uv).all():
        return np.zeros(0, np.int64)
    r_px = float(cam.image_length(seg.mean(axis=0), radius_mm))
    H, W = view.image.shape
    a, b = uv
    # only the bounding box of the segment's r_px neighbourhood (full-size images); the
    # indices are those of the whole image, so the draw is the same as over all pixels
    u0, v0 = np.maximum(np.floor(np.minimum(a, b) - r_px - 1), 0).astype(int)
    u1 = int(min(np.ceil(max(a[0], b[0]) + r_px + 1), W - 1))
    v1 = int(min(np.ceil(max(a[1], b[1]) + r_px + 1), H - 1))
    if u1 < u0 or v1 < v0:
        return np.zeros(0, np.int64)
    ab = b - a
    L2 = max(float(ab @ ab), 1e-12)
    return _near_segment(float(a[0]), float(a[1]), float(ab[0]), float(ab[1]), L2, r_px,
                         int(u0), u1, int(v0), v1, np.ascontiguousarray(view.excluded, bool),
                         np.ascontiguousarray(view.image))


def _draw_pixels(full: NDArray, W: int, n: int, rng: np.random.Generator) -> NDArray:
    """At most ``n`` of the row-major indices ``full`` (a seeded draw, in order) as ``(u, v)``."""
    if full.size > n:
        full = np.sort(rng.choice(full, size=n, replace=False))
    return np.stack([full % W, full // W], -1).astype(np.float64)


@nb.njit(cache=True)
def _irls(A: NDArray, y: NDArray, gain: NDArray, y_floor: float, rel: float, v0: float,
          huber: float, passes: int) -> tuple[NDArray, NDArray]:  # pragma: no cover - compiled
    """:meth:`_Problem.solve`: ``passes`` weighted solves of ``A x ~ y`` with the variance
    ``gain (p + y_floor) + (rel p)^2 + v0`` of the prediction ``p = max(A x, 0)`` (of
    ``max(y, 0)`` at first) and Huber weights (``huber`` sigmas); the solution and each
    pixel's ``2 rho(r)``. Raises LinAlgError for a singular normal matrix."""
    N, p = A.shape
    var = np.empty(N)
    hub = np.ones(N)
    r = np.zeros(N)
    for i in range(N):
        q = max(y[i], 0.0)
        var[i] = gain[i] * (q + y_floor) + (rel * q) ** 2 + v0
    x = np.zeros(p)
    for _ in range(passes):
        M = np.zeros((p, p))
        b = np.zeros(p)
        for i in range(N):
            wi = hub[i] / var[i]
            for j in range(p):
                aj = A[i, j] * wi
                b[j] += aj * y[i]
                for k in range(j + 1):
                    M[j, k] += aj * A[i, k]
        for j in range(p):
            for k in range(j + 1, p):
                M[j, k] = M[k, j]
        x = np.linalg.solve(M, b)
        for i in range(N):
            pred = 0.0
            for j in range(p):
                pred += A[i, j] * x[j]
            q = max(pred, 0.0)
            var[i] = gain[i] * (q + y_floor) + (rel * q) ** 2 + v0
            r[i] = abs(y[i] - pred) / np.sqrt(var[i])
            hub[i] = 1.0 if r[i] <= huber else huber / max(r[i], 1e-300)
    rho2 = np.empty(N)
    for i in range(N):  # Huber loss, scaled so that it equals chi2 for inliers
        rho2[i] = r[i] * r[i] if r[i] <= huber else 2.0 * huber * r[i] - huber * huber
    return x, rho2


#: Sub-pixel rays per axis of a pixel's footprint where a polygon's shadow edge crosses it
#: (:func:`~scatterscan.physics.halo.halo_basis_footprint`; the simulator's ``ss_halo``,
#: both :data:`~scatterscan.geometry.camera.HALO_SUBPIXELS`); 1: centre rays only
FOOTPRINT_SS = HALO_SUBPIXELS

#: Footprints only with at most this many blocker polygons. Planar screens (sheets) are a
#: few triangles; a curved visual-hull face is hundreds, and on the `sweep` scene's 50
#: shots with such a face (243 triangles, 512 x 384) footprints made the estimate 3x
#: slower (median 5.4 -> 15.9 s) for the same points (median error 0.0224 -> 0.0223 mm)
FOOTPRINT_MAX_POLYGONS = 64


class _Problem:
    """Stacked pixels of all views and the weighted least-squares solve per candidate."""

    def __init__(self, views, beam, seg, medium, box, surfaces, settings):
        rng = np.random.default_rng(settings.seed)
        self.settings = settings
        self.medium = medium
        self.surfaces = surfaces
        self.beam = beam
        O, D, SN, SF, Y, CAM, A, SUB = [], [], [], [], [], [], [], []
        self.names = []
        self.n_pixels = {}
        self.gains = {}
        # each camera's candidate pixels in threads, the draws in the cameras' order
        cands = per_camera_or_raise(lambda i: _candidate_pixels(views[i], seg, settings.radius_mm),
                                    list(range(len(views))))
        # the draws in the cameras' order (one generator), then each camera's rays and
        # noise gains in threads
        draws = [_draw_pixels(cands[ci], v.image.shape[1], settings.n_pixels, rng)
                 for ci, v in enumerate(views)]

        # with a few polygon blockers (sheets), each pixel's footprint too (FOOTPRINT_SS^2
        # sub-pixel rays): a shadow's edge along a pixel makes its centre ray a step of the
        # spot's position
        footprint = (surfaces is not None and 0 < surfaces.polys.shape[0] <= FOOTPRINT_MAX_POLYGONS
                     and FOOTPRINT_SS > 1)

        def camera_pixels(ci):
            v, uv = views[ci], draws[ci]
            o, d = v.camera.rays(uv)
            sn, sf = box_intervals(o, d, *box)
            keep = sf > sn
            o, d, sn, sf, uv = o[keep], d[keep], sn[keep], sf[keep], uv[keep]
            rr, cc = np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)
            sub = None
            if footprint:
                off = subpixel_offsets(FOOTPRINT_SS)
                o9, d9 = v.camera.rays((uv[:, None, :] + off[None]).reshape(-1, 2))
                sn9, sf9 = box_intervals(o9, d9, *box)
                k = off.shape[0]
                sub = (o9.reshape(-1, k, 3), d9.reshape(-1, k, 3), sn9.reshape(-1, k),
                       sf9.reshape(-1, k))
            y = np.asarray(v.image[rr, cc], np.float64)  # a float32 image's values as float64
            return (o, d, sn, sf, y, _noise_gain_at(v.image, v.excluded, rr, cc), sub)

        drawn = [ci for ci in range(len(views)) if draws[ci].shape[0] > 0]
        pixels = per_camera_or_raise(camera_pixels, drawn)
        for ci, v in enumerate(views):
            if ci not in pixels or pixels[ci][4].size == 0:
                # nothing drawn, or every drawn pixel's ray misses the tank: not a camera of
                # this fit (its name would have no pixels, nor a column of the model)
                self.n_pixels[v.camera.name] = 0
                continue
            o, d, sn, sf, y, gain, sub = pixels[ci]
            if sub is not None:
                SUB.append(sub)
            O.append(o)
            D.append(d)
            SN.append(sn)
            SF.append(sf)
            Y.append(y.astype(np.float64))
            CAM.append(np.full(y.size, ci))
            A.append(gain)
            self.names.append(v.camera.name)
            self.n_pixels[v.camera.name] = int(y.size)
            self.gains[v.camera.name] = float(np.median(gain))
        if not O:
            raise ValueError("no pixel to fit: every pixel near the beam is masked")
        self.o = np.concatenate(O)
        self.d = np.concatenate(D)
        self.sn = np.concatenate(SN)
        self.sf = np.concatenate(SF)
        self.y = np.concatenate(Y)
        self.cam = np.concatenate(CAM)
        self.gain = np.concatenate(A)
        if SUB:
            self.o_sub, self.d_sub, self.sn_sub, self.sf_sub = (
                np.concatenate([t[k] for t in SUB]) for k in range(4))
        cams = np.unique(self.cam)
        self.onehot = (self.cam[:, None] == cams[None, :]).astype(np.float64)
        ymax = float(np.max(np.abs(self.y))) if self.y.size else 1.0
        # Poisson floor: the variance of a pixel at 10 % of the median brightness, so
        # that a prediction of 0 where light is seen is a large but finite residual
        self.y_floor = 0.1 * float(np.median(np.maximum(self.y, 0.0)))
        self.v0 = (1e-6 * ymax) ** 2 + 1e-300

    def subset(self, per_camera: int) -> _Problem:
        """A view of at most ``per_camera`` pixels of each camera (seeded draw, in order),
        sharing the settings; ``self`` when no camera has more."""
        rng = np.random.default_rng(self.settings.seed + 2)
        keep = []
        for ci in np.unique(self.cam):
            idx = np.flatnonzero(self.cam == ci)
            if idx.size > per_camera:
                idx = np.sort(rng.choice(idx, size=per_camera, replace=False))
            keep.append(idx)
        keep = np.concatenate(keep)
        if keep.size == self.y.size:
            return self
        sub = object.__new__(_Problem)
        sub.__dict__.update(self.__dict__)
        for name in ("o", "d", "sn", "sf", "y", "cam", "gain", "onehot"):
            setattr(sub, name, getattr(self, name)[keep])
        for name in ("extra", "double", "o_sub", "d_sub", "sn_sub", "sf_sub"):
            v = getattr(self, name)
            if v is not None:
                setattr(sub, name, v[keep])
        return sub

    def with_settings(self, settings: FitSettings) -> _Problem:
        """A view of the same pixels with other settings (e.g. fewer nodes)."""
        out = object.__new__(_Problem)
        out.__dict__.update(self.__dict__)
        out.settings = settings
        return out

    def centre_rays(self) -> _Problem:
        """A view of the same pixels without their footprints (:attr:`o_sub`): each pixel
        its centre ray; ``self`` when it has none."""
        if self.o_sub is None:
            return self
        out = self.with_settings(self.settings)
        out.o_sub = out.d_sub = out.sn_sub = out.sf_sub = None
        return out

    #: the glossy model's fixed normal, exponent and beam hypothesis ``(n, e, reflected)``
    #: (:mod:`scatterscan.estimate.glossy`): when set, every evaluation is that model's;
    #: None: the Lambertian model
    lobe: tuple[NDArray, float, bool] | None = None
    #: fixed extra model columns ``(N, k)`` fitted with ``m`` (the halos of a shot's
    #: other beams, :mod:`scatterscan.estimate.multifit`); None: none
    extra: NDArray | None = None

    #: fixed double-scattering basis ``(N, 3)`` added to the halo's (``fit_point`` with
    #: ``FitSettings.double_scattering``); None: single scattering only
    double: NDArray | None = None

    #: each pixel's sub-pixel rays ``(N, K, 3)``, ``(N, K)`` (:data:`FOOTPRINT_SS`), when the
    #: blockers have polygons (:func:`~scatterscan.physics.halo.halo_basis_footprint`);
    #: None: the centre rays only
    o_sub: NDArray | None = None
    d_sub: NDArray | None = None
    sn_sub: NDArray | None = None
    sf_sub: NDArray | None = None

    def basis(self, P, clamp):
        if self.o_sub is not None:
            G = halo_basis_footprint(self.o_sub, self.d_sub, self.sn_sub, self.sf_sub, P,
                                     self.medium, self.surfaces, clamp=clamp,
                                     n_nodes=self.settings.n_nodes)
        else:
            G = halo_basis(self.o, self.d, self.sn, self.sf, P, self.medium, self.surfaces,
                           clamp=clamp, n_nodes=self.settings.n_nodes)
        return G if self.double is None else G + self.double

    def double_basis(self, P, clamp, box):
        """The double-scattering basis at ``P`` on every pixel: exact on up to
        ``double_pixels`` per camera, linearly interpolated in between (over the view
        rays' closest approach to ``P``, in the plane across the camera's mean ray)."""
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        from ..physics.double import double_basis

        out = np.zeros((self.y.size, 3))
        rng = np.random.default_rng(self.settings.seed + 1)
        for ci in np.unique(self.cam):
            idx = np.flatnonzero(self.cam == ci)
            k = min(idx.size, max(self.settings.double_pixels, 3))
            sub = np.sort(rng.choice(idx, size=k, replace=False)) if k < idx.size else idx
            G2 = double_basis(self.o[sub], self.d[sub], self.sn[sub], self.sf[sub], P, self.medium,
                              self.surfaces, box, clamp=clamp)
            if sub.size == idx.size or sub.size < 8:
                out[sub] = G2
                continue
            dm = self.d[idx].mean(axis=0)
            dm /= np.linalg.norm(dm)
            a1 = np.cross(dm, [1.0, 0.0, 0.0] if abs(dm[0]) < 0.9 else [0.0, 1.0, 0.0])
            a1 /= np.linalg.norm(a1)
            a2 = np.cross(dm, a1)
            o, d = self.o[idx], self.d[idx]
            s0 = np.sum((P - o) * d, axis=1)
            e = o + s0[:, None] * d - P
            xy = np.stack([e @ a1, e @ a2], -1)
            pos = np.searchsorted(idx, sub)
            lin = LinearNDInterpolator(xy[pos], G2)(xy)
            near = NearestNDInterpolator(xy[pos], G2)(xy)
            out[idx] = np.where(np.isfinite(lin), lin, near)
            out[sub] = G2
        return out

    def var(self, pred):
        p = np.maximum(pred, 0.0)
        return self.gain * (p + self.y_floor) + (self.settings.rel_floor * p) ** 2 + self.v0

    def solve(self, G):
        """Robust weighted least squares for ``(m, c)``; returns the solution and ``2 rho(r)``.

        IRLS with Huber weights (``settings.irls`` re-weightings) in one Numba kernel
        (:func:`_irls`); a singular normal matrix falls back to :meth:`solve_numpy`,
        which solves that pass by least squares."""
        A = np.ascontiguousarray(np.concatenate([G, self.onehot], axis=1))
        try:
            return _irls(A, self.y, self.gain, float(self.y_floor), float(self.settings.rel_floor),
                         float(self.v0), float(self.settings.huber), int(self.settings.irls) + 1)
        except np.linalg.LinAlgError:
            return self.solve_numpy(G)

    def solve_numpy(self, G):
        """:meth:`solve` in NumPy (the same numbers to rounding), with a least-squares
        solve of a pass whose normal matrix is singular."""
        A = np.concatenate([G, self.onehot], axis=1)
        var = self.var(np.maximum(self.y, 0.0))
        hub = np.ones_like(self.y)
        k = self.settings.huber
        x = None
        for _ in range(self.settings.irls + 1):
            w = hub / var
            Aw = A * w[:, None]
            try:
                x = np.linalg.solve(A.T @ Aw, Aw.T @ self.y)
            except np.linalg.LinAlgError:
                x = np.linalg.lstsq(A * np.sqrt(w)[:, None], self.y * np.sqrt(w), rcond=None)[0]
            pred = A @ x
            var = self.var(pred)
            r = np.abs(self.y - pred) / np.sqrt(var)
            hub = np.where(r <= k, 1.0, k / np.maximum(r, 1e-300))
        # Huber loss, scaled so that it equals chi2 for inliers
        rho2 = np.where(r <= k, r * r, 2 * k * r - k * k)
        return x, rho2

    #: a further start of the clamp's active set (:meth:`evaluate`): the direction of the
    #: other beams' ``m`` in a joint fit of several beams (:mod:`scatterscan.estimate.multifit`)
    hint: NDArray | None = None

    def evaluate(self, t, clamp):
        """Loss at ``P(t)``, the best of the starts of the clamp's active set: ``-b`` (a
        surface facing the beam), ``clamp`` (e.g. the previous candidate's ``m``) and
        :attr:`hint` when set. The other starts run first; the start from ``-b`` stops
        once its ``m`` reaches the direction one of them settled on (the same active set:
        its further passes would repeat that start's)."""
        if self.lobe is not None:
            return self.evaluate_point(self.beam.at(t), clamp)
        done = [self._evaluate(t, start) for start in (clamp, self.hint) if start is not None]
        best = self._evaluate(t, -self.beam.direction, [d[1] for d in done])
        for other in done:
            if other[0] < best[0]:
                best = other
        return best

    def _evaluate(self, t, clamp, stop_at=()):
        """Loss at ``P(t)``: the clamp ``m . omega > 0`` is an active set, re-solved
        (at most ``clamp_passes`` times) until the direction of ``m`` is stable."""
        return self.evaluate_point(self.beam.at(t), clamp, stop_at=stop_at)

    def evaluate_point(self, P, clamp, passes=None, stop_at=()):
        """Loss at the 3D point ``P`` (on the beam or off it), as :meth:`_evaluate`
        (``passes``: at most that many active-set passes, default ``clamp_passes``;
        ``stop_at``: directions of ``m`` at which to stop, see :meth:`evaluate`); with
        :attr:`lobe` set, the glossy model's loss at ``P`` (``clamp`` unused)."""
        if self.lobe is not None:
            from .glossy import glossy_loss

            return glossy_loss(self, P, *self.lobe)[:3]
        best = None
        for _ in range(self.settings.clamp_passes if passes is None else passes):
            G = self.basis(P, clamp)
            if self.extra is not None:
                G = np.concatenate([G, self.extra], axis=1)
            x, r2 = self.solve(G)
            m = x[:3]
            loss = float(r2.sum())
            if best is None or loss < best[0]:
                best = (loss, m, r2)
            nm = np.linalg.norm(m)
            if clamp is not None and nm > 0 and \
                    np.dot(m, clamp) >= (1.0 - self.settings.clamp_tol) * nm * np.linalg.norm(clamp):
                break
            if nm == 0:
                break
            if any(np.dot(m, q) >= (1.0 - self.settings.clamp_stop_tol) * nm * np.linalg.norm(q)
                   for q in stop_at
                   if np.linalg.norm(q) > 0):
                break
            clamp = m
        return best


def fit_point(views: list[FitView], beam: Line3D, t_range: tuple[float, float], medium: Medium,
              box: tuple[NDArray, NDArray], surfaces: Surfaces | None = None,
              settings: FitSettings = FitSettings(),
              trails: list[TrailLine] | None = None) -> FitResult:
    """Find the reflecting point on ``beam`` by fitting the halo model to the images.

    Parameters
    ----------
    views : list of FitView
        Cameras with images and excluded pixels.
    beam : Line3D
        The 3D beam (direction of travel).
    t_range : (float, float)
        Beam parameters (mm) that can hold the point (inside every object mask).
    medium : Medium
        The medium (from the manifest, or the paper's by default).
    box : (lo, hi)
        The medium box (tank inner faces), mm.
    surfaces : Surfaces, optional
        Known blockers of reflected light (e.g. screens).
    settings : FitSettings
    trails : list of TrailLine, optional
        Each camera's trail line with its 1-sigma error, for the joint refinement of the
        point and the beam (``settings.joint_beam``; two cameras or more, as one trail
        leaves the point free along that camera's rays); None: the point stays on the beam.

    Returns
    -------
    FitResult
    """
    surfaces = empty_surfaces() if surfaces is None else surfaces
    t0, t1 = float(t_range[0]), float(t_range[1])
    if not t1 > t0:
        t1 = t0 + settings.coarse_step_mm
    seg = beam.at(np.array([t0, t1]))
    prob = _Problem(views, beam, seg, medium, (np.asarray(box[0]), np.asarray(box[1])),
                    surfaces, settings)
    # the one search over the whole range may walk past its fine window; the narrowed
    # searches below, and a joint fit's searches with other beams' halos held
    # (:mod:`~scatterscan.estimate.multifit`, where a window's end can face another beam's
    # point: a 4-beam shot's point went 30 mm off), stay in their windows
    res = _search(prob, beam, t0, t1, settings, walk_past=True)
    if settings.gloss_exponents and res.reduced_chi2 > settings.gloss_trigger:
        from .glossy import glossy_search

        glossy = glossy_search(prob, beam, t0, t1, settings, res)
        if glossy.chi2 < res.chi2:
            res = glossy
        else:
            prob.lobe = None
    if settings.double_scattering and np.linalg.norm(res.m) > 0:
        # y ~ (G1(t) + G2(t*)) m + c: the double-scattering basis, which varies slowly
        # with t, at the current point t* (clamped with its m), held fixed in a search
        # near t*; recomputed at the new point while the point moves
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        h = settings.double_halfwidth_mm
        for _ in range(max(1, settings.double_rounds)):
            prob.double = prob.double_basis(beam.at(res.t), res.m, (lo, hi))
            new = _search(prob, beam, max(t0, res.t - h), min(t1, res.t + h), settings)
            new.glossy, new.lobe = res.glossy, res.lobe
            moved = abs(new.t - res.t)
            res = new
            if moved <= settings.fine_step_mm or np.linalg.norm(res.m) == 0:
                break
    if settings.joint_beam and trails is not None and len(trails) >= 2 and np.linalg.norm(res.m) > 0:
        res = _refine_jointly(prob, res, trails, settings)
    return with_sigma_floor(res, [v.camera for v in views], beam.direction)


@dataclass
class TrailLine:
    """A camera and its fitted trail, for the joint refinement: how far a 3D point's
    projection lies from the trail's line, and that line's 1-sigma error there
    (:meth:`scatterscan.detect.trail.Trail2D.line_sigma_px`)."""

    camera: Camera
    trail: Trail2D

    def residual_px(self, X: NDArray) -> float:
        """Signed distance (px) of the projection of ``X`` from the line."""
        return float(self.trail.distance(self.camera.project(X)))

    def sigma_px(self, X: NDArray) -> float:
        """1-sigma error (px) of the line where ``X`` projects."""
        return float(self.trail.line_sigma_px(self.camera.project(X)))


def _refine_jointly(prob: _Problem, res: FitResult, trails: list[TrailLine],
                    settings: FitSettings) -> FitResult:
    """The point refined in 3D, with the beam free within its trails' errors.

    Objective: ``chi2_halo(P) / s + sum_c (r_c(P) / sigma_c)^2`` with ``s`` the fit's
    reduced chi-square at its minimum (the halo's noise model rescaled to it, as for
    ``t_sigma``), ``r_c`` the distance (px) of ``P``'s projection from camera ``c``'s
    trail line and ``sigma_c`` that line's 1-sigma error there: the beam through the
    refined point is the one that both trails and the halo agree on. Minimised by
    Nelder-Mead over ``P`` from the fit's point (start simplex 2 ``t_sigma`` along the
    beam, 2 trail sigmas across it); kept only when it lowers the objective.
    """
    from scipy.optimize import minimize

    dof = max(res.dof, 1)
    scale = max(res.chi2 / dof, 1e-12)
    b = prob.beam.direction
    e1 = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b, e1)
    P0 = res.point.copy()
    # sizes of the start simplex: the uncertainties along and across the beam
    px_mm = min(float(tl.camera.image_length(P0, 1.0)) for tl in trails)
    across = max(max(tl.sigma_px(P0) for tl in trails) / max(px_mm, 1e-9), 1e-3)
    along = 2.0 * res.t_sigma if np.isfinite(res.t_sigma) else settings.fine_step_mm
    along = float(np.clip(along, 0.01, settings.fine_step_mm * 4))
    basis = np.stack([b * along, e1 * 2 * across, e2 * 2 * across])

    def objective(x):
        P = P0 + x @ basis
        # the clamp stays that of the fit's m: the point moves by micrometres
        loss = prob.evaluate_point(P, res.m, passes=1)[0]
        trail = sum((tl.residual_px(P) / tl.sigma_px(P)) ** 2 for tl in trails)
        return loss / scale + trail

    f0 = objective(np.zeros(3))
    simplex = np.vstack([np.zeros(3), np.eye(3)])
    opt = minimize(objective, np.zeros(3), method="Nelder-Mead",
                   options=dict(initial_simplex=simplex, maxfev=settings.joint_evals,
                                xatol=0.02, fatol=0.05))
    info = {"objective_before": float(f0), "objective_after": float(opt.fun),
            "evaluations": int(opt.nfev)}
    if not opt.fun < f0:
        info.update(moved_mm=0.0, off_beam_mm=float(prob.beam.distance(P0)))
        res.joint = info
        return res
    P = P0 + opt.x @ basis
    loss, m, _ = prob.evaluate_point(P, res.m, passes=1)
    nm = np.linalg.norm(m)
    info.update(moved_mm=float(np.linalg.norm(P - P0)), off_beam_mm=float(prob.beam.distance(P)))
    res.joint = info
    res.point = P
    res.t = float(prob.beam.param(P))
    res.chi2 = float(loss)
    res.m = m
    res.normal = m / nm if nm > 0 else res.normal
    return res


def _fine_walk(at, lattice: NDArray, start: float, bounds: tuple[float, float] | None = None):
    """The part of the fine scan's ``lattice`` that its results depend on.

    ``at(t)`` gives ``(loss, m, per-camera losses)``. Starting from the 5 lattice points
    about ``start``, the evaluated interval grows one point at a time towards the side
    where the total loss or one camera's loss has its minimum at the interval's end, or
    where the total's minimum has fewer than 2 neighbours (the parabola's 5 points), and
    stops at the lattice's ends. Each point's evaluation does not depend on the others,
    so where every curve has one minimum in the lattice (the case of a fit's fine
    scan) the minima, the parabola and the per-camera minima are those of evaluating the
    whole lattice, with 5-9 of its 25 points evaluated on the scans measured
    (docs/estimator-fit.md, "Search").

    ``bounds`` (the search's range): where the *total* loss's minimum is at an end of
    the lattice (the coarse scan's minimum was more than the lattice's half-width from
    the fine one), the lattice goes on past that end in the same steps, up to
    ``bounds``, until the minimum has its 2 neighbours on either side (a camera's own
    minimum never extends it). Without this the point stayed at the lattice's end,
    without a parabola or a sigma (2 of 64 `sweep` shots at 512 x 384, one 1.5 mm off).

    Returns
    -------
    t, loss, m, per-camera losses : ndarray
        Of the evaluated interval, in lattice order.
    """
    n = lattice.size
    step = float(lattice[1] - lattice[0]) if n > 1 else 0.0
    k_lo, k_hi = 0, n  # the lattice's points are lattice[0] + k step, k in [k_lo, k_hi)
    if bounds is not None and step > 0:
        k_lo = -int(np.floor((float(lattice[0]) - bounds[0]) / step + 1e-9))
        k_hi = n + max(0, int(np.floor((bounds[1] - float(lattice[-1])) / step + 1e-9)))

    def t_of(k: int) -> float:
        return float(lattice[k]) if 0 <= k < n else float(lattice[0] + k * step)

    done: dict[int, tuple] = {}
    i0 = int(np.argmin(np.abs(lattice - start)))
    lo, hi = max(0, i0 - 2), min(n, i0 + 3)
    while True:
        for i in range(lo, hi):
            if i not in done:
                done[i] = at(t_of(i))
        loss = np.array([done[i][0] for i in range(lo, hi)])
        per = np.array([done[i][2] for i in range(lo, hi)]).reshape(hi - lo, -1)
        jb = lo + int(np.argmin(loss))
        ends = lo + np.argmin(per, axis=0) if per.shape[1] else np.array([], int)
        # the total's minimum extends the interval up to [k_lo, k_hi), a camera's minimum
        # at the interval's end within the lattice [0, n) only
        left = (jb - 2 < lo and lo > k_lo) or (lo > 0 and bool(np.any(ends == lo)))
        right = (jb + 3 > hi and hi < k_hi) or (hi < n and bool(np.any(ends == hi - 1)))
        if not (left or right):
            break
        lo -= int(left)
        hi += int(right)
    idx = range(lo, hi)
    return (np.array([t_of(i) for i in idx]), loss, np.array([done[i][1] for i in idx]).reshape(-1, 3),
            per)


def _search(prob, beam, t0, t1, settings, walk_past: bool = False) -> FitResult:
    """The coarse scan, the fine walk (past its window up to ``[t0, t1]`` when
    ``walk_past``: :func:`_fine_walk`'s ``bounds``) and the parabola: the point on
    ``beam`` in ``[t0, t1]``."""
    n = max(2, int(np.ceil((t1 - t0) / settings.coarse_step_mm)) + 1)
    grid = np.linspace(t0, t1, n)
    chi = np.empty(n)
    percam = np.zeros((n, len(prob.names)))
    ms = np.zeros((n, 3))
    clamp = None
    # the coarse scan on a subset of the pixels, its losses scaled to the full set's count
    # (per camera) so that the reported curve and the per-camera minima are comparable
    coarse = prob.subset(settings.coarse_pixels) if settings.coarse_pixels > 0 else prob
    coarse_settings = settings.with_coarse_clamp()
    if 0 < settings.coarse_nodes < settings.n_nodes:
        coarse_settings = replace(coarse_settings, n_nodes=settings.coarse_nodes)
    # the coarse scan on the pixels' centre rays
    coarse = coarse.with_settings(coarse_settings).centre_rays()
    cams_all = np.unique(prob.cam)
    scale = np.array([np.sum(prob.cam == c) / max(np.sum(coarse.cam == c), 1) for c in cams_all])
    for i, t in enumerate(grid):
        _, m, r2 = coarse.evaluate(t, clamp)
        ms[i] = m
        clamp = m if np.linalg.norm(m) > 0 else None
        for k in range(len(prob.names)):
            percam[i, k] = r2[coarse.cam == cams_all[k]].sum() * scale[k]
        chi[i] = percam[i].sum()
    ib = int(np.argmin(chi))
    # fine scan around the best: the lattice of ``fine_step_mm`` within
    # ``fine_halfwidth_mm``, evaluated only where the walk needs it
    h = settings.fine_halfwidth_mm
    lattice = np.arange(max(t0, grid[ib] - h), min(t1, grid[ib] + h) + 1e-9, settings.fine_step_mm)
    cams = np.unique(prob.cam)

    def at(t):
        loss, m, r2 = prob.evaluate(t, ms[ib])
        return loss, m, np.array([r2[prob.cam == c].sum() for c in cams])

    fine, fchi, fms, fper = _fine_walk(at, lattice, grid[ib], (t0, t1) if walk_past else None)
    jb = int(np.argmin(fchi))
    t_best = float(fine[jb])
    curvature = float("nan")
    if 0 < jb < fine.size - 1:
        sl = slice(max(0, jb - 2), min(fine.size, jb + 3))
        c2, c1, _ = np.polyfit(fine[sl] - fine[jb], fchi[sl], 2)
        if c2 > 0:
            curvature = float(c2)
            t_best = float(np.clip(fine[jb] - c1 / (2 * c2), fine[jb] - settings.fine_step_mm,
                                   fine[jb] + settings.fine_step_mm))
    chi_best, m_best, _ = prob.evaluate(t_best, fms[jb])
    nm = np.linalg.norm(m_best)
    normal = m_best / nm if nm > 0 else np.zeros(3)
    # each camera's own minimum along the beam (its share of the loss, on the fine
    # grid when it lies there): their spread is the cameras' disagreement
    ts_all = np.concatenate([grid, fine])
    per_all = np.concatenate([percam, fper])
    per_cam = {name: float(ts_all[int(np.argmin(per_all[:, k]))]) for k, name in enumerate(prob.names)}
    all_t = np.concatenate([grid, fine])
    all_chi = np.concatenate([chi, fchi])
    order = np.argsort(all_t)
    dof = int(prob.y.size - 3 - prob.onehot.shape[1])
    # 1-sigma along the beam: Delta chi2 = 1 on the parabola, with the noise model
    # rescaled so that the reduced chi2 is 1 (it is < 1 where the 3 % floor over-states
    # the noise, > 1 where the model misses something), times the calibration factor
    t_sigma = (SIGMA_CALIBRATION * float(np.sqrt(max(chi_best, 0.0) / max(dof, 1) / curvature))
               if np.isfinite(curvature) else float("nan"))
    return FitResult(t_best, beam.at(t_best), m_best, normal, chi_best, dof, all_t[order],
                     all_chi[order], per_cam, prob.n_pixels, prob.gains, t_sigma=t_sigma)
