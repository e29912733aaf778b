"""The model fit's inputs, settings and result (``docs/estimator-fit.md``)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ...constants import HALO_RADIUS_MM, REL_FLOOR
from ...geometry.camera import Camera
from .consistency import RegionCheck, widened

__all__ = ["FitView", "FitSettings", "FitResult"]


@dataclass
class FitView:
    """One camera's data for the fit.

    Parameters
    ----------
    camera : Camera
    image : (H, W) ndarray
        Linear radiance, float32 (an HDR's, not copied) or float64; its values are read
        as float64.
    excluded : (H, W) bool ndarray
        Pixels not to fit (object mask, trail band, invalid pixels).
    """

    camera: Camera
    image: NDArray[np.floating]
    excluded: NDArray[np.bool_]


@dataclass(frozen=True)
class FitSettings:
    """Settings of the model fit (defaults documented in ``docs/estimator-fit.md``)."""

    coarse_step_mm: float = 2.0
    #: pixels per camera of the coarse scan (a seeded subset of the fit's pixels; the fine
    #: scan and the parabola use all): it only has to find the minimum's basin
    coarse_pixels: int = 1000
    #: Gauss-Legendre nodes per ray of the coarse scan (0: ``n_nodes``); the fine scan
    #: and the parabola use ``n_nodes``
    coarse_nodes: int = 8
    fine_step_mm: float = 0.25
    fine_halfwidth_mm: float = 3.0
    n_pixels: int = 3000
    radius_mm: float = HALO_RADIUS_MM
    n_nodes: int = 12
    rel_floor: float = REL_FLOOR
    huber: float = 3.0
    irls: int = 3
    #: at most this many passes of the clamp's active set (:meth:`FitProblem.evaluate_point`)
    clamp_passes: int = 12
    #: the clamp's active set is settled when the direction of ``m`` moves by less than
    #: this in ``1 - cos`` between passes (1e-7: 0.026 deg). Where a camera sees the
    #: surface edge-on, the clamp's plane is a sharp edge of the halo: 1e-3 (2.6 deg) in
    #: at most 4 passes stops 1.9 deg off and puts the point up to 0.9 mm off on the
    #: `sweep` (``docs/estimator-fit.md``, "When the clamp has settled")
    clamp_tol: float = 1e-7
    #: ``clamp_tol`` and ``clamp_passes`` of the coarse scan, which only finds the basin
    coarse_clamp_tol: float = 1e-3
    coarse_clamp_passes: int = 4
    #: a start of the active set stops when its ``m`` comes this close (``1 - cos``) to the
    #: direction another start settled on (:meth:`FitProblem.evaluate`)
    clamp_stop_tol: float = 1e-3
    #: the glossy model's starting exponents (the best at the Lambertian point starts the
    #: fit of the exponent; :mod:`scatterscan.estimate.fit.glossy`); ``()``: no glossy model
    gloss_exponents: tuple[float, ...] = (10.0, 50.0, 200.0)
    #: the Lambertian fit's reduced chi-square above which the glossy model is tried
    gloss_trigger: float = 3.0
    seed: int = 0
    #: add light scattered twice to the model (``docs/estimator-fit.md``, "Double
    #: scattering"): its basis is computed at the single-scattering fit's point on
    #: ``double_pixels`` pixels per camera (interpolated to the others), held fixed in a
    #: new search within ``double_halfwidth_mm``, recomputed at the new point up to
    #: ``double_rounds`` times while the point moves more than ``fine_step_mm``.
    #: ``"auto"``: where the light scattered twice is at least ``rel_floor`` of the
    #: single-scattered halo on the fit's pixels (:meth:`FitProblem.double_fraction`, at
    #: the single-scattering fit's point): a missing term larger than the noise model's
    #: own relative floor moves the point, a smaller one is within it
    double_scattering: bool | Literal["auto"] = "auto"
    #: pixels per camera on which ``"auto"`` measures the fraction
    double_probe_pixels: int = 40
    #: refine the point off the beam, jointly with the beam (``docs/estimator-fit.md``,
    #: "Joint refinement"): the halo's chi-square (rescaled to a reduced chi-square of 1)
    #: plus each camera's trail-line term, minimised over the point in 3D from the fit's
    #: point (Nelder-Mead, at most ``joint_evals`` evaluations); needs the trails. Off by
    #: default: measured, it helps only where the halo model is off (``benchmarks/joint.md``)
    joint_beam: bool = False
    joint_evals: int = 40
    double_pixels: int = 400
    double_halfwidth_mm: float = 10.0
    double_rounds: int = 2

    def with_coarse_clamp(self) -> FitSettings:
        """These settings with the coarse scan's clamp (``coarse_clamp_tol``,
        ``coarse_clamp_passes``): for searches that only screen, the coarse scan's and
        the short joint fits that rank several beams' trail pairings."""
        return replace(self, clamp_tol=self.coarse_clamp_tol, clamp_passes=self.coarse_clamp_passes)


@dataclass
class FitResult:
    """Outcome of :func:`fit_point`.

    ``t_sigma`` is the 1-sigma uncertainty of ``t`` (mm along the beam): the width of the
    chi-square parabola at its minimum (``Delta chi2 = 1``) with the noise model rescaled
    to a reduced chi-square of 1; NaN when the minimum lies at the end of the search.
    """

    t: float
    point: NDArray[np.float64]
    m: NDArray[np.float64]
    normal: NDArray[np.float64]
    chi2: float
    dof: int
    t_grid: NDArray[np.float64]
    chi2_grid: NDArray[np.float64]
    per_camera_t: dict[str, float] = field(default_factory=dict)
    n_pixels: dict[str, int] = field(default_factory=dict)
    noise_gain: dict[str, float] = field(default_factory=dict)
    glossy: bool = False
    t_sigma: float = float("nan")
    #: the glossy model's fitted lobe (``normal``, ``exponent``, ``amplitude``, ``beam``,
    #: ``sigma_inflation``; :mod:`scatterscan.estimate.fit.glossy`) when it won; None otherwise
    lobe: dict | None = None
    #: the joint refinement: the point's distance from the beam (mm), its move from the
    #: fit's point on the beam (mm), the objective before and after; empty when not run
    joint: dict = field(default_factory=dict)
    #: whether the image's regions agree about the point (:mod:`~scatterscan.estimate.fit.consistency`)
    regions: RegionCheck | None = None
    #: the light scattered twice over the single-scattered halo on the fit's pixels (at
    #: the single-scattering point), where measured; and whether the fit modelled it
    double_fraction: float | None = None
    double: bool = False

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / max(self.dof, 1)

    def widened(self, factor: float) -> FitResult:
        """This result with ``t_sigma`` times ``factor`` (where it is finite) and the
        regions' widths with it (:func:`~scatterscan.estimate.fit.consistency.widened`):
        the width with other parameters held (a glossy lobe, the screens' depth, the other
        beams) widened to the marginal one."""
        return replace(self, t_sigma=self.t_sigma * factor if np.isfinite(factor) else self.t_sigma,
                       regions=widened(self.regions, factor))
