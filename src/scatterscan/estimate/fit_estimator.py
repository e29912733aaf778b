"""The default estimator: each beam's point by fitting the halo model to the images.

One beam: its trail's band, the other trails' bands and the dilated object masks are left
out of every camera's pixels (:func:`excluded_pixels`); where a camera's spot is hidden,
the masks' visual hull stands in for the blockers (:mod:`~scatterscan.estimate.screens`);
the point is :func:`~scatterscan.estimate.fit.point.fit_point`'s. A poor glossy fit is
repeated without the band of the spot's other (reflected or incident) beam
(:func:`refit_without_other_beam`).

Several beams: every trail's band is left out, and the beams' points are found together
by the joint fit of their superposed halos (:func:`~scatterscan.estimate.fit.multi.fit_points`),
started from the matching's quick joint fit where the model matched the trails
(:meth:`FitEstimator.ranker`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from ..beam.pairing import Ranker
from ..detect.trail import Trail2D, dilate
from ..detect.trails import band_half_width_px, or_band
from ..errors import ShotError
from ..geometry.camera import Camera
from ..geometry.lines import Line3D
from ..geometry.primitives import Surfaces, box_intervals
from ..io.report import FitEstimate, JointFitInfo, LobeInfo, OtherBeamInfo, RegionInfo, ScreenInfo
from ..threads import per_camera_or_raise
from .base import Estimate, JointStart, ShotData, ShotEstimates
from .fit.multi import fit_points, rank_assignments
from .fit.point import TrailLine, fit_point
from .fit.types import FitResult, FitSettings, FitView
from .screen_depth import DepthSettings, ScreenDepth, fit_with_screen_depths
from .screens import Screens, screen_faces, spot_hidden

__all__ = ["FitEstimator", "excluded_pixels", "hidden_spots", "other_beam_band", "refit_without_other_beam"]

#: Points on the chi-square curve that ``report.json`` keeps (every k-th of the scan).
CURVE_POINTS = 200


def excluded_pixels(mask: NDArray[np.bool_], trails: list[Trail2D], margin_px: int) -> NDArray[np.bool_]:
    """A camera's pixels left out of the fit: its object mask dilated by ``margin_px``, and
    the bands of ``trails``."""
    m = np.ascontiguousarray(mask, bool)
    if margin_px > 0:  # on the masks' bytes (0 or 1; a dilation keeps them so)
        k = 2 * margin_px + 1
        ex = cv2.dilate(m.view(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        ex = ex.view(bool)
    else:
        ex = m.copy()
    for tr in trails:
        or_band(ex, tr)
    return ex


def camera_spot_hidden(data: ShotData, trails: dict[str, Trail2D], n: str) -> bool:
    """Whether camera ``n``'s spot is hidden: not where the mask holds pixels saturated in
    every exposure, or far brighter than the trail."""
    mask = data.masks.masks[n]
    if n in data.saturated and bool(np.any(data.saturated[n] & mask)):
        return False
    if n not in trails:
        return True
    tr = trails[n]
    return spot_hidden(data.images[n], mask, tr.trail_mask, trail_box=tr.mask_slices)


def hidden_spots(data: ShotData, hidden: list[bool]) -> tuple[Screens | None, list[dict]]:
    """The screens that hide the spot from the cameras where ``hidden`` (in the order of
    ``data.images``), from the masks, and their info per camera; None when no spot is
    hidden (or one camera)."""
    names = list(data.images)
    if not (any(hidden) and len(names) >= 2):
        return None, []
    return screen_faces(
        [data.cameras[n] for n in names], [data.masks.masks[n] for n in names], hidden, data.box,
        margins_px=[data.masks.margin_px(n) for n in names])


def _screen_info(info: list[dict], depth: ScreenDepth | None) -> list[ScreenInfo]:
    """The report's screens, with each face's fitted depth offset where it was kept."""
    out = []
    for d in info:
        off = depth.offsets_mm.get(d["camera"]) if depth is not None and depth.kept else None
        out.append(ScreenInfo(**d, depth_offset_mm=off))
    return out


def other_beam_band(cam: Camera, P: NDArray, direction: NDArray, box: tuple[NDArray, NDArray],
                    shape: tuple[int, int], half_width_px: float) -> NDArray[np.bool_]:
    """The pixels within ``half_width_px`` (rounded up) of the image of the beam leaving
    ``P`` along ``direction`` to the tank wall: the 1 px polyline through 64 projected
    points (the view rays may be refracted and the lens distorted), dilated by a disc on
    its bounding box."""
    s_far = float(box_intervals(P, direction, *box)[1])
    s = np.linspace(0.0, max(s_far, 0.0), 64)
    uv = cam.project(P[None, :] + s[:, None] * direction[None, :])
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    line = np.zeros(shape, np.uint8)
    if len(uv) >= 2:
        cv2.polylines(line, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], False, 1)
    band = line.view(bool)
    rows, cols = np.nonzero(band)
    if rows.size == 0:
        return band
    r = int(np.ceil(half_width_px))
    bb = (slice(max(rows.min() - r, 0), rows.max() + r + 1),
          slice(max(cols.min() - r, 0), cols.max() + r + 1))
    band[bb] = dilate(band[bb], r)
    return band


@dataclass(frozen=True)
class _OneBeam:
    """The inputs of one beam's fit (what a refit repeats)."""

    views: list[FitView]
    beam: Line3D
    t_range: tuple[float, float]
    screens: Surfaces | None
    lines: list[TrailLine]


