"""What an estimator takes and gives: a shot's data in, one :class:`Estimate` per beam out.

Three estimators implement :class:`Estimator`: the model fit
(:class:`~scatterscan.estimate.fit_estimator.FitEstimator`, the default), the paper's score
(:class:`~scatterscan.estimate.paper_estimator.PaperEstimator`) and a mirror's trail
crossing (:class:`~scatterscan.estimate.mirror.MirrorEstimator`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ..beam.line import Beam
from ..detect.mask import ObjectMasks
from ..detect.trails import TrailSearch
from ..errors import ShotError
from ..geometry.camera import Camera
from ..io.report import FitEstimate, JointFitInfo, MirrorEstimate, PaperEstimate
from ..physics.medium import Medium
from .fit.types import FitResult

__all__ = ["BeamTarget", "Estimate", "Estimator", "JointStart", "ShotData", "ShotEstimates"]


@dataclass(frozen=True)
class JointStart:
    """A quick joint fit of several beams (the matching's, by the model) to start from.

    Attributes
    ----------
    results : list of FitResult
        One per matched beam, in their order.
    move_mm : float
        How far it may be from a finer fit's points (its last round's largest move).
    independent_t_mm : list of float
        Each beam's fit alone, as the joint fit reports it.
    """

    results: list[FitResult]
    move_mm: float
    independent_t_mm: list[float]


@dataclass(frozen=True)
class BeamTarget:
    """One beam of a shot as the estimators get it: its line and where its point may lie.

    ``beam`` is None where no trail of this beam was found; ``t_range`` is None where the
    line has no candidate point (``error`` says why). A mirror's crossing needs neither.
    ``doubt`` is why its trails' pairing is in doubt (several unknown beams matched by
    the model, :func:`scatterscan.beam.pairing.doubted_pairs`), None where it is not.
    """

    beam: Beam | None
    t_range: tuple[float, float] | None
    error: ShotError | None = None
    doubt: str | None = None


@dataclass(frozen=True)
class ShotData:
    """Everything the stages before the estimate found in one shot.

    Attributes
    ----------
    shot : str
    cameras : dict
        ``name -> Camera`` of every camera of the scan.
    images : dict
        ``name -> (H, W)`` radiance (float32 or float64) of the cameras with an image.
    saturated : dict
        ``name -> (H, W) bool``: pixels saturated in every exposure.
    masks : ObjectMasks
    trails : TrailSearch
        Every trail found per camera.
    targets : list of BeamTarget
        One per beam of the shot.
    others : dict
        ``name -> [Trail2D, ...]``: the trails that are no beam of the shot (e.g. a
        mirror's reflected beam), left out of a fit.
    medium : Medium
    box : (min, max)
        The medium box, mm.
    """

    shot: str
    cameras: dict[str, Camera]
    images: dict[str, NDArray]
    saturated: dict[str, NDArray[np.bool_]]
    masks: ObjectMasks
    trails: TrailSearch
    targets: list[BeamTarget]
    medium: Medium
    box: tuple[NDArray[np.float64], NDArray[np.float64]]
    others: dict[str, list] = field(default_factory=dict)
    #: several beams matched by the model: the matching's quick joint fit
    start: JointStart | None = None

    @property
    def image_cameras(self) -> dict[str, Camera]:
        """The cameras with an image in this shot."""
        return {n: self.cameras[n] for n in self.images}


@dataclass(frozen=True)
class Estimate:
    """One beam's reflecting point, or why there is none.

    Attributes
    ----------
    point : (3,) ndarray or None
        mm; None where ``status`` is not ``ok``.
    score : float
        The estimator's figure of merit (``points.csv``'s ``score``): the fit's reduced
        chi-square, the paper's mean score, the mirror's largest reprojection (px).
    sigma_mm : float
        1-sigma uncertainty along the beam (NaN where unknown).
    disagreement_mm : float
        Spread of the cameras' own estimates along the beam (NaN with one camera).
    report : FitEstimate, PaperEstimate or MirrorEstimate
        What ``report.json`` gives about it.
    status : str
        ``ok`` or a short reason (e.g. ``no_fit``).
    reason : str, optional
    reduced_chi2 : float, optional
        The model fit's reduced chi-square (a status of ``poor_fit`` above a threshold).
    tau_mm, agreement_p, pixel_mm, model_mm : float, optional
        The model fit's regions: the spread of their minima beyond their noise, the
        p-value of their agreement, one pixel of the beam's image in mm (a status of
        ``suspect``: :func:`scatterscan.estimate.uncertainty.suspect`), and what their
        spread adds to the point's uncertainty (its model term).
    """

    point: NDArray[np.float64] | None
    score: float
    sigma_mm: float
    disagreement_mm: float
    report: FitEstimate | PaperEstimate | MirrorEstimate | None
    status: str = "ok"
    reason: str | None = None
    reduced_chi2: float | None = None
    #: the model fit's regions: their between-region spread (mm), the p-value of their
    #: agreement and the beam's mm per pixel (:mod:`scatterscan.estimate.fit.consistency`);
    #: None where not measured
    tau_mm: float | None = None
    agreement_p: float | None = None
    pixel_mm: float | None = None
    model_mm: float | None = None

    @classmethod
    def failed(cls, error: ShotError) -> Estimate:
        """No point: ``error``'s status and reason."""
        return cls(None, float("nan"), float("nan"), float("nan"), None, error.status, str(error))


@dataclass(frozen=True)
class ShotEstimates:
    """An estimator's answer for a shot: one :class:`Estimate` per beam, and the joint fit
    of several beams (None for one)."""

    beams: list[Estimate]
    joint_fit: JointFitInfo | None = None


class Estimator(Protocol):
    """Finds the reflecting point of each beam of a shot."""

    #: ``report.json``'s name of the estimator (``fit``, ``paper``, ``mirror``)
    name: str

    def estimate(self, data: ShotData) -> ShotEstimates:
        """One :class:`Estimate` per ``data.targets`` (a failure is an estimate's status).

        Raises
        ------
        ShotError
            The whole shot cannot be estimated.
        """
        ...
