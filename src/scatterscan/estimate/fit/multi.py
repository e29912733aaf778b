"""Several beams in one shot: a joint fit of their superposed halos (issue: several beams).

Single scattering is linear in the light sources, so a shot lit by ``B`` beams at once
shows the sum of ``B`` halos. The model of :mod:`scatterscan.estimate.fit` becomes

    y_i ~ sum_b G_i(t_b) . m_b + c_c

with one reflecting point ``P_b = beam_b(t_b)`` and one intensity vector ``m_b`` per
beam (``3 B + cameras`` linear unknowns for given ``t``'s). The pixels are the union of
each beam's pixels (within ``radius_mm`` of its hidden part, outside every object mask
and every trail's band). The ``t``'s are found by coordinate descent:

1. each beam alone (the others' halos left out of the model), over its whole range
   (or, given a ``start`` such as the quick joint fit that matched the trails, from it);
2. each beam in turn with the others' halos as fixed columns of the linear model (their
   ``G(t_k)`` at the current ``t_k``, clamped to their current ``m_k``), searched over its
   whole range again (alone, a beam's minimum can sit tens of mm off, pulled by the
   halo of its neighbour); once no ``t`` moved more than two coarse steps in a round,
   only within ``max(4 coarse steps, 3 x the last round's largest move)`` of it, and
   after such a round a joint Newton step of all the ``t``'s (:func:`newton_step`;
   coordinate descent alone converges linearly where the halos overlap);
3. step 2 repeated until no ``t`` moves more than ``tol_mm`` (at most ``rounds`` times).

The clamp ``m . omega > 0`` of a beam's halo is an active set found by re-solving from a
start (:meth:`~scatterscan.estimate.fit.problem.FitProblem.evaluate`). In steps 2-3 a further
start is the mean direction of the other beams' ``m``: beams on one surface share its
normal, and from ``-b`` and the previous candidate alone the superposed halos can settle
on a wrong active set whose loss is lower than the truth's with its own (4 beams on the
white plate: points 2-9 mm off, the joint loss at the true points 40 % below theirs
once their clamps start from the normal).

Each beam's :class:`~scatterscan.estimate.fit.types.FitResult` comes from its last
search; its 1-sigma from that search's chi-square curve (the other beams held fixed)
is widened by ``sqrt(H_bb (H^-1)_bb)`` of the joint loss's Hessian in all the ``t``'s
(:func:`joint_inflation`): the width with the other beams' points free.
Glossy lobes are not part of the joint model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ...beam.pairing import Ranking
from ...geometry.lines import Line3D
from ...geometry.primitives import Surfaces, empty_surfaces
from ...physics.medium import Medium
from .curvature import central_expansion, marginal_widening
from .problem import FitProblem
from .search import search, with_sigma_floor
from .types import FitResult, FitSettings, FitView

__all__ = ["descent", "fit_points", "joint_inflation", "newton_step", "rank_assignments",
           "screen_assignments"]


def fit_points(views: list[FitView], beams: list[Line3D], t_ranges: list[tuple[float, float]],
               medium: Medium, box: tuple[NDArray, NDArray], surfaces: Surfaces | None = None,
               settings: FitSettings | None = None, rounds: int = 8,
               tol_mm: float = 0.02, start: list[FitResult] | None = None,
               start_move_mm: float = float("inf")) -> tuple[list[FitResult], dict]:
    """Find the reflecting point of every beam of a shot by a joint fit of their halos.

    Parameters
    ----------
    views : list of FitView
        Cameras with images and excluded pixels (every beam's trail band excluded).
    beams : list of Line3D
        The shot's 3D beams (directions of travel).
    t_ranges : list of (float, float)
        Per beam, the parameters (mm) that can hold its point.
    medium, box, surfaces, settings
        As :func:`~scatterscan.estimate.fit.point.fit_point`.
    rounds : int
        Most coordinate-descent rounds after the independent start.
    tol_mm : float
        Stop when no beam's ``t`` moves more than this in a round.
    start : list of FitResult, optional
        A fit of every beam to start from (e.g. the quick joint fit of
        :func:`rank_assignments`, on other pixels: only its points and ``m`` are used),
        instead of step 1.
    start_move_mm : float
        How far ``start`` may be from this fit's points (e.g. the last move of the fit
        that gave it): at most two coarse steps, the first round searches near the
        start only (within ``max(4 coarse steps, 3 start_move_mm)``), else over the
        whole ranges.

    Returns
    -------
    results : list of FitResult
        One per beam, in the order of ``beams``; each ``t_sigma`` is widened by its
        ``sigma_inflation`` (the other beams' points free, :func:`joint_inflation`), and
        the floor of :func:`~scatterscan.estimate.fit.search.with_sigma_floor` added.
    info : dict
        ``rounds`` run, ``moves_mm`` (largest move per round), ``newton_mm`` (each joint
        Newton step's largest move), ``sigma_inflation`` (per beam; with ``rounds > 0``),
        ``independent_t_mm`` (step 1's ``t`` per beam; the start's ``t`` when ``start`` is
        given) and ``n_pixels`` of the union.
    """
    settings = FitSettings() if settings is None else settings
    if len(beams) != len(t_ranges) or not beams:
        raise ValueError("give one t range per beam (and at least one beam)")
    surfaces = empty_surfaces() if surfaces is None else surfaces
    box = (np.asarray(box[0]), np.asarray(box[1]))
    ranges = []
    probs = []
    for beam, (t0, t1) in zip(beams, t_ranges, strict=True):
        t0, t1 = float(t0), float(t1)
        if not t1 > t0:
            t1 = t0 + settings.coarse_step_mm
        ranges.append((t0, t1))
        try:
            probs.append(FitProblem(views, beam, beam.at(np.array([t0, t1])), medium, box,
                                  surfaces, settings))
        except ValueError:
            continue  # no pixel near this beam: the union may still have some
    if not probs:
        raise ValueError("no pixel to fit: every pixel near the beams is masked")
    prob = FitProblem.union(probs)
    if start is not None and len(start) != len(beams):
        raise ValueError("give one start per beam")
    results, info = descent(prob, beams, ranges, settings, rounds, tol_mm, start=start,
                             start_move_mm=start_move_mm, newton=True)
    if rounds > 0 and len(results) == len(beams):
        # each t_sigma is the width with the other beams held: widen it to the marginal one
        inflation = joint_inflation(prob, beams, results, settings.fine_step_mm)
        results = [r.widened(f) for r, f in zip(results, inflation, strict=True)]
        info["sigma_inflation"] = inflation
    if len(results) == len(beams):  # and the floor of the widths (search.SIGMA_FLOOR_PX)
        cams = [v.camera for v in views]
        results = [with_sigma_floor(r, cams, b.direction) for r, b in zip(results, beams, strict=True)]
    info["n_pixels"] = prob.n_pixels
    return results, info


def descent(prob: FitProblem, beams: list[Line3D], ranges: list[tuple[float, float]],
             settings: FitSettings, rounds: int, tol_mm: float,
             start: list[FitResult] | None = None,
             start_move_mm: float = float("inf"),
             newton: bool = False) -> tuple[list[FitResult], dict]:
    """The coordinate descent of :func:`fit_points` on the merged problem ``prob``
    (``start``: each beam's fit to start from instead of its independent fit, e.g. that
    fit when already known; ``start_move_mm``: how far the start may be off, which sets
    the first round's search window as a last round's move would; ``newton``: after
    each round that searched near the points only and moved one of them by more than a
    quarter of the fine step, a joint Newton step of all the ``t``'s,
    :func:`newton_step`)."""

    def beam_search(b: int, others: list[FitResult | None], lo: float, hi: float) -> FitResult:
        cols = [prob.basis(r.point, r.m) for k, r in enumerate(others)
                if k != b and r is not None and np.linalg.norm(r.m) > 0]
        extra = np.concatenate(cols, axis=1) if cols else None
        # the others' m as a further start of this beam's clamp: beams on one surface share
        # its normal, and from -b alone the active sets of superposed halos can settle on a
        # wrong minimum (4 beams on the white plate: 2-9 mm off, the truth's loss 40 % lower)
        dirs = [r.m / np.linalg.norm(r.m) for k, r in enumerate(others)
                if k != b and r is not None and np.linalg.norm(r.m) > 0]
        view = prob.with_others(extra, np.mean(dirs, axis=0) if dirs else None).with_beam(beams[b])
        res = search(view, beams[b], lo, hi, settings)
        if extra is not None:
            res.dof -= extra.shape[1]
        return res

    results: list[FitResult | None] = [None] * len(beams) if start is None else list(start)
    for b, (t0, t1) in enumerate(ranges):
        if start is None:
            results[b] = beam_search(b, [None] * len(beams), t0, t1)
    independent = [float(r.t) for r in results]  # type: ignore[union-attr]
    moves: list[float] = []
    steps: list[float] = []
    searched: list[float] | None = None  # where the last round's searches put the points
    converged = False
    n_rounds = rounds if len(beams) > 1 else 0
    for k in range(n_rounds):
        moved = 0.0
        last = moves[-1] if moves else float(start_move_mm)
        for b, (t0, t1) in enumerate(ranges):
            t = results[b].t  # type: ignore[union-attr]
            if last > 2 * settings.coarse_step_mm:
                lo, hi = t0, t1
            else:  # converging: search near the current point only
                reach = max(4 * settings.coarse_step_mm, 3 * last)
                lo, hi = max(t0, t - reach), min(t1, t + reach)
            new = beam_search(b, results, lo, hi)
            moved = max(moved, abs(new.t - t))
            results[b] = new
        moves.append(moved)
        now = [float(r.t) for r in results]  # type: ignore[union-attr]
        # the searches back where the last round's put the points, a Newton step between:
        # the searches' own fixed point (the step's expansion holds each beam's clamp, the
        # searches re-solve it, so the two can disagree by more than the tolerance and
        # the rounds alternate between them)
        back = (searched is not None and bool(steps) and steps[-1] > 0
                and max(abs(a - b) for a, b in zip(now, searched, strict=True)) <= tol_mm)
        searched = now
        if moved <= tol_mm or back:
            converged = True
            break
        # a Newton step where the searches moved more than their own resolution (a
        # quarter of the fine step: below it, the step and the next round's searches
        # differ by 0.02-0.03 mm on the 4-beam shot and the rounds alternate), and a
        # round of searches is left to follow it (they give each beam's result)
        if newton and k < n_rounds - 1 and last <= 2 * settings.coarse_step_mm \
                and moved > settings.fine_step_mm / 4:
            results, step = newton_step(prob, beams, ranges, results,  # type: ignore[arg-type]
                                         settings.fine_step_mm, 3 * moved)
            steps.append(step)
    info = {"rounds": len(moves), "moves_mm": moves, "independent_t_mm": independent,
            "converged": converged or n_rounds == 0}
    if newton:
        info["newton_mm"] = steps
    return [r for r in results if r is not None], info


def joint_expansion(prob: FitProblem, beams: list[Line3D], results: list[FitResult],
                     h: float):
    """The joint loss ``F(t_1 ... t_B)`` of the lit beams near their results, to second
    order: every lit beam's halo at its ``t``, clamped with its current ``m``, all ``m``
    and the cameras' constants solved together (the model each beam's search sees), by
    central differences of step ``h`` (:func:`~scatterscan.estimate.fit.curvature.
    central_expansion`: ``3 B`` halo bases, ``1 + 2 B + B (B - 1)`` solves).

    Returns
    -------
    lit : list of int
        The beams with light (``m != 0``), the order of ``g`` and ``H``; empty when fewer
        than 2 (nothing joint).
    t0, f0, g, H : ndarray, float, ndarray, ndarray
        Their ``t``'s, ``F`` there, its gradient and Hessian.
    loss : callable
        ``loss(ts) -> (F, x)`` at other ``t``'s of the lit beams (their bases kept).
    """
    lit = [b for b, r in enumerate(results) if np.linalg.norm(r.m) > 0]
    t0 = np.array([results[b].t for b in lit])
    cols: dict[tuple[int, float], NDArray] = {}

    def column(k: int, t: float) -> NDArray:
        if (k, t) not in cols:
            b = lit[k]
            cols[(k, t)] = prob.basis(beams[b].at(t), results[b].m)
        return cols[(k, t)]

    def loss(ts: NDArray) -> tuple[float, NDArray]:
        x, r2 = prob.solve(np.concatenate([column(k, float(t)) for k, t in enumerate(ts)], axis=1))
        return float(r2.sum()), x

    if len(lit) < 2:
        return [], t0, float("nan"), np.zeros(0), np.zeros((0, 0)), loss
    f0, g, H = central_expansion(lambda k: loss(t0 + h * np.asarray(k, float))[0],
                                 np.full(len(lit), h))
    return lit, t0, f0, g, H, loss


def newton_step(prob: FitProblem, beams: list[Line3D], ranges: list[tuple[float, float]],
                 results: list[FitResult], h: float,
                 max_step: float) -> tuple[list[FitResult], float]:
    """One Newton step of all the beams' ``t`` together on the joint loss.

    Coordinate descent converges linearly where the beams' halos overlap (on the 4-beam
    shot of ``benchmarks/multibeam.md`` each round's largest move is about 0.6 times the last
    one's, 3.3 mm to 0.1 mm in 8 rounds). The joint loss is expanded to second order
    (:func:`joint_expansion`); the step ``-H^-1 g`` is taken when ``H`` is positive
    definite, scaled to at most ``max_step`` and kept in the ranges, and halved (at most
    3 times) until the loss decreases. Each beam's result gets the new ``t``, point and
    ``m`` (what the next round's searches use); the rest stays that of its last search,
    which the next round replaces.

    Returns
    -------
    results : list of FitResult
        Updated (the same when no step was taken).
    step : float
        The largest move (mm), 0 when no step was taken.
    """
    lit, t0, f0, g, H, loss = joint_expansion(prob, beams, results, h)
    if not lit or marginal_widening(H) is None:
        return results, 0.0  # nothing joint, or not a minimum's neighbourhood
    step = -np.linalg.solve(H, g)
    big = float(np.max(np.abs(step)))
    if big > max_step > 0:
        step *= max_step / big
    lo = np.array([ranges[b][0] for b in lit])
    hi = np.array([ranges[b][1] for b in lit])
    for _ in range(4):
        t1 = np.clip(t0 + step, lo, hi)
        f1, x = loss(t1)
        if f1 < f0:
            out = list(results)
            for k, b in enumerate(lit):
                m = x[3 * k:3 * k + 3]
                out[b] = replace(results[b], t=float(t1[k]), point=beams[b].at(float(t1[k])),
                                 m=m if np.linalg.norm(m) > 0 else results[b].m)
            return out, float(np.max(np.abs(t1 - t0)))
        step *= 0.5
    return results, 0.0


def joint_inflation(prob: FitProblem, beams: list[Line3D], results: list[FitResult],
                     h: float) -> list[float]:
    """Per beam, how much wider its ``t`` is with the other beams' ``t`` free than with
    them fixed: ``sqrt(H_bb (H^-1)_bb)`` of the joint loss's Hessian at the results
    (:func:`joint_expansion`; 1 for a beam without light, or where ``H`` is not
    positive definite). Each beam's ``t_sigma`` comes from its own search with the others
    held, which is the conditional width; where halos overlap the points trade off."""
    out = [1.0] * len(results)
    lit, _, _, _, H, _ = joint_expansion(prob, beams, results, h)
    widening = marginal_widening(H) if lit else None
    if widening is not None:
        for k, b in enumerate(lit):
            out[b] = float(widening[k])
    return out


def rank_assignments(views: list[FitView], lines: list[Line3D],
                     t_ranges: list[tuple[float, float]], assignments: list[list[int]],
                     medium: Medium, box: tuple[NDArray, NDArray],
                     surfaces: Surfaces | None = None,
                     settings: FitSettings | None = None, joint_top: int = 3,
                     screen_pixels: int = 400) -> tuple[Ranking, dict]:
    """Which set of candidate beams explains the images best (matching trails by the model).

    Every candidate line (a pair of trails of two cameras) is fitted alone (a coarser
    search: twice the coarse step, 1 mm fine steps) over the pixels near *all*
    candidates (``n_pixels / len(lines)`` drawn near each, at least 500); each
    assignment (a set of lines, one per beam) gets the loss of the joint linear model
    with its lines' halos at those points, over those same pixels. The ``joint_top``
    best then get a quick joint fit (the coordinate descent of :func:`fit_points` with
    the coarser search, at most 3 rounds) and are scored again by the joint loss at
    its points; the lowest of these wins. (Alone, a line's minimum is pulled toward the
    other beams' halos, which can make a wrong pairing look better.) With more
    assignments than ``joint_top`` (4 beams: 24), that first ranking does not find the
    right one (on a 4-beam white-plate shot it ranked it 22nd of 24), so every assignment
    instead gets a short joint fit on a seeded subset of ``screen_pixels`` pixels per
    camera (:func:`screen_assignments`) and the ``joint_top`` best by that loss go on.

    Returns
    -------
    ranking : Ranking
        ``best``, the index of the assignment with the lowest loss; ``losses``, each
        assignment's loss (after its joint fit for the ``joint_top`` best); ``fitted``,
        the assignments that got the quick joint fit (their losses compare with each
        other) and ``dof``, those fits' pixels less their parameters.
    fit : dict
        The winner's quick joint fit, a start for :func:`fit_points`: ``results`` (one
        FitResult per line of the assignment, in its order; None when no quick joint fit
        ran, i.e. for a single assignment), ``move_mm`` (how far it may be from a finer
        fit's points, :func:`fit_points`'s ``start_move_mm``: its last round's largest
        move, at least its coarse step) and ``independent_t_mm`` (each line's fit alone,
        as :func:`fit_points` reports it).
    """
    settings = FitSettings() if settings is None else settings
    prob = _ranking_problem(views, lines, t_ranges, medium, box, surfaces, settings)
    quick = replace(settings, coarse_step_mm=2 * settings.coarse_step_mm, fine_step_mm=1.0,
                    fine_halfwidth_mm=settings.coarse_step_mm)
    ranges = [(float(t0), float(max(t1, t0 + 1.0))) for t0, t1 in t_ranges]
    alone: dict[int, FitResult] = {}

    def alone_fit(i: int) -> FitResult:
        """Line ``i`` fitted alone over these pixels (the others' halos left out): the
        first step of every quick joint fit with it, computed once."""
        if i not in alone:
            alone[i] = search(prob.with_beam(lines[i]), lines[i], *ranges[i], quick)
        return alone[i]

    if len(assignments) > joint_top and screen_pixels > 0:
        first = screen_assignments(prob.subset(screen_pixels), lines, ranges, assignments, quick)
    else:
        # 1. every candidate line alone: a first ranking (each line's halo at its own minimum)
        cols = []
        for i in range(len(lines)):
            res = alone_fit(i)
            cols.append(prob.basis(res.point, res.m) if np.linalg.norm(res.m) > 0 else None)
        first = [_joint_loss(prob, [cols[i] for i in a]) for a in assignments]
    # 2. the best few: a (quick) joint fit each, on the same pixels, scored the same way
    # (alone, a line's minimum is pulled by the other beams' halos, which can favour a
    # wrong pairing)
    losses = list(first)
    top = list(np.argsort(first)[:joint_top]) if len(assignments) > 1 else []
    fits: dict[int, tuple[list[FitResult], dict]] = {}
    for k in top:
        a = assignments[k]
        # from the lines' fits alone on these pixels, each computed once for all the
        # pairings (the descent's own first step, the same numbers); started from the
        # screen's short joint fit instead, on the 4-beam shot of benchmarks/multibeam.md
        # the wrong pairing won (15 mm off)
        fits[k] = descent(prob, [lines[i] for i in a], [ranges[i] for i in a], quick,
                           rounds=3, tol_mm=quick.fine_step_mm,
                           start=[alone_fit(i) for i in a])
        losses[k] = _fit_loss(prob, fits[k][0])
    ranked = [losses[k] if k in top else float("inf") for k in range(len(assignments))]
    best = int(np.argmin(ranked))
    # the quick joint fits' losses compare (the same pixels, fits alike); their degrees
    # of freedom: the pixels less each line's point, intensity vector and the offsets
    dof = int(prob.y.size - 4 * len(assignments[best]) - prob.onehot.shape[1])
    ranking = Ranking(best, [float(x) for x in losses], sorted(int(k) for k in top), dof)
    return ranking, _winner_start(fits.get(best), quick.coarse_step_mm)


def _ranking_problem(views: list[FitView], lines: list[Line3D], t_ranges: list[tuple[float, float]],
                     medium: Medium, box: tuple[NDArray, NDArray], surfaces: Surfaces | None,
                     settings: FitSettings) -> FitProblem:
    """The pixels near every candidate line (``n_pixels / len(lines)`` drawn near each, at
    least 500), with the coarse scan's clamp settings."""
    surfaces = empty_surfaces() if surfaces is None else surfaces
    box = (np.asarray(box[0]), np.asarray(box[1]))
    # the short joint fits that rank the assignments settle the clamps as the coarse scan
    # does (2.6 deg, 4 passes): settled to 0.026 deg, the short fit of 4-beam shot m01's
    # true assignment ends at loss 39650 (2625 settled loosely; another assignment wins
    # at 2857) and two of its beams' points are 30 mm off
    few = replace(settings.with_coarse_clamp(), n_pixels=max(500, settings.n_pixels // len(lines)))
    probs = []
    for line, (t0, t1) in zip(lines, t_ranges, strict=True):
        try:
            probs.append(FitProblem(views, line, line.at(np.array([t0, max(t1, t0 + 1.0)])),
                                    medium, box, surfaces, few))
        except ValueError:
            continue
    if not probs:
        raise ValueError("no pixel to fit: every pixel near the beams is masked")
    return FitProblem.union(probs)


def _winner_start(fit: tuple[list[FitResult], dict] | None, coarse_step_mm: float) -> dict:
    """The winner's quick joint fit as :func:`rank_assignments` returns it."""
    if fit is None:
        return {"results": None, "move_mm": float("inf"), "independent_t_mm": None}
    res, info = fit
    last = info["moves_mm"][-1] if info["moves_mm"] else float("inf")
    return {"results": res, "move_mm": max(last, coarse_step_mm), "independent_t_mm": info["independent_t_mm"]}


def _joint_loss(prob: FitProblem, columns: list[NDArray | None]) -> float:
    """The loss of the joint linear model with these halos' columns (None: a halo
    without light, left out)."""
    G = [c for c in columns if c is not None]
    if not G:
        return float("inf")
    return float(prob.solve(np.concatenate(G, axis=1))[1].sum())


def _fit_loss(prob: FitProblem, results: list[FitResult]) -> float:
    """:func:`_joint_loss` with the halos of fitted points."""
    return _joint_loss(prob, [prob.basis(r.point, r.m) if np.linalg.norm(r.m) > 0 else None
                              for r in results])


def screen_assignments(sub: FitProblem, lines: list[Line3D], ranges: list[tuple[float, float]],
            assignments: list[list[int]], settings: FitSettings) -> list[float]:
    """Every assignment's joint loss after a short joint fit (2 rounds of the coordinate
    descent from the lines' own fits) on the pixel subset ``sub``: what ranks the
    assignments when there are more than a few (the lines' minima alone do not)."""
    alone = [search(sub.with_beam(line), line, t0, t1, settings)
             for line, (t0, t1) in zip(lines, ranges, strict=True)]
    out = []
    for a in assignments:
        res, _ = descent(sub, [lines[i] for i in a], [ranges[i] for i in a], settings, rounds=2,
                          tol_mm=settings.fine_step_mm, start=[alone[i] for i in a])
        out.append(_fit_loss(sub, res))
    return out
