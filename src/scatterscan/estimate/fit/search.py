"""The search along the beam: a coarse scan, a fine walk and a parabola, with the point's
1-sigma width (``docs/estimator-fit.md``, "Search" and "Uncertainty")."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ...geometry.camera import Camera
from .consistency import region_check, region_labels
from .types import FitResult

__all__ = ["SIGMA_CALIBRATION", "SIGMA_FLOOR_PX", "fine_walk", "search", "sigma_floor_mm", "with_sigma_floor"]


#: Factor on the statistical width of the chi-square minimum that, with the floor
#: :data:`SIGMA_FLOOR_PX`, makes the 1-sigma interval hold the truth 68 % of the time;
#: both set on simulated scans (``benchmarks/bench_uncertainty.py``,
#: ``benchmarks/uncertainty.md``: 208 points of the `sweep`, `white-plate` (also
#: bracketed) and `glossy-plate` at two sizes, none of them the scans that check it)
#: and checked on the other built-in scenes by ``benchmarks/bench_accuracy.py``; never
#: on the Mitsuba sample. The statistical width alone is a little too narrow because
#: the fit's residual error is not only photon noise (quadrature and sampling of the
#: model, the beam's own error). With this factor and floor, the calibration sets'
#: intervals hold the truth in 69 % of the points (64-72 % per set).
SIGMA_CALIBRATION = 1.0

#: A floor on the 1-sigma width, in pixels of the beam's image at the point (the
#: cameras combined, :func:`sigma_floor_mm`), added in quadrature: errors of the model on
#: the scale of a pixel that no number of photons averages away. A bracketed HDR shot has
#: so many photons that its statistical width is 3-4 um, while its errors are 5-6 um
#: (without a floor its interval holds the truth in 25-42 % of the shots of three
#: 12-shot scans, measured with a factor of 1.5). Set with ``SIGMA_CALIBRATION``
#: (``benchmarks/bench_uncertainty.py``): 0.03 px is 7 um at 1024 x 768 (3 px/mm).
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


def fine_walk(at, lattice: NDArray, start: float, bounds: tuple[float, float] | None = None):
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
    the lattice (the coarse scan's minimum is more than the lattice's half-width from
    the fine one), the lattice goes on past that end in the same steps, up to
    ``bounds``, until the minimum has its 2 neighbours on either side (a camera's own
    minimum never extends it). Without it the point would stay at the lattice's end,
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


def search(prob, beam, t0, t1, settings, walk_past: bool = False) -> FitResult:
    """The coarse scan, the fine walk (past its window up to ``[t0, t1]`` when
    ``walk_past``: :func:`fine_walk`'s ``bounds``) and the parabola: the point on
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
    labels, n_regions = region_labels(prob.o, prob.d, prob.cam, beam.at(grid[ib]), beam.direction)
    by_region: dict[float, NDArray] = {}

    def at(t):
        loss, m, r2 = prob.evaluate(t, ms[ib])
        by_region[t] = np.bincount(labels, weights=r2, minlength=n_regions)
        return loss, m, np.array([r2[prob.cam == c].sum() for c in cams])

    fine, fchi, fms, fper = fine_walk(at, lattice, grid[ib], (t0, t1) if walk_past else None)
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
    floors = {v.name: sigma_floor_mm([v], beam.at(t_best), beam.direction) for v in prob.cameras}
    # each region's noise scale from its own residuals at the lattice's best point: the
    # noise model may be off by different factors near the spot and far from it
    n_r = np.bincount(labels, minlength=n_regions)
    scale_r = by_region[float(fine[jb])] / np.maximum(n_r, 1)
    pixel_mm = sigma_floor_mm(prob.cameras, beam.at(t_best), beam.direction) / SIGMA_FLOOR_PX
    regions = region_check(fine, np.array([by_region[float(t)] for t in fine]), scale_r,
                           prob.names, settings.fine_halfwidth_mm, floors, pixel_mm)
    return FitResult(t_best, beam.at(t_best), m_best, normal, chi_best, dof, all_t[order],
                     all_chi[order], per_cam, prob.n_pixels, prob.gains, t_sigma=t_sigma, regions=regions)
