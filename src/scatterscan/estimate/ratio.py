"""The paper's estimator of the 2D reflecting point: the 1/k intensity ratio (eqs. 8-12).

For a candidate ``pc`` (``--model paper``), rays leave ``pc`` in ``N`` directions
``psi_d = 2 pi d / N`` (``d = 0 .. N-1``, angle from the image's +u axis toward +v).
Each ray is sampled at distances ``k = s * spacing_px`` (``s = 1, 2, ...``) up to
``ray_length_px`` or the image border. A sample is *valid* when it lies inside the image
(the hull of the pixel centres, ``0 <= u <= W-1``, ``0 <= v <= H-1``) and none of the
pixels its bilinear interpolation gives a non-zero weight is excluded (object mask OR
trail mask), so no masked intensity (the lit spot is ~1e5 times brighter than the halo)
leaks into a sample. The valid samples of ray ``psi`` are the set ``L_psi(pc)``; each one
in turn is the pivot ``i`` and predicts the others (eq. 10, with ``k`` measured from
``pc`` so that the paper's ratio is ``k_j / k_i``)::

    I'(p_j) = I(p_i) / (k_j / k_i)                       (1/k law, eq. 9)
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
processed in chunks that bound the temporary arrays to a few tens of MB. The median is an
exact order statistic (``np.partition`` on padded rows), equal to ``np.median``.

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
_PIVOT_BUDGET = 1 << 22  # rows x pivots x samples in eq. (11)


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
        ``O(max_samples^2)`` per ray, and 128 samples bound the cost to ~0.2 s per 100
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
        return RatioResult(
            np.zeros(0), np.zeros(0, np.int64), np.zeros((0, n_dir)), -1, (), cfg
        )
    angles = cfg.angles_rad
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    origins = np.repeat(cand, n_dir, axis=0)
    row_dirs = np.tile(dirs, (k_cand, 1))
    errors, _, _ = _score_rows(img, excl, origins, row_dirs, cfg)
    errors = errors.reshape(k_cand, n_dir)
    used = np.isfinite(errors)
    n_used = used.sum(axis=1).astype(np.int64)
    total = np.where(used, errors, 0.0).sum(axis=1)
    scores = np.where(n_used > 0, total, np.nan)
    best = int(np.nanargmin(scores)) if np.isfinite(scores).any() else -1
    details: tuple[RayDetail, ...] = ()
    if best >= 0:
        details = _details(img, excl, cand[best], dirs, angles, cfg)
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


def _bilinear(
    img: FloatArray, excl: BoolArray | None, u: FloatArray, v: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Bilinear values at ``(u, v)`` and whether each is valid (inside, no excluded support).

    A corner pixel is part of the support when its weight is non-zero, so a sample exactly
    on a pixel centre next to the mask is still valid.
    """
    h, w = img.shape
    inside = (u >= 0.0) & (u <= w - 1) & (v >= 0.0) & (v <= h - 1)
    uc = np.where(inside, u, 0.0)
    vc = np.where(inside, v, 0.0)
    x0 = np.minimum(np.floor(uc).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(vc).astype(np.int64), h - 2)
    fx, fy = uc - x0, vc - y0
    i00 = y0 * w + x0
    flat = img.ravel()
    w00, w01 = (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy)
    w10, w11 = (1.0 - fx) * fy, fx * fy
    vals = (
        w00 * flat.take(i00)
        + w01 * flat.take(i00 + 1)
        + w10 * flat.take(i00 + w)
        + w11 * flat.take(i00 + w + 1)
    )
    ok = inside
    if excl is not None:
        ex = excl.ravel()
        bad = (
            (ex.take(i00) & (w00 > 0.0))
            | (ex.take(i00 + 1) & (w01 > 0.0))
            | (ex.take(i00 + w) & (w10 > 0.0))
            | (ex.take(i00 + w + 1) & (w11 > 0.0))
        )
        ok = inside & ~bad
    return np.where(inside, vals, np.nan), ok


