"""Detect the laser trail in one image: a 2D line, sub-pixel, oriented (paper Sec. V.A).

The paper binarises the image (region A), removes the line-like part of A with an
erosion followed by a dilation sized from the laser's width in the image (region B),
keeps C = A - B and finds the 2D trail with a Hough transform. A single global
threshold cannot make region A here: the lit spot (inside the object mask) is about
1e5 times brighter than the trail, and the halo scattered from it is, near the spot,
as bright as the trail or brighter. So every threshold is *local* and derived from
the image itself; the only fixed numbers are statistical (false-alarm rates, sigmas)
or in units of the trail's own measured width.

1. The object mask, dilated by ``margin_px``, is excluded. The rest is smoothed a
   little (``presmooth_px``, normalised over the valid pixels so the spot cannot leak
   out) and taken in log intensity: the halo's multiplicative variations become
   additive and its relative (Monte Carlo) noise uniform. The photon noise is measured
   first (``var(I) = alpha I + beta I^2`` fitted to binned local variances), and
   ``log(I + 10 alpha)`` is used, i.e. the log is flattened below about 10 photons
   per pixel, so photon-starved regions (shadows full of zeros) stay quiet.
2. Smooth background: a Gaussian-weighted local *linear* regression of the log image
   over the valid pixels (normalised convolution of the pixel moments). A plane, unlike
   a weighted mean or a median, follows the halo's steep gradient in the one-sided
   window at the mask's edge, instead of leaving a bright rim there. It is fitted
   twice, the second time without the pixels (and their neighbours) that stood out
   by more than ``k`` local sigmas in the first, so the trail does not lift it.
3. Noise: the residual's robust spread, ``1.4826 * MAD``, in tiles of about
   ``4 sigma_bg`` (bilinearly interpolated), as the noise varies over the image.
   ``Z = residual / local sigma``.
4. Region A is ``Z > k`` with ``k = Phi^-1(1 - 1/N)`` for ``N`` valid pixels, i.e.
   about one noise pixel in A by chance (``k`` is about 4.5 for a VGA image).
5. Region B is the opening of A with a disc wider than the trail; the trail's
   thickness in A is read from A's distance transform (95th percentile on A's ridge
   pixels). C = A - B keeps the line-like pixels and drops blobs.
6. Hough transform (``cv2.HoughLinesWithAccumulator``, 1 px x 0.25 deg) of C; up to
   ``max_candidates`` distinct peaks with more votes than both ``min_length_px`` and
   what C's pixel count would give a random line (mean + 5 sigma).
7. Each candidate is refined on the *unsmoothed linear* image. Every 1 px slice across
   the line gets a background (a straight line fitted to its outer pixels, which
   follows the halo's gradient across the trail), the trail's excess over it, a
   significance against the outer pixels' scatter, and the excess-weighted centroid of
   its inner pixels: the ridge's sub-pixel offset. A weighted total least squares line
   through the centroids of the significant slices (inverse-variance weights, 4 sigma
   rejection) replaces the candidate until it moves less than 1e-3 px. The FWHM of
   the mean cross-profile sets the windows (inner ``1.5 FWHM + 1`` px).
8. A slice is significant when its significance exceeds ``Phi^-1(1 - 1/n)`` for
   ``n`` slices. The visible extent is a run of significant slices (gaps up to
   ``max(3, 2 FWHM)``): the one with the most slices whose inner part touches region
   A (a smooth halo shape in a noise-free image is significant but not in A; a
   trail beside a photon-starved region, where the log residual is noisy, may be in
   A only in part but keeps its whole run). The candidate whose run has the most
   support in A wins; its run must be at least ``min_length_px`` and 4 FWHMs long.
   The winner is the best candidate whose line, extended, meets the object mask (the
   beam goes on to the hidden spot). When none does, steps 6-8 run again on C without
   the pixels near the lines found, up to ``SKIP_ROUNDS`` times. A straight edge of the
   halo can hold every Hough peak of the first search: an occluder's shadow seen
   edge-on, where each view ray is all lit or all dark.
9. If the background scale is under 2 FWHMs of the trail found (or nothing is found),
   it is doubled and the search repeated (at most twice).
10. The line is extended past both ends of the run; the end whose extension meets the
    object mask first is the end near the object, the other is where the beam enters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, optimize, special

from ..io.hdr import as_radiance

__all__ = ["Trail2D", "TrailError", "TrailReason", "TrailSettings", "band_and_box", "band_half_px", "block_any",
           "detect_trail",
           "dilate", "first_hit", "float32_values", "line_fit_sigmas", "line_sigma_px", "pyramid_factor",
           "reduce_image", "refine_coarse_trail"]

TrailReason = Literal["no_trail", "trail_misses_mask"]

MAD_TO_SIGMA = 1.4826
SIGMA_FLOOR = 1e-3  # least local noise of the log residual (0.1 % per pixel)
_DARK_PHOTONS = 10.0  # below this many photons per pixel the log is flattened
_BG_PER_FWHM = 2.0  # background scale >= this many trail FWHMs, else retry wider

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


def line_fit_sigmas(rms_px: float, n_samples: int, length_px: float) -> tuple[float, float]:
    """1-sigma errors of a line fitted to ``n_samples`` ridge samples spread evenly over
    ``length_px`` with RMS residual ``rms_px``: its offset at the samples' centroid (px),
    ``rms / sqrt(n)``, and its slope (rad), ``rms sqrt(12 / n) / L`` (least squares of
    evenly spaced samples)."""
    n = max(int(n_samples), 2)
    rms = max(float(rms_px), 1e-3)
    return float(rms / np.sqrt(n)), float(rms * np.sqrt(12.0 / n) / max(float(length_px), 1.0))


def line_sigma_px(along: ArrayLike, rms_px: float, n_samples: int, length_px: float) -> FloatArray:
    """1-sigma perpendicular error (px) of such a line (:func:`line_fit_sigmas`) at
    ``along`` px from the samples' centroid: offset and slope combined."""
    s_off, s_ang = line_fit_sigmas(rms_px, n_samples, length_px)
    return np.hypot(s_off, np.asarray(along, dtype=np.float64) * s_ang)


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
        Median local noise (``1.4826 MAD``) of the log-intensity residual of the
        pre-smoothed image: a relative noise.
    hough_votes : int
        Accumulator votes of the Hough peak that led to this line.
    residual_rms_px : float
        RMS perpendicular distance of the fitted ridge samples to the line (px).
    n_samples : int
        Number of 1 px slices in the fit.
    mask_box : (int, int, int, int) or None
        Rows ``r0:r1`` and columns ``c0:c1`` (half-open) that hold every pixel of
        ``trail_mask``; None: not known (the whole image).
    predicted : bool
        Not found in the image but a known beam's projection
        (:func:`scatterscan.beam.pairing.projected_trail`): no fit, ``n_samples`` 0.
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
    mask_box: tuple[int, int, int, int] | None = None
    predicted: bool = False

    @property
    def mask_slices(self) -> tuple[slice, slice]:
        """``(rows, cols)`` slices of the image that hold every pixel of ``trail_mask``
        (:attr:`mask_box`, or the whole image)."""
        if self.mask_box is None:
            return slice(None), slice(None)
        r0, r1, c0, c1 = self.mask_box
        return slice(r0, r1), slice(c0, c1)

    @property
    def length_px(self) -> float:
        """Length of the visible trail (px)."""
        return float(np.linalg.norm(self.end - self.start))

    def line_sigma_px(self, points: ArrayLike) -> FloatArray:
        """1-sigma perpendicular error (px) of the fitted line at ``(..., 2)`` points
        (:func:`line_sigma_px` with this trail's fit)."""
        return line_sigma_px(self.along(points), self.residual_rms_px, self.n_samples,
                             self.length_px)

    def distance(self, points: ArrayLike) -> FloatArray:
        """Signed perpendicular distance (px) of ``(..., 2)`` points to the line."""
        p = np.asarray(points, dtype=np.float64)
        return (p - self.point) @ self.normal

    def along(self, points: ArrayLike) -> FloatArray:
        """Position (px) of ``(..., 2)`` points along the line, from ``point``, in beam order."""
        p = np.asarray(points, dtype=np.float64)
        return (p - self.point) @ self.direction


