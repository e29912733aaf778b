"""The default estimator's fit of one beam: the point on the beam whose halo explains the
images (``docs/estimator-fit.md``).

:func:`fit_point` runs the search along the beam (:func:`~scatterscan.estimate.fit.search.search`)
with the Lambertian model; where that fit is poor, the glossy model
(:mod:`~scatterscan.estimate.fit.glossy`); optionally double scattering, and a joint
refinement of the point and the beam (:func:`refine_jointly`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ...detect.trail import Trail2D
from ...geometry.camera import Camera
from ...geometry.lines import Line3D
from ...geometry.primitives import Surfaces, empty_surfaces
from ...physics.medium import Medium
from .glossy import glossy_search
from .problem import FitProblem
from .search import search, with_sigma_floor
from .types import FitResult, FitSettings, FitView

__all__ = ["TrailLine", "fit_point", "refine_jointly"]


def fit_point(views: list[FitView], beam: Line3D, t_range: tuple[float, float], medium: Medium,
              box: tuple[NDArray, NDArray], surfaces: Surfaces | None = None,
              settings: FitSettings = FitSettings(),
              trails: list[TrailLine] | None = None) -> FitResult:
    """Find the reflecting point on ``beam`` by fitting the halo model to the images.

    Parameters
    ----------
    views : list of FitView
        Cameras with images and excluded pixels.
    beam : Line3D
        The 3D beam (direction of travel).
    t_range : (float, float)
        Beam parameters (mm) that can hold the point (inside every object mask).
    medium : Medium
        The medium (from the manifest, or the paper's by default).
    box : (lo, hi)
        The medium box (tank inner faces), mm.
    surfaces : Surfaces, optional
        Known blockers of reflected light (e.g. screens).
    settings : FitSettings
    trails : list of TrailLine, optional
        Each camera's trail line with its 1-sigma error, for the joint refinement of the
        point and the beam (``settings.joint_beam``; two cameras or more, as one trail
        leaves the point free along that camera's rays); None: the point stays on the beam.

    Returns
    -------
    FitResult
    """
    surfaces = empty_surfaces() if surfaces is None else surfaces
    t0, t1 = float(t_range[0]), float(t_range[1])
    if not t1 > t0:
        t1 = t0 + settings.coarse_step_mm
    seg = beam.at(np.array([t0, t1]))
    prob = FitProblem(views, beam, seg, medium, (np.asarray(box[0]), np.asarray(box[1])),
                      surfaces, settings)
    # the one search over the whole range may walk past its fine window; the narrowed
    # searches below, and a joint fit's searches with other beams' halos held
    # (:mod:`~scatterscan.estimate.fit.multi`, where a window's end can face another beam's
    # point: walking past there puts a 4-beam shot's point 30 mm off), stay in their windows
    res = search(prob, beam, t0, t1, settings, walk_past=True)
    if settings.gloss_exponents and res.reduced_chi2 > settings.gloss_trigger:
        glossy, glossy_prob = glossy_search(prob, beam, t0, t1, settings, res)
        if glossy.chi2 < res.chi2:
            res, prob = glossy, glossy_prob  # later evaluations are the glossy model's
    fraction = None
    if settings.double_scattering == "auto" and np.linalg.norm(res.m) > 0:
        fraction = prob.double_fraction(res.point, res.m, (np.asarray(box[0], float), np.asarray(box[1], float)))
    use_double = settings.double_scattering is True or (fraction is not None and fraction >= settings.rel_floor)
    if use_double and np.linalg.norm(res.m) > 0:
        # y ~ (G1(t) + G2(t*)) m + c: the double-scattering basis, which varies slowly
        # with t, at the current point t* (clamped with its m), held fixed in a search
        # near t*; recomputed at the new point while the point moves
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        h = settings.double_halfwidth_mm
        for _ in range(max(1, settings.double_rounds)):
            prob = prob.with_double(prob.double_basis(beam.at(res.t), res.m, (lo, hi)))
            new = search(prob, beam, max(t0, res.t - h), min(t1, res.t + h), settings)
            new.glossy, new.lobe = res.glossy, res.lobe
            moved = abs(new.t - res.t)
            res = new
            if moved <= settings.fine_step_mm or np.linalg.norm(res.m) == 0:
                break
    if settings.joint_beam and trails is not None and len(trails) >= 2 and np.linalg.norm(res.m) > 0:
        res = refine_jointly(prob, res, trails, settings)
    res = replace(res, double_fraction=fraction, double=bool(use_double and np.linalg.norm(res.m) > 0))
    return with_sigma_floor(res, [v.camera for v in views], beam.direction)


@dataclass
class TrailLine:
    """A camera and its fitted trail, for the joint refinement: how far a 3D point's
    projection lies from the trail's line, and that line's 1-sigma error there
    (:meth:`scatterscan.detect.trail.Trail2D.line_sigma_px`)."""

    camera: Camera
    trail: Trail2D

    def residual_px(self, X: NDArray) -> float:
        """Signed distance (px) of the projection of ``X`` from the line."""
        return float(self.trail.distance(self.camera.project(X)))

    def sigma_px(self, X: NDArray) -> float:
        """1-sigma error (px) of the line where ``X`` projects."""
        return float(self.trail.line_sigma_px(self.camera.project(X)))


def refine_jointly(prob: FitProblem, res: FitResult, trails: list[TrailLine],
                    settings: FitSettings) -> FitResult:
    """The point refined in 3D, with the beam free within its trails' errors.

    Objective: ``chi2_halo(P) / s + sum_c (r_c(P) / sigma_c)^2`` with ``s`` the fit's
    reduced chi-square at its minimum (the halo's noise model rescaled to it, as for
    ``t_sigma``), ``r_c`` the distance (px) of ``P``'s projection from camera ``c``'s
    trail line and ``sigma_c`` that line's 1-sigma error there: the beam through the
    refined point is the one that both trails and the halo agree on. Minimised by
    Nelder-Mead over ``P`` from the fit's point (start simplex 2 ``t_sigma`` along the
    beam, 2 trail sigmas across it); kept only when it lowers the objective.
    """
    from scipy.optimize import minimize

    dof = max(res.dof, 1)
    scale = max(res.chi2 / dof, 1e-12)
    b = prob.beam.direction
    e1 = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b, e1)
    P0 = res.point.copy()
    # sizes of the start simplex: the uncertainties along and across the beam
    px_mm = min(float(tl.camera.image_length(P0, 1.0)) for tl in trails)
    across = max(max(tl.sigma_px(P0) for tl in trails) / max(px_mm, 1e-9), 1e-3)
    along = 2.0 * res.t_sigma if np.isfinite(res.t_sigma) else settings.fine_step_mm
    along = float(np.clip(along, 0.01, settings.fine_step_mm * 4))
    basis = np.stack([b * along, e1 * 2 * across, e2 * 2 * across])

    def objective(x):
        P = P0 + x @ basis
        # the clamp stays that of the fit's m: the point moves by micrometres
        loss = prob.evaluate_point(P, res.m, passes=1)[0]
        trail = sum((tl.residual_px(P) / tl.sigma_px(P)) ** 2 for tl in trails)
        return loss / scale + trail

    f0 = objective(np.zeros(3))
    simplex = np.vstack([np.zeros(3), np.eye(3)])
    opt = minimize(objective, np.zeros(3), method="Nelder-Mead",
                   options=dict(initial_simplex=simplex, maxfev=settings.joint_evals,
                                xatol=0.02, fatol=0.05))
    info = {"objective_before": float(f0), "objective_after": float(opt.fun),
            "evaluations": int(opt.nfev)}
    if not opt.fun < f0:
        info.update(moved_mm=0.0, off_beam_mm=float(prob.beam.distance(P0)))
        res.joint = info
        return res
    P = P0 + opt.x @ basis
    loss, m, _ = prob.evaluate_point(P, res.m, passes=1)
    nm = np.linalg.norm(m)
    info.update(moved_mm=float(np.linalg.norm(P - P0)), off_beam_mm=float(prob.beam.distance(P)))
    res.joint = info
    res.point = P
    res.t = float(prob.beam.param(P))
    res.chi2 = float(loss)
    res.m = m
    res.normal = m / nm if nm > 0 else res.normal
    return res
