"""Detect the laser trail in one image: a 2D line, sub-pixel, oriented (paper Sec. V.A).

The paper binarises the image (region A), removes the line-like part of A with an
erosion followed by a dilation sized from the laser's width in the image (region B),
keeps C = A - B and finds the 2D trail with a Hough transform. A single global
threshold cannot make region A here: the lit spot (inside the object mask) is about
1e5 times brighter than the trail, and the halo scattered from it is, near the spot,
as bright as the trail or brighter. So every threshold is *local* and derived from
the image itself:

1. The object mask, dilated by ``margin_px``, is excluded. The rest is worked on in
   log intensity (a multiplicative halo becomes additive and its Poisson/Monte
   Carlo noise roughly uniform).
2. Smooth background: a Gaussian-weighted local *linear* regression of the log image
   over the valid pixels (normalised convolution of the pixel moments, so a one-sided
   window at the mask's edge follows the halo's steep gradient instead of leaving a
   bright rim there). Its scale ``sigma_bg`` is several times the trail's width. It
   is fitted twice, the second time without the pixels that stood out in the first.
3. Noise: the residual's robust spread, ``1.4826 * MAD``, in blocks of about
   ``4 sigma_bg`` (interpolated between block centres), since the noise varies over
   the image. ``Z = residual / local sigma``.
4. Region A is ``Z > k``, with ``k = Phi^-1(1 - 1/N)`` for ``N`` valid pixels: about
   one noise pixel is expected in A by chance (``k`` about 4.6 for a VGA image).
5. Region B is the opening of A with a disc wider than the trail; the trail's
   thickness in A is read from A's distance transform (the upper end of its values
   on A's ridge pixels). C = A - B holds the line-like pixels.
6. Hough transform (``cv2.HoughLinesWithAccumulator``) of C; a few distinct peaks are
   kept as candidates.
7. Each candidate is refined on the linear image. Along the line, every 1 px slice
   across it gives a background (a straight-line fit of the slice's outer pixels, which
   follows the halo's gradient across the trail), the trail's signal above it, its
   significance against the outer pixels' noise, and the intensity-weighted centroid
   of the inner pixels, i.e. the ridge's sub-pixel offset. A total least squares line
   through the centroids of the significant slices (outliers rejected) replaces the
   candidate, and this is repeated until it stops moving. The width is the FWHM of the
   mean cross-profile of the pixels, and the windows are resized from it.
8. The visible extent is the longest run of significant slices. The line is extended
   past both ends; the end whose extension meets the object mask first is the end
   near the object, the other one is where the beam enters.

The candidate with the longest visible run wins.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, special

__all__ = ["Trail2D", "TrailError", "TrailReason", "detect_trail"]

TrailReason = Literal["no_trail", "trail_misses_mask"]

_MAD_TO_SIGMA = 1.4826
_FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))
_ORDER = 1
_SIGMA_FLOOR = 1e-3

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class TrailError(ValueError):
    """No usable laser trail in an image.

    Attributes
    ----------
    reason : {"no_trail", "trail_misses_mask"}
        ``no_trail``: nothing line-like was found; ``trail_misses_mask``: a trail was
        found but its extension never reaches the object mask.
    """

    def __init__(self, reason: TrailReason, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason: TrailReason = reason


@dataclass(frozen=True, eq=False)
class Trail2D:
    """The laser trail in one image. Pixel coordinates are ``(u, v) = (column, row)``.

    Attributes
    ----------
    point : ndarray, shape (2,)
        A point on the line (px): the centroid of the fitted samples.
    direction : ndarray, shape (2,)
        Unit vector along the line, in the beam's travel direction (from where it
        enters the image toward the object).
    normal : ndarray, shape (2,)
        Unit normal, ``(-direction[1], direction[0])``.
    start, end : ndarray, shape (2,)
        Ends of the visible trail on the line (px): ``start`` where the beam enters,
        ``end`` near the object.
    mask_hit : ndarray, shape (2,)
        First object-mask pixel met by the line extended past ``end`` (px).
    width_px : float
        Full width at half maximum of the trail's cross-profile (px).
    trail_mask : ndarray of bool, shape (H, W)
        Band of ``trail_mask_width`` FWHMs (plus 1 px each side) around the trail,
        from ``start`` to ``mask_hit``: pixels to leave out of later fits.
    threshold : float
        ``k``: region A is the residual above ``k`` local noise sigmas.
    noise_sigma : float
        Median local noise of the log-intensity residual (a relative noise).
    hough_votes : int
        Accumulator votes of the Hough peak that led to this line.
    residual_rms_px : float
        RMS perpendicular distance of the fitted ridge samples to the line (px).
    n_samples : int
        Number of 1 px slices in the fit.
    """

    point: FloatArray
    direction: FloatArray
    normal: FloatArray
    start: FloatArray
    end: FloatArray
    mask_hit: FloatArray
    width_px: float
    trail_mask: BoolArray
    threshold: float
    noise_sigma: float
    hough_votes: int
    residual_rms_px: float
    n_samples: int

    @property
    def length_px(self) -> float:
        """Length of the visible trail (px)."""
        return float(np.linalg.norm(self.end - self.start))

    def distance(self, points: ArrayLike) -> FloatArray:
        """Signed perpendicular distance (px) of ``(..., 2)`` points to the line."""
        p = np.asarray(points, dtype=np.float64)
        return (p - self.point) @ self.normal

    def along(self, points: ArrayLike) -> FloatArray:
        """Position (px) of ``(..., 2)`` points along the line, from ``point``, in beam order."""
        p = np.asarray(points, dtype=np.float64)
        return (p - self.point) @ self.direction


@dataclass(frozen=True)
class _Line:
    """A 2D line ``p0 + t d``, ``n = (-d_y, d_x)``."""

    p0: FloatArray
    d: FloatArray

    @property
    def n(self) -> FloatArray:
        return np.array([-self.d[1], self.d[0]])

    @classmethod
    def from_hough(cls, rho: float, theta: float) -> _Line:
        c, s = np.cos(theta), np.sin(theta)
        return cls(np.array([rho * c, rho * s]), np.array([-s, c]))


@dataclass(frozen=True)
class _Fit:
    """Result of refining one candidate line."""

    line: _Line
    t_range: tuple[float, float]
    width: float
    rms: float
    n_used: int
    votes: int


def detect_trail(
    image: ArrayLike,
    object_mask: ArrayLike,
    *,
    margin_px: int = 3,
    k_sigma: float | None = None,
    background_sigma_px: float | None = None,
    min_length_px: float | None = None,
    max_candidates: int = 4,
    trail_mask_width: float = 3.0,
    presmooth_px: float = 1.0,
) -> Trail2D:
    """Find the laser trail in a radiance image (paper Sec. V.A; method in the module doc).

    Parameters
    ----------
    image : array_like, shape (H, W)
        Linear radiance image (any scale), finite.
    object_mask : array_like of bool, shape (H, W)
        ``True`` on the object (see :mod:`scatterscan.detect.mask`).
    margin_px : int, optional
        The mask is dilated by this much (px) before its pixels are excluded.
    k_sigma : float, optional
        Threshold of region A in local noise sigmas. Default ``Phi^-1(1 - 1/N)`` for
        ``N`` valid pixels.
    background_sigma_px : float, optional
        Scale (px) of the smooth background. Default: 1.5 % of the image diagonal,
        at least 6 px; when no trail is found at that scale, twice and four times
        that (for trails too wide for the first scale).
    min_length_px : float, optional
        Shortest acceptable trail (px): the Hough threshold, and the least number of
        significant 1 px slices (also at least 4 FWHMs). Default 10.
    max_candidates : int, optional
        Distinct Hough peaks refined.
    trail_mask_width : float, optional
        Width of ``trail_mask`` in FWHMs (plus 1 px each side).
    presmooth_px : float, optional
        Gaussian sigma (px) of a smoothing over the valid pixels used for region A
        only (it raises a dim trail's per-pixel significance; the sub-pixel fit uses
        the image as given). 0 disables it.

    Returns
    -------
    Trail2D

    Raises
    ------
    ValueError
        If the image is not 2D or not finite, or the mask's shape differs.
    TrailError
        ``no_trail`` if nothing line-like is found, ``trail_misses_mask`` if the
        trail's extension never reaches the mask.
    """
    img, mask = _validate(image, object_mask)
    valid = ~_dilate(mask, margin_px)
    n_valid = int(valid.sum())
    if n_valid < 100:
        raise TrailError("no_trail", "almost the whole image is masked")
    log_img = _log_image(_smooth_valid(img, valid, presmooth_px))
    k = float(special.ndtri(1.0 - 1.0 / n_valid)) if k_sigma is None else float(k_sigma)
    if background_sigma_px is None:
        s0 = max(6.0, 0.015 * float(np.hypot(*img.shape)))
        scales = [s0 * 2.0**i for i in range(3)]
    else:
        scales = [float(background_sigma_px)]
    error = TrailError("no_trail", "no line-like structure outside the mask")
    for sigma_bg in scales:
        try:
            fit, noise = _find_line(img, log_img, valid, sigma_bg, k, min_length_px, max_candidates)
        except TrailError as exc:
            error = exc
            continue
        return _orient(fit, mask, k, noise, trail_mask_width)
    raise error


def _find_line(
    img: FloatArray,
    log_img: FloatArray,
    valid: BoolArray,
    sigma_bg: float,
    k: float,
    min_length_px: float | None,
    max_candidates: int,
) -> tuple[_Fit, float]:
    """Regions A, B, C at one background scale, Hough candidates, the best refined fit."""
    z, noise = _significance(log_img, valid, sigma_bg, k)
    region_a = valid & (z > k)
    open_d = _opening_diameter(region_a)
    region_c = region_a & ~_open(region_a, open_d)
    min_len = 10.0 if min_length_px is None else float(min_length_px)
    candidates = _hough_candidates(region_c, valid, min_len, open_d, max_candidates)
    if not candidates:
        raise TrailError("no_trail", "no line-like structure (Hough) outside the mask")
    fits = [_refine(img, valid, region_a, ln, votes, open_d) for ln, votes in candidates]
    best = max(fits, key=lambda f: (f.n_used, f.votes))
    if best.n_used < max(min_len, 4.0 * best.width):
        raise TrailError(
            "no_trail",
            f"longest significant run is {best.n_used} px, FWHM {best.width:.1f} px",
        )
    return _with_votes_of_twins(best, fits), noise


def _with_votes_of_twins(best: _Fit, fits: list[_Fit]) -> _Fit:
    """``best`` with the most votes among the candidates that converged to its line."""
    t = np.array(best.t_range)
    ends = best.line.p0 + t[:, None] * best.line.d
    votes = best.votes
    for f in fits:
        if f.n_used and np.max(np.abs((ends - f.line.p0) @ f.line.n)) < 1.0:
            votes = max(votes, f.votes)
    return replace(best, votes=votes)


# --------------------------------------------------------------------------- inputs


def _validate(image: ArrayLike, object_mask: ArrayLike) -> tuple[FloatArray, BoolArray]:
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise ValueError(f"image must be 2D (H, W), got shape {img.shape}")
    if not np.isfinite(img).all():
        raise ValueError("image holds NaN or infinity")
    mask = np.asarray(object_mask)
    if mask.shape != img.shape:
        raise ValueError(f"object_mask shape {mask.shape} differs from image {img.shape}")
    return img, mask.astype(bool)


def _smooth_valid(img: FloatArray, valid: BoolArray, sigma: float) -> FloatArray:
    """Gaussian smoothing normalised over the valid pixels (the masked spot does not leak)."""
    if sigma <= 0:
        return img
    w = valid.astype(np.float64)
    num = cv2.GaussianBlur(img * w, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(w, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return np.where(valid, num / np.maximum(den, 1e-12), img)


def _log_image(img: FloatArray) -> FloatArray:
    """``log(max(I, floor))``, floor half the 0.1th percentile of the positive values."""
    positive = img[img > 0]
    if positive.size < 100:
        raise TrailError("no_trail", "image is dark")
    floor = 0.5 * float(np.percentile(positive, 0.1))
    return np.log(np.maximum(img, floor))


def _ellipse(diameter: int) -> NDArray[np.uint8]:
    d = int(diameter) | 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


def _dilate(mask: BoolArray, radius: int) -> BoolArray:
    if radius <= 0:
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), _ellipse(2 * radius + 1)).astype(bool)


def _open(mask: BoolArray, diameter: int) -> BoolArray:
    """Erosion then dilation (region B)."""
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _ellipse(diameter)).astype(
        bool
    )


# ------------------------------------------------------------- local significance


_POLY_TERMS = {1: ((0, 0), (1, 0), (0, 1)), 2: ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))}


def _local_poly(values: FloatArray, weights: FloatArray, sigma: float, order: int) -> FloatArray:
    """Gaussian-weighted local polynomial fit of ``values`` over ``weights``, its value per pixel.

    Normalised convolution: the moments ``sum w x^i y^j`` and ``sum w f x^i y^j`` in a
    Gaussian window are separable filters (float32, on values centred on their median);
    the normal equations of the plane (``order=1``) or quadric (``order=2``) are solved
    per pixel, with a small ridge on the non-constant terms where the window holds too
    few valid pixels. The value at the window's centre is the constant term.
    """
    r = int(np.ceil(3.0 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float32) / np.float32(sigma)
    g = np.exp(-0.5 * x * x)
    kern = [g * x**i for i in range(2 * order + 1)]
    sel = weights > 0
    offset = float(np.median(values[sel])) if sel.any() else 0.0
    w32 = weights.astype(np.float32)
    wf = (weights * (values - offset)).astype(np.float32)

    def conv(src: NDArray[np.float32], i: int, j: int) -> FloatArray:
        out = cv2.sepFilter2D(src, cv2.CV_64F, kern[i], kern[j], borderType=cv2.BORDER_CONSTANT)
        return out

    terms = _POLY_TERMS[order]
    cache: dict[tuple[int, int], FloatArray] = {}
    for ti in terms:
        for tj in terms:
            key = (ti[0] + tj[0], ti[1] + tj[1])
            if key not in cache:
                cache[key] = conv(w32, *key)
    m00 = cache[(0, 0)] + 1e-6 * float(cache[(0, 0)].max()) + 1e-30
    mat = np.empty(values.shape + (len(terms), len(terms)))
    for p, ti in enumerate(terms):
        for q, tj in enumerate(terms):
            mat[..., p, q] = cache[(ti[0] + tj[0], ti[1] + tj[1])]
    mat[..., 0, 0] = m00
    for p in range(1, len(terms)):
        mat[..., p, p] += 1e-3 * m00
    rhs = np.stack([conv(wf, *t) for t in terms], axis=-1)
    return np.linalg.solve(mat, rhs[..., None])[..., 0, 0] + offset


def _block_sigma(resid: FloatArray, valid: BoolArray, block: int) -> FloatArray:
    """Local robust noise ``1.4826 MAD`` in ``block`` x ``block`` tiles, interpolated."""
    h, w = resid.shape
    nby, nbx = -(-h // block), -(-w // block)
    pad = np.full((nby * block, nbx * block), np.nan)
    pad[:h, :w] = np.where(valid, resid, np.nan)
    tiles = pad.reshape(nby, block, nbx, block).transpose(0, 2, 1, 3).reshape(nby * nbx, -1)
    count = np.sum(~np.isnan(tiles), axis=-1)
    enough = count >= max(16, tiles.shape[-1] // 8)
    glob = _MAD_TO_SIGMA * _mad(resid[valid])
    sig = np.full(nby * nbx, glob)
    if enough.any():
        t, n = tiles[enough], count[enough]
        med = _nan_median_rows(t, n)
        sig[enough] = _MAD_TO_SIGMA * _nan_median_rows(np.abs(t - med[:, None]), n)
    sig = np.maximum(sig, max(0.1 * glob, _SIGMA_FLOOR)).reshape(nby, nbx)
    full = cv2.resize(sig, (nbx * block, nby * block), interpolation=cv2.INTER_LINEAR)
    return full[:h, :w]


def _nan_median_rows(rows: FloatArray, count: NDArray[np.int64]) -> FloatArray:
    """Median of each row's ``count`` non-NaN values (NaN sorts last)."""
    srt = np.sort(rows, axis=-1)
    lo = np.take_along_axis(srt, ((count - 1) // 2)[:, None], axis=-1)[:, 0]
    hi = np.take_along_axis(srt, (count // 2)[:, None], axis=-1)[:, 0]
    return 0.5 * (lo + hi)


def _mad(x: FloatArray) -> float:
    if x.size == 0:
        return 0.0
    return float(np.median(np.abs(x - np.median(x))))


def _significance(
    log_img: FloatArray, valid: BoolArray, sigma_bg: float, k: float
) -> tuple[FloatArray, float]:
    """Residual of the log image over its smooth background, in local noise sigmas."""
    block = max(16, int(round(4.0 * sigma_bg)))
    resid = log_img - _local_poly(log_img, valid.astype(np.float64), sigma_bg, _ORDER)
    keep = valid & (np.abs(resid) <= k * _block_sigma(resid, valid, block))
    keep &= ~_dilate(valid & ~keep, 1) | ~valid
    resid = log_img - _local_poly(log_img, keep.astype(np.float64), sigma_bg, _ORDER)
    sigma = _block_sigma(resid, valid, block)
    z = np.where(valid, resid / sigma, 0.0)
    return z, float(np.median(sigma[valid]))


def _opening_diameter(region_a: BoolArray) -> int:
    """Odd disc diameter wider than the trail's thickness in region A."""
    a8 = region_a.astype(np.uint8)
    dist = cv2.distanceTransform(a8, cv2.DIST_L2, 5)
    ridge = region_a & (dist >= cv2.dilate(dist, np.ones((3, 3), np.uint8)))
    half = float(np.percentile(dist[ridge], 95)) if ridge.any() else 1.0
    return 2 * int(np.ceil(half)) + 3


# ------------------------------------------------------------------------- Hough


def _hough_candidates(
    region_c: BoolArray, valid: BoolArray, min_len: float, open_d: int, max_n: int
) -> list[tuple[_Line, int]]:
    """Distinct strong Hough lines of region C, strongest first."""
    n_c = int(region_c.sum())
    if n_c < 2:
        return []
    diag = float(np.hypot(*region_c.shape))
    lam = n_c * diag / max(int(valid.sum()), 1)  # votes a random pixel set would give
    min_votes = int(np.ceil(max(min_len, lam + 5.0 * np.sqrt(lam))))
    acc = cv2.HoughLinesWithAccumulator(
        region_c.astype(np.uint8) * 255, 1.0, np.pi / 720.0, min_votes - 1
    )
    if acc is None:
        return []
    chosen: list[tuple[float, float, int]] = []
    for rho, theta, votes in acc.reshape(-1, 3):
        if not any(_same_line(rho, theta, r2, t2, open_d) for r2, t2, _ in chosen):
            chosen.append((float(rho), float(theta), int(votes)))
        if len(chosen) >= max_n:
            break
    return [(_Line.from_hough(r, t), v) for r, t, v in chosen]


def _same_line(rho: float, theta: float, rho2: float, theta2: float, tol_px: float) -> bool:
    c = np.cos(theta - theta2)
    if np.sqrt(max(0.0, 1.0 - c * c)) > np.sin(np.radians(2.0)):
        return False
    return abs(rho - np.sign(c) * rho2) < tol_px


# --------------------------------------------------------------- sub-pixel refine


@dataclass(frozen=True)
class _Band:
    """Pixels near a candidate line: centres ``(u, v)``, values, validity, region A."""

    coords: FloatArray
    values: FloatArray
    ok: BoolArray
    in_a: BoolArray
    size: tuple[int, int]  # (W, H)


@dataclass(frozen=True)
class _Slices:
    """Per-slice (1 px along the line) measurements."""

    t: FloatArray  # mean position along the line of the core pixels
    offset: FloatArray  # intensity-weighted centroid across the line
    snr: FloatArray  # significance of the trail's signal in the slice
    usable: BoolArray  # complete, positive signal, centroid inside the core
    in_a: BoolArray  # the core holds a region-A pixel


def _band_pixels(
    img: FloatArray, valid: BoolArray, region_a: BoolArray, line: _Line, reach: float
) -> _Band:
    """The pixels within ``reach`` of ``line``."""
    h, w = img.shape
    vv, uu = np.divmod(np.arange(h * w), w)
    coords = np.stack([uu, vv], axis=-1).astype(np.float64)
    sel = np.abs((coords - line.p0) @ line.n) <= reach
    return _Band(
        coords[sel], img.ravel()[sel], valid.ravel()[sel], region_a.ravel()[sel], (w, h)
    )


def _refine(
    img: FloatArray, valid: BoolArray, region_a: BoolArray, line: _Line, votes: int, open_d: int
) -> _Fit:
    """Iterate slice centroids and a TLS line from a Hough candidate (see module doc)."""
    band = _band_pixels(img, valid, region_a, line, 2.0 * open_d + 8.0)
    width = max(1.0, 0.5 * open_d)
    fit = _Fit(line, (0.0, 0.0), width, np.inf, 0, votes)
    for it in range(40):
        core = 1.5 * width + 1.0
        outer = core + max(1.5 * width, 3.0)
        sl = _measure_slices(band, line, core, outer)
        used = _main_run(sl, width)
        if used.sum() < 3:
            return replace(fit, n_used=0)
        new_line, rms, used = _tls(sl, used, line)
        t_used = (sl.t[used][:, None] * line.d + line.p0 - new_line.p0) @ new_line.d
        span = (float(t_used.min()), float(t_used.max()))
        if it % 4 == 3:
            width = _fwhm(band, new_line, span, core, outer, width)
        moved = _line_shift(line, new_line, t_used)
        line = new_line
        fit = _Fit(line, span, width, rms, int(used.sum()), votes)
        if moved < 1e-4 and it >= 7:
            break
    return fit


def _measure_slices(band: _Band, line: _Line, core: float, outer: float) -> _Slices:
    """Background, signal, significance and centroid for each 1 px slice of the band.

    The background of a slice is a straight line ``a + b s`` fitted to its outer pixels
    (``core < |s| <= outer``); the signal is the sum of the inner pixels' excess over it;
    the noise is the outer pixels' scatter about the fit (a running median over
    neighbouring slices); the offset is the excess-weighted mean of ``s``.
    """
    rel = band.coords - line.p0
    s, t = rel @ line.n, rel @ line.d
    m = np.abs(s) <= outer
    s, t, v, good, in_a = s[m], t[m], band.values[m], band.ok[m], band.in_a[m]
    t0 = np.floor(t.min()) if t.size else 0.0
    idx = (t - t0).astype(np.int64)
    nb = int(idx.max()) + 1 if idx.size else 0
    ones = np.ones_like(s)

    def total(x: FloatArray, sel: BoolArray) -> FloatArray:
        return np.bincount(idx[sel], weights=x[sel], minlength=nb)

    wing = good & (np.abs(s) > core)
    s0, s1, s2 = total(ones, wing), total(s, wing), total(s * s, wing)
    f0, f1 = total(v, wing), total(s * v, wing)
    det = s0 * s2 - s1 * s1
    safe = np.where(det > 0, det, 1.0)
    a, b = (s2 * f0 - s1 * f1) / safe, (s0 * f1 - s1 * f0) / safe
    res = v - a[idx] - b[idx] * s
    noise = np.sqrt(total(res * res, wing) / np.maximum(s0 - 2.0, 1.0))

    is_core = np.abs(s) <= core
    cm = is_core & good
    n_core, signal = total(ones, cm), total(res, cm)
    centroid = total(res * s, cm) / np.where(signal != 0, signal, 1.0)
    centres = t0 + np.arange(nb) + 0.5
    t_mean = np.where(n_core > 0, total(t, cm) / np.maximum(n_core, 1.0), centres)
    complete = (
        (total(ones, is_core & ~good) == 0)
        & (det > 0)
        & (total(ones, wing & (s < 0)) >= 2)
        & (total(ones, wing & (s > 0)) >= 2)
        & (n_core >= 2)
        & _core_inside(line, centres, core, band.size)
    )
    noise = _smooth_noise(noise, complete)
    snr = signal / np.maximum(noise * np.sqrt(np.maximum(n_core, 1.0)), 1e-300)
    usable = complete & (signal > 0) & (np.abs(centroid) <= core)
    return _Slices(t_mean, centroid, snr, usable, total(in_a.astype(np.float64), cm) > 0)


def _core_inside(line: _Line, t: FloatArray, core: float, size: tuple[int, int]) -> BoolArray:
    """Whether the slice's core segment lies inside the image (pixel-centre bounds)."""
    w, h = size
    pts = line.p0 + t[:, None] * line.d
    inside = np.ones(t.shape, dtype=bool)
    for sign in (-1.0, 1.0):
        q = pts + sign * core * line.n
        inside &= (q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5)
    return inside


def _smooth_noise(noise: FloatArray, usable: BoolArray) -> FloatArray:
    """Median of the slices' noise over neighbouring usable slices (few pixels each)."""
    out = noise.copy()
    if usable.sum() >= 3:
        idx = np.flatnonzero(usable)
        out[idx] = ndimage.median_filter(noise[idx], size=min(9, idx.size), mode="nearest")
    return out


def _main_run(sl: _Slices, width: float) -> BoolArray:
    """Significant slices of the longest run (gaps up to ``max(3, 2 width)`` slices)."""
    n_all = max(int(sl.usable.sum()), 2)
    k_bin = float(special.ndtri(1.0 - 1.0 / n_all))
    sig = sl.usable & sl.in_a & (sl.snr > max(k_bin, 2.0))
    idx = np.flatnonzero(sig)
    out = np.zeros_like(sig)
    if idx.size == 0:
        return out
    gap = max(3.0, 2.0 * width)
    cuts = np.flatnonzero(np.diff(idx) > gap + 1) + 1
    runs = np.split(idx, cuts)
    best = max(runs, key=len)
    out[best] = True
    return out


def _tls(sl: _Slices, used: BoolArray, line: _Line) -> tuple[_Line, float, BoolArray]:
    """Total least squares line through the slice centroids, with outlier rejection."""
    pts = line.p0 + sl.t[:, None] * line.d + sl.offset[:, None] * line.n
    keep = used.copy()
    new = line
    rms = np.inf
    for _ in range(4):
        p = pts[keep]
        centre = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
        d = vt[0] if vt[0] @ line.d >= 0 else -vt[0]
        new = _Line(centre, d / np.linalg.norm(d))
        r = (pts - centre) @ new.n
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        lim = max(4.0 * _MAD_TO_SIGMA * _mad(r[keep]), 0.05)
        nxt = used & (np.abs(r) <= lim)
        if nxt.sum() < 3 or np.array_equal(nxt, keep):
            break
        keep = nxt
    return new, rms, keep


def _line_shift(old: _Line, new: _Line, t: FloatArray) -> float:
    """Largest distance (px) between the two lines over the fitted span."""
    ends = new.p0 + np.array([t.min(), t.max()])[:, None] * new.d
    return float(np.max(np.abs((ends - old.p0) @ old.n)))


def _fwhm(
    band: _Band,
    line: _Line,
    t_span: tuple[float, float],
    core: float,
    outer: float,
    fallback: float,
) -> float:
    """FWHM (px) of the mean background-subtracted cross-profile over the fitted span.

    Each 1 px slice gets a straight-line background from its outer pixels; the pixels'
    excess over it, pooled by distance to the line in 0.25 px bins, is divided by the
    sum of the slices' areas (an area-weighted mean of the normalised profiles).
    """
    rel = band.coords - line.p0
    s, t = rel @ line.n, rel @ line.d
    m = (np.abs(s) <= outer) & band.ok & (t >= t_span[0]) & (t <= t_span[1] + 1.0)
    s, t, v = s[m], t[m], band.values[m]
    if s.size < 10:
        return fallback
    idx = np.floor(t - t.min()).astype(np.int64)
    nb = int(idx.max()) + 1
    wing = np.abs(s) > core

    def total(x: FloatArray, sel: BoolArray) -> FloatArray:
        return np.bincount(idx[sel], weights=x[sel], minlength=nb)

    c0, c1, c2 = total(np.ones_like(s), wing), total(s, wing), total(s * s, wing)
    f0, f1 = total(v, wing), total(s * v, wing)
    det = c0 * c2 - c1 * c1
    safe = np.where(det > 0, det, 1.0)
    a, b = (c2 * f0 - c1 * f1) / safe, (c0 * f1 - c1 * f0) / safe
    res = v - a[idx] - b[idx] * s
    area = total(res, ~wing)
    good = ((det > 0) & (area > 0))[idx]
    return _half_max_width(s[good], res[good], area[idx][good], core, fallback)


def _half_max_width(
    s: FloatArray, excess: FloatArray, area: FloatArray, core: float, fallback: float
) -> float:
    """Width at half maximum of ``sum(excess) / sum(area)`` binned in ``s`` (0.25 px)."""
    step = 0.25
    edges = np.arange(-core, core + step, step)
    k = np.digitize(s, edges) - 1
    inside = (k >= 0) & (k < edges.size - 1)
    cnt = np.bincount(k[inside], weights=area[inside], minlength=edges.size - 1)
    tot = np.bincount(k[inside], weights=excess[inside], minlength=edges.size - 1)
    centres = edges[:-1] + 0.5 * step
    filled = cnt > 0
    if filled.sum() < 4:
        return fallback
    prof = np.interp(centres, centres[filled], tot[filled] / cnt[filled])
    peak = int(np.argmax(prof))
    half = 0.5 * prof[peak]
    left = np.flatnonzero(prof[:peak] < half)
    right = np.flatnonzero(prof[peak:] < half)
    if left.size == 0 or right.size == 0:
        return fallback
    i, j = left[-1], peak + right[0]
    xl = centres[i] + (half - prof[i]) / (prof[i + 1] - prof[i]) * step
    xr = centres[j - 1] + (prof[j - 1] - half) / (prof[j - 1] - prof[j]) * step
    return float(max(xr - xl, 0.5))


# ------------------------------------------------------------------ orientation


def _orient(fit: _Fit, mask: BoolArray, k: float, noise: float, band_fwhm: float) -> Trail2D:
    """Decide the entry end, find where the extension meets the mask, build the result."""
    line = fit.line
    ta, tb = fit.t_range
    ends = [line.p0 + ta * line.d, line.p0 + tb * line.d]
    hit_fwd = _first_hit(mask, ends[1], line.d)
    hit_back = _first_hit(mask, ends[0], -line.d)
    if hit_fwd is None and hit_back is None:
        raise TrailError("trail_misses_mask", "the trail's extension never meets the object mask")
    forward = hit_back is None or (hit_fwd is not None and hit_fwd[0] <= hit_back[0])
    if forward:
        d, start, end, hit = line.d, ends[0], ends[1], hit_fwd
    else:
        d, start, end, hit = -line.d, ends[1], ends[0], hit_back
    assert hit is not None
    normal = np.array([-d[1], d[0]])
    half = 0.5 * band_fwhm * fit.width + 1.0
    band = _band(mask.shape, start, hit[1], d, normal, half)
    return Trail2D(
        point=line.p0.copy(),
        direction=d.copy(),
        normal=normal,
        start=start,
        end=end,
        mask_hit=hit[1],
        width_px=float(fit.width),
        trail_mask=band,
        threshold=k,
        noise_sigma=noise,
        hough_votes=fit.votes,
        residual_rms_px=fit.rms,
        n_samples=fit.n_used,
    )


def _first_hit(
    mask: BoolArray, origin: FloatArray, d: FloatArray
) -> tuple[float, FloatArray] | None:
    """First mask pixel on the ray ``origin + r d`` (r >= 0, 0.25 px steps) in the image."""
    h, w = mask.shape
    r = np.arange(0.0, float(np.hypot(h, w)) + 1.0, 0.25)
    pts = origin + r[:, None] * d
    col, row = np.rint(pts[:, 0]).astype(np.int64), np.rint(pts[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    ins = np.flatnonzero(inside)
    if ins.size == 0:
        return None
    outs = np.flatnonzero(~inside[ins[0] :])
    seg = np.arange(ins[0], ins[0] + outs[0] if outs.size else r.size)
    hits = seg[mask[row[seg], col[seg]]]
    if hits.size == 0:
        return None
    return float(r[hits[0]]), pts[hits[0]]


def _band(
    shape: tuple[int, ...],
    start: FloatArray,
    stop: FloatArray,
    d: FloatArray,
    n: FloatArray,
    half: float,
) -> BoolArray:
    """Pixels within ``half`` of the segment ``start -> stop`` (with ``half`` overhang)."""
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w]
    rel_u, rel_v = uu - start[0], vv - start[1]
    t = rel_u * d[0] + rel_v * d[1]
    s = rel_u * n[0] + rel_v * n[1]
    length = float((stop - start) @ d)
    return (np.abs(s) <= half) & (t >= -half) & (t <= length + half)