@dataclass(frozen=True, eq=False)
class ImageLine:
    """A 2D line ``p0 + t d``, ``n = (-d_y, d_x)``."""

    p0: FloatArray
    d: FloatArray

    @property
    def n(self) -> FloatArray:
        """Unit normal."""
        return np.array([-self.d[1], self.d[0]])

    @classmethod
    def from_hough(cls, rho: float, theta: float) -> ImageLine:
        """The line ``u cos(theta) + v sin(theta) = rho`` (OpenCV's Hough convention)."""
        c, s = np.cos(theta), np.sin(theta)
        return cls(np.array([rho * c, rho * s]), np.array([-s, c]))


@dataclass(frozen=True, eq=False)
class _Fit:
    """Result of refining one candidate line."""

    line: ImageLine
    t_range: tuple[float, float]  # the visible run, along ``line``
    width: float
    rms: float
    n_used: int  # slices in the run
    n_fit: int  # slices kept by the line fit
    support: int  # slices of the run touching region A
    votes: int


#: Further Hough searches, each without the lines found before, when every line found
#: misses the object mask (:func:`detect_trail`)
SKIP_ROUNDS = 3


@dataclass(frozen=True)
class TrailSettings:
    """Settings of :func:`detect_trail` (defaults: the paper's images and ours).

    Attributes
    ----------
    margin_px : int
        The mask is dilated by this much (px) before its pixels are excluded.
    k_sigma : float, optional
        Threshold of region A in local noise sigmas. Default ``Phi^-1(1 - 1/N)`` for
        ``N`` valid pixels.
    background_sigma_px : float, optional
        Scale (px) of the smooth background. Default: 1 % of the image diagonal,
        at least 6 px; when no trail is found at that scale, or the trail's FWHM is
        more than half of it, twice and then four times that.
    min_length_px : float, optional
        Shortest acceptable trail (px): the Hough threshold, and the least number of
        significant 1 px slices (also at least 4 FWHMs). Default 10.
    max_candidates : int
        Distinct Hough peaks refined. The trail is the best refined line whose extension
        meets the mask. When none does, the Hough search is repeated without the pixels
        near the lines found (at most :data:`SKIP_ROUNDS` times): a straight edge of the
        halo, e.g. an occluder's shadow seen edge-on, can hold all the first peaks.
    trail_mask_width : float
        Width of ``trail_mask`` in FWHMs (plus 1 px each side).
    presmooth_px : float
        Gaussian sigma (px) of a smoothing over the valid pixels used for region A
        only (it raises a dim trail's per-pixel significance; the sub-pixel fit uses
        the image as given). 0 disables it.
    max_side_px : int, optional
        Images larger than this (either side) are searched on a pyramid level: the
        image is reduced by the smallest integer factor ``f`` that brings it under
        ``min(max_side_px, search_side_px)`` (``f x f`` block means; a block is masked
        when any of its pixels is), steps 1-9 run there, and the line found is refined
        at full resolution (step 7 on the full image, in a band around it, with the
        coarse visible extent as region A's support). None: always at full resolution.
    search_side_px : int
        Largest side of the pyramid level searched (see ``max_side_px``).
    """

    margin_px: int = 3
    k_sigma: float | None = None
    background_sigma_px: float | None = None
    min_length_px: float | None = None
    max_candidates: int = 4
    trail_mask_width: float = 3.0
    presmooth_px: float = 1.0
    max_side_px: int | None = 800
    search_side_px: int = 800

    def coarse(self, f: int) -> TrailSettings:
        """These settings for the pyramid level reduced ``f`` times (searched there)."""
        return replace(
            self, margin_px=max(1, int(np.ceil(self.margin_px / f))),
            background_sigma_px=None if self.background_sigma_px is None else self.background_sigma_px / f,
            min_length_px=None if self.min_length_px is None else self.min_length_px / f,
            max_side_px=None)


def band_half_px(width_px: float, fwhms: float) -> float:
    """Half-width (px) of a trail's band (:attr:`Trail2D.trail_mask`): ``fwhms`` of the
    trail's FWHM ``width_px``, plus 1 px each side."""
    return 0.5 * fwhms * width_px + 1.0