def refit_without_other_beam(res: FitResult, fit: _OneBeam, data: ShotData, trails: dict[str, Trail2D],
                             settings: FitSettings) -> tuple[FitResult, OtherBeamInfo]:
    """The glossy fit again with the image of the spot's other beam left out.

    A mirror-like spot sends a reflected beam (with the beam read as the incident one;
    read as a mirror's reflected beam, the other one is the incident beam): both leave the
    spot along ``b - 2 (b.n) n`` for the fitted normal ``n``. Its trail is left out of the
    fit where it was detected; where it was not (too short, faint or cut by the mask in
    that view), its light is in the fit's pixels and no term of the model explains it.
    Its predicted band (:func:`~scatterscan.detect.trails.band_half_width_px` of the
    camera's trail FWHM) is added to every camera's excluded pixels and the fit repeated;
    the new fit is kept when its reduced chi-square is lower. Returns the fit kept and what
    was done."""
    n = np.asarray(res.normal, float)
    b = fit.beam.direction
    d = b - 2.0 * float(b @ n) * n
    bands = {}
    new_views = []
    for v in fit.views:
        name = v.camera.name
        w = trails[name].width_px if name in trails else 2.0
        band = other_beam_band(v.camera, res.point, d, data.box, v.excluded.shape, band_half_width_px(w))
        bands[name] = int(np.count_nonzero(band & ~v.excluded))
        new_views.append(FitView(v.camera, v.image, v.excluded | band))
    try:
        new = fit_point(new_views, fit.beam, fit.t_range, data.medium, data.box, surfaces=fit.screens,
                        settings=settings, trails=fit.lines)
    except ValueError:
        return res, OtherBeamInfo(direction=[float(x) for x in d], excluded_px=bands,
                                  reduced_chi2_before=res.reduced_chi2, kept=False)
    kept = bool(new.reduced_chi2 < res.reduced_chi2)
    return (new if kept else res), OtherBeamInfo(direction=[float(x) for x in d], excluded_px=bands,
                                                 reduced_chi2_before=res.reduced_chi2, kept=kept)


