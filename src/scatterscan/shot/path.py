"""One shot, with one beam or several: images -> trails -> beams -> range -> medium ->
estimate -> points.

:func:`reconstruct_shot` calls the stages in order and passes their objects on. A stage
that cannot go on raises :class:`~scatterscan.errors.ShotError`, which becomes the shot's
status (the shot's other beams keep theirs); nothing here raises it further.

The beam stage depends on the shot. One beam: each camera's trail of it (the brightest,
or the pair of two cameras that covers one 3D line best), its line from the manifest's
``laser`` or from two views, and where on it the point may lie; a mirror's crossing trails
need no line (the mirror estimator then gives the point). Several beams: each known
beam's trail per camera, or two cameras' trails matched to beams by geometry and, where
that is ambiguous, by the model (``docs/estimator-fit.md``, "Several beams").
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

from ..beam.line import Beam, beam_from_trails, laser_line, lateral_covariance
from ..beam.pairing import known_trails, match_two_views, pair_trails
from ..beam.range import candidate_range
from ..detect.mask import ObjectMasks
from ..detect.trail import Trail2D
from ..detect.trails import TrailSearch, find_trails
from ..errors import ShotError
from ..estimate.base import BeamTarget, Estimate, Estimator, JointStart, ShotData, ShotEstimates
from ..estimate.fit_estimator import FitEstimator
from ..estimate.mirror import MirrorEstimator, MirrorPoint, mirror_point
from ..estimate.paper_estimator import PaperEstimator
from ..estimate.screen_depth import DepthSettings
from ..estimate.uncertainty import SUSPECT, PointUncertainty, calibration_covariance, combine, isotropic, suspect
from ..io.calibration import CalibrationRecord, scan_calibration
from ..io.report import BeamReport, MatchingInfo, MediumFromTrail, ShotReport, SigmaInfo
from ..io.results import PointRow
from ..io.scan import Scan, Shot
from ..medium.shot import medium_from_trail, scan_box, scan_medium
from .images import load_shot_images
from .settings import ReconstructSettings

__all__ = ["ShotResult", "reconstruct_shot", "select_estimator"]

#: The reason of a ``poor_fit`` status.
POOR_FIT = ("the model does not explain the images (reduced chi2 {chi2:.1f} > {limit:g}): a surface "
            "or light the forward model lacks (glossy or mirror-like BRDF, occluders), or two "
            "cameras' trails of different beams")


@dataclass(frozen=True)
class ShotResult:
    """A shot's rows of ``points.csv`` (one per beam) and its report."""

    rows: list[PointRow]
    report: ShotReport


def select_estimator(settings: ReconstructSettings, crossing: MirrorPoint | None = None) -> Estimator:
    """The estimator of ``settings.model``; a mirror's ``crossing`` when the model fit may
    take it (``settings.mirror``)."""
    if settings.model == "paper":
        return PaperEstimator(settings.ratio)
    if crossing is not None and settings.mirror:
        return MirrorEstimator(crossing)
    return FitEstimator(settings.fit, settings.mask_margin_px, settings.max_reduced_chi2, settings.joint_rounds,
                        screen_depth=DepthSettings() if settings.screen_depth else None)


@dataclass
class _Timer:
    """The stages' wall-clock seconds, in the order they ran (``timings_s``)."""

    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = time.perf_counter() - t


def reconstruct_shot(scan: Scan, shot_id: str, masks: ObjectMasks,
                     settings: ReconstructSettings = ReconstructSettings()) -> ShotResult:
    """Reconstruct one shot; a failure becomes the status of its rows (never raises ShotError).

    Returns one row per beam: a shot of one beam gives one row without a ``beam`` column.
    """
    shot = scan.shot(shot_id)
    timer = _Timer()
    report = ShotReport(shot=shot_id, status="ok", n_beams=shot.n_beams)
    try:
        return _reconstruct(scan, shot, shot_id, masks, settings, timer, report)
    except ShotError as e:
        report.status, report.reason = e.status, str(e)
        if not report.beams:
            report.beams = [BeamReport(beam=k + 1, status=e.status, reason=str(e)) for k in range(shot.n_beams)]
        return ShotResult(_failed_rows(shot_id, shot.n_beams, e.status), report)
    finally:
        report.timings_s = timer.seconds


