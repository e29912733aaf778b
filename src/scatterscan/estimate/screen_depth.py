"""The depth of the screens that hide the spot, fitted to the shadow they cast on the halo.

The masks fix an occluder's outline in the image of the camera it hides the spot from,
not its depth: the visual hull (:mod:`~scatterscan.estimate.screens`) only bounds it,
and where the other cameras' image frames cut the hull, the face lies at a frame's edge.
The occluder's depth sets the shadow it casts on the light the spot sends into the
medium, and so where the halo seen above it is dark: on the `plate-occluded` benchmark
scene a face 5-20 mm off its sheet puts the point 5 mm along the beam
(``benchmarks/independent.md``). Here each hidden camera's planar face becomes a
parameter, its offset along that camera's rays (the outline in the image, and so the
hidden spot, stay), fitted with the point: Nelder-Mead over ``(t, offsets)`` on a seeded
subset of the fit's pixels, each offset within the tank and in front of the spot; then
the full fit (:func:`~scatterscan.estimate.fit.fit_point`) with the faces moved, kept
where its chi-square is lower than the hull's. The faces' depths trade off against the
point, so the kept fit's width along the beam (the faces held fixed) is widened to the
marginal one, ``sqrt(H_tt (H^-1)_tt)`` of the subset's loss in ``(t, offsets)`` by central
differences, as the glossy lobe's is (:attr:`ScreenDepth.sigma_inflation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry.lines import Line3D
from ..geometry.primitives import Surfaces
from ..physics.medium import Medium
from .fit import FitProblem, FitResult, FitSettings, FitView, TrailLine, fit_point
from .fit.curvature import marginal_widening
from .screens import Screens

__all__ = ["DepthSettings", "ScreenDepth", "fit_with_screen_depths"]


@dataclass(frozen=True)
class DepthSettings:
    """Settings of the screens' depth fit.

    Attributes
    ----------
    pixels : int
        Pixels per camera of the Nelder-Mead search (a seeded subset of the fit's).
    evaluations : int
        At most this many evaluations of the loss in that search.
    start_step_mm : float
        The start simplex's step of each face's offset (the point's is the fit's coarse
        step).
    margin_mm : float
        A face stays this far in front of the spot it hides.
    """

    pixels: int = 1000
    evaluations: int = 100
    start_step_mm: float = 10.0
    margin_mm: float = 2.0


@dataclass(frozen=True)
class ScreenDepth:
    """What the depth fit did: each hidden camera's face offset (mm along its rays, away
    from the camera where positive), the chi-square with the hull's faces and with the
    moved ones, and whether the moved ones were kept."""

    offsets_mm: dict[str, float]
    chi2_hull: float
    chi2: float
    kept: bool
    #: the kept fit's width along the beam over the width with the faces held fixed (1:
    #: not widened, the hull's faces kept or the loss's Hessian not positive)
    sigma_inflation: float = 1.0


def _planar_faces(screens: Screens, info: list[dict]) -> list[int]:
    """The cameras whose face is planar (a few triangles: a sheet)."""
    return [i for i in screens.faces()
            if info[i].get("planar_faces") and not info[i].get("curved_triangles")]


def fit_with_screen_depths(views: list[FitView], beam: Line3D, t_range: tuple[float, float],
                           medium: Medium, box, screens: Screens, info: list[dict],
                           settings: FitSettings, trails: list[TrailLine] | None,
                           depth: DepthSettings = DepthSettings()
                           ) -> tuple[FitResult, Surfaces, ScreenDepth | None]:
    """:func:`~scatterscan.estimate.fit.fit_point` with the hidden cameras' planar faces
    moved in depth to where the halo's shadow puts them (see the module docstring).

    ``screens`` and ``info`` are :func:`~scatterscan.estimate.screens.screen_faces`' for
    the cameras of ``views`` (in that order). Returns the fit kept, the blockers it was
    made with, and what the depth fit did (None where no face is planar).
    """
    res = fit_point(views, beam, t_range, medium, box, surfaces=screens.surfaces, settings=settings,
                    trails=trails)
    faces = _planar_faces(screens, info)
    if not faces or not np.linalg.norm(res.m) > 0:
        return res, screens.surfaces, None
    search = _Search(views, beam, t_range, medium, box, screens, faces, settings, depth, res)
    offsets = search.run()
    names = [v.camera.name for v in views]
    surfaces = screens.shifted(offsets)
    moved = fit_point(views, beam, t_range, medium, box, surfaces=surfaces, settings=settings,
                      trails=trails)
    kept = bool(moved.chi2 < res.chi2)
    inflation = search.inflation(moved.t, offsets[faces]) if kept else 1.0
    report = ScreenDepth({names[i]: float(offsets[i]) for i in faces}, float(res.chi2),
                         float(moved.chi2), kept, inflation)
    if not kept:
        return res, screens.surfaces, report
    return moved.widened(inflation), surfaces, report


#: central-difference steps of the marginal width: the point's (mm, the fit's fine step
#: times this) and each face's offset (mm)
_HESS_T_STEPS = 2.0
_HESS_OFFSET_MM = 1.0


class _Search:
    """The subset's loss over ``(t, offsets of faces)``: its Nelder-Mead minimum from the
    hull's fit, and the marginal width's inflation there."""

    def __init__(self, views, beam, t_range, medium, box, screens: Screens, faces: list[int],
                 settings: FitSettings, depth: DepthSettings, res: FitResult) -> None:
        seg = beam.at(np.asarray(t_range, float))
        self.prob = FitProblem(views, beam, seg, medium, (np.asarray(box[0]), np.asarray(box[1])),
                               screens.surfaces, settings).subset(depth.pixels)
        self.screens, self.faces, self.settings, self.depth = screens, faces, settings, depth
        self.t_range, self.res = t_range, res
        self.bounds = [(float(t_range[0]), float(t_range[1]))]
        self.bounds += [screens.depth_range(i, res.point, box, depth.margin_mm) for i in faces]
        self.m_start = np.asarray(res.m, float)

    def offsets_of(self, x: NDArray) -> NDArray:
        out = np.zeros(len(self.screens.cameras))
        out[self.faces] = x[1:]
        return out

    def loss(self, x: NDArray) -> float:
        prob = self.prob.with_surfaces(self.screens.shifted(self.offsets_of(x)))
        chi, m = prob.evaluate(float(x[0]), self.m_start)[:2]
        if np.linalg.norm(m) > 0:
            self.m_start = np.asarray(m, float)
        return float(chi)

    def run(self) -> NDArray:
        """The offsets found (zero for the cameras without a planar face)."""
        from scipy.optimize import minimize

        x0 = np.concatenate([[self.res.t], np.zeros(len(self.faces))])
        simplex = [x0]
        for k in range(x0.size):
            x = x0.copy()
            step = self.settings.coarse_step_mm if k == 0 else self.depth.start_step_mm
            lo, hi = self.bounds[k]
            x[k] = x[k] + step if x[k] + step <= hi else x[k] - step
            simplex.append(x)
        out = minimize(self.loss, x0, method="Nelder-Mead", bounds=self.bounds,
                       options={"initial_simplex": np.array(simplex), "maxfev": self.depth.evaluations,
                                "xatol": 0.1 * self.settings.fine_step_mm, "fatol": 0.1})
        return self.offsets_of(out.x)

    def inflation(self, t: float, offsets: NDArray) -> float:
        """``sqrt(H_tt (H^-1)_tt)`` of the loss at ``(t, offsets)`` (>= 1; 1 where the
        Hessian is not positive definite)."""
        x0 = np.concatenate([[t], np.asarray(offsets, float)])
        h = np.array([_HESS_T_STEPS * self.settings.fine_step_mm] + [_HESS_OFFSET_MM] * len(offsets))
        H = _hessian(self.loss, x0, h)
        try:
            widening = marginal_widening(H)
        except np.linalg.LinAlgError:
            return 1.0
        return 1.0 if widening is None else float(max(1.0, widening[0]))


def _hessian(f, x0: NDArray, h: NDArray) -> NDArray:
    """The Hessian of ``f`` at ``x0`` by central differences of steps ``h``."""
    n = x0.size
    f0 = f(x0)
    H = np.zeros((n, n))
    e = np.diag(h)
    for i in range(n):
        H[i, i] = (f(x0 + e[i]) - 2.0 * f0 + f(x0 - e[i])) / h[i] ** 2
        for j in range(i):
            H[i, j] = H[j, i] = (f(x0 + e[i] + e[j]) - f(x0 + e[i] - e[j]) - f(x0 - e[i] + e[j])
                                 + f(x0 - e[i] - e[j])) / (4.0 * h[i] * h[j])
    return H
