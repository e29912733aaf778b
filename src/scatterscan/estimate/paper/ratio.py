"""The paper's estimator of the 2D reflecting point: the 1/k intensity ratio (eqs. 8-12).

For a candidate ``pc`` (``--model paper``), rays leave ``pc`` in ``N`` directions
``psi_d = 2 pi d / N`` (``d = 0 .. N-1``, angle from the image's +u axis toward +v).
Each ray is sampled at distances ``k = s * spacing_px`` (``s = 1, 2, ...``) up to
``ray_length_px`` or the image border. A sample is *valid* when it lies inside the image
(the hull of the pixel centres, ``0 <= u <= W-1``, ``0 <= v <= H-1``) and none of the
pixels its bilinear interpolation gives a non-zero weight is excluded (object mask OR
trail mask), so no masked intensity (the lit spot is ~1e5 times brighter than the halo)
leaks into a sample. The valid samples of ray ``psi`` are the set ``L_psi(pc)``; each one
in turn is the pivot ``i`` and predicts the others (eq. 10; the paper's ``k_j`` is the
ratio of distances, here ``k`` is the distance from ``pc`` and that ratio is ``k_j / k_i``)::

    I'(p_j) = I(p_i) k_i / k_j                           (1/k law, eq. 9)
    Err_psi,i = median_{j != i} |I(p_j) - I'(p_j)|        (eq. 11)
    Err(pc)   = sum_psi min_i Err_psi,i                  (eq. 12)

Rays with fewer than ``min_samples`` valid samples are left out of the sum; a candidate
with no ray left scores NaN. The candidate with the lowest score wins.

Fall-off
--------
Eq. (10) is computed as ``I'(p_j) = I(p_i) q_i / q_j`` with per-sample *denominators* ``q``
(``RatioSettings.falloff``, :mod:`scatterscan.estimate.paper.falloff`): ``q = k``, the pixel
distance (the paper's 1/k, the default, and whenever no :class:`FalloffGeometry` is given or
the camera is orthographic); for a pinhole camera with ``falloff="1/k"``, ``q`` is the
distance (mm) from the candidate's hypothesised 3D point to the sample's view ray; with
``falloff="exact"``, ``1 / q`` is the single-scattered halo of the sample's view ray between
the tank walls for an isotropic source at that point. ``q`` is computed for the samples the
kernel uses (after thinning) before the kernel runs; samples with ``q = inf`` (view ray
outside the medium) are then dropped. With ``q = k`` the arithmetic is the plain 1/k score's,
bit for bit that of the NumPy reference of the tests (``tests/estimate/paper/reference_ratio.py``).

Cost and subsampling
--------------------
Eq. (11) is ``O(n^2)`` per ray (every pivot against every sample). With rays to the
border of a 1024 x 768 image, ``n`` reaches ~1000 and 200 candidates x 16 rays would need
~3e9 error terms. ``RatioSettings.max_samples`` (default 128) therefore keeps at most that
many of a ray's valid samples, evenly spread by rank (``round(q (n-1)/(M-1))``,
``q = 0 .. M-1``: the first and the last valid sample are always kept); the same subset is
both the pivot set and the sample set. ``max_samples=None`` is the literal reference: all
valid samples, every pivot. Both paths run the same code, so with ``max_samples >= n`` the
results are identical, bit for bit.

Implementation
--------------
The hot path is one Numba kernel (:func:`_score_kernel`, ``parallel=True``) over the
``K x N`` (candidate, direction) rows: per row it walks the ray (the exclusion test per
sample, skipped over runs of samples that are certainly valid or certainly invalid, far
from the mask's edges, :func:`exclusion_maps`; then bilinear values for the kept samples
only, :func:`ray_samples`), thins it to
``max_samples`` and runs the pivot step (:func:`best_pivot`): for each pivot the ``n - 1``
errors go into a preallocated buffer, and their exact median (equal to ``np.median``) is
found by an ``O(n)`` selection (:func:`_select`). The pivot at 2/3 of the ray is evaluated
first; its median bounds the minimum, and a pivot with at most ``(n - 2) // 2`` terms
``<=`` that bound (or the best so far) cannot win and skips the selection, which a
division-free count with a rounding margin (:func:`_count_le_bound`) decides for most
pivots. None of this changes a result: the arithmetic is that of the plain NumPy reference
(:mod:`scatterscan.estimate._reference_ratio`), operation for operation, so the per-ray
errors, pivots and samples agree with it bit for bit (tested); only the sum of eq. (12) may
differ in its last bits. ``benchmarks/bench_score.py`` times the two (32-68x, median 56x, on 2 cores).

See ``docs/estimator-paper.md`` for the derivation and the estimator's known failure modes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...io.hdr import as_radiance
from .falloff import FALLOFF_NODES, FalloffGeometry, exact_denominators, ray_distances

__all__ = ["FALLOFFS", "FalloffGeometry", "RatioResult", "RatioSettings", "RayDetail", "check_geometry",
           "paper_scores", "sample_bilinear", "uses_denominators", "validate_inputs"]

Falloff = Literal["1/k", "exact"]
#: The fall-off laws of :attr:`RatioSettings.falloff`.
FALLOFFS: tuple[str, ...] = ("1/k", "exact")

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]



@dataclass(frozen=True)
class RatioSettings:
    """Settings of the paper's ratio estimator (:func:`paper_scores`).

    Attributes
    ----------
    n_directions : int
        Number ``N`` of rays per candidate, at angles ``2 pi d / N``. Default 16 (22.5 deg
        apart): the paper draws "several directions" (Fig. 6 shows 8); 16 covers the halo's
        anisotropy (forward scattering, g = 0.714) at a cost linear in ``N``.
    ray_length_px : float or None
        Length of each ray (px). Default None: to the image border, i.e. every valid pixel
        on the line, as in the paper's Fig. 10 where the rays cross the whole image.
    spacing_px : float
        Distance (px) between samples along a ray; the first sample is at ``spacing_px``
        (``k = 0`` is singular). Default 1 px: one sample per pixel crossed, as the paper
        takes the pixels on the lines.
    min_samples : int
        Rays with fewer valid samples are skipped (a median of a handful of terms is not
        robust to the dust outliers eq. (11) is meant to reject). Default 8. At least 2.
    max_samples : int or None
        At most this many valid samples per ray (evenly spread by rank, see the module
        doc), used both as pivots and as samples. Default 128: eq. (11) costs
        ``O(max_samples^2)`` per ray, and 128 samples bound the cost to ~0.25 s per 100
        candidates x 16 rays while the median over an evenly thinned set stays close to the
        full one. None: all samples (the literal reference). At least 3.
    falloff : {"1/k", "exact"}
        The law of eq. (10)'s prediction ``I'(p_j) = I(p_i) q_i / q_j``. ``"1/k"`` (default,
        the paper's eq. 9): ``q = k``, the distance from the candidate in pixels, or with a
        pinhole camera (a :class:`FalloffGeometry` given) the distance in mm from the
        hypothesised 3D point to the sample's view ray. ``"exact"``: ``1 / q`` is the halo
        of eqs. (3)-(4) for the sample's view ray cut at the tank walls, with the
        hypothesised point as an isotropic source (needs a geometry with the medium and
        the tank); see :mod:`scatterscan.estimate.paper.falloff`.
    """

    n_directions: int = 16
    ray_length_px: float | None = None
    spacing_px: float = 1.0
    min_samples: int = 8
    max_samples: int | None = 128
    falloff: Falloff = "1/k"

    def __post_init__(self) -> None:
        if int(self.n_directions) != self.n_directions or self.n_directions < 1:
            raise ValueError(f"n_directions must be an integer >= 1, got {self.n_directions}")
        if not (np.isfinite(self.spacing_px) and self.spacing_px > 0):
            raise ValueError(f"spacing_px must be > 0, got {self.spacing_px}")
        if self.ray_length_px is not None and not (
            np.isfinite(self.ray_length_px) and self.ray_length_px >= self.spacing_px
        ):
            raise ValueError(
                f"ray_length_px must be >= spacing_px or None, got {self.ray_length_px}"
            )
        if int(self.min_samples) != self.min_samples or self.min_samples < 2:
            raise ValueError(f"min_samples must be an integer >= 2, got {self.min_samples}")
        if self.max_samples is not None and (
            int(self.max_samples) != self.max_samples or self.max_samples < 3
        ):
            raise ValueError(f"max_samples must be an integer >= 3 or None, got {self.max_samples}")
        if self.falloff not in FALLOFFS:
            raise ValueError(f"falloff must be one of {', '.join(FALLOFFS)}, got {self.falloff!r}")

    @property
    def angles_rad(self) -> FloatArray:
        """Ray angles ``2 pi d / N`` (rad), shape (N,)."""
        return 2.0 * np.pi * np.arange(self.n_directions) / self.n_directions


@dataclass(frozen=True, eq=False)
class RayDetail:
    """One ray of the winning candidate: what the paper plots in Fig. 10.

    Attributes
    ----------
    angle_rad : float
        Direction ``psi`` of the ray (rad from +u toward +v).
    k : ndarray, shape (n,)
        Distances (px) from the candidate of the samples used (after ``max_samples``).
    intensity : ndarray, shape (n,)
        Their bilinearly interpolated intensities ``I(p_j)``.
    points : ndarray, shape (n, 2)
        Their ``(u, v)`` positions (px).
    pivot : int
        Index (into ``k``) of the best pivot, ``-1`` when the ray was skipped.
    error : float
        ``min_i Err_psi,i`` (eq. 11), NaN when the ray was skipped.
    used : bool
        Whether the ray entered the sum of eq. (12) (``n >= min_samples``).
    q : ndarray, shape (n,), or None
        The prediction denominators of the samples (``I'(p_j) = I(p_i) q_i / q_j``); None
        when they are the pixel distances ``k`` (``falloff="1/k"``, orthographic or no
        geometry).
    """

    angle_rad: float
    k: FloatArray
    intensity: FloatArray
    points: FloatArray
    pivot: int
    error: float
    used: bool
    q: FloatArray | None = None

    @property
    def denominators(self) -> FloatArray:
        """``q`` of the samples: :attr:`q`, or ``k`` when that is None."""
        return self.k if self.q is None else self.q

    @property
    def constant(self) -> float:
        """``I(p_i) q_i`` of the best pivot: the fit is ``constant / q`` (NaN if skipped)."""
        if self.pivot < 0:
            return float("nan")
        return float(self.intensity[self.pivot] * self.denominators[self.pivot])

    def fitted(self, k: ArrayLike | None = None) -> FloatArray:
        """The fitted curve ``I(p_i) / (q / q_i)`` (the 1/k curve when ``q = k``).

        Parameters
        ----------
        k : array_like, optional
            Distances (px) to evaluate the 1/k curve at; default: the samples. Only for
            ``q = k`` (the exact fall-off is known at the samples only).
        """
        if k is not None and self.q is not None:
            raise ValueError("the fitted curve of a fall-off other than pixel 1/k is known at the samples only")
        kk = self.denominators if k is None else np.asarray(k, dtype=np.float64)
        if self.pivot < 0:
            return np.full(np.shape(kk), np.nan)
        return self.intensity[self.pivot] / (kk / self.denominators[self.pivot])


@dataclass(frozen=True, eq=False)
class RatioResult:
    """Scores of the candidates under the paper's estimator.

    Attributes
    ----------
    scores : ndarray, shape (K,)
        ``Err(pc)`` of eq. (12) (same units as the image), NaN where no ray was usable.
    n_directions_used : ndarray of int, shape (K,)
        Number of rays that entered each sum.
    direction_errors : ndarray, shape (K, N)
        ``min_i Err_psi,i`` per candidate and ray, NaN for skipped rays.
    best : int
        Index of the lowest finite score (first one on ties), ``-1`` when there is none.
    details : tuple of RayDetail
        The ``N`` rays of the winning candidate (empty when ``best == -1``).
    settings : RatioSettings
        The settings used.
    """

    scores: FloatArray
    n_directions_used: IntArray
    direction_errors: FloatArray
    best: int
    details: tuple[RayDetail, ...]
    settings: RatioSettings = field(default_factory=RatioSettings)


def sample_bilinear(image: ArrayLike, points: ArrayLike) -> FloatArray:
    """Bilinear interpolation of an image at ``(..., 2)`` sub-pixel ``(u, v)`` positions.

    Pixel ``(row r, column c)`` has its centre at ``(u, v) = (c, r)``. Positions outside the
    hull of the pixel centres (``0 <= u <= W-1``, ``0 <= v <= H-1``) give NaN.

    Parameters
    ----------
    image : array_like, shape (H, W)
        The image, ``H, W >= 2``.
    points : array_like, shape (..., 2)
        Positions ``(u, v)`` (px).

    Returns
    -------
    ndarray, shape (...)
        Interpolated values.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 2:
        raise ValueError(f"image must be 2D with H, W >= 2, got shape {img.shape}")
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError(f"points must have shape (..., 2), got {p.shape}")
    flat = p.reshape(-1, 2)
    vals, _ = bilinear(img, None, flat[:, 0], flat[:, 1])
    return vals.reshape(p.shape[:-1])


def paper_scores(
    image: ArrayLike,
    candidates: ArrayLike,
    excluded: ArrayLike,
    settings: RatioSettings | None = None,
    geometry: FalloffGeometry | None = None,
) -> RatioResult:
    """Score reflecting-point candidates with the paper's eqs. (10)-(12).

    Parameters
    ----------
    image : array_like, shape (H, W)
        Linear radiance image (any scale), finite, ``H, W >= 2``.
    candidates : array_like, shape (K, 2)
        Candidate positions ``(u, v)`` (px), e.g. from
        :func:`scatterscan.estimate.paper.candidates.candidate_pixels`.
    excluded : array_like of bool, shape (H, W)
        Pixels no sample may use: the object mask OR the trail mask.
    settings : RatioSettings, optional
        Number of rays, their length, sample spacing, ``min_samples``, ``max_samples``,
        the fall-off law. Default ``RatioSettings()``.
    geometry : FalloffGeometry, optional
        The camera and every candidate's hypothesised 3D point (and for
        ``falloff="exact"`` the medium and the tank). With ``falloff="1/k"`` it matters
        only for a pinhole camera (``k`` in mm from the point to the sample's view ray);
        None: pixel distances.

    Returns
    -------
    RatioResult
        Scores (lower is better), rays used, per-ray errors, the winner and its rays.
        With ``K = 0``: empty arrays, ``best = -1``.

    Raises
    ------
    ValueError
        If the image is not 2D or not finite, the shapes disagree, a candidate is not
        finite, or ``falloff="exact"`` without a geometry holding the medium and the box.
    """
    cfg = RatioSettings() if settings is None else settings
    img, excl, cand = validate_inputs(image, excluded, candidates)
    check_geometry(cfg, geometry, cand.shape[0])
    n_dir = cfg.n_directions
    k_cand = cand.shape[0]
    if k_cand == 0:
        return RatioResult(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, n_dir)), -1, (), cfg)
    img, cand = np.ascontiguousarray(img), np.ascontiguousarray(cand)  # one compiled signature
    angles = cfg.angles_rad
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    steps = ray_steps(img.shape, cand, dirs, cfg)
    codes, radii = exclusion_maps(excl)
    errors = np.empty((k_cand, n_dir))
    pivots = np.empty((k_cand, n_dir), np.int64)
    max_samples = 0 if cfg.max_samples is None else int(cfg.max_samples)
    qs = _denominators(codes, radii, cand, dirs, steps, cfg, geometry)
    _score_kernel(img, codes, radii, cand, dirs, steps, float(cfg.spacing_px), int(cfg.min_samples), max_samples,
                  4 * nb.get_num_threads(), qs, errors, pivots)
    used = np.isfinite(errors)
    n_used = used.sum(axis=1).astype(np.int64)
    total = np.where(used, errors, 0.0).sum(axis=1)
    scores = np.where(n_used > 0, total, np.nan)
    best = int(np.nanargmin(scores)) if np.isfinite(scores).any() else -1
    details: tuple[RayDetail, ...] = ()
    if best >= 0:
        q_best = qs[best] if qs.shape[0] else None
        details = _details(img, codes, radii, cand[best], dirs, angles, steps[best], errors[best], pivots[best], cfg,
                           q_best)
    return RatioResult(scores, n_used, errors, best, details, cfg)