def _fit_report(res: FitResult, names: list[str], hidden: list[bool], screens: list[ScreenInfo],
                other: OtherBeamInfo | None, disagreement: float) -> FitEstimate:
    step = max(1, res.t_grid.size // CURVE_POINTS)
    lobe = None if res.lobe is None else LobeInfo(**res.lobe)
    rc = res.regions
    regions = None if rc is None else RegionInfo(q=rc.q, dof=rc.dof, p_value=rc.p_value, tau_mm=rc.tau_mm,
                                                pixel_mm=rc.pixel_mm, model_mm=rc.model_mm, labels=rc.labels,
                                                t_mm=rc.t_mm, sigma_mm=rc.sigma_mm)
    return FitEstimate(t_mm=res.t, reduced_chi2=res.reduced_chi2, chi2=res.chi2, dof=res.dof,
                       normal=res.normal.tolist(), m=res.m.tolist(), per_camera_t_mm=res.per_camera_t,
                       disagreement_mm=disagreement, sigma_mm=res.t_sigma, n_pixels=res.n_pixels,
                       noise_gain=res.noise_gain,
                       spot_hidden=dict(zip(names, hidden, strict=True)) if hidden else {},
                       screens=screens, glossy=res.glossy, lobe=lobe, joint=res.joint,
                       t_grid=res.t_grid[::step].tolist(), chi2_grid=res.chi2_grid[::step].tolist(),
                       other_beam=other, regions=regions, double_fraction=res.double_fraction, double=res.double)


def _estimate(res: FitResult, disagreement: float, report: FitEstimate) -> Estimate:
    rc = res.regions
    return Estimate(res.point, res.reduced_chi2, res.t_sigma, disagreement, report, reduced_chi2=res.reduced_chi2,
                    tau_mm=None if rc is None else rc.tau_mm, agreement_p=None if rc is None else rc.p_value,
                    pixel_mm=None if rc is None else rc.pixel_mm, model_mm=None if rc is None else rc.model_mm)


def _disagreement(res: FitResult) -> float:
    ts = list(res.per_camera_t.values())
    return float(np.ptp(ts)) if len(ts) > 1 else float("nan")


@dataclass(frozen=True)
class FitEstimator:
    """The model fit (``--model fit``).

    Attributes
    ----------
    fit : FitSettings
    mask_margin_px : int
        Dilation of the object masks before their pixels are left out.
    refit_chi2 : float
        A glossy fit above this reduced chi-square is repeated without the band of the
        spot's other beam (:func:`refit_without_other_beam`).
    joint_rounds : int
        Several beams: most rounds of their joint fit (0: each beam alone).
    """

    fit: FitSettings = field(default_factory=FitSettings)
    mask_margin_px: int = 2
    refit_chi2: float = 3.0
    joint_rounds: int = 8
    #: the depth fit of the screens that hide the spot (:mod:`~scatterscan.estimate.screen_depth`);
    #: None: the visual hull's faces as they are
    screen_depth: DepthSettings | None = field(default_factory=DepthSettings)
    name: str = "fit"

    def estimate(self, data: ShotData) -> ShotEstimates:
        """One estimate per beam (see the module docstring).

        Raises
        ------
        ShotError
            ``no_fit``: no pixel to fit near the beam(s).
        """
        if len(data.targets) == 1:
            return ShotEstimates([self._one(data)])
        return self._joint(data)

    # --------------------------------------------------------------- one beam
    def _one(self, data: ShotData) -> Estimate:
        target = data.targets[0]
        assert target.beam is not None and target.t_range is not None
        trails = target.beam.trails
        names = list(data.images)

        def prepare(n: str) -> tuple[FitView, bool]:  # per camera, in threads
            own = [trails[n]] if n in trails else []
            ex = excluded_pixels(data.masks.masks[n], own + data.others.get(n, []), self.mask_margin_px)
            return FitView(data.cameras[n], data.images[n], ex), camera_spot_hidden(data, trails, n)

        prepared = per_camera_or_raise(prepare, names)
        hidden = [prepared[n][1] for n in names]
        screens, info = hidden_spots(data, hidden)
        one = _OneBeam([prepared[n][0] for n in names], target.beam.line, target.t_range,
                       None if screens is None else screens.surfaces,
                       [TrailLine(data.cameras[n], tr) for n, tr in trails.items()])
        try:
            res, one, depth = self._fit(one, data, screens, info)
        except ValueError as e:
            raise ShotError("no_fit", str(e)) from None
        screen_info = _screen_info(info, depth)
        other = None
        if res.glossy and not res.reduced_chi2 <= self.refit_chi2:
            res, other = refit_without_other_beam(res, one, data, trails, self.fit)
        dis = _disagreement(res)
        report = _fit_report(res, names, hidden, screen_info, other, dis)
        if depth is not None:
            report = report.model_copy(update={"screen_chi2_hull": depth.chi2_hull,
                                               "screen_sigma_inflation": depth.sigma_inflation})
        return _estimate(res, dis, report)

    def _fit(self, one: _OneBeam, data: ShotData, screens: Screens | None, info: list[dict]
             ) -> tuple[FitResult, _OneBeam, ScreenDepth | None]:
        """One beam's fit, with the screens' depth fitted where they stand in for what hides
        the spot (:attr:`screen_depth`); ``one`` with the screens the fit kept."""
        if screens is None or self.screen_depth is None:
            res = fit_point(one.views, one.beam, one.t_range, data.medium, data.box,
                            surfaces=one.screens, settings=self.fit, trails=one.lines)
            return res, one, None
        res, surfaces, depth = fit_with_screen_depths(one.views, one.beam, one.t_range, data.medium,
                                                      data.box, screens, info, self.fit, one.lines,
                                                      self.screen_depth)
        return res, replace(one, screens=surfaces), depth

    # --------------------------------------------------------- several beams
    def joint_views(self, data: ShotData) -> tuple[list[FitView], Surfaces | None]:
        """Every camera's view with all the shot's trails left out, and the screens that
        hide the spots (from each camera's brightest trail)."""
        views = []
        for n in data.images:
            ex = excluded_pixels(data.masks.masks[n], [], self.mask_margin_px)
            for tr in data.trails.found.get(n, []):
                or_band(ex, tr)
            views.append(FitView(data.cameras[n], data.images[n], ex))
        first = {n: v[0] for n, v in data.trails.found.items()}
        hidden = [camera_spot_hidden(data, first, n) for n in data.images]
        screens = hidden_spots(data, hidden)[0]
        return views, None if screens is None else screens.surfaces

    def ranker(self, data: ShotData) -> Ranker:
        """Ranks the assignments of trails to beams by the model
        (:func:`~scatterscan.estimate.fit.multi.rank_assignments` over :meth:`joint_views`)."""
        views, screens = self.joint_views(data)

        def rank(lines, ranges, assignments):
            ranking, fit = rank_assignments(views, lines, ranges, assignments, data.medium, data.box,
                                            screens, self.fit)
            start = None if fit["results"] is None else JointStart(fit["results"], fit["move_mm"],
                                                                   fit["independent_t_mm"])
            return ranking, start

        return rank

    def _joint(self, data: ShotData) -> ShotEstimates:
        views, screens = self.joint_views(data)
        live = [k for k, tg in enumerate(data.targets) if tg.t_range is not None]
        out = [Estimate.failed(tg.error or ShotError("no_trail", "no trail of this beam found"))
               for tg in data.targets]
        if not live:
            return ShotEstimates(out)
        start = data.start
        use = (start is not None and len(start.results) == len(live) and self.joint_rounds > 0)
        try:
            results, info = fit_points(views, [data.targets[k].beam.line for k in live],  # type: ignore[union-attr]
                                       [data.targets[k].t_range for k in live], data.medium, data.box,  # type: ignore[misc]
                                       surfaces=screens, settings=self.fit, rounds=self.joint_rounds,
                                       start=start.results if use else None,  # type: ignore[union-attr]
                                       start_move_mm=start.move_mm if use else float("inf"))  # type: ignore[union-attr]
        except ValueError as e:
            raise ShotError("no_fit", str(e)) from None
        if use:
            info["start"] = "the matching's quick joint fit"
            info["start_t_mm"] = info["independent_t_mm"]
            info["independent_t_mm"] = start.independent_t_mm  # type: ignore[union-attr]
        inflation = info.get("sigma_inflation", [1.0] * len(live))
        names = list(data.images)
        for k, res, f in zip(live, results, inflation, strict=True):
            dis = _disagreement(res)
            rep = _fit_report(res, names, [], [], None, dis).model_copy(update={"sigma_inflation": f})
            out[k] = _estimate(res, dis, rep)
        return ShotEstimates(out, JointFitInfo(**info))
