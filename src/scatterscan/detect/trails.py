"""Several trails per image: the beam's, a mirror's reflected beam, a shot's other beams.

:func:`detect_trails` finds the brightest trail (:func:`~scatterscan.detect.trail.detect_trail`),
fills its band from its surroundings (:func:`inpaint_bands`) and looks again, up to a
number of trails; :func:`find_trails` does it for every camera of a shot (one thread
each) and returns a :class:`TrailSearch`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from ..io.report import TrailInfo
from ..threads import per_camera
from .trail import (
    Trail2D,
    TrailError,
    TrailSettings,
    band_half_px,
    block_any,
    detect_trail,
    float32_values,
    pyramid_factor,
    reduce_image,
    refine_coarse_trail,
)

__all__ = ["TrailSearch", "band_half_width_px", "detect_trails", "find_trails", "inpaint_bands",
           "is_ghost", "or_band", "trail_info", "trail_level"]

#: A further trail must be at least this fraction of the first one's level (its 90th
#: percentile): fainter lines are the halo's structure, not a beam.
MIN_LEVEL_RATIO = 0.05


def band_half_width_px(width_px: float) -> float:
    """Half-width (px) of a found trail's band as the next search sees it: ``trail_mask``
    (:class:`~scatterscan.detect.trail.TrailSettings`' 3 FWHMs, plus 1 px each side),
    dilated 2 px by :func:`inpaint_bands`: ``1.5 w + 3`` for a trail ``w`` px wide."""
    return band_half_px(width_px, TrailSettings().trail_mask_width) + 2.0


@dataclass(frozen=True)
class TrailSearch:
    """The trails found in every image of a shot.

    Attributes
    ----------
    found : dict
        ``camera name -> [Trail2D, ...]``, brightest first (cameras with a trail).
    fails : dict
        ``camera name -> TrailError`` for the cameras where none was found.
    """

    found: dict[str, list[Trail2D]]
    fails: dict[str, TrailError]

    def first_failure(self) -> tuple[str, TrailError]:
        """The first camera's failure (in the cameras' order).

        Raises
        ------
        ValueError
            No camera failed.
        """
        if not self.fails:
            raise ValueError("every camera has a trail")
        return next(iter(self.fails.items()))

    def report(self) -> dict[str, list[TrailInfo]]:
        """``report.json``'s ``trails``: every trail found per camera."""
        return {n: [trail_info(tr) for tr in v] for n, v in self.found.items()}


def trail_info(tr: Trail2D) -> TrailInfo:
    """A trail as ``report.json`` gives it."""
    return TrailInfo(point=tr.point.tolist(), direction=tr.direction.tolist(),
                     start=tr.start.tolist(), end=tr.end.tolist(), width_px=tr.width_px,
                     hough_votes=tr.hough_votes, residual_rms_px=tr.residual_rms_px,
                     predicted=tr.predicted)


def trail_level(img: NDArray, tr: Trail2D) -> float:
    """The trail's brightness: the 90th percentile of the radiance in its band."""
    box = tr.mask_slices  # the trail's pixels, in the whole image's (row-major) order
    vals = np.asarray(img[box][tr.trail_mask[box]], np.float64)
    return float(np.percentile(vals, 90)) if vals.size else 0.0


def or_band(out: NDArray[np.bool_], tr: Trail2D) -> None:
    """``out |= tr.trail_mask`` in place, on the band's box only (:attr:`Trail2D.mask_slices`)."""
    box = tr.mask_slices
    out[box] |= tr.trail_mask[box]


def inpaint_bands(work: NDArray, bands: list[NDArray]) -> NDArray:
    """``work`` with the ``bands`` (boolean masks, e.g. found trails' ``trail_mask``,
    dilated 2 px) filled in place from their surroundings.

    The fill is a normalised Gaussian convolution of the pixels outside the bands
    (``G * (I w) / G * w``, ``w = 0`` in the bands), with sigma the bands' largest
    half-width (at least 2 px), doubled where a band pixel still has too little weight
    around it: a smooth background under each found trail, so that the next trail is
    looked for against it. (OpenCV's Telea inpainting returns noise of 1e7 times the
    image's scale on float32 images of radiance, and a checkerboard when rescaled.)
    Only the bands' bounding box with a margin of 4 sigma is convolved: pixels outside
    the bands are not changed.
    """
    band_full = np.zeros(work.shape, np.uint8)
    for b in bands:
        band_full |= np.asarray(b, bool).view(np.uint8)
    if not band_full.any():
        return work
    band_full = cv2.dilate(band_full, np.ones((5, 5), np.uint8))
    sigma = max(2.0, float(cv2.distanceTransform(band_full, cv2.DIST_L2, 3).max()))
    for _ in range(4):
        r = np.flatnonzero(band_full.any(axis=1))
        c = np.flatnonzero(band_full.any(axis=0))
        m = int(np.ceil(4 * sigma)) + 2
        r0, r1 = max(int(r[0]) - m, 0), min(int(r[-1]) + 1 + m, work.shape[0])
        c0, c1 = max(int(c[0]) - m, 0), min(int(c[-1]) + 1 + m, work.shape[1])
        band = band_full[r0:r1, c0:c1].astype(bool)
        sub = work[r0:r1, c0:c1]
        w = (~band & np.isfinite(sub)).astype(np.float64)
        k = int(2 * np.ceil(3 * sigma) + 1)
        num = cv2.GaussianBlur(np.where(w > 0, sub, 0.0), (k, k), sigma, borderType=cv2.BORDER_REFLECT)
        den = cv2.GaussianBlur(w, (k, k), sigma, borderType=cv2.BORDER_REFLECT)
        ok = den > 1e-3
        fill = band & ok
        sub[fill] = num[fill] / den[fill]
        band_full[r0:r1, c0:c1][fill] = 0
        if not band_full.any():
            break
        sigma *= 2.0
    return work