# --------------------------------------------------------------------------- internals


def check_geometry(cfg: RatioSettings, geometry: FalloffGeometry | None, k_cand: int) -> None:
    if geometry is not None and geometry.points.shape[0] != k_cand:
        raise ValueError(f"geometry has {geometry.points.shape[0]} points for {k_cand} candidates")
    if cfg.falloff == "exact" and (geometry is None or geometry.medium is None or geometry.box is None):
        raise ValueError('falloff="exact" needs a FalloffGeometry with the medium and the box')


def uses_denominators(cfg: RatioSettings, geometry: FalloffGeometry | None) -> bool:
    """Whether eq. (10) needs per-sample ``q`` other than the pixel distance ``k``."""
    if cfg.falloff == "exact":
        return True
    return geometry is not None and not geometry.parallel_rays


def _denominators(
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    cand: FloatArray,
    dirs: FloatArray,
    steps: IntArray,
    cfg: RatioSettings,
    geometry: FalloffGeometry | None,
) -> FloatArray:
    """Per (candidate, direction, used sample) the ``q`` of eq. (10), shape (K, N, W).

    Shape ``(0, 0, 0)`` when ``q = k`` (the paper's pixel 1/k). Otherwise ``q[c, d, t]``
    belongs to the ``t``-th used sample of the row (:func:`ray_valid`, the samples the
    kernel will take, in order; NaN past them).
    """
    if not uses_denominators(cfg, geometry):
        return np.zeros((0, 0, 0))
    assert geometry is not None
    max_samples = 0 if cfg.max_samples is None else int(cfg.max_samples)
    k, n = _used_distances(codes, radii, cand, dirs, steps, float(cfg.spacing_px), max_samples)
    q = np.full(k.shape, np.nan)
    width = k.shape[2]
    live = np.arange(width)[None, None, :] < n[:, :, None]  # skipped rows too: their RayDetail shows q
    c_idx, d_idx, t_idx = np.nonzero(live)
    if c_idx.size == 0:
        return q
    kk = k[c_idx, d_idx, t_idx]
    uv = cand[c_idx] + kk[:, None] * dirs[d_idx]  # the kernel's positions: o + k d
    pts = geometry.points[c_idx]
    if cfg.falloff == "exact":
        q[c_idx, d_idx, t_idx] = exact_denominators(geometry.camera, pts, uv, geometry.medium, geometry.box,
                                                    FALLOFF_NODES)
    else:
        q[c_idx, d_idx, t_idx] = ray_distances(geometry.camera, pts, uv)
    return q


