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

Everything is vectorised over (candidate, direction) rows, pivots and samples; rows are
processed in chunks that bound the temporary arrays to a few MB. The median is exact (a
sort of each pivot's errors), equal to ``np.median`` of the ``n - 1`` terms.

See ``docs/estimator-paper.md`` for the derivation and the estimator's known failure modes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["RatioResult", "RatioSettings", "RayDetail", "paper_scores", "sample_bilinear"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# Element budgets of one chunk's largest temporary arrays (float64 / int64 each).
_SAMPLE_BUDGET = 1 << 21  # rows x samples along the rays
_PIVOT_BUDGET = 1 << 18  # rows x pivots x samples in eq. (11)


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
    """

    n_directions: int = 16
    ray_length_px: float | None = None
    spacing_px: float = 1.0
    min_samples: int = 8
    max_samples: int | None = 128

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
    """

    angle_rad: float
    k: FloatArray
    intensity: FloatArray
    points: FloatArray
    pivot: int
    error: float
    used: bool

    @property
    def constant(self) -> float:
        """``I(p_i) k_i`` of the best pivot: the fit is ``constant / k`` (NaN if skipped)."""
        if self.pivot < 0:
            return float("nan")
        return float(self.intensity[self.pivot] * self.k[self.pivot])

    def fitted(self, k: ArrayLike | None = None) -> FloatArray:
        """The fitted 1/k curve ``I(p_i) / (k / k_i)`` at ``k`` (default: the samples' ``k``)."""
        kk = self.k if k is None else np.asarray(k, dtype=np.float64)
        if self.pivot < 0:
            return np.full(np.shape(kk), np.nan)
        return self.intensity[self.pivot] / (kk / self.k[self.pivot])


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
    vals, _ = _bilinear(img, None, flat[:, 0], flat[:, 1])
    return vals.reshape(p.shape[:-1])


def paper_scores(
    image: ArrayLike,
    candidates: ArrayLike,
    excluded: ArrayLike,
    settings: RatioSettings | None = None,
) -> RatioResult:
    """Score reflecting-point candidates with the paper's eqs. (10)-(12).

    Parameters
    ----------
    image : array_like, shape (H, W)
        Linear radiance image (any scale), finite, ``H, W >= 2``.
    candidates : array_like, shape (K, 2)
        Candidate positions ``(u, v)`` (px), e.g. from
        :func:`scatterscan.estimate.candidates.candidate_pixels`.
    excluded : array_like of bool, shape (H, W)
        Pixels no sample may use: the object mask OR the trail mask.
    settings : RatioSettings, optional
        Number of rays, their length, sample spacing, ``min_samples``, ``max_samples``.
        Default ``RatioSettings()``.

    Returns
    -------
    RatioResult
        Scores (lower is better), rays used, per-ray errors, the winner and its rays.
        With ``K = 0``: empty arrays, ``best = -1``.

    Raises
    ------
    ValueError
        If the image is not 2D or not finite, the shapes disagree, or a candidate is not
        finite.
    """
    cfg = RatioSettings() if settings is None else settings
    img, excl, cand = _validate(image, excluded, candidates)
    n_dir = cfg.n_directions
    k_cand = cand.shape[0]
    if k_cand == 0:
        return RatioResult(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, n_dir)), -1, (), cfg)
    angles = cfg.angles_rad
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    origins = np.repeat(cand, n_dir, axis=0)
    row_dirs = np.tile(dirs, (k_cand, 1))
    codes = _corner_codes(excl)
    errors, _, _ = _score_rows(img, codes, origins, row_dirs, cfg)
    errors = errors.reshape(k_cand, n_dir)
    used = np.isfinite(errors)
    n_used = used.sum(axis=1).astype(np.int64)
    total = np.where(used, errors, 0.0).sum(axis=1)
    scores = np.where(n_used > 0, total, np.nan)
    best = int(np.nanargmin(scores)) if np.isfinite(scores).any() else -1
    details: tuple[RayDetail, ...] = ()
    if best >= 0:
        details = _details(img, codes, cand[best], dirs, angles, cfg)
    return RatioResult(scores, n_used, errors, best, details, cfg)


# --------------------------------------------------------------------------- internals