def _reconstruct(scan: Scan, shot: Shot, shot_id: str, masks: ObjectMasks, settings: ReconstructSettings,
                 timer: _Timer, report: ShotReport) -> ShotResult:
    """:func:`reconstruct_shot`'s stages (raises ShotError)."""
    if shot.n_beams > 1 and settings.model != "fit":
        raise ShotError("unsupported", "several beams per shot need the model fit "
                        "(--model fit): the paper's score assumes one halo")
    with timer("images"):
        images = load_shot_images(scan, shot_id, settings.refraction)
    with timer("trail"):
        trails = _trails(images.radiance, masks, shot, settings)
    report.trails = trails.report()
    box, report.tank = scan_box(scan)
    medium, report.medium = scan_medium(scan)
    data = ShotData(shot_id, images.cameras, images.radiance, images.saturated, masks, trails, [],
                    medium, box)
    if shot.n_beams == 1:
        data, estimator = _one_beam(data, shot, settings, timer, report)
    else:
        data, estimator = _several_beams(data, shot, settings, timer, report)
    with timer("estimate"):
        estimates = estimator.estimate(data)
    return _result(data, estimates, settings, report, scan_calibration(scan))


def _failed_rows(shot_id: str, n_beams: int, status: str) -> list[PointRow]:
    if n_beams == 1:
        return [PointRow(shot_id, status)]
    return [PointRow(shot_id, status, extra={"beam": k + 1}) for k in range(n_beams)]


def _trails(images: dict, masks: ObjectMasks, shot: Shot, settings: ReconstructSettings) -> TrailSearch:
    """Every image's trails (``max_trails``, ``N - 1`` more for ``N`` beams).

    Raises
    ------
    ShotError
        The first camera's trail error, where the beam(s) cannot be had without it.
    """
    search = find_trails(images, masks.masks, settings.max_trails + shot.n_beams - 1)
    if shot.n_beams == 1:
        fatal = not search.found or (shot.laser is None and len(search.found) < 2 and search.fails)
    else:
        fatal = bool(search.fails) and shot.known_beams() is None
    if fatal:
        n, e = search.first_failure()
        raise ShotError(e.reason, f"{n}: {e}")
    if not search.found:
        raise ShotError("no_trail", "no trail in any camera")
    return search


def _trail_indices(trails: TrailSearch, mine: dict[str, Trail2D]) -> dict[str, int]:
    return {n: next(i for i, t in enumerate(trails.found[n]) if t is tr) for n, tr in mine.items()}


# ------------------------------------------------------------------- one beam
def _one_beam(data: ShotData, shot: Shot, settings: ReconstructSettings, timer: _Timer,
              report: ShotReport) -> tuple[ShotData, Estimator]:
    """The beam of a one-beam shot, its range and its medium; the estimator to run."""
    found = data.trails.found
    paired = pair_trails(found, data.cameras, shot.laser is not None)
    others = {n: [tr for tr in found[n] if tr is not paired.get(n)] for n in found}
    report.beam_trails = [_trail_indices(data.trails, paired)]
    with timer("mirror"):
        # two trails crossing in the mask: a mirror's reflected beam (also used below to
        # tell whether the trails' beam may be the reflected one)
        crossing = mirror_point(found, data.cameras, data.masks.masks)
    estimator = select_estimator(settings, crossing if settings.model == "fit" else None)
    entry = BeamReport(beam=1, trail_cameras=list(paired))
    report.beams = [entry]
    with timer("beam"):
        try:
            beam = beam_from_trails(data.cameras, paired, shot.laser, data.shot, settings.beam_gap_tol)
            entry.line = beam.info()
            t_range = candidate_range(beam, data.image_cameras, data.masks.masks, data.box,
                                      settings.candidate_margin_mm)
            entry.candidates_t_mm = list(t_range)
            target = BeamTarget(beam, t_range)
        except ShotError as e:
            if not isinstance(estimator, MirrorEstimator):
                raise
            # the reflected beam's crossing needs no 3D beam (e.g. one camera's brightest
            # trail is the incident beam, the other's the reflected one)
            entry.line_error = f"{e.status}: {e}"
            target = BeamTarget(None, None, e)
    if settings.estimate_medium and target.beam is not None:
        with timer("medium"):
            report.medium_from_scan = _shot_medium(data, target.beam, crossing)
    return ShotData(data.shot, data.cameras, data.images, data.saturated, data.masks, data.trails, [target],
                    data.medium, data.box, others), estimator


def _shot_medium(data: ShotData, beam: Beam, crossing: MirrorPoint | None) -> MediumFromTrail:
    est = medium_from_trail(data.images, data.cameras, beam.line, beam.trails, data.masks.masks, data.box,
                            data.medium)
    if crossing is not None and beam.source == "two-view" and est.usable:
        # the trails' beam may be the reflected one, which travels away from the point
        # (its decay runs the other way): which beam it is cannot be told from the images
        # (light paths reverse), only from a known `laser`
        est = est.model_copy(update={"usable": False, "mirror_shot": True,
                                     "note": "mirror shot: the beam may be the reflected one; give the "
                                             "shot's laser to use it"})
    return est