def detect_trail(
    image: ArrayLike,
    object_mask: ArrayLike,
    settings: TrailSettings | None = None,
    *,
    pyramid: tuple[ArrayLike, ArrayLike] | None = None,
) -> Trail2D:
    """Find the laser trail in a radiance image (paper Sec. V.A; method in the module doc).

    Parameters
    ----------
    image : array_like, shape (H, W)
        Linear radiance image (any scale), finite.
    object_mask : array_like of bool, shape (H, W)
        ``True`` on the object (see :mod:`scatterscan.detect.mask`).
    settings : TrailSettings, optional
    pyramid : (image, mask), optional
        That pyramid level, when the caller already has it:
        ``reduce_image(image, object_mask, pyramid_factor(image.shape, max_side_px,
        search_side_px))`` (not checked; ignored when the image is searched at full
        resolution).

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
    cfg = TrailSettings() if settings is None else settings
    img, mask = _validate(image, object_mask)
    f = pyramid_factor(img.shape, cfg.max_side_px, cfg.search_side_px)
    if f > 1:
        return _detect_on_pyramid(img, mask, f, pyramid, cfg)
    img = np.asarray(img, np.float64)  # searched at full resolution: float64 throughout
    valid = ~dilate(mask, cfg.margin_px)
    n_valid = int(valid.sum())
    if n_valid < 100:
        raise TrailError("no_trail", "almost the whole image is masked")
    alpha, _ = _noise_model(img, valid)
    log_img = _log_image(_smooth_valid(img, valid, cfg.presmooth_px), alpha)
    k = float(special.ndtri(1.0 - 1.0 / n_valid)) if cfg.k_sigma is None else float(cfg.k_sigma)
    if cfg.background_sigma_px is None:
        s0 = max(6.0, 0.01 * float(np.hypot(*img.shape)))
        scales = [s0 * 2.0**i for i in range(3)]
    else:
        scales = [float(cfg.background_sigma_px)]
    error = TrailError("no_trail", "no line-like structure outside the mask")
    found: tuple[list[_Fit], float] | None = None
    for sigma_bg in scales:
        try:
            found = _find_line(img, log_img, valid, sigma_bg, k, cfg.min_length_px, cfg.max_candidates,
                               meets=lambda f: _meets_mask(f, mask))
        except TrailError as exc:
            error = exc
            continue
        if _BG_PER_FWHM * found[0][0].width <= sigma_bg:
            break  # the background scale is wide enough for this trail
    if found is None:
        raise error
    # the best line whose extension meets the mask (the beam goes on to the hidden spot):
    # a straight edge of the halo, e.g. an occluder's shadow seen edge-on, may score higher
    fits, noise = found
    first: TrailError | None = None
    for fit in fits:
        try:
            return _orient(fit, mask, k, noise, cfg.trail_mask_width)
        except TrailError as exc:
            if exc.reason != "trail_misses_mask":
                raise
            first = first or exc
    assert first is not None
    raise first


def pyramid_factor(shape: tuple[int, ...], max_side_px: int | None = 800,
                   search_side_px: int = 800) -> int:
    """The reduction ``f`` of :func:`detect_trail`'s pyramid search for an image of
    ``shape`` (1: searched at full resolution)."""
    if max_side_px is None or max(shape) <= max_side_px:
        return 1
    return int(np.ceil(max(shape) / min(max_side_px, search_side_px)))


def reduce_image(image: ArrayLike, mask: ArrayLike, f: int) -> tuple[FloatArray, BoolArray]:
    """The pyramid level of :func:`detect_trail`: ``f x f`` block means of ``image`` and
    block "any" of ``mask`` (whole blocks only)."""
    return reduce_blocks(np.ascontiguousarray(as_radiance(image)), np.ascontiguousarray(mask, bool), int(f))


def _detect_on_pyramid(img: FloatArray, mask: BoolArray, f: int,
                       pyramid: tuple[ArrayLike, ArrayLike] | None, cfg: TrailSettings) -> Trail2D:
    """Detect on the image reduced ``f`` times (``pyramid``, or reduced here), refine at
    full resolution (see ``max_side_px``)."""
    small, small_mask = reduce_blocks(img, mask, f) if pyramid is None else pyramid
    coarse = detect_trail(small, small_mask, cfg.coarse(f))
    return refine_coarse_trail(img, mask, coarse, f, margin_px=cfg.margin_px,
                               min_length_px=cfg.min_length_px, trail_mask_width=cfg.trail_mask_width)


def refine_coarse_trail(image: ArrayLike, mask: ArrayLike, coarse: Trail2D, f: int, *,
                        margin_px: int = 3, min_length_px: float | None = None,
                        trail_mask_width: float = 3.0,
                        exclude: ArrayLike | None = None) -> Trail2D:
    """A trail found on the pyramid level ``f`` (:func:`reduce_image`) refined at full
    resolution (step 7 of the module doc in a band around it, with the coarse visible
    extent as region A's support); ``exclude`` (full resolution): further pixels left
    out, e.g. the bands of trails found before.

    Raises
    ------
    TrailError
        ``no_trail`` when too few slices are significant at full resolution.
    """
    img = as_radiance(image)  # only the band's values are read (as float64)
    mask = np.asarray(mask, bool)

    def full(p: FloatArray) -> FloatArray:  # centre of coarse pixel (c, r) -> full-res coords
        return (np.asarray(p, float) + 0.5) * f - 0.5

    line = ImageLine(full(coarse.point), coarse.direction.copy())
    open_d = max(3, int(np.ceil(coarse.width_px * f)))
    band = band_outside(img, mask, margin_px, exclude, line, 2.0 * open_d + 8.0)
    # region A's support: the coarse visible extent (one coarse pixel of slack each end)
    t_band = (band.coords - line.p0) @ line.d
    ta, tb = sorted(((full(coarse.start) - line.p0) @ line.d, (full(coarse.end) - line.p0) @ line.d))
    band = replace(band, in_a=band.ok & (t_band >= ta - f) & (t_band <= tb + f))
    fit = _refine_band(band, line, coarse.hough_votes, open_d)
    min_len = 10.0 if min_length_px is None else float(min_length_px)
    if fit.n_used < max(min_len, 4.0 * fit.width):
        raise TrailError("no_trail", f"the trail found at 1/{f} resolution does not refine at "
                         f"full resolution ({fit.n_used} significant slices)")
    return _orient(fit, mask, coarse.threshold, coarse.noise_sigma, trail_mask_width)


def block_any(mask: ArrayLike, f: int, shape: tuple[int, int],
              box: tuple[int, int, int, int] | None = None) -> BoolArray:
    """``mask`` (full resolution) on the pyramid level ``f`` of ``shape``: a block is set
    when any of its pixels is, as :func:`reduce_image` reduces the mask (whole blocks).
    ``box``: rows ``r0:r1``, columns ``c0:c1`` that hold every set pixel (only they are
    read), e.g. :attr:`Trail2D.mask_box`."""
    h, w = int(shape[0]), int(shape[1])
    m = np.asarray(mask, bool)
    r0, r1, c0, c1 = (0, m.shape[0], 0, m.shape[1]) if box is None else box
    return _block_any(m, int(f), h, w, int(r0), int(r1), int(c0), int(c1))


@nb.njit(cache=True, nogil=True)
def _block_any(mask: BoolArray, f: int, h: int, w: int, r0: int, r1: int, c0: int,
               c1: int) -> BoolArray:  # pragma: no cover - compiled
    out = np.zeros((h, w), np.bool_)
    for r in range(max(r0, 0), min(r1, h * f)):
        for c in range(max(c0, 0), min(c1, w * f)):
            if mask[r, c]:
                out[r // f, c // f] = True
    return out


@nb.njit(cache=True, nogil=True)
def float32_values(img: NDArray) -> FloatArray:  # pragma: no cover - compiled
    """``img.astype(float32).astype(float64)`` in one pass."""
    out = np.empty(img.shape)
    for r in range(img.shape[0]):
        for c in range(img.shape[1]):
            out[r, c] = np.float64(np.float32(img[r, c]))
    return out


@nb.njit(cache=True, nogil=True)
def reduce_blocks(img: FloatArray, mask: BoolArray, f: int) -> tuple[FloatArray, BoolArray]:
    """``f x f`` block means of ``img`` and block "any" of ``mask`` (whole blocks only)."""
    h2, w2 = img.shape[0] // f, img.shape[1] // f
    small = np.zeros((h2, w2))
    small_mask = np.zeros((h2, w2), np.bool_)
    for i in range(h2):
        for a in range(f):
            r = i * f + a
            for j in range(w2):
                acc = 0.0
                hit = False
                for b in range(f):
                    acc += img[r, j * f + b]
                    hit |= mask[r, j * f + b]
                small[i, j] += acc
                small_mask[i, j] |= hit
        for j in range(w2):
            small[i, j] /= f * f
    return small, small_mask


def _find_line(
    img: FloatArray,
    log_img: FloatArray,
    valid: BoolArray,
    sigma_bg: float,
    k: float,
    min_length_px: float | None,
    max_candidates: int,
    meets: Callable[[_Fit], bool] | None = None,
) -> tuple[list[_Fit], float]:
    """Regions A, B, C at one background scale, Hough candidates, the refined fits long
    enough to be a trail, best first (and the noise level). With ``meets`` (whether a
    fit's extension meets the object mask): when no fit does, Hough again on region C
    without the pixels near the fits so far (up to :data:`SKIP_ROUNDS` times), and the
    first round's fits if none ever does."""
    z, noise = _significance(log_img, valid, sigma_bg, k)
    region_a = valid & (z > k)
    open_d = _opening_diameter(region_a)
    region_c = region_a & ~_open(region_a, open_d)
    min_len = 10.0 if min_length_px is None else float(min_length_px)
    fits = _line_fits(img, valid, region_a, region_c, min_len, open_d, max_candidates)
    if meets is None or any(meets(f) for f in fits):
        return fits, noise
    skipped = list(fits)
    for _ in range(SKIP_ROUNDS):
        for f in skipped:  # each fit's band: its width and the opening's
            rows, cols, _ = _line_pixels(region_c.shape, f.line, 2.0 * f.width + open_d)
            region_c[rows, cols] = False
        try:
            more = _line_fits(img, valid, region_a, region_c, min_len, open_d, max_candidates)
        except TrailError:
            break
        if any(meets(f) for f in more):
            return more, noise
        skipped = more
    return fits, noise


def _line_fits(img: FloatArray, valid: BoolArray, region_a: BoolArray, region_c: BoolArray,
               min_len: float, open_d: int, max_candidates: int) -> list[_Fit]:
    """Hough candidates of region C refined; the fits long enough, best first."""
    candidates = _hough_candidates(region_c, valid, min_len, open_d, max_candidates)
    if not candidates:
        raise TrailError("no_trail", "no line-like structure (Hough) outside the mask")
    fits: list[_Fit] = []
    for ln, votes in candidates:
        twin = next((i for i, f in enumerate(fits) if f.n_used and _covers(f, ln, open_d)), None)
        if twin is None:
            fits.append(_refine(img, valid, region_a, ln, votes, open_d))
        else:  # a weaker peak of a line already refined: keep the larger vote count
            fits[twin] = replace(fits[twin], votes=max(fits[twin].votes, votes))
    ranked = sorted(fits, key=lambda f: (f.support, f.n_used, f.votes), reverse=True)
    best = ranked[0]
    if best.n_used < max(min_len, 4.0 * best.width):
        raise TrailError(
            "no_trail",
            f"the best run of significant slices is {best.n_used} px, FWHM {best.width:.1f} px",
        )
    return [f for f in ranked if f.n_used >= max(min_len, 4.0 * f.width)]


def _mask_hits(fit: _Fit, mask: BoolArray
               ) -> tuple[tuple[float, FloatArray] | None, tuple[float, FloatArray] | None]:
    """Where the fit's line, extended beyond its far end (along ``d``) and beyond its near
    end (along ``-d``), first meets the mask (:func:`first_hit`; None: never)."""
    line = fit.line
    ta, tb = fit.t_range
    return (first_hit(mask, line.p0 + tb * line.d, line.d),
            first_hit(mask, line.p0 + ta * line.d, -line.d))


def _meets_mask(fit: _Fit, mask: BoolArray) -> bool:
    """Whether the fit's line, extended beyond either end, meets the mask."""
    return any(h is not None for h in _mask_hits(fit, mask))


def _covers(fit: _Fit, line: ImageLine, tol_px: float) -> bool:
    """Whether ``line`` lies within ``tol_px`` of the fitted line over its span."""
    ends = fit.line.p0 + np.array(fit.t_range)[:, None] * fit.line.d
    return bool(np.max(np.abs((ends - line.p0) @ line.n)) < tol_px)


# --------------------------------------------------------------------------- inputs


def _validate(image: ArrayLike, object_mask: ArrayLike) -> tuple[FloatArray, BoolArray]:
    """A finite 2D float32 or float64 image (:func:`~scatterscan.io.hdr.as_radiance`: an HDR's
    float32 radiance is not copied) and a boolean mask of its shape, or ValueError."""
    img = as_radiance(image)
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


def _noise_model(img: FloatArray, valid: BoolArray) -> tuple[float, float]:
    """``(alpha, beta)`` of the pixel noise ``var(I) = alpha I + beta I^2`` (up to a factor).

    Photon (Poisson) noise gives the ``alpha`` term, Monte Carlo or speckle-like
    relative noise the ``beta`` term. Each valid pixel's departure from a small
    Gaussian mean of its neighbours is pooled in 32 quantile bins of that mean; the
    bins' robust variances (``1.4826 MAD``, so the trail and edges are ignored) are
    fitted by non-negative least squares on relative errors, once more without the
    bins off the fit by more than a factor 2. Bins where a third of the pixels are
    <= 0 (photon-starved: the MAD of a few photons is meaningless) are left out. Both
    are 0 for a noise-free image. ``alpha`` is the intensity of one photon (for
    ``Poisson(G I) / G``, ``alpha = 1 / G``); ``beta`` is fitted so as not to bias it.
    """
    mean = _smooth_valid(img, valid, 1.5)
    raw, dev, mu = img[valid], (img - mean)[valid], mean[valid]
    if mu.size < 64:
        return 0.0, 0.0
    bins = np.array_split(np.argsort(mu, kind="stable"), 32)
    m_b = np.array([np.median(mu[b]) for b in bins])
    v_b = np.array([(MAD_TO_SIGMA * mad(dev[b])) ** 2 for b in bins])
    starved = np.array([np.mean(raw[b] <= 0) > 1 / 3 for b in bins])
    ok = (v_b > 0) & (m_b > 0) & ~starved
    coef = np.zeros(2)
    for _ in range(2):
        if ok.sum() < 2:
            return 0.0, 0.0
        design = np.stack([m_b[ok], m_b[ok] ** 2], axis=1) / v_b[ok, None]
        scale = design.max(axis=0)
        coef = optimize.nnls(design / scale, np.ones(int(ok.sum())))[0] / scale
        model = coef[0] * m_b + coef[1] * m_b**2
        ok &= np.abs(np.log(np.maximum(model, 1e-300) / np.maximum(v_b, 1e-300))) < np.log(2)
    return float(coef[0]), float(coef[1])


def _log_image(img: FloatArray, alpha: float) -> FloatArray:
    """``log(I + c)``, with ``c`` the intensity of ``_DARK_PHOTONS`` photons.

    ``alpha`` (the photon-noise term of :func:`_noise_model`) is the intensity of one
    photon. Above ``c`` this is the log, which makes the halo's multiplicative
    variations additive (and the log of a ``1/r`` halo is harmonic, so a local plane
    fits it well); below, in photon-starved regions such as shadows with many zero
    pixels, it flattens, and its noise stays under ``1 / (2 sqrt(_DARK_PHOTONS))``
    instead of exploding. Without photon noise (noise-free or purely relative noise)
    the floor is half the 0.1th percentile of the positive values.
    """
    positive = img[img > 0]
    if positive.size < 100:
        raise TrailError("no_trail", "image is dark")
    if alpha > 0:
        return np.log(np.maximum(img, 0.0) + _DARK_PHOTONS * alpha)
    return np.log(np.maximum(img, 0.5 * float(np.percentile(positive, 0.1))))


def _ellipse(diameter: int) -> NDArray[np.uint8]:
    """Elliptic (disc) structuring element, made odd so that it is centred."""
    d = int(diameter) | 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


def dilate(mask: BoolArray, radius: int) -> BoolArray:
    """Dilation by a disc of ``radius`` px (a copy for 0)."""
    if radius <= 0:
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), _ellipse(2 * radius + 1)).astype(bool)