def validate_inputs(
    image: ArrayLike, excluded: ArrayLike, candidates: ArrayLike
) -> tuple[FloatArray, BoolArray, FloatArray]:
    img = as_radiance(image)  # float32 (an HDR's, not copied) or float64
    if img.ndim != 2 or min(img.shape) < 2:
        raise ValueError(f"image must be 2D (H, W) with H, W >= 2, got shape {img.shape}")
    if not np.isfinite(img).all():
        raise ValueError("image holds NaN or infinity")
    excl = np.asarray(excluded)
    if excl.shape != img.shape:
        raise ValueError(f"excluded shape {excl.shape} differs from image {img.shape}")
    cand = np.asarray(candidates, dtype=np.float64)
    if cand.size == 0:
        cand = cand.reshape(0, 2)
    if cand.ndim != 2 or cand.shape[1] != 2:
        raise ValueError(f"candidates must have shape (K, 2), got {cand.shape}")
    if not np.isfinite(cand).all():
        raise ValueError("candidates hold NaN or infinity")
    return img, excl.astype(bool), cand


#: Side (px) of the blocks of :func:`exclusion_maps`' run radii.
BLOCK = 16
#: Margin (px) taken off a run radius: the ``2 sqrt(2)`` of the argument in
#: :func:`exclusion_maps`, plus rounding.
_RUN_MARGIN = 3.0