def _ray_extent(origins: FloatArray, dirs: FloatArray, w: int, h: int) -> FloatArray:
    """Per row, the largest ``t >= 0`` with ``origin + t dir`` in the pixel-centre hull.

    ``-inf`` for rays that never are inside for any ``t >= 0``.
    """
    t_lo = np.zeros(origins.shape[0])
    t_hi = np.full(origins.shape[0], np.inf)
    for axis, size in ((0, w), (1, h)):
        o, d = origins[:, axis], dirs[:, axis]
        lo, hi = -o, (size - 1) - o
        par = np.abs(d) < 1e-15
        safe = np.where(par, 1.0, d)
        a, b = lo / safe, hi / safe
        t_lo = np.where(par, np.where((lo > 0) | (hi < 0), np.inf, t_lo),
                        np.maximum(t_lo, np.minimum(a, b)))
        t_hi = np.where(par, t_hi, np.minimum(t_hi, np.maximum(a, b)))
    return np.where(t_hi >= t_lo, t_hi, -np.inf)


def _ray_samples(
    img: FloatArray,
    excl: BoolArray,
    origins: FloatArray,
    dirs: FloatArray,
    cfg: RatioSettings,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """The used samples of each ray, compacted to the left: ``k``, ``I`` (R, M) and ``n`` (R,).

    Columns ``>= n`` of a row are padding (``k = 1``, ``I = 0``).
    """
    h, w = img.shape
    reach = _ray_extent(origins, dirs, w, h)
    if cfg.ray_length_px is not None:
        reach = np.minimum(reach, cfg.ray_length_px)
    n_steps = int(np.floor(max(float(reach.max()), 0.0) / cfg.spacing_px + 1e-9))
    n_rows = origins.shape[0]
    if n_steps == 0:
        return np.ones((n_rows, 0)), np.zeros((n_rows, 0)), np.zeros(n_rows, np.int64)
    radii = cfg.spacing_px * np.arange(1, n_steps + 1, dtype=np.float64)
    u = origins[:, 0:1] + radii * dirs[:, 0:1]
    v = origins[:, 1:2] + radii * dirs[:, 1:2]
    vals, ok = _bilinear(img, excl, u, v)
    if cfg.ray_length_px is not None:
        ok &= radii <= cfg.ray_length_px + 1e-9 * cfg.spacing_px
    n = ok.sum(axis=1)
    # Compact the valid samples to the left, in ray order.
    width = int(n.max()) if n_rows else 0
    col = np.zeros((n_rows, max(width, 1)), np.int64)
    rr, cc = np.nonzero(ok)
    rank = np.cumsum(ok, axis=1)[rr, cc] - 1
    col[rr, rank] = cc
    m = width if cfg.max_samples is None else min(width, cfg.max_samples)
    q = np.arange(m)
    if cfg.max_samples is not None and width > cfg.max_samples:
        # Evenly spread ranks: round(q (n-1) / (M-1)) where n > M, else the first n.
        step = (n - 1).astype(np.float64)[:, None] / (m - 1)
        thinned = np.floor(q * step + 0.5).astype(np.int64)
        sel = np.where((n > m)[:, None], thinned, q)
        n = np.minimum(n, m)
    else:
        sel = np.broadcast_to(q, (n_rows, m))
    good = q < n[:, None]
    sel = np.where(good, sel, 0)
    cols = np.take_along_axis(col, sel, axis=1)
    k = np.where(good, radii[cols], 1.0)
    vals_c = np.where(good, np.take_along_axis(vals, cols, axis=1), 0.0)
    return k, vals_c, n.astype(np.int64)


def _pivot_errors(k: FloatArray, vals: FloatArray, n: IntArray) -> tuple[FloatArray, IntArray]:
    """``min_i median_{j != i} |I_j - I_i / (k_j / k_i)|`` per row, and the best ``i``.

    Rows with ``n < 2`` give ``inf`` and ``-1``. The median is exact: each row of the
    ``(R, M, M)`` error array is padded so that its invalid entries (``j >= n``, ``j == i``)
    split evenly below (``-inf``) and above (``+inf``) the valid ones; ``np.partition`` at
    the three middle positions then yields the median of the valid entries.
    """
    n_rows, m = k.shape
    if m < 2:
        return np.full(n_rows, np.inf), np.full(n_rows, -1, np.int64)
    pred = vals[:, :, None] / (k[:, None, :] / k[:, :, None])  # pivot i on axis 1, j on axis 2
    err = np.abs(vals[:, None, :] - pred)
    cnt = n - 1  # valid terms per pivot
    n_pad = m - cnt  # invalid entries per pivot row (the diagonal and j >= n)
    n_low = n_pad // 2
    j = np.arange(m)
    # -inf at the diagonal (when n_low >= 1) and at j in [n, n + n_low - 1); +inf elsewhere.
    diag = j[:, None] == j[None, :]
    tail = j[None, None, :] >= n[:, None, None]
    low_tail = tail & (j[None, None, :] < (n + n_low - 1)[:, None, None])
    low = low_tail | (diag[None] & (n_low >= 1)[:, None, None])
    err = np.where(tail | diag[None], np.where(low, -np.inf, np.inf), err)
    mid = (m - 1) // 2
    kth = sorted({max(mid - 1, 0), mid, m // 2})
    part = np.partition(err, kth, axis=-1)
    # Median positions of the valid block [n_low, n_low + cnt) in each row.
    a = n_low + (cnt - 1) // 2
    b = n_low + cnt // 2
    ia = np.broadcast_to(a[:, None, None], (n_rows, m, 1))
    ib = np.broadcast_to(b[:, None, None], (n_rows, m, 1))
    med = 0.5 * (
        np.take_along_axis(part, np.clip(ia, 0, m - 1), axis=-1)[..., 0]
        + np.take_along_axis(part, np.clip(ib, 0, m - 1), axis=-1)[..., 0]
    )
    med = np.where((j[None, :] < n[:, None]) & (cnt[:, None] >= 1), med, np.inf)
    pivot = np.argmin(med, axis=1)
    best = med[np.arange(n_rows), pivot]
    return best, np.where(np.isfinite(best), pivot, -1).astype(np.int64)


def _score_rows(
    img: FloatArray,
    excl: BoolArray,
    origins: FloatArray,
    dirs: FloatArray,
    cfg: RatioSettings,
) -> tuple[FloatArray, IntArray, list[tuple[int, FloatArray, FloatArray, IntArray]]]:
    """Per (candidate, direction) row: ``min_i Err`` (NaN if skipped), the pivot, the samples."""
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
        k, vals, n = _ray_samples(img, excl, origins[lo:hi], dirs[lo:hi], cfg)
        samples.append((lo, k, vals, n))
        m = k.shape[1]
        sub = max(1, _PIVOT_BUDGET // max(m * m, 1))
        for s0 in range(0, hi - lo, sub):
            s1 = min(s0 + sub, hi - lo)
            use = n[s0:s1] >= cfg.min_samples
            if not use.any():
                continue
            rows = np.flatnonzero(use) + s0
            m_rows = int(n[rows].max())
            err, piv = _pivot_errors(k[rows, :m_rows], vals[rows, :m_rows], n[rows])
            errors[lo + rows] = err
            pivots[lo + rows] = piv
    return errors, pivots, samples


def _details(
    img: FloatArray,
    excl: BoolArray,
    pc: FloatArray,
    dirs: FloatArray,
    angles: FloatArray,
    cfg: RatioSettings,
) -> tuple[RayDetail, ...]:
    """The rays of one candidate, as used by the score."""
    origins = np.repeat(pc[None], dirs.shape[0], axis=0)
    errors, pivots, samples = _score_rows(img, excl, origins, dirs, cfg)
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