# ------------------------------------------------------------- several beams
def _several_beams(data: ShotData, shot: Shot, settings: ReconstructSettings, timer: _Timer,
                   report: ShotReport) -> tuple[ShotData, Estimator]:
    """Each beam's trails, line and range (matched across the cameras); the estimator."""
    estimator = FitEstimator(settings.fit, settings.mask_margin_px, settings.max_reduced_chi2,
                             settings.joint_rounds)
    with timer("beam"):
        trails = data.trails
        if shot.known_beams() is not None:
            (targets, trails), start = _known_targets(data, shot, settings), None
            report.matching = MatchingInfo(by="known beams (lasers)")
            report.trails = trails.report()
        else:
            targets, report.matching, start = _matched_targets(data, shot, settings, estimator)
    report.beams = [_beam_entry(k, tg) for k, tg in enumerate(targets)]
    report.beam_trails = [_trail_indices(trails, tg.beam.trails) if tg.beam else {} for tg in targets]
    return ShotData(data.shot, data.cameras, data.images, data.saturated, data.masks, trails, targets,
                    data.medium, data.box, start=start), estimator


def _range_or_none(data: ShotData, beam: Beam, settings: ReconstructSettings) -> tuple[float, float] | None:
    try:
        return candidate_range(beam, data.image_cameras, data.masks.masks, data.box, settings.candidate_margin_mm)
    except ShotError:
        return None


_NO_TRAIL = ShotError("no_trail", "no trail of this beam found")
_NO_CANDIDATE = ShotError("no_candidate", "no point of the beam beyond the trail lies inside every object mask")


def _target(data: ShotData, beam: Beam | None, settings: ReconstructSettings) -> BeamTarget:
    if beam is None:
        return BeamTarget(None, None, _NO_TRAIL)
    rng = _range_or_none(data, beam, settings)
    return BeamTarget(beam, rng, None if rng is not None else _NO_CANDIDATE)


def _known_targets(data: ShotData, shot: Shot, settings: ReconstructSettings
                   ) -> tuple[list[BeamTarget], TrailSearch]:
    """Each known beam (``lasers``) with its trail in each camera: the found trail its
    projection lies on, else its projection (:func:`~scatterscan.beam.pairing.known_trails`).
    The search comes back with the projected trails added (their bands are left out of
    the fit like the found ones')."""
    lasers = shot.known_beams() or []
    lines = [laser_line(las) for las in lasers]
    per_cam = {n: known_trails(lines, data.cameras[n], v, data.masks.masks[n], data.box)
               for n, v in data.trails.found.items()}
    found = {n: list(v) for n, v in data.trails.found.items()}
    out = []
    for k, las in enumerate(lasers):
        trails = {n: v[k] for n, v in per_cam.items() if v[k] is not None}
        for n, tr in trails.items():
            if tr.predicted:
                found[n].append(tr)
        try:
            if not trails:
                raise _NO_TRAIL
            beam = beam_from_trails(data.cameras, trails, las, data.shot, settings.beam_gap_tol)
        except ShotError:
            out.append(_target(data, None, settings))
            continue
        out.append(_target(data, beam, settings))
    return out, TrailSearch(found, data.trails.fails)


def _matched_targets(data: ShotData, shot: Shot, settings: ReconstructSettings, estimator: FitEstimator
                     ) -> tuple[list[BeamTarget], MatchingInfo, JointStart | None]:
    """Unknown beams: two cameras' trails matched one to one (by the model where the
    geometry leaves several assignments)."""
    if len(data.trails.found) < 2:
        raise ShotError("no_beam", "unknown beams need two cameras with trails (or the shot's `lasers`)")
    matched, info, start = match_two_views(
        data.cameras, data.trails.found, shot.n_beams, data.shot, settings.beam_gap_tol,
        lambda beam: _range_or_none(data, beam, settings), estimator.ranker(data))
    targets = [BeamTarget(beam, rng, doubt=info.doubted.get(n)) for n, (beam, rng) in enumerate(matched)]
    targets += [_target(data, None, settings)] * (shot.n_beams - len(matched))
    return targets, info, start


def _beam_entry(k: int, tg: BeamTarget) -> BeamReport:
    entry = BeamReport(beam=k + 1, trail_cameras=list(tg.beam.trails) if tg.beam else [],
                       line=tg.beam.info() if tg.beam else None,
                       candidates_t_mm=list(tg.t_range) if tg.t_range else None)
    if tg.error is not None:
        entry.status, entry.reason = tg.error.status, str(tg.error)
    return entry