def is_ghost(tr: Trail2D, o: Trail2D) -> bool:
    """Whether ``tr`` is an edge of the filled band of the found trail ``o``: parallel to
    it and within twice the filled band's half-width (:func:`band_half_width_px`)."""
    if abs(float(np.dot(tr.direction, o.direction))) <= 0.995:
        return False
    reach = 2.0 * band_half_width_px(o.width_px)
    return float(np.max(np.abs(o.distance(np.array([tr.start, tr.end]))))) < reach


def detect_trails(img: NDArray, mask: NDArray, max_trails: int) -> list[Trail2D]:
    """The brightest trail, then (up to ``max_trails``) others, e.g. a mirror's reflected beam.

    Each found trail's band is filled (:func:`inpaint_bands`) before looking for the
    next; a further trail must reach :data:`MIN_LEVEL_RATIO` of the first one's level and
    not be an edge of a filled band (:func:`is_ghost`). An image large enough for
    :func:`~scatterscan.detect.trail.detect_trail`'s pyramid search is reduced once:
    the further trails are looked for on that level, their bands filled there, and
    each one found is refined at full resolution with the earlier trails' bands left
    out. Trails come back brightest first.
    """
    f = pyramid_factor(img.shape)
    if max_trails > 1 and f > 1:
        work, small_mask = reduce_image(img, mask, f)
        first = detect_trail(img, mask, pyramid=(work, small_mask))
    else:
        first = detect_trail(img, mask)
    out = [first]
    levels = {id(first): trail_level(img, first)}
    level0 = levels[id(first)]
    # a further trail is a thin line like the first: searched at the first scale only
    bg = max(6.0, 0.015 * float(np.hypot(*img.shape)))
    if max_trails > 1 and f == 1:
        # the band fill (inpaint_bands) works on the image's float32 values
        work = float32_values(np.ascontiguousarray(img))
    for _ in range(max_trails - 1):
        try:
            if f > 1:
                work = inpaint_bands(work, [block_any(o.trail_mask, f, work.shape, o.mask_box)
                                            for o in out])
                coarse = detect_trail(work, small_mask,
                                      replace(TrailSettings(), background_sigma_px=bg / f, max_side_px=None))
                exclude = np.zeros(img.shape, bool)
                for o in out:
                    or_band(exclude, o)
                tr = refine_coarse_trail(img, mask, coarse, f, exclude=exclude)
            else:
                work = inpaint_bands(work, [o.trail_mask for o in out])
                tr = detect_trail(work, mask, replace(TrailSettings(), background_sigma_px=bg))
        except TrailError:
            break
        levels[id(tr)] = trail_level(img, tr)
        if levels[id(tr)] < MIN_LEVEL_RATIO * level0 or any(is_ghost(tr, o) for o in out):
            break
        out.append(tr)
    out.sort(key=lambda tr: -levels[id(tr)])
    return out


def find_trails(images: dict[str, NDArray], masks: dict[str, NDArray], max_trails: int) -> TrailSearch:
    """:func:`detect_trails` in every image (one thread per camera,
    :func:`~scatterscan.threads.per_camera`); an error other than a TrailError is raised."""
    found: dict[str, list[Trail2D]] = {}
    fails: dict[str, TrailError] = {}
    res = per_camera(lambda n: detect_trails(images[n], masks[n], max_trails), list(images))
    for n, (ok, r) in res.items():
        if ok:
            found[n] = r
        elif isinstance(r, TrailError):
            fails[n] = r
        else:
            raise r
    return TrailSearch(found, fails)
