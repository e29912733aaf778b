"""Which trail belongs to which beam.

One beam, two cameras: the brightest trails, unless another pair covers the same part of
its 3D line better (:func:`pair_trails`). Several beams: with known beams (``lasers``),
each camera's trail of a beam is the one its projection lies on (:func:`known_match`);
without, two cameras' trails are matched one to one (:func:`match_two_views`): each pair
of trails gives a 3D line; a pair is consistent when the two trails cover overlapping
parts of that line and the line has candidate points inside every object mask. Two views
cannot tell which trail is which by geometry alone (every pair of view planes meets in
*some* line), so when more than one assignment has the most consistent pairs, the model
decides (the ``rank`` callable, :func:`scatterscan.estimate.fit.rank_assignments`).

The model's choice is only as good as its lead: where another assignment that the model
fitted the same way explains the images nearly as well (:func:`doubted_pairs`), the
beams whose trails it pairs differently are in doubt (their points get status
``suspect``; ``docs/estimator-fit.md``, "A pairing in doubt").
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..detect.trail import Trail2D, TrailSettings, band_and_box, band_half_px, first_hit
from ..errors import ShotError
from ..geometry.camera import Camera
from ..geometry.lines import Line3D, backproject_line, intersect_planes, ray_line_closest
from ..geometry.primitives import box_intervals
from ..io.report import MatchingInfo
from .line import Beam, beam_from_trails

__all__ = ["MATCH_DOUBT", "MATCH_EVIDENCE", "MATCH_PX", "MAX_ASSIGNMENTS", "MAX_RANKED", "Ranking",
           "doubted_pairs", "known_match", "known_trails", "match_two_views", "pair_trails", "projected_trail",
           "span_overlap"]

#: A known beam's image must lie within this many px (plus the trail's width) of its trail.
MATCH_PX = 10.0

#: Unknown beams: at most this many one-to-one assignments of the trails are enumerated
#: (8 beams: 8!); more are refused (each would be scored in turn)
MAX_ASSIGNMENTS = 40320

#: at most this many assignments that tie on the geometry go to the model's ranking (5
#: beams: 5!; the 24 of 4 beams take about 3 minutes at 512 x 384, ``benchmarks/multibeam.md``)
MAX_RANKED = 120

#: The model's choice of an assignment holds when its loss is below every other fitted
#: assignment's by at least this much, in units of the noise (Delta chi^2; the fit's
#: reduced chi-square where it is above 1): a likelihood ratio of e^5 ~ 150, "very
#: strong" evidence between two models with as many parameters (Kass & Raftery 1995)
MATCH_EVIDENCE = 10.0

#: The reason of a point whose beam's trails are paired in doubt.
MATCH_DOUBT = ("the trails' pairing is in doubt: pairing {other} of the {n} that the model fitted pairs this "
               "beam's trails differently and explains the images nearly as well (its loss is {lead:.1f} noise "
               "units above the chosen one's, under {need:g}); give the shot's `lasers`")


@dataclass(frozen=True)
class Ranking:
    """The model's ranking of the assignments of trails to beams.

    Attributes
    ----------
    best : int
        The chosen assignment.
    losses : list of float
        Each assignment's loss.
    fitted : list of int
        The assignments whose losses come from the same joint fit on the same pixels (the
        only ones that compare with each other; ``best`` is one of them).
    dof : int
        That fit's degrees of freedom (its pixels less its parameters).
    """

    best: int
    losses: list[float]
    fitted: list[int]
    dof: int

    def lead(self, k: int) -> float:
        """How much assignment ``k``'s loss is above the chosen one's, in units of the
        noise: the loss difference over the larger of 1 and the chosen fit's reduced
        chi-square (where the model misses light, its residuals are wider than the noise
        model's and so is every difference)."""
        best = self.losses[self.best]
        return (self.losses[k] - best) / max(1.0, best / max(self.dof, 1))


#: ``rank(lines, ranges, assignments) -> (ranking, start)``: picks among assignments (the
#: second item is passed through: the joint fit's start, or None).
Ranker = Callable[[list[Line3D], list[tuple[float, float]], list[list[int]]], tuple[Ranking, Any]]


def doubted_pairs(options: list[list[tuple[int, int]]], ranking: Ranking) -> dict[tuple[int, int], tuple[int, float]]:
    """The pairs of the chosen assignment that a close rival pairs differently.

    A rival is another fitted assignment whose :meth:`Ranking.lead` is under
    :data:`MATCH_EVIDENCE`; each pair of the chosen assignment that a rival lacks maps to
    the closest such rival and its lead. Pairs that every rival shares are not in doubt."""
    chosen = options[ranking.best]
    rivals = sorted((ranking.lead(k), k) for k in ranking.fitted
                    if k != ranking.best and ranking.lead(k) < MATCH_EVIDENCE)
    out: dict[tuple[int, int], tuple[int, float]] = {}
    for lead, k in rivals:
        for p in chosen:
            if p not in options[k] and p not in out:
                out[p] = (k, float(lead))
    return out


def _span(line: Line3D, cam: Camera, tr: Trail2D) -> tuple[float, float]:
    X, _ = ray_line_closest(line, cam, np.array([tr.start, tr.end]))
    a, b = sorted(line.param(X).tolist())
    return a, b


def span_overlap(line: Line3D, cam_a: Camera, tr_a: Trail2D, cam_b: Camera,
                 tr_b: Trail2D) -> tuple[float, float]:
    """How two views' trails cover the 3D ``line``: the parameter spans of their visible
    parts (``start`` to ``end``) on it, and ``(overlap, iou)`` of those spans: their
    common length over the shorter one (1 when one lies within the other; negative when
    they are apart) and over their union (0 when apart)."""
    (a0, a1), (b0, b1) = _span(line, cam_a, tr_a), _span(line, cam_b, tr_b)
    common = min(a1, b1) - max(a0, b0)
    overlap = common / max(min(a1 - a0, b1 - b0), 1e-9)
    iou = max(common, 0.0) / max(max(a1, b1) - min(a0, b0), 1e-9)
    return overlap, iou


def pair_trails(found: dict[str, list[Trail2D]], cams: dict[str, Camera],
                known_beam: bool) -> dict[str, Trail2D]:
    """One trail per camera: the brightest, or with two cameras the most consistent pair.

    Two cameras' trails of the same beam cover the same part of the 3D beam; a pair
    of different beams (incident in one view, reflected in the other) does not.
    Among consistent pairs the brighter (the incident beam) wins, then the one whose
    parts overlap most, then (when one part lies within the other for several pairs,
    an overlap of 1 each) the one whose parts coincide most (intersection over union).
    """
    names = list(found)
    if known_beam or len(names) < 2:
        return {n: v[0] for n, v in found.items()}
    a, b = names[:2]
    best, best_key = None, None
    for i, ta in enumerate(found[a]):
        for j, tb in enumerate(found[b]):
            try:
                pa = backproject_line(cams[a], ta.point, ta.direction)
                pb = backproject_line(cams[b], tb.point, tb.direction)
                beam = intersect_planes(pa, pb)
            except ValueError:
                continue
            overlap, iou = span_overlap(beam, cams[a], ta, cams[b], tb)
            key = (overlap > 0.5, i + j == 0, overlap, iou)
            if best_key is None or key > best_key:
                best, best_key = (i, j), key
    out = {n: v[0] for n, v in found.items()}
    if best is not None:
        out[a], out[b] = found[a][best[0]], found[b][best[1]]
    return out


def known_match(beam: Line3D, cam: Camera, trails: list[Trail2D]) -> tuple[int, float]:
    """Index of the trail the known ``beam`` projects onto, and the mean distance (px)."""
    best, best_d = -1, np.inf
    for i, tr in enumerate(trails):
        X, _ = ray_line_closest(beam, cam, np.array([tr.start, tr.end]))
        uv = cam.project(beam.at(np.linspace(beam.param(X[0]), beam.param(X[1]), 9)))
        d = float(np.mean(np.abs(tr.distance(uv)))) if np.isfinite(uv).all() else np.inf
        if d < best_d:
            best, best_d = i, d
    return best, best_d


def known_trails(beams: list[Line3D], cam: Camera, trails: list[Trail2D], mask: NDArray[np.bool_],
                 box: tuple[NDArray, NDArray]) -> list[Trail2D | None]:
    """Each known beam's trail in one camera: a found trail that its projection lies on
    (within :data:`MATCH_PX` plus the trail's width), each found trail given to one beam
    only (the nearest first), else the beam's projection (:func:`projected_trail`, as wide
    as the camera's found trails; None where the camera found none, or the projection
    meets no object mask).

    Beams from one unit converge in the images toward it: where their trails lie a few px
    apart, the search finds only some of them, and a found trail lies within the
    tolerance of several beams' projections."""
    dist = np.full((len(beams), len(trails)), np.inf)
    for k, line in enumerate(beams):
        for i, tr in enumerate(trails):
            d = known_match(line, cam, [tr])[1]
            if d <= MATCH_PX + tr.width_px:
                dist[k, i] = d
    out: list[Trail2D | None] = [None] * len(beams)
    for flat in np.argsort(dist, axis=None):
        k, i = np.unravel_index(flat, dist.shape)
        if not np.isfinite(dist[k, i]):
            break
        if out[k] is None and not any(o is trails[i] for o in out):
            out[k] = trails[i]
    if trails:
        width = float(np.median([tr.width_px for tr in trails]))
        for k, line in enumerate(beams):
            if out[k] is None:
                out[k] = projected_trail(line, cam, mask, box, replace(trails[0], width_px=width))
    return out


def projected_trail(line: Line3D, cam: Camera, mask: NDArray[np.bool_], box: tuple[NDArray, NDArray],
                    like: Trail2D) -> Trail2D | None:
    """A known beam's trail from its projection: from where the beam, inside the tank
    ``box``, enters the image to where its image meets the object ``mask``, as wide as
    ``like`` (a trail of the same image), with ``predicted`` set; None where it meets no
    mask pixel or stays outside the image."""
    t0, t1 = box_intervals(line.point, line.direction, np.asarray(box[0]), np.asarray(box[1]))
    if not t1 > t0:
        return None
    uv = cam.project(line.at(np.linspace(float(t0), float(t1), 512)))
    h, w = mask.shape
    ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    if ok.sum() < 2:
        return None
    first, last = uv[np.flatnonzero(ok)[[0, -1]]]
    d = (last - first) / max(float(np.linalg.norm(last - first)), 1e-12)
    hit = first_hit(mask, first, d)
    if hit is None:
        return None
    end = hit[1]
    n = np.array([-d[1], d[0]])
    half = band_half_px(like.width_px, TrailSettings().trail_mask_width)  # as a found trail's band
    band, mbox = band_and_box(mask.shape, first, end, d, n, half)
    return replace(like, point=first.copy(), direction=d, normal=n, start=first.copy(), end=end.copy(),
                   mask_hit=end.copy(), trail_mask=band, mask_box=mbox, hough_votes=0, residual_rms_px=0.0,
                   n_samples=0, predicted=True)


def _pair_beam(cams: dict[str, Camera], a: str, b: str, ta: Trail2D, tb: Trail2D, shot_id: str,
               gap_tol: float) -> Beam | None:
    """The two-view beam of trails ``ta`` (camera ``a``) and ``tb`` (``b``), with how far
    apart their ends lie along it; None where they are no beam."""
    try:
        beam = beam_from_trails(cams, {a: ta, b: tb}, None, shot_id, gap_tol)
    except ShotError:
        return None
    ends = []
    for n, tr in ((a, ta), (b, tb)):
        X, _ = ray_line_closest(beam.line, cams[n], np.asarray(tr.end, float))
        ends.append(float(beam.line.param(X)))
    return replace(beam, end_gap_mm=abs(ends[0] - ends[1]))


def match_two_views(cams: dict[str, Camera], found: dict[str, list[Trail2D]], n_beams: int,
                    shot_id: str, gap_tol: float,
                    range_of: Callable[[Beam], tuple[float, float] | None], rank: Ranker
                    ) -> tuple[list[tuple[Beam, tuple[float, float]]], MatchingInfo, Any]:
    """One-to-one assignment of the first two cameras' trails (see the module docstring).

    ``range_of(beam)`` gives a candidate line's t range (None: no candidate point);
    ``rank`` picks among several complete assignments.

    Returns
    -------
    matched : list of (Beam, range)
        The matched beams, in the order of the first camera's trails.
    info : MatchingInfo
        How they were matched; with the model's ranking, its lead over the closest rival
        and the matched beams in doubt (each with its reason, :func:`doubted_pairs`).
    start
        What the ranking passed through for the joint fit (None when the geometry decided).
    """
    a, b = list(found)[:2]
    A, B = found[a], found[b]
    k = min(n_beams, len(A), len(B))
    count = math.comb(len(A), k) * math.perm(len(B), k)
    if count > MAX_ASSIGNMENTS:
        raise ShotError("unsupported", f"shot {shot_id}: {k} unknown beams give {count:.3g} ways to pair "
                        f"the trails of {a} and {b} (at most {MAX_ASSIGNMENTS} are tried); give the "
                        "shot's `lasers`")
    pairs: dict[tuple[int, int], tuple[Beam, tuple[float, float]]] = {}
    for i, j in itertools.product(range(len(A)), range(len(B))):
        beam = _pair_beam(cams, a, b, A[i], B[j], shot_id, gap_tol)
        rng = None if beam is None else range_of(beam)
        if rng is not None:
            pairs[(i, j)] = (beam, rng)  # type: ignore[assignment]
    options = _best_assignments(pairs, k, len(A), len(B))
    if len(options) > MAX_RANKED:
        raise ShotError("unsupported", f"shot {shot_id}: {len(options)} ways to pair the trails of {a} "
                        f"and {b} fit the geometry alike (at most {MAX_RANKED} are ranked by the "
                        "model); give the shot's `lasers`")
    if len(options) > 1:
        keys = sorted({p for o in options for p in o})
        idx = [[keys.index(p) for p in o] for o in options]
        ranking, start = rank([pairs[p][0].line for p in keys], [pairs[p][1] for p in keys], idx)
        chosen = options[ranking.best]
        info = _model_info(options, ranking, [a, b])
    else:
        chosen = options[0] if options else []
        start = None
        info = MatchingInfo(by="geometry", cameras=[a, b])
    return [pairs[p] for p in chosen], info, start


def _model_info(options: list[list[tuple[int, int]]], ranking: Ranking, cameras: list[str]) -> MatchingInfo:
    """The report of a matching by the model: the losses, the chosen one's lead over its
    closest fitted rival and the matched beams in doubt (indices in the chosen order)."""
    leads = [ranking.lead(k) for k in ranking.fitted if k != ranking.best]
    doubt = doubted_pairs(options, ranking)
    reasons = {n: MATCH_DOUBT.format(other=doubt[p][0] + 1, n=len(ranking.fitted), lead=doubt[p][1],
                                     need=MATCH_EVIDENCE)
               for n, p in enumerate(options[ranking.best]) if p in doubt}
    return MatchingInfo(by="model fit", cameras=cameras, assignments=len(options), losses=ranking.losses,
                        chosen=ranking.best + 1, fitted=[k + 1 for k in ranking.fitted],
                        lead=min(leads) if leads else None, lead_needed=MATCH_EVIDENCE, doubted=reasons)


def _best_assignments(pairs: dict, k: int, n_a: int, n_b: int) -> list[list[tuple[int, int]]]:
    """The one-to-one assignments of ``k`` of the ``n_a`` and ``n_b`` trails with the most
    consistent pairs (each a sorted list of ``(i, j)``)."""
    options: list[list[tuple[int, int]]] = []
    size = 0
    for ia in itertools.combinations(range(n_a), k):
        for jb in itertools.permutations(range(n_b), k):
            sel = sorted((i, j) for i, j in zip(ia, jb, strict=True) if (i, j) in pairs)
            if len(sel) > size:
                options, size = [sel], len(sel)
            elif len(sel) == size and size and sel not in options:
                options.append(sel)
    return options