def _validate(
    image: ArrayLike, excluded: ArrayLike, candidates: ArrayLike
) -> tuple[FloatArray, BoolArray, FloatArray]:
    img = np.asarray(image, dtype=np.float64)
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


def _corner_codes(excl: BoolArray) -> NDArray[np.uint8]:
    """Per pixel ``(y, x)``: which of the cell's corners ``(y|y+1, x|x+1)`` are excluded.

    Bit 0: ``(y, x)``, bit 1: ``(y, x+1)``, bit 2: ``(y+1, x)``, bit 3: ``(y+1, x+1)``.
    The last row and column (no cell) are 0.
    """
    e = excl.astype(np.uint8)
    code = np.zeros(excl.shape, np.uint8)
    code[:-1, :-1] = e[:-1, :-1] | (e[:-1, 1:] << 1) | (e[1:, :-1] << 2) | (e[1:, 1:] << 3)
    return code


def _bilinear(
    img: FloatArray, codes: NDArray[np.uint8] | None, u: FloatArray, v: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Bilinear values at 1D ``(u, v)`` and whether each is valid (inside, no excluded support).

    A corner pixel is part of the support when its weight is non-zero, so a sample exactly
    on a pixel centre next to the mask is still valid. ``codes`` is :func:`_corner_codes` of
    the excluded mask (None: nothing excluded). Outside values are NaN.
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


def _ray_samples(
    img: FloatArray,
    codes: NDArray[np.uint8],
    origins: FloatArray,
    dirs: FloatArray,
    cfg: RatioSettings,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """The used samples of each ray, compacted to the left: ``k``, ``I`` (R, M) and ``n`` (R,).

    Samples are generated only up to each ray's exit from the image (a ragged, flattened
    set). Columns ``>= n`` of a row are padding (``k = 1``, ``I = 0``).
    """
    h, w = img.shape
    n_rows = origins.shape[0]
    reach = _ray_extent(origins, dirs, w, h)
    if cfg.ray_length_px is not None:
        reach = np.minimum(reach, cfg.ray_length_px)
    steps = np.floor(np.maximum(reach, 0.0) / cfg.spacing_px + 1e-9).astype(np.int64)
    first = np.cumsum(steps) - steps
    row = np.repeat(np.arange(n_rows), steps)
    radius = (np.arange(row.size) - first[row] + 1).astype(np.float64) * cfg.spacing_px
    u = origins[row, 0] + radius * dirs[row, 0]
    v = origins[row, 1] + radius * dirs[row, 1]
    vals, ok = _bilinear(img, codes, u, v)
    keep = np.flatnonzero(ok)
    row, radius, vals = row[keep], radius[keep], vals[keep]
    n = np.bincount(row, minlength=n_rows).astype(np.int64)
    width = int(n.max()) if n_rows else 0
    if width == 0:
        return np.ones((n_rows, 0)), np.zeros((n_rows, 0)), n
    start = np.cumsum(n) - n
    m = width if cfg.max_samples is None else min(width, cfg.max_samples)
    q = np.arange(m)
    if m < width:
        # Evenly spread ranks round(q (n-1) / (M-1)) where n > M; the first n elsewhere.
        step = (n - 1).astype(np.float64)[:, None] / (m - 1)
        sel = np.where((n > m)[:, None], np.floor(q * step + 0.5).astype(np.int64), q)
        n = np.minimum(n, m)
    else:
        sel = np.broadcast_to(q, (n_rows, m))
    good = q < n[:, None]
    idx = start[:, None] + np.where(good, sel, 0)
    idx = np.minimum(idx, radius.size - 1)
    k = np.where(good, radius[idx], 1.0)
    intensity = np.where(good, vals[idx], 0.0)
    return k, intensity, n


def _pivot_errors(k: FloatArray, vals: FloatArray, n: IntArray) -> tuple[FloatArray, IntArray]:
    """``min_i median_{j != i} |I_j - I_i k_i / k_j|`` per row, and the best pivot ``i``.

    ``k``, ``vals``: (R, M), valid in the first ``n`` columns (``n >= 2``). The (R, M, M)
    error array (pivot ``i`` on axis 1, sample ``j`` on axis 2) gets ``+inf`` at ``j == i``
    and ``j >= n`` and is sorted along ``j`` (NumPy's SIMD sort is faster than a
    multi-``kth`` partition here); the median of the ``n - 1`` valid terms is then read at
    positions ``(n-2)//2`` and ``(n-1)//2``, exactly as ``np.median`` would give it.
    """
    n_rows, m = k.shape
    err = np.divide((vals * k)[:, :, None], k[:, None, :])  # I'(p_j) for pivot i (eq. 10)
    np.subtract(vals[:, None, :], err, out=err)
    np.abs(err, out=err)
    j = np.arange(m)
    if (n < m).any():
        np.copyto(err, np.inf, where=(j[None, :] >= n[:, None])[:, None, :])
    err[:, j, j] = np.inf
    err.sort(axis=-1)
    cnt = n - 1  # valid terms per pivot
    a = np.broadcast_to(((cnt - 1) // 2)[:, None, None], (n_rows, m, 1))
    b = np.broadcast_to((cnt // 2)[:, None, None], (n_rows, m, 1))
    med = 0.5 * (
        np.take_along_axis(err, a, axis=-1)[..., 0] + np.take_along_axis(err, b, axis=-1)[..., 0]
    )  # eq. (11)
    med = np.where(j[None, :] < n[:, None], med, np.inf)
    pivot = np.argmin(med, axis=1)
    return med[np.arange(n_rows), pivot], pivot.astype(np.int64)


def _score_rows(
    img: FloatArray,
    codes: NDArray[np.uint8],
    origins: FloatArray,
    dirs: FloatArray,
    cfg: RatioSettings,
    keep_samples: bool = False,
) -> tuple[FloatArray, IntArray, list[tuple[int, FloatArray, FloatArray, IntArray]]]:
    """Per (candidate, direction) row: ``min_i Err`` (NaN if skipped), the pivot, the samples.

    Rays are sampled in chunks of rows; within a chunk the usable rows are taken in
    decreasing ``n`` so that each slice of eq. (11) pads little (``M`` = its largest ``n``)
    and holds at most ``_PIVOT_BUDGET`` error terms. ``keep_samples``: also return each
    chunk's ``(first row, k, I, n)``.
    """
    n_rows = origins.shape[0]
    h, w = img.shape
    diag = float(np.hypot(h - 1, w - 1))
    length = diag if cfg.ray_length_px is None else min(diag, cfg.ray_length_px)
    per_row = max(1, int(length / cfg.spacing_px))
    chunk = max(1, _SAMPLE_BUDGET // per_row)
    errors = np.full(n_rows, np.nan)
    pivots = np.full(n_rows, -1, np.int64)
    samples: list[tuple[int, FloatArray, FloatArray, IntArray]] = []
    for lo in range(0, n_rows, chunk):
        hi = min(lo + chunk, n_rows)
        k, vals, n = _ray_samples(img, codes, origins[lo:hi], dirs[lo:hi], cfg)
        if keep_samples:
            samples.append((lo, k, vals, n))
        usable = np.flatnonzero(n >= cfg.min_samples)
        order = usable[np.argsort(-n[usable], kind="stable")]
        i = 0
        while i < order.size:
            m = int(n[order[i]])
            rows = order[i : i + max(1, _PIVOT_BUDGET // (m * m))]
            err, piv = _pivot_errors(k[rows, :m], vals[rows, :m], n[rows])
            errors[lo + rows] = err
            pivots[lo + rows] = piv
            i += rows.size
    return errors, pivots, samples


def _details(
    img: FloatArray,
    codes: NDArray[np.uint8],
    pc: FloatArray,
    dirs: FloatArray,
    angles: FloatArray,
    cfg: RatioSettings,
) -> tuple[RayDetail, ...]:
    """The rays of one candidate, as used by the score."""
    origins = np.repeat(pc[None], dirs.shape[0], axis=0)
    errors, pivots, samples = _score_rows(img, codes, origins, dirs, cfg, keep_samples=True)
    out = []
    for lo, k, vals, n in samples:
        for r in range(k.shape[0]):
            d = lo + r
            kd, vd = k[r, : n[r]].copy(), vals[r, : n[r]].copy()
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
                )
            )
    return tuple(out)