# ------------------------------------------------------------------- points
def _result(data: ShotData, estimates: ShotEstimates, settings: ReconstructSettings,
            report: ShotReport, calibration: CalibrationRecord | None = None) -> ShotResult:
    """The rows and the report of the estimates, each with its uncertainty and status
    (:func:`_judged`)."""
    multi = len(data.targets) > 1
    report.joint_fit = estimates.joint_fit
    rows = []
    for k, est in enumerate(estimates.beams):
        entry = report.beams[k]
        entry.estimate = est.report
        unc = _uncertainty(data, data.targets[k], est, calibration)
        if unc is not None:
            entry.sigma = SigmaInfo(total_mm=unc.sigma_mm, stat_mm=unc.stat_mm, model_mm=unc.model_mm,
                                    beam_mm=unc.beam_mm, calibration_mm=unc.calibration_mm,
                                    covariance=unc.covariance.tolist())
        est = _judged(est, settings.max_reduced_chi2, entry, data.targets[k].doubt)
        rows.append(_row(data, est, unc, k + 1 if multi else None))
    n_ok = sum(r.ok for r in rows)
    report.status = "ok" if n_ok == len(rows) else ("partial" if n_ok else rows[0].status)
    if not multi and not n_ok:
        report.reason = report.beams[0].reason
    return ShotResult(rows, report)


def _uncertainty(data: ShotData, target: BeamTarget, est: Estimate, calibration: CalibrationRecord | None
                 ) -> PointUncertainty | None:
    """The point's uncertainty in parts: the estimator's width, the regions' spread, on a
    two-view beam where the beam passes the point, and the calibration's part where the
    scan has its covariance (:mod:`scatterscan.estimate.uncertainty`)."""
    if est.point is None or not math.isfinite(est.sigma_mm):
        return None  # no point, or an estimator without a width (the paper's score)
    if target.beam is None:  # a mirror's crossing: its own width in 3D, no beam
        return isotropic(est.sigma_mm)
    beam_cov = lateral_covariance(target.beam, data.cameras, est.point)
    cal = None
    if calibration is not None:
        cams = list(data.image_cameras.values())
        cal = calibration_covariance(cams, calibration.parameters, calibration.covariance, est.point)
    return combine(target.beam.line.direction, est.sigma_mm, est.model_mm or 0.0, beam_cov, cal)


def _judged(est: Estimate, limit: float, entry: BeamReport, doubt: str | None = None) -> Estimate:
    """``est`` with its status: ``poor_fit`` where the model fit's reduced chi-square
    exceeds ``limit``, ``suspect`` where its image's regions disagree about the point
    (:func:`~scatterscan.estimate.uncertainty.suspect`) or where its beam's trails are
    paired in ``doubt`` (the reason); the point of either goes to ``entry.point_rejected``."""
    if est.status == "ok" and est.reduced_chi2 is not None and not est.reduced_chi2 <= limit:
        est = _flagged(est, "poor_fit", POOR_FIT.format(chi2=est.reduced_chi2, limit=limit), entry)
    elif est.status == "ok" and suspect(est.agreement_p, est.tau_mm, est.pixel_mm):
        est = _flagged(est, "suspect", SUSPECT.format(p=est.agreement_p, tau=est.tau_mm, pixel=est.pixel_mm),
                       entry)
    elif est.status == "ok" and doubt is not None:
        est = _flagged(est, "suspect", doubt, entry)
    entry.status, entry.reason = est.status, est.reason
    return est


def _flagged(est: Estimate, status: str, reason: str, entry: BeamReport) -> Estimate:
    entry.point_rejected = [float(x) for x in est.point]  # type: ignore[union-attr]
    return replace(est, point=None, status=status, reason=reason)


def _row(data: ShotData, est: Estimate, unc: PointUncertainty | None, beam: int | None) -> PointRow:
    extra: dict = {} if beam is None else {"beam": beam}
    if est.status != "ok" or est.point is None:
        # a flagged point keeps its uncertainty's columns (its coordinates are in the report)
        if unc is not None:
            extra.update({"sigma_mm": unc.sigma_mm, **unc.columns()})
        return PointRow(data.shot, est.status, extra=extra)
    point = est.point
    uv = {n: tuple(float(x) for x in cam.project(point)) for n, cam in data.cameras.items()}
    sigma = {"sigma_mm": est.sigma_mm} if unc is None else {"sigma_mm": unc.sigma_mm, **unc.columns(),
                                                            **unc.covariance_columns()}
    return PointRow(data.shot, "ok", tuple(float(x) for x in point), float(est.score), uv,  # type: ignore[arg-type]
                    {"disagreement_mm": est.disagreement_mm, **sigma, **extra})