def _open(mask: BoolArray, diameter: int) -> BoolArray:
    """Erosion then dilation (region B)."""
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _ellipse(diameter)).astype(bool)


# ------------------------------------------------------------- local significance


def local_linear(values: FloatArray, weights: FloatArray, sigma: float) -> FloatArray:
    """Gaussian-weighted local plane fit of ``values`` over ``weights``; its value per pixel.

    Normalised convolution: the moments ``sum w x^i y^j`` (``i + j <= 2``) and
    ``sum w f``, ``sum w f x``, ``sum w f y`` in a Gaussian window are separable filters
    (float32, on values centred on their median); the 3 x 3 normal equations are solved
    in closed form per pixel, with a small ridge on the slopes where the window holds
    too few valid pixels. A plane, unlike a weighted mean, follows the halo's gradient
    in a one-sided window at the edge of the excluded region.
    """
    r = int(np.ceil(3.0 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float32) / np.float32(sigma)
    g = np.exp(-0.5 * x * x)
    kern = (g, x * g, x * x * g)
    sel = weights > 0
    offset = float(np.median(values[sel])) if sel.any() else 0.0
    w32 = weights.astype(np.float32)
    wf = (weights * (values - offset)).astype(np.float32)
    one = np.ones(1, np.float32)

    # the 2D filters share their row passes (a row pass then a column pass is what
    # sepFilter2D does: the same float32 result)
    def rows(src: NDArray[np.float32], i: int) -> NDArray[np.float32]:
        return cv2.sepFilter2D(src, cv2.CV_32F, kern[i], one, borderType=cv2.BORDER_CONSTANT)

    def cols(src: NDArray[np.float32], j: int) -> NDArray[np.float32]:
        return cv2.sepFilter2D(src, cv2.CV_32F, one, kern[j], borderType=cv2.BORDER_CONSTANT)

    w0, w1, w2 = rows(w32, 0), rows(w32, 1), rows(w32, 2)
    m00 = cols(w0, 0)
    eps = 1e-6 * float(m00.max()) + 1e-30
    m01, m02, m10, m11, m20 = cols(w0, 1), cols(w0, 2), cols(w1, 0), cols(w1, 1), cols(w2, 0)
    f0 = rows(wf, 0)
    b0, b2, b1 = cols(f0, 0), cols(f0, 1), cols(rows(wf, 1), 0)
    return _plane_value(m00, m10, m01, m11, m20, m02, b0, b1, b2, eps, offset)


@nb.njit(cache=True, nogil=True)
def _plane_value(m00: NDArray[np.float32], m10: NDArray[np.float32], m01: NDArray[np.float32],
                 m11: NDArray[np.float32], m20: NDArray[np.float32], m02: NDArray[np.float32],
                 b0: NDArray[np.float32], b1: NDArray[np.float32], b2: NDArray[np.float32],
                 eps: float, offset: float) -> FloatArray:  # pragma: no cover - compiled
    """Per pixel, the plane's value from the window moments (float64, see :func:`local_linear`):
    the first row of the inverse of ``[[m00, m10, m01], [m10, m20, m11], [m01, m11, m02]]``
    (``m00 + eps``, a ridge of ``1e-3 m00`` on the slopes) times ``(b0, b1, b2)``."""
    h, w = m00.shape
    out = np.empty((h, w))
    for r in range(h):
        for c in range(w):
            a00 = np.float64(m00[r, c]) + eps
            a10, a01, a11 = np.float64(m10[r, c]), np.float64(m01[r, c]), np.float64(m11[r, c])
            a20 = np.float64(m20[r, c]) + 1e-3 * a00
            a02 = np.float64(m02[r, c]) + 1e-3 * a00
            c0 = a20 * a02 - a11 * a11
            c1 = a01 * a11 - a10 * a02
            c2 = a10 * a11 - a01 * a20
            num = c0 * np.float64(b0[r, c]) + c1 * np.float64(b1[r, c]) + c2 * np.float64(b2[r, c])
            out[r, c] = num / (a00 * c0 + a10 * c1 + a01 * c2) + offset
    return out


def block_sigma(resid: FloatArray, valid: BoolArray, block: int) -> FloatArray:
    """Local robust noise ``1.4826 MAD`` in ``block`` x ``block`` tiles, interpolated."""
    h, w = resid.shape
    nby, nbx = -(-h // block), -(-w // block)
    glob = MAD_TO_SIGMA * mad(resid[valid])
    tile = _tile_mad(np.ascontiguousarray(resid), np.ascontiguousarray(valid), block,
                     max(16, block * block // 8))
    sig = np.where(np.isnan(tile), glob, tile)
    sig = np.maximum(sig, max(0.1 * glob, SIGMA_FLOOR)).reshape(nby, nbx)
    full = cv2.resize(sig, (nbx * block, nby * block), interpolation=cv2.INTER_LINEAR)
    return full[:h, :w]


@nb.njit(cache=True, nogil=True)
def _tile_mad(resid: FloatArray, valid: BoolArray, block: int,
              min_count: int) -> FloatArray:  # pragma: no cover - compiled
    """``1.4826 MAD`` of each tile's valid (non-NaN) values, row-major over the tiles; NaN
    for a tile with fewer than ``min_count``. Medians as :func:`nan_median_rows`."""
    h, w = resid.shape
    nby, nbx = -(-h // block), -(-w // block)
    out = np.full(nby * nbx, np.nan)
    buf = np.empty(block * block)
    for t in range(nby * nbx):
        i, j = t // nbx, t % nbx
        n = 0
        for r in range(i * block, min((i + 1) * block, h)):
            for c in range(j * block, min((j + 1) * block, w)):
                x = resid[r, c]
                if valid[r, c] and not np.isnan(x):
                    buf[n] = x
                    n += 1
        if n >= min_count:
            med = np.median(buf[:n])
            for k in range(n):
                buf[k] = abs(buf[k] - med)
            out[t] = MAD_TO_SIGMA * np.median(buf[:n])
    return out


def nan_median_rows(rows: FloatArray, count: NDArray[np.int64]) -> FloatArray:
    """Median of each row's ``count`` non-NaN values (NaN sorts last)."""
    srt = np.sort(rows, axis=-1)
    lo = np.take_along_axis(srt, ((count - 1) // 2)[:, None], axis=-1)[:, 0]
    hi = np.take_along_axis(srt, (count // 2)[:, None], axis=-1)[:, 0]
    return 0.5 * (lo + hi)


def mad(x: FloatArray) -> float:
    """Median absolute deviation from the median (0 for no data)."""
    if x.size == 0:
        return 0.0
    return float(np.median(np.abs(x - np.median(x))))


def _significance(
    log_img: FloatArray, valid: BoolArray, sigma_bg: float, k: float
) -> tuple[FloatArray, float]:
    """Residual of the log image over its smooth background, in local noise sigmas."""
    block = max(16, int(round(4.0 * sigma_bg)))
    resid = log_img - local_linear(log_img, valid.astype(np.float64), sigma_bg)
    keep = valid & (np.abs(resid) <= k * block_sigma(resid, valid, block))
    keep &= ~dilate(valid & ~keep, 1)  # drop the outliers and their neighbours
    resid = log_img - local_linear(log_img, keep.astype(np.float64), sigma_bg)
    sigma = block_sigma(resid, valid, block)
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
) -> list[tuple[ImageLine, int]]:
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
    return [(ImageLine.from_hough(r, t), v) for r, t, v in chosen]


def _same_line(rho: float, theta: float, rho2: float, theta2: float, tol_px: float) -> bool:
    """Whether two Hough lines are within 2 deg and ``tol_px`` of each other."""
    c = np.cos(theta - theta2)
    if np.sqrt(max(0.0, 1.0 - c * c)) > np.sin(np.radians(2.0)):
        return False
    return abs(rho - np.sign(c) * rho2) < tol_px


# --------------------------------------------------------------- sub-pixel refine


@dataclass(frozen=True)
class Band:
    """Pixels near a candidate line: centres ``(u, v)``, values, validity, region A."""

    coords: FloatArray
    values: FloatArray
    ok: BoolArray
    in_a: BoolArray
    size: tuple[int, int]  # (W, H)


@dataclass(frozen=True)
class Slices:
    """Per-slice (1 px along the line) measurements."""

    t: FloatArray  # mean position along the line of the core pixels
    offset: FloatArray  # intensity-weighted centroid across the line
    snr: FloatArray  # significance of the trail's signal in the slice
    var: FloatArray  # variance of the offset from the background noise (px^2)
    usable: BoolArray  # complete, positive signal, centroid inside the core
    in_a: BoolArray  # the core holds a region-A pixel


def band_pixels(
    img: FloatArray, valid: BoolArray, region_a: BoolArray, line: ImageLine, reach: float
) -> Band:
    """The pixels within ``reach`` of ``line`` (row-major order)."""
    rows, cols, coords = _line_pixels(img.shape, line, reach)
    h, w = img.shape
    return Band(coords, img[rows, cols], valid[rows, cols], region_a[rows, cols], (w, h))


def _line_pixels(shape: tuple[int, ...], line: ImageLine,
                 reach: float) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """Rows, columns and centres ``(u, v)`` of the pixels within ``reach`` of ``line``
    (row-major order)."""
    h, w = shape[0], shape[1]
    rows, cols = _near_line(h, w, float(line.p0[0]), float(line.p0[1]), float(line.n[0]),
                            float(line.n[1]), float(reach))
    return rows, cols, np.stack([cols, rows], axis=-1).astype(np.float64)


def band_outside(img: FloatArray, mask: BoolArray, margin_px: int, exclude: ArrayLike | None,
                  line: ImageLine, reach: float) -> Band:
    """:func:`band_pixels` with the valid pixels those outside ``mask`` dilated by
    ``margin_px`` and outside ``exclude``, and no region A; the mask is dilated only
    on the band's bounding box (with ``margin_px + 1`` px around it, so the values are
    those of the whole image's dilation)."""
    h, w = img.shape
    rows, cols, coords = _line_pixels(img.shape, line, reach)
    ok = np.ones(rows.size, bool)
    if rows.size:
        pad = max(int(margin_px), 0) + 1
        r0, r1 = max(int(rows.min()) - pad, 0), min(int(rows.max()) + 1 + pad, h)
        c0, c1 = max(int(cols.min()) - pad, 0), min(int(cols.max()) + 1 + pad, w)
        ok = ~dilate(np.ascontiguousarray(mask[r0:r1, c0:c1]), margin_px)[rows - r0, cols - c0]
        if exclude is not None:
            ok &= ~np.asarray(exclude, bool)[rows, cols]
    return Band(coords, np.asarray(img[rows, cols], np.float64), ok, np.zeros(rows.size, bool),
                 (w, h))


@nb.njit(cache=True, nogil=True)
def _row_span(r: int, w: int, p0u: float, p0v: float, n0: float, n1: float,
              reach: float) -> tuple[int, int]:  # pragma: no cover - compiled
    """Columns ``[c0, c1)`` of row ``r`` that may lie within ``reach`` of the line (2 px slack)."""
    vn = (float(r) - p0v) * n1
    if abs(n0) < 1e-9:
        return 0, w
    a, b = (-reach - vn) / n0 + p0u, (reach - vn) / n0 + p0u
    lo, hi = min(a, b), max(a, b)
    c0 = int(max(min(np.floor(lo) - 2.0, float(w)), 0.0))
    c1 = int(max(min(np.ceil(hi) + 3.0, float(w)), 0.0))
    return c0, c1


@nb.njit(cache=True, nogil=True)
def _near_line(h: int, w: int, p0u: float, p0v: float, n0: float, n1: float,
               reach: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:  # pragma: no cover
    """Rows and columns (row-major) of the pixels with ``|(v - p0v) n1 + (u - p0u) n0| <= reach``."""
    counts = np.zeros(h + 1, np.int64)
    for r in range(h):
        c0, c1 = _row_span(r, w, p0u, p0v, n0, n1, reach)
        v = float(r) - p0v
        k = 0
        for c in range(c0, c1):
            if abs(v * n1 + (float(c) - p0u) * n0) <= reach:
                k += 1
        counts[r + 1] = k
    offs = np.cumsum(counts)
    rows = np.empty(offs[-1], np.int64)
    cols = np.empty(offs[-1], np.int64)
    for r in range(h):
        c0, c1 = _row_span(r, w, p0u, p0v, n0, n1, reach)
        v = float(r) - p0v
        k = offs[r]
        for c in range(c0, c1):
            if abs(v * n1 + (float(c) - p0u) * n0) <= reach:
                rows[k] = r
                cols[k] = c
                k += 1
    return rows, cols


def _refine(
    img: FloatArray, valid: BoolArray, region_a: BoolArray, line: ImageLine, votes: int, open_d: int
) -> _Fit:
    """Iterate slice centroids and a TLS line from a Hough candidate (see module doc).

    The windows start from the trail's thickness in region A; once the line has
    settled (0.01 px), the FWHM is measured and the windows resized from it (twice),
    then the iteration runs until the line moves less than 1e-3 px.
    """
    return _refine_band(band_pixels(img, valid, region_a, line, 2.0 * open_d + 8.0), line, votes,
                        open_d)


def _refine_band(band: Band, line: ImageLine, votes: int, open_d: int) -> _Fit:
    """:func:`_refine` on the band's pixels."""
    fit = _Fit(line, (0.0, 0.0), max(1.0, 0.5 * open_d), np.inf, 0, 0, 0, votes)
    for stage, tol in enumerate((1e-2, 1e-2, 1e-3)):
        if stage:
            core = 1.5 * fit.width + 1.0
            outer = core + max(1.5 * fit.width, 3.0)
            fit = replace(fit, width=_fwhm(band, fit.line, fit.t_range, core, outer, fit.width))
        for _ in range(15):
            step = _refine_step(band, fit)
            if step is None:
                return replace(fit, n_used=0, support=0)
            moved = _line_shift(fit.line, step.line, np.array(step.t_range))
            fit = step
            if moved < tol:
                break
    return fit


def _refine_step(band: Band, fit: _Fit) -> _Fit | None:
    """One pass: slices about ``fit.line``, the main run, a new TLS line."""
    line, width = fit.line, fit.width
    core = 1.5 * width + 1.0
    outer = core + max(1.5 * width, 3.0)
    sl = measure_slices(band, line, core, outer)
    run, support = _main_run(sl, width)
    if support == 0 or run.sum() < 3:
        return None
    new_line, rms, kept = _tls(sl, run, line)
    t_run = (sl.t[run][:, None] * line.d + line.p0 - new_line.p0) @ new_line.d
    span = (float(t_run.min()), float(t_run.max()))
    return _Fit(new_line, span, width, rms, int(run.sum()), int(kept.sum()), support, fit.votes)


def measure_slices(band: Band, line: ImageLine, core: float, outer: float) -> Slices:
    """Background, signal, significance and centroid for each 1 px slice of the band.

    The background of a slice is a straight line ``a + b s`` fitted to its outer pixels
    (``core < |s| <= outer``); the signal is the sum of the inner pixels' excess over it;
    the noise is the outer pixels' scatter about the fit (a running median over
    neighbouring slices); the offset is the excess-weighted mean of ``s``. The per-pixel
    sums are one Numba kernel (:func:`_slice_sums`, the band's pixels in order, as
    ``np.bincount`` adds them).
    """
    p0, d, n = line.p0, line.d, line.n
    sums = _slice_sums(band.coords, band.values, band.ok, band.in_a, float(p0[0]), float(p0[1]),
                       float(d[0]), float(d[1]), float(n[0]), float(n[1]), float(core),
                       float(outer))
    t0, fitted, noise, n_core, signal, centroid, t_sum, counts, spread, in_core_a = sums
    nb_ = signal.size
    centres = t0 + np.arange(nb_) + 0.5
    t_mean = np.where(n_core > 0, t_sum / np.maximum(n_core, 1.0), centres)
    complete = (
        (counts[0] == 0)
        & fitted
        & (counts[1] >= 2)
        & (counts[2] >= 2)
        & (n_core >= 2)
        & core_inside(line, centres, core, band.size)
    )
    noise = smooth_noise(noise, complete)
    snr = signal / np.maximum(noise * np.sqrt(np.maximum(n_core, 1.0)), 1e-300)
    usable = complete & (signal > 0) & (np.abs(centroid) <= core)
    var = noise**2 * spread / np.where(signal > 0, signal, np.inf) ** 2
    return Slices(t_mean, centroid, snr, var, usable, in_core_a)


@nb.njit(cache=True, nogil=True)
def _slice_sums(coords: FloatArray, values: FloatArray, ok: BoolArray, in_a: BoolArray,
                p0u: float, p0v: float, d0: float, d1: float, n0: float, n1: float, core: float,
                outer: float):  # pragma: no cover - compiled
    """The per-slice sums of :func:`measure_slices` over the band's pixels within ``outer``
    of the line (slices of 1 px along it from ``t0 = floor(min t)``): ``t0``, whether the
    slice's wing line is fitted, the wing noise (before smoothing), the core's pixel
    count, signal, centroid and sum of ``t``, the counts of core pixels not ok / wing
    pixels with ``s < 0`` / ``s > 0`` (rows of ``counts``), the centroid spread and
    whether the core holds a region-A pixel. Sums run over the pixels in order."""
    N = coords.shape[0]
    s = np.empty(N)
    t = np.empty(N)
    m = 0
    t_min = np.inf
    for i in range(N):  # the pixels within outer, in order
        r0 = coords[i, 0] - p0u
        r1 = coords[i, 1] - p0v
        si = r0 * n0 + r1 * n1
        if abs(si) <= outer:
            ti = r0 * d0 + r1 * d1
            s[i] = si
            t[i] = ti
            m += 1
            if ti < t_min:
                t_min = ti
        else:
            s[i] = np.nan
    t0 = np.floor(t_min) if m > 0 else 0.0
    idx = np.full(N, -1, np.int64)
    nbins = 0
    for i in range(N):
        if not np.isnan(s[i]):
            idx[i] = np.int64(t[i] - t0)
            if idx[i] + 1 > nbins:
                nbins = idx[i] + 1
    z = np.zeros(nbins)
    w0, w1, w2, f0, f1 = z.copy(), z.copy(), z.copy(), z.copy(), z.copy()
    counts = np.zeros((3, nbins))
    for i in range(N):  # the wing's straight line per slice
        k = idx[i]
        if k < 0:
            continue
        si = s[i]
        if abs(si) > core:
            if ok[i]:
                v = values[i]
                w0[k] += 1.0
                w1[k] += si
                w2[k] += si * si
                f0[k] += v
                f1[k] += si * v
                if si < 0:
                    counts[1, k] += 1.0
                if si > 0:
                    counts[2, k] += 1.0
        elif not ok[i]:
            counts[0, k] += 1.0
    a = np.empty(nbins)
    b = np.empty(nbins)
    fitted = np.empty(nbins, np.bool_)
    for k in range(nbins):
        det = w0[k] * w2[k] - w1[k] * w1[k]
        fitted[k] = det > 1e-9 * max(w0[k] * w2[k], 1.0)
        safe = det if fitted[k] else 1.0
        a[k] = (w2[k] * f0[k] - w1[k] * f1[k]) / safe
        b[k] = (w0[k] * f1[k] - w1[k] * f0[k]) / safe
    rr = z.copy()
    n_core, signal, c1, t_sum = z.copy(), z.copy(), z.copy(), z.copy()
    in_core_a = np.zeros(nbins, np.bool_)
    for i in range(N):
        k = idx[i]
        if k < 0 or not ok[i]:
            continue
        si = s[i]
        res = values[i] - a[k] - b[k] * si
        if abs(si) > core:
            rr[k] += res * res
        else:
            n_core[k] += 1.0
            signal[k] += res
            c1[k] += res * si
            t_sum[k] += t[i]
            if in_a[i]:
                in_core_a[k] = True
    noise = np.empty(nbins)
    centroid = np.empty(nbins)
    for k in range(nbins):
        noise[k] = np.sqrt(rr[k] / max(w0[k] - 2.0, 1.0))
        centroid[k] = c1[k] / (signal[k] if signal[k] != 0 else 1.0)
    spread = z.copy()
    for i in range(N):
        k = idx[i]
        if k < 0 or not ok[i] or abs(s[i]) > core:
            continue
        q = s[i] - centroid[k]
        spread[k] += q * q
    return t0, fitted, noise, n_core, signal, centroid, t_sum, counts, spread, in_core_a


def slice_background(
    idx: NDArray[np.int64], nb: int, s: FloatArray, v: FloatArray, wing: BoolArray
) -> tuple[FloatArray, BoolArray]:
    """Per slice, the straight line ``a + b s`` through its ``wing`` pixels.

    Returns every pixel's excess over its slice's line, and which slices have one.
    """

    def total(x: FloatArray) -> FloatArray:
        return np.bincount(idx[wing], weights=x[wing], minlength=nb)

    s0, s1, s2 = total(np.ones_like(s)), total(s), total(s * s)
    f0, f1 = total(v), total(s * v)
    det = s0 * s2 - s1 * s1
    fitted = det > 1e-9 * np.maximum(s0 * s2, 1.0)
    safe = np.where(fitted, det, 1.0)
    a, b = (s2 * f0 - s1 * f1) / safe, (s0 * f1 - s1 * f0) / safe
    return v - a[idx] - b[idx] * s, fitted


def core_inside(line: ImageLine, t: FloatArray, core: float, size: tuple[int, int]) -> BoolArray:
    """Whether the slice's core segment lies inside the image (pixel-centre bounds)."""
    w, h = size
    pts = line.p0 + t[:, None] * line.d
    inside = np.ones(t.shape, dtype=bool)
    for sign in (-1.0, 1.0):
        q = pts + sign * core * line.n
        inside &= (
            (q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5)
        )
    return inside


def smooth_noise(noise: FloatArray, usable: BoolArray) -> FloatArray:
    """Median of the slices' noise over neighbouring usable slices (few pixels each)."""
    out = noise.copy()
    if usable.sum() >= 3:
        idx = np.flatnonzero(usable)
        out[idx] = ndimage.median_filter(noise[idx], size=min(9, idx.size), mode="nearest")
    return out


def _main_run(sl: Slices, width: float) -> tuple[BoolArray, int]:
    """The run of significant slices that region A supports most.

    Significant: usable and above ``Phi^-1(1 - 1/n)`` for ``n`` usable slices. Runs are
    split at gaps of more than ``max(3, 2 width)`` slices; the run with the most slices
    whose core touches region A wins (then the longest). A long run with no support
    in A (e.g. a halo's smooth shape in a noise-free image) is not a trail; a trail
    whose part is missing from A (next to a dark, photon-starved region where the log
    residual is noisy) keeps its whole significant extent.

    Returns
    -------
    run : ndarray of bool
        The slices of the winning run.
    support : int
        How many of them touch region A.
    """
    n_all = max(int(sl.usable.sum()), 2)
    k_bin = float(special.ndtri(1.0 - 1.0 / n_all))
    idx = np.flatnonzero(sl.usable & (sl.snr > max(k_bin, 2.0)))
    out = np.zeros(sl.usable.shape, dtype=bool)
    if idx.size == 0:
        return out, 0
    cuts = np.flatnonzero(np.diff(idx) > max(3.0, 2.0 * width) + 1) + 1
    runs = np.split(idx, cuts)
    support = [int(sl.in_a[r].sum()) for r in runs]
    best = max(range(len(runs)), key=lambda i: (support[i], runs[i].size))
    out[runs[best]] = True
    return out, support[best]


def _tls(sl: Slices, used: BoolArray, line: ImageLine) -> tuple[ImageLine, float, BoolArray]:
    """Weighted total least squares line through the slice centroids.

    Weights are ``1 / (var_i + v)``: ``var_i`` is a slice's centroid variance from its
    background noise, ``v`` the extra scatter not explained by it (speckle on the trail
    itself), estimated from the residuals by moments. Slices beyond 4 sigma are
    rejected and the fit repeated.
    """
    pts = line.p0 + sl.t[:, None] * line.d + sl.offset[:, None] * line.n
    keep = used.copy()
    extra = max(float(np.median(sl.var[keep])), 1e-4)
    new, r = line, np.zeros(len(pts))
    for _ in range(6):
        wts = 1.0 / (sl.var[keep] + extra)
        new = _weighted_line(pts[keep], wts, line.d)
        r = (pts - new.p0) @ new.n
        extra = max(float(np.mean(r[keep] ** 2 - sl.var[keep])), 1e-4)
        nxt = used & (np.abs(r) <= 4.0 * np.sqrt(sl.var + extra))
        if nxt.sum() < 3 or np.array_equal(nxt, keep):
            break
        keep = nxt
    return new, float(np.sqrt(np.mean(r[keep] ** 2))), keep


def _weighted_line(pts: FloatArray, wts: FloatArray, hint: FloatArray) -> ImageLine:
    """Weighted orthogonal-regression line through ``pts``, direction along ``hint``."""
    centre = (wts[:, None] * pts).sum(axis=0) / wts.sum()
    q = pts - centre
    cov = (wts[:, None, None] * q[:, :, None] * q[:, None, :]).sum(axis=0)
    evals, evecs = np.linalg.eigh(cov)
    d = evecs[:, int(np.argmax(evals))]
    return ImageLine(centre, d if d @ hint >= 0 else -d)


def _line_shift(old: ImageLine, new: ImageLine, t: FloatArray) -> float:
    """Largest distance (px) between the two lines over the span ``t`` of ``new``."""
    ends = new.p0 + np.array([t.min(), t.max()])[:, None] * new.d
    return float(np.max(np.abs((ends - old.p0) @ old.n)))


def _fwhm(
    band: Band,
    line: ImageLine,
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
    res, fitted = slice_background(idx, nb, s, v, wing)
    area = np.bincount(idx[~wing], weights=res[~wing], minlength=nb)
    good = (fitted & (area > 0))[idx]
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
    hit_fwd, hit_back = _mask_hits(fit, mask)
    if hit_fwd is None and hit_back is None:
        raise TrailError("trail_misses_mask", "the trail's extension never meets the object mask")
    forward = hit_back is None or (hit_fwd is not None and hit_fwd[0] <= hit_back[0])
    if forward:
        d, start, end, hit = line.d, ends[0], ends[1], hit_fwd
    else:
        d, start, end, hit = -line.d, ends[1], ends[0], hit_back
    assert hit is not None
    normal = np.array([-d[1], d[0]])
    band, box = band_and_box(mask.shape, start, hit[1], d, normal, band_half_px(fit.width, band_fwhm))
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
        n_samples=fit.n_fit,
        mask_box=box,
    )


def first_hit(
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


def band_and_box(
    shape: tuple[int, ...],
    start: FloatArray,
    stop: FloatArray,
    d: FloatArray,
    n: FloatArray,
    half: float,
) -> tuple[BoolArray, tuple[int, int, int, int]]:
    """Pixels within ``half`` of the segment ``start -> stop`` (with ``half`` overhang),
    and the rows ``r0:r1``, columns ``c0:c1`` (half-open) that hold them."""
    h, w = shape
    out = np.zeros((h, w), dtype=bool)
    # only the bounding box of the segment's neighbourhood (full-size images)
    ends = np.array([start - half * d, stop + half * d])
    r = half * 1.5 + 1.0
    u0, v0 = np.floor(ends.min(axis=0) - r).astype(int)
    u1, v1 = np.ceil(ends.max(axis=0) + r).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - 1), min(v1, h - 1)
    if u1 < u0 or v1 < v0:
        return out, (0, 0, 0, 0)
    length = float((stop - start) @ d)
    _fill_band(out, u0, u1, v0, v1, float(start[0]), float(start[1]), float(d[0]), float(d[1]),
               float(n[0]), float(n[1]), float(half), length)
    return out, (int(v0), int(v1) + 1, int(u0), int(u1) + 1)


@nb.njit(cache=True, nogil=True)
def _fill_band(out: BoolArray, u0: int, u1: int, v0: int, v1: int, s0: float, s1: float,
               d0: float, d1: float, n0: float, n1: float, half: float,
               length: float) -> None:  # pragma: no cover - compiled
    """``out[v, u]`` for ``[v0, v1] x [u0, u1]``: within ``half`` of the segment (see :func:`_band`)."""
    top = length + half
    for vv in range(v0, v1 + 1):
        rel_v = vv - s1
        for uu in range(u0, u1 + 1):
            rel_u = uu - s0
            t = rel_u * d0 + rel_v * d1
            s = rel_u * n0 + rel_v * n1
            out[vv, uu] = abs(s) <= half and t >= -half and t <= top