def exclusion_maps(excl: BoolArray) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """The corner codes of ``excl`` and the run radii that let a ray skip its tests.

    ``codes[y, x]``: which of the cell's corners ``(y|y+1, x|x+1)`` are excluded (bit 0:
    ``(y, x)``, bit 1: ``(y, x+1)``, bit 2: ``(y+1, x)``, bit 3: ``(y+1, x+1)``; the last
    row and column, with no cell, are 0).

    ``radii[I, J, 0]`` (``radii[I, J, 1]``) is, for the pixels of block ``(I - 1, J - 1)``
    of ``BLOCK x BLOCK`` pixels (a frame of blocks outside the image), how far (px) a
    ray may go from a sample whose floor pixel lies in that block with all its samples
    certainly valid (certainly invalid). Why it is certain: let ``b`` be the chessboard
    distance (in blocks) from the block to the nearest block that holds an excluded pixel
    or a pixel outside the image (for ``[..., 1]``: a pixel inside the image that is not
    excluded). Every such pixel is then at least ``(b - 1) BLOCK + 1`` px from the floor
    pixel ``c`` of the sample ``p`` (Chebyshev, hence also Euclidean). A later sample
    ``p'`` on the ray with ``|p' - p| = t`` has its bilinear support within ``sqrt(2)`` of
    ``p'``, and ``|p - c| < sqrt(2)``: all its support lies within ``t + 2 sqrt(2)`` of
    ``c``. So with ``t <= (b - 1) BLOCK + 1 - _RUN_MARGIN`` (the radius stored) no support
    pixel is excluded or outside (the sample is valid), or (``[..., 1]``) every support
    pixel inside the image is excluded (the sample is invalid). A radius below the
    spacing allows no skip. The skips change no sample's validity: only the work.
    """
    e = np.ascontiguousarray(excl, dtype=np.bool_)
    h, w = e.shape
    hb, wb = -(-h // BLOCK), -(-w // BLOCK)
    codes = np.empty((h, w), np.uint8)
    has = np.zeros((hb + 2, wb + 2, 2), np.bool_)
    _exclusion_kernel(e, codes, has)
    return codes, _run_radii(has)


@nb.njit(parallel=True, cache=True)
def _exclusion_kernel(e: BoolArray, codes: NDArray[np.uint8], has: BoolArray) -> None:
    """Fill ``codes`` (:func:`exclusion_maps`) and ``has[I, J, 0 | 1]``: block ``(I - 1, J - 1)``
    holds an excluded or outside pixel | an inside pixel that is not excluded."""
    h, w = e.shape
    hb = has.shape[0] - 2
    wb = has.shape[1] - 2
    for bi in nb.prange(hb):
        for y in range(bi * BLOCK, min(h, (bi + 1) * BLOCK)):
            for x in range(w):
                if y < h - 1 and x < w - 1:
                    codes[y, x] = (e[y, x] | (e[y, x + 1] << 1) | (e[y + 1, x] << 2)
                                   | (e[y + 1, x + 1] << 3))
                else:
                    codes[y, x] = 0
                J = x // BLOCK + 1
                if e[y, x]:
                    has[bi + 1, J, 0] = True
                else:
                    has[bi + 1, J, 1] = True
    for I in range(hb + 2):  # the frame, and edge blocks that reach past the image
        for J in range(wb + 2):
            if I == 0 or J == 0 or I == hb + 1 or J == wb + 1 \
                    or (I == hb and h % BLOCK) or (J == wb and w % BLOCK):
                has[I, J, 0] = True


@nb.njit(cache=True)
def _chessboard(src: BoolArray) -> NDArray[np.int64]:
    """Exact chessboard distance of every cell to the nearest ``src`` cell (two-pass
    chamfer with a 3 x 3 mask; a large number when there is none)."""
    n, m = src.shape
    big = n + m + 2
    d = np.empty((n, m), np.int64)
    for i in range(n):
        for j in range(m):
            d[i, j] = 0 if src[i, j] else big
    for i in range(n):
        for j in range(m):
            v = d[i, j]
            if j > 0:
                v = min(v, d[i, j - 1] + 1)
            if i > 0:
                v = min(v, d[i - 1, j] + 1)
                if j > 0:
                    v = min(v, d[i - 1, j - 1] + 1)
                if j < m - 1:
                    v = min(v, d[i - 1, j + 1] + 1)
            d[i, j] = v
    for i in range(n - 1, -1, -1):
        for j in range(m - 1, -1, -1):
            v = d[i, j]
            if j < m - 1:
                v = min(v, d[i, j + 1] + 1)
            if i < n - 1:
                v = min(v, d[i + 1, j] + 1)
                if j > 0:
                    v = min(v, d[i + 1, j - 1] + 1)
                if j < m - 1:
                    v = min(v, d[i + 1, j + 1] + 1)
            d[i, j] = v
    return d


def _run_radii(has: BoolArray) -> NDArray[np.float32]:
    radii = np.empty(has.shape, np.float32)
    for c in range(2):
        b = _chessboard(np.ascontiguousarray(has[..., c]))
        radii[..., c] = (b - 1) * BLOCK + 1 - _RUN_MARGIN
    return radii


def bilinear(
    img: FloatArray, codes: NDArray[np.uint8] | None, u: FloatArray, v: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Bilinear values at 1D ``(u, v)`` and whether each is valid (inside, no excluded support).

    A corner pixel is part of the support when its weight is non-zero, so a sample exactly
    on a pixel centre next to the mask is still valid. ``codes`` are the corner codes of
    the excluded mask (:func:`exclusion_maps`; None: nothing excluded). Outside values
    are NaN.
    """
    h, w = img.shape
    inside = (u >= 0.0) & (u <= w - 1) & (v >= 0.0) & (v <= h - 1)
    uc = np.where(inside, u, 0.0)
    vc = np.where(inside, v, 0.0)
    x0 = np.minimum(uc.astype(np.int64), w - 2)  # uc >= 0: truncation is floor
    y0 = np.minimum(vc.astype(np.int64), h - 2)
    fx = uc - x0
    fy = vc - y0
    i00 = y0 * w + x0
    flat = img.ravel()
    top = flat.take(i00)
    top += fx * (flat.take(i00 + 1) - top)
    bot = flat.take(i00 + w)
    bot += fx * (flat.take(i00 + w + 1) - bot)
    vals = top + fy * (bot - top)
    ok = inside
    if codes is not None:
        code = codes.ravel().take(i00)
        hit = np.flatnonzero(code)
        if hit.size:
            c, gx, gy = code[hit], fx[hit], fy[hit]
            bad = (
                (((c & 1) != 0) & (gx < 1.0) & (gy < 1.0))
                | (((c & 2) != 0) & (gx > 0.0) & (gy < 1.0))
                | (((c & 4) != 0) & (gx < 1.0) & (gy > 0.0))
                | (((c & 8) != 0) & (gx > 0.0) & (gy > 0.0))
            )
            ok = inside.copy()
            ok[hit[bad]] = False
    return np.where(inside, vals, np.nan), ok


def _ray_extent(origins: FloatArray, dirs: FloatArray, w: int, h: int) -> FloatArray:
    """Per row, the largest ``t >= 0`` with ``origin + t dir`` in the pixel-centre hull.

    ``-inf`` for rays that are never inside for ``t >= 0``.
    """
    t_lo = np.zeros(origins.shape[0])
    t_hi = np.full(origins.shape[0], np.inf)
    for axis, size in ((0, w), (1, h)):
        o, d = origins[:, axis], dirs[:, axis]
        lo, hi = -o, (size - 1) - o
        par = np.abs(d) < 1e-15
        safe = np.where(par, 1.0, d)
        a, b = lo / safe, hi / safe
        t_lo = np.where(
            par, np.where((lo > 0) | (hi < 0), np.inf, t_lo), np.maximum(t_lo, np.minimum(a, b))
        )
        t_hi = np.where(par, t_hi, np.minimum(t_hi, np.maximum(a, b)))
    return np.where(t_hi >= t_lo, t_hi, -np.inf)



def ray_steps(shape: tuple[int, ...], cand: FloatArray, dirs: FloatArray, cfg: RatioSettings) -> IntArray:
    """Number of sample positions ``s = 1 .. steps`` of every ray, shape (K, N).

    The ray stops at ``ray_length_px`` or where it leaves the pixel-centre hull
    (:func:`_ray_extent`); ``0`` for rays that never enter it.
    """
    h, w = shape
    k_cand, n_dir = cand.shape[0], dirs.shape[0]
    origins = np.repeat(cand, n_dir, axis=0)
    row_dirs = np.tile(dirs, (k_cand, 1))
    reach = _ray_extent(origins, row_dirs, w, h)
    if cfg.ray_length_px is not None:
        reach = np.minimum(reach, cfg.ray_length_px)
    steps = np.floor(np.maximum(reach, 0.0) / cfg.spacing_px + 1e-9).astype(np.int64)
    return steps.reshape(k_cand, n_dir)


@nb.njit(cache=True, error_model="numpy")
def ray_samples(
    img: FloatArray,
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    ou: float,
    ov: float,
    du: float,
    dv: float,
    steps: int,
    spacing: float,
    max_samples: int,
    k: FloatArray,
    vals: FloatArray,
) -> int:
    """Fill ``k[:n]``, ``vals[:n]`` with the used samples of one ray and return ``n``.

    Samples ``s = 1 .. steps`` at distance ``k = s * spacing`` from ``(ou, ov)`` along
    ``(du, dv)``; a sample is valid when inside the pixel-centre hull and none of the pixels
    with a non-zero bilinear weight is excluded (``codes``: :func:`exclusion_maps`). With
    ``max_samples > 0`` and more valid samples than that, the ranks
    ``floor(q (n-1)/(M-1) + 0.5)`` are kept (in place: the rank of ``q`` is ``>= q``); only
    those are interpolated. ``k`` must hold ``steps`` elements, ``vals`` ``min(steps, M)``.
    """
    h, w = img.shape
    n = ray_valid(codes, radii, h, w, ou, ov, du, dv, steps, spacing, max_samples, k)
    for q in range(n):  # pass 2: the intensities of the samples kept (same k, same u, v)
        u = ou + k[q] * du
        v = ov + k[q] * dv
        x0 = min(int(u), w - 2)
        y0 = min(int(v), h - 2)
        fx = u - x0
        fy = v - y0
        # each value read as float64 (a float32 image gives its float64 copy's results)
        top = np.float64(img[y0, x0])
        top += fx * (np.float64(img[y0, x0 + 1]) - top)
        bot = np.float64(img[y0 + 1, x0])
        bot += fx * (np.float64(img[y0 + 1, x0 + 1]) - bot)
        vals[q] = top + fy * (bot - top)
    return n


@nb.njit(cache=True, error_model="numpy")
def ray_valid(
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    h: int,
    w: int,
    ou: float,
    ov: float,
    du: float,
    dv: float,
    steps: int,
    spacing: float,
    max_samples: int,
    k: FloatArray,
) -> int:
    """Pass 1 of :func:`ray_samples`: the distances ``k[:n]`` of the used samples, and ``n``.

    Far from the mask's edges the per-sample test is skipped: from a sample whose block
    (:func:`exclusion_maps`) allows it, the samples up to the block's run radius are
    taken as valid (or passed over as invalid) without looking at them; elsewhere each
    sample is tested. Either way the valid samples are the same.
    """
    n = 0
    s = 1
    while s <= steps:  # which samples are valid
        r = float(s) * spacing
        u = ou + r * du
        v = ov + r * dv
        if not (u >= 0.0 and u <= w - 1 and v >= 0.0 and v <= h - 1):
            s += 1
            continue
        x0 = min(int(u), w - 2)  # u >= 0: truncation is floor
        y0 = min(int(v), h - 2)
        bi = y0 // BLOCK + 1
        bj = x0 // BLOCK + 1
        run = radii[bi, bj, 0]
        if run >= spacing:  # s and the next int(run / spacing) samples are valid
            last = min(steps, s + int(run / spacing))
            for t in range(s, last + 1):
                k[n] = float(t) * spacing
                n += 1
            s = last + 1
            continue
        run = radii[bi, bj, 1]
        if run >= spacing:  # ... are invalid
            s += int(run / spacing) + 1
            continue
        c = codes[y0, x0]
        s += 1
        if c != 0:
            fx = u - x0
            fy = v - y0
            if (c & 1) != 0 and fx < 1.0 and fy < 1.0:
                continue
            if (c & 2) != 0 and fx > 0.0 and fy < 1.0:
                continue
            if (c & 4) != 0 and fx < 1.0 and fy > 0.0:
                continue
            if (c & 8) != 0 and fx > 0.0 and fy > 0.0:
                continue
        k[n] = r
        n += 1
    if max_samples > 0 and n > max_samples:
        step = float(n - 1) / (max_samples - 1)
        for q in range(max_samples):
            k[q] = k[int(np.floor(q * step + 0.5))]
        n = max_samples
    return n


@nb.njit(cache=True, error_model="numpy")
def _used_distances(
    codes: NDArray[np.uint8], radii: NDArray[np.float32], cand: FloatArray, dirs: FloatArray, steps: IntArray,
    spacing: float, max_samples: int
) -> tuple[FloatArray, IntArray]:
    """The distances ``k`` (K, N, W) of every row's used samples (:func:`ray_valid`) and their number (K, N)."""
    h, w = codes.shape
    k_cand = cand.shape[0]
    n_dir = dirs.shape[0]
    width = 1
    for c in range(k_cand):
        for d in range(n_dir):
            width = max(width, steps[c, d])
    kk = np.zeros((k_cand, n_dir, width))
    n = np.zeros((k_cand, n_dir), np.int64)
    for c in range(k_cand):
        for d in range(n_dir):
            n[c, d] = ray_valid(codes, radii, h, w, cand[c, 0], cand[c, 1], dirs[d, 0], dirs[d, 1], steps[c, d],
                                 spacing, max_samples, kk[c, d])
    keep = 1
    for c in range(k_cand):
        for d in range(n_dir):
            keep = max(keep, n[c, d])
    return kk[:, :, :keep].copy(), n


@nb.njit(cache=True, error_model="numpy")
def _compact(q: FloatArray, k: FloatArray, vals: FloatArray, n: int) -> int:
    """Replace ``k[:n]`` by the denominators ``q[:n]``, dropping samples whose ``q`` is not finite and > 0.

    Keeps the order; returns the new ``n``. (A sample whose view ray misses the medium has
    a predicted intensity 0, ``q = inf``: it predicts nothing and cannot be a pivot.)
    """
    m = 0
    for t in range(n):
        qt = q[t]
        if qt > 0.0 and qt < np.inf:
            k[m] = qt
            vals[m] = vals[t]
            m += 1
    return m


@nb.njit(cache=True, error_model="numpy")
def _select(a: FloatArray, n: int, kth: int) -> float:
    """Partially order ``a[:n]`` in place so that ``a[kth]`` is its ``kth`` smallest; return it.

    Quickselect (Hoare partition, median-of-three pivot), ``O(n)`` expected: afterwards
    ``a[:kth] <= a[kth] <= a[kth+1:n]``.
    """
    lo = 0
    hi = n - 1
    while hi > lo:
        mid = (lo + hi) // 2
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[hi] < a[mid]:
            a[hi], a[mid] = a[mid], a[hi]
        pivot = a[mid]
        i = lo
        j = hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:  # a[j+1 .. i-1] all equal the pivot
            break
    return a[kth]


@nb.njit(cache=True, error_model="numpy")
def _pivot_terms(k: FloatArray, vals: FloatArray, n: int, i: int, thr: float, buf: FloatArray) -> int:
    """``buf[:n-1]`` = the terms ``|I_j - I_i k_i / k_j|``, ``j != i``, of eq. (11); how many are ``<= thr``.

    All ``n`` terms are computed (a loop LLVM vectorises), then the ``j == i`` one is
    overwritten by the last; the median does not depend on the order.
    """
    c = vals[i] * k[i]  # I'(p_j) = c / k_j (eq. 10)
    n_le = 0
    for j in range(n):
        e = abs(vals[j] - c / k[j])
        buf[j] = e
        n_le += e <= thr
    n_le -= buf[i] <= thr
    buf[i] = buf[n - 1]
    return n_le


@nb.njit(cache=True, error_model="numpy")
def _count_le_bound(k: FloatArray, vals: FloatArray, inv_k: FloatArray, n: int, i: int, thr: float) -> int:
    """An upper bound of the number of terms ``|I_j - I_i k_i / k_j| <= thr``, ``j != i``, without division.

    Each term is approximated with ``inv_k = 1 / k`` (products instead of quotients, ~3x
    faster) and counted when it is ``<= thr + 1e-14 (|I_j| + |x_j|) + 1e-300``: the margin
    exceeds the rounding difference to the exact term (a few ulps of ``|I_j|`` and of
    ``x_j = I_i k_i / k_j``), so no exact term ``<= thr`` is missed (an infinite or NaN
    approximation compares as ``inf <= inf``: counted).
    """
    c = vals[i] * k[i]
    m = 0
    for j in range(n):
        x = c * inv_k[j]
        m += abs(vals[j] - x) <= thr + (1e-14 * (abs(vals[j]) + abs(x)) + 1e-300)
    x = c * inv_k[i]
    m -= abs(vals[i] - x) <= thr + (1e-14 * (abs(vals[i]) + abs(x)) + 1e-300)
    return m


_TOP_R = 12  # up to this many terms beyond the lower middle one: a top-r insertion, else quickselect


@nb.njit(cache=True, error_model="numpy")
def median_below(buf: FloatArray, cnt: int, thr: float, n_le: int, low: FloatArray) -> float:
    """Exact median of ``buf[:cnt]`` (``np.median``'s value) when more than ``(cnt - 1) // 2`` are ``<= thr``.

    ``n_le`` is the number of terms ``<= thr``; the lower middle order statistic (rank
    ``lo = (cnt - 1) // 2``) is among them, the ``r``-th largest with ``r = n_le - lo``. The
    upper one (``cnt`` even) is the next one up: the ``(r - 1)``-th largest term ``<= thr``,
    or the smallest term ``> thr`` when ``r = 1``. With ``r <= _TOP_R`` (the usual case
    after pruning) the ``r`` largest terms ``<= thr`` are kept sorted in ``low[:r]`` by
    insertion; otherwise the terms ``<= thr`` are copied to ``low`` (branch-free) and
    :func:`_select` finds rank ``lo`` among them. ``thr = inf``: a plain median.
    """
    lo = (cnt - 1) // 2
    hi = cnt // 2
    r = n_le - lo
    above = np.inf
    if r <= _TOP_R:
        fill = 0  # low[:fill] ascending: the largest terms <= thr seen so far
        for j in range(cnt):
            e = buf[j]
            if e > thr:
                if e < above:
                    above = e
                continue
            if fill < r:
                p = fill
                fill += 1
            elif e > low[0]:
                p = 0
                while p + 1 < r and low[p + 1] < e:  # drop low[0], shift the smaller ones down
                    low[p] = low[p + 1]
                    p += 1
                low[p] = e
                continue
            else:
                continue
            while p > 0 and low[p - 1] > e:  # insert while filling
                low[p] = low[p - 1]
                p -= 1
            low[p] = e
        a = low[0]
        if hi == lo:
            return a
        b = low[1] if r >= 2 else above
        return 0.5 * (a + b)
    m = 0
    for j in range(cnt):
        e = buf[j]
        low[m] = e
        m += e <= thr
        if e > thr and e < above:
            above = e
    a = _select(low, n_le, lo)
    if hi == lo:
        return a
    if n_le > hi:
        b = low[hi]
        for j in range(hi + 1, n_le):
            if low[j] < b:
                b = low[j]
    else:
        b = above
    return 0.5 * (a + b)


@nb.njit(cache=True, error_model="numpy")
def best_pivot(
    k: FloatArray, vals: FloatArray, n: int, buf: FloatArray, low: FloatArray, inv_k: FloatArray
) -> tuple[float, int]:
    """``min_i median_{j != i} |I_j - I_i k_i / k_j|`` over the ``n >= 2`` samples, and its ``i``.

    The median of the ``n - 1`` terms is exact (the mean of the two middle order
    statistics when ``n - 1`` is even, as ``np.median``); on ties the first pivot wins.
    ``buf``, ``low`` and ``inv_k`` (scratch) hold at least ``n`` elements.

    Pruning, which changes no result: the pivot at 2/3 of the ray (where the best one
    usually is) is evaluated first, giving a bound ``B`` (a median of this ray, so
    ``>= min``). Scanning the pivots in order with ``thr = min(best so far, B)``, a pivot
    with at most ``(n - 2) // 2`` terms ``<= thr`` has its lower middle term, hence its
    median, ``> thr`` (``a, b > thr`` implies ``fl(a + b) / 2 > thr``): it is neither a new
    best nor the first minimiser, and skips the selection. The first minimiser is never
    skipped (its median is ``<= thr``) and no earlier pivot reaches its value. The count
    is first bounded without division (:func:`_count_le_bound`); only the pivots that
    bound does not rule out get their exact terms.
    """
    for j in range(n):
        inv_k[j] = 1.0 / k[j]
    cnt = n - 1
    lo = (cnt - 1) // 2
    _pivot_terms(k, vals, n, (2 * (n - 1)) // 3, np.inf, buf)
    bound = median_below(buf, cnt, np.inf, cnt, low)
    best = np.inf
    pivot = -1
    for i in range(n):
        thr = min(best, bound)
        if _count_le_bound(k, vals, inv_k, n, i, thr) <= lo:
            continue
        n_le = _pivot_terms(k, vals, n, i, thr, buf)
        if n_le <= lo:
            continue
        med = median_below(buf, cnt, thr, n_le, low)  # eq. (11)
        if med < best:
            best = med
            pivot = i
    return best, pivot


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _score_kernel(
    img: FloatArray,
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    cand: FloatArray,
    dirs: FloatArray,
    steps: IntArray,
    spacing: float,
    min_samples: int,
    max_samples: int,
    n_blocks: int,
    qs: FloatArray,
    errors: FloatArray,
    pivots: IntArray,
) -> None:
    """Eqs. (10)-(11) for every (candidate, direction) row, in parallel over the rows.

    Writes ``errors[c, d] = min_i Err_psi,i`` (NaN when the ray has fewer than
    ``min_samples`` used samples) and ``pivots[c, d]`` (``-1`` then). The rows are dealt
    round-robin to ``n_blocks`` blocks (a few per thread), each with its own buffers.
    ``qs`` (K, N, W) holds the prediction denominators of the used samples
    (:func:`_denominators`; samples with a non-finite one are dropped, :func:`_compact`),
    or has size 0: ``q = k``, the paper's pixel 1/k.
    """
    use_q = qs.shape[0] > 0
    k_cand = cand.shape[0]
    n_dir = dirs.shape[0]
    n_rows = k_cand * n_dir
    width = 1
    for c in range(k_cand):
        for d in range(n_dir):
            width = max(width, steps[c, d])
    n_blocks = max(1, min(n_rows, n_blocks))
    for blk in nb.prange(n_blocks):
        k = np.empty(width)
        vals = np.empty(width)
        buf = np.empty(width)
        low = np.empty(width)
        inv_k = np.empty(width)
        for row in range(blk, n_rows, n_blocks):
            c = row // n_dir
            d = row - c * n_dir
            n = ray_samples(img, codes, radii, cand[c, 0], cand[c, 1], dirs[d, 0], dirs[d, 1], steps[c, d], spacing,
                             max_samples, k, vals)
            if use_q and n >= min_samples:
                n = _compact(qs[c, d], k, vals, n)
            if n >= min_samples:
                err, piv = best_pivot(k, vals, n, buf, low, inv_k)
                errors[c, d] = err
                pivots[c, d] = piv
            else:
                errors[c, d] = np.nan
                pivots[c, d] = -1


@nb.njit(cache=True, error_model="numpy")
def _candidate_samples(
    img: FloatArray,
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    pc: FloatArray,
    dirs: FloatArray,
    steps: IntArray,
    spacing: float,
    max_samples: int,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """The used samples of one candidate's ``N`` rays: ``k``, ``I`` (N, max steps) and ``n`` (N,)."""
    n_dir = dirs.shape[0]
    width = 1
    for d in range(n_dir):
        width = max(width, steps[d])
    k = np.zeros((n_dir, width))
    vals = np.zeros((n_dir, width))
    n = np.zeros(n_dir, np.int64)
    for d in range(n_dir):
        n[d] = ray_samples(img, codes, radii, pc[0], pc[1], dirs[d, 0], dirs[d, 1], steps[d], spacing, max_samples,
                            k[d], vals[d])
    return k, vals, n


def _details(
    img: FloatArray,
    codes: NDArray[np.uint8],
    radii: NDArray[np.float32],
    pc: FloatArray,
    dirs: FloatArray,
    angles: FloatArray,
    steps: IntArray,
    errors: FloatArray,
    pivots: IntArray,
    cfg: RatioSettings,
    qs: FloatArray | None = None,
) -> tuple[RayDetail, ...]:
    """The rays of one candidate as used by the score (its ``errors`` and ``pivots`` rows).

    ``qs`` (N, W): the candidate's prediction denominators (None: ``q = k``); a ray's
    samples with a non-finite ``q`` are left out, as in the score.
    """
    max_samples = 0 if cfg.max_samples is None else int(cfg.max_samples)
    k, vals, n = _candidate_samples(img, codes, radii, pc, dirs, steps, float(cfg.spacing_px), max_samples)
    out = []
    for d in range(dirs.shape[0]):
        kd, vd = k[d, : n[d]].copy(), vals[d, : n[d]].copy()
        qd = None
        if qs is not None:
            qd = qs[d, : n[d]].copy()
            keep = (qd > 0.0) & (qd < np.inf)  # NaN (a row the score skipped) is dropped too
            kd, vd, qd = kd[keep], vd[keep], qd[keep]
        used = bool(np.isfinite(errors[d]))
        out.append(
            RayDetail(
                angle_rad=float(angles[d]),
                k=kd,
                intensity=vd,
                points=pc + kd[:, None] * dirs[d],
                pivot=int(pivots[d]) if used else -1,
                error=float(errors[d]),
                used=used,
                q=qd,
            )
        )
    return tuple(out)
