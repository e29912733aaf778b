"""Plain NumPy reference of the paper's score, eqs. (10)-(12): the yardstick of the Numba kernel.

:func:`reference_scores` takes the inputs of :func:`scatterscan.estimate.paper.ratio.paper_scores`
and returns the same :class:`~scatterscan.estimate.paper.ratio.RatioResult`, computed the
straightforward way: a Python loop over candidates and directions, and per ray NumPy
arrays for the samples (bilinear interpolation, the exclusion test) and the full
``(n, n)`` matrix of eq. (11)'s errors whose off-diagonal rows go through ``np.median``.
It shares nothing with the kernel but the settings, the validation and the result types,
and uses the same formulas (``top = f00 + fx (f01 - f00)`` ...), so the per-ray errors
agree bit for bit. It is slow (~0.1-0.3 ms per ray); tests and ``benchmarks/bench_score.py``
use it.

With a fall-off other than the pixel ``1/k`` (:mod:`scatterscan.estimate.paper.falloff`) the
per-sample denominators ``q`` come from the same functions as the kernel's
(:func:`~scatterscan.estimate.paper.falloff.exact_denominators`,
:func:`~scatterscan.estimate.paper.falloff.ray_distances`), one ray at a time; everything after
them (dropping the samples with a non-finite ``q``, eq. 11's matrix, the medians) is this
module's own.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from scatterscan.estimate.paper.falloff import FALLOFF_NODES, FalloffGeometry, exact_denominators, ray_distances
from scatterscan.estimate.paper.ratio import (
    RatioResult,
    RatioSettings,
    RayDetail,
    check_geometry,
    uses_denominators,
    validate_inputs,
)

__all__ = ["reference_best_pivot", "reference_denominators", "reference_ray", "reference_scores"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def reference_ray(
    img: FloatArray, excluded: BoolArray, pc: FloatArray, direction: FloatArray, cfg: RatioSettings
) -> tuple[FloatArray, FloatArray]:
    """The used samples of one ray: distances ``k`` and intensities ``I``, shape (n,) each.

    Positions ``pc + s spacing direction`` for ``s = 1, 2, ...`` up to ``ray_length_px``
    (and far enough to leave the image); kept when inside the pixel-centre hull and no pixel
    with a non-zero bilinear weight is excluded; then thinned to ``max_samples`` by rank.
    """
    h, w = img.shape
    # far enough to leave the image from wherever pc is
    s_max = int((abs(pc[0]) + abs(pc[1]) + w + h) / cfg.spacing_px) + 2
    if cfg.ray_length_px is not None:
        s_max = min(s_max, int(math.floor(cfg.ray_length_px / cfg.spacing_px + 1e-9)))
    k = np.arange(1, s_max + 1).astype(np.float64) * cfg.spacing_px
    u = pc[0] + k * direction[0]
    v = pc[1] + k * direction[1]
    inside = (u >= 0.0) & (u <= w - 1) & (v >= 0.0) & (v <= h - 1)
    k, u, v = k[inside], u[inside], v[inside]
    x0 = np.minimum(np.floor(u).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(v).astype(np.int64), h - 2)
    fx, fy = u - x0, v - y0
    touches = np.zeros(k.shape, bool)
    for dy, dx, weight in (
        (0, 0, (1 - fx) * (1 - fy)),
        (0, 1, fx * (1 - fy)),
        (1, 0, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        touches |= excluded[y0 + dy, x0 + dx] & (weight > 0)
    top = img[y0, x0] + fx * (img[y0, x0 + 1] - img[y0, x0])  # along u, then along v
    bot = img[y0 + 1, x0] + fx * (img[y0 + 1, x0 + 1] - img[y0 + 1, x0])
    vals = top + fy * (bot - top)
    k, vals = k[~touches], vals[~touches]
    n, m = k.size, cfg.max_samples
    if m is not None and n > m:
        keep = np.floor(np.arange(m) * ((n - 1) / (m - 1)) + 0.5).astype(np.int64)
        k, vals = k[keep], vals[keep]
    return k, vals


def reference_denominators(
    k: FloatArray, pc: FloatArray, direction: FloatArray, point: FloatArray, geometry: FalloffGeometry,
    cfg: RatioSettings,
) -> FloatArray:
    """The ``q`` of eq. (10) for one ray's samples at distances ``k`` (px) from ``pc``.

    ``falloff="exact"``: ``1 / L`` of the halo of an isotropic source at ``point``;
    ``"1/k"``: the distance (mm) from ``point`` to each sample's view ray.
    """
    uv = pc + k[:, None] * direction
    if cfg.falloff == "exact":
        return exact_denominators(geometry.camera, point, uv, geometry.medium, geometry.box, FALLOFF_NODES)
    return ray_distances(geometry.camera, point, uv)


def reference_best_pivot(k: FloatArray, vals: FloatArray) -> tuple[float, int]:
    """Eq. (11) minimised over the pivots: ``min_i median_{j != i} |I_j - I_i k_i / k_j|`` and ``i``.

    ``k`` may be any prediction denominators ``q`` (eq. 10: ``I'(p_j) = I(p_i) q_i / q_j``).
    """
    n = k.size
    predicted = (vals * k)[:, None] / k[None, :]  # row i: pivot i predicts every j (eq. 10)
    err = np.abs(vals[None, :] - predicted)
    others = err[~np.eye(n, dtype=bool)].reshape(n, n - 1)  # drop j == i
    med = np.median(others, axis=1)
    pivot = int(np.argmin(med))
    return float(med[pivot]), pivot


def reference_scores(
    image: ArrayLike,
    candidates: ArrayLike,
    excluded: ArrayLike,
    settings: RatioSettings | None = None,
    geometry: FalloffGeometry | None = None,
) -> RatioResult:
    """Eqs. (10)-(12) with loops over candidates and directions; same contract as ``paper_scores``.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Linear radiance image, finite, ``H, W >= 2``.
    candidates : array_like, shape (K, 2)
        Candidate positions ``(u, v)`` (px).
    excluded : array_like of bool, shape (H, W)
        Pixels no sample may use.
    settings : RatioSettings, optional
        Default ``RatioSettings()``.
    geometry : FalloffGeometry, optional
        As for ``paper_scores``.

    Returns
    -------
    RatioResult
        As :func:`scatterscan.estimate.paper.ratio.paper_scores`.
    """
    cfg = RatioSettings() if settings is None else settings
    img, excl, cand = validate_inputs(image, excluded, candidates)
    check_geometry(cfg, geometry, cand.shape[0])
    use_q = uses_denominators(cfg, geometry)

    def ray(c: int, d: int) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        k, vals = reference_ray(img, excl, cand[c], dirs[d], cfg)
        if not use_q:
            return k, vals, None
        assert geometry is not None
        q = reference_denominators(k, cand[c], dirs[d], geometry.points[c], geometry, cfg)
        keep = (q > 0.0) & (q < np.inf)
        return k[keep], vals[keep], q[keep]

    n_dir = cfg.n_directions
    angles = cfg.angles_rad
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    errors = np.full((cand.shape[0], n_dir), np.nan)
    pivots = np.full((cand.shape[0], n_dir), -1, np.int64)
    for c in range(cand.shape[0]):
        for d in range(n_dir):
            k, vals, q = ray(c, d)
            if k.size >= cfg.min_samples:
                errors[c, d], pivots[c, d] = reference_best_pivot(k if q is None else q, vals)
    used = np.isfinite(errors)
    n_used = used.sum(axis=1).astype(np.int64)
    scores = np.array([errors[c, used[c]].sum() if n_used[c] else np.nan for c in range(cand.shape[0])])
    best = int(np.nanargmin(scores)) if np.isfinite(scores).any() else -1
    details: list[RayDetail] = []
    if best >= 0:
        for d in range(n_dir):
            k, vals, q = ray(best, d)
            ok = bool(used[best, d])
            details.append(
                RayDetail(
                    angle_rad=float(angles[d]),
                    k=k,
                    intensity=vals,
                    points=cand[best] + k[:, None] * dirs[d],
                    pivot=int(pivots[best, d]) if ok else -1,
                    error=float(errors[best, d]),
                    used=ok,
                    q=q,
                )
            )
    return RatioResult(scores.reshape(-1), n_used, errors, best, tuple(details), cfg)
