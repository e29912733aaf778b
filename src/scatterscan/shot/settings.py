"""The reconstruction's settings, one frozen object (``report.json`` records them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

from ..estimate.fit.types import FitSettings
from ..estimate.paper.ratio import RatioSettings

__all__ = ["MODELS", "Model", "ReconstructSettings"]

Model = Literal["fit", "paper"]
#: The estimators ``--model`` may name.
MODELS: tuple[str, ...] = get_args(Model)


@dataclass(frozen=True)
class ReconstructSettings:
    """Settings of the reconstruction.

    Parameters
    ----------
    model : {"fit", "paper"}
        The estimator: the forward-model fit (default) or the paper's ratio score.
    mask_margin_px : int
        Dilation of the object mask before its pixels are excluded from the fit.
    candidate_margin_mm : float
        Candidates start this far before the trail's visible end.
    beam_gap_tol : float
        Two cameras' trails must cover overlapping parts of the 3D beam, up to this
        fraction of the shorter one (else ``beam_mismatch``).
    max_trails : int
        Trails looked for per image (the beam, and e.g. a mirror's reflected beam,
        which is masked out of the fit); a shot of ``N`` beams looks for ``N - 1`` more.
    max_reduced_chi2 : float
        A model fit worse than this is status ``poor_fit`` (its point stays in
        ``report.json``): the forward model does not explain the images.
    estimate_medium : bool
        Also estimate ``sigma_t`` (and ``g`` where measurable) from the trail's decay
        along the beam (``medium_from_scan`` per shot and for the scan in
        ``report.json``); the estimators keep using the manifest's medium.
    refraction : bool
        With a ``[tank]``, view rays are refracted through the walls (Snell's law);
        False assumes straight rays (``--no-refraction``, to measure what it costs).
    joint_rounds : int
        Shots with several beams: most rounds of the joint fit of their halos after
        each beam's independent fit (0: independent fits only, each beam's model
        lacking the others' halos).
    mirror : bool
        With ``model="fit"``: where an image shows the incident and a reflected beam's
        trails crossing in the object mask (a mirror-like target), the point is their
        crossing (:mod:`scatterscan.estimate.mirror`) rather than the halo fit
        (``--no-mirror``: always the halo fit).
    screen_depth : bool
        With ``model="fit"``: where the masks' visual hull stands in for what hides the
        spot, fit each planar face's depth to the shadow it casts on the halo
        (:mod:`scatterscan.estimate.screen_depth`; ``--no-screen-depth``: the hull's faces).
    fit : FitSettings
        Settings of the model fit.
    ratio : RatioSettings
        Settings of the paper's score (``model="paper"``), e.g. its fall-off law
        (``falloff``: ``"1/k"`` or ``"exact"``, ``reconstruct --falloff``).

    Raises
    ------
    ValueError
        ``model`` is not one of :data:`MODELS`, or a count is out of range.
    """

    model: Model = "fit"
    mask_margin_px: int = 2
    candidate_margin_mm: float = 10.0
    beam_gap_tol: float = 0.5
    max_trails: int = 2
    max_reduced_chi2: float = 3.0
    estimate_medium: bool = True
    refraction: bool = True
    joint_rounds: int = 8
    mirror: bool = True
    screen_depth: bool = True
    fit: FitSettings = field(default_factory=FitSettings)
    ratio: RatioSettings = field(default_factory=RatioSettings)

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model: must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.max_trails < 1:
            raise ValueError(f"max_trails: must be >= 1, got {self.max_trails}")
        if self.mask_margin_px < 0 or self.joint_rounds < 0:
            raise ValueError("mask_margin_px and joint_rounds must be >= 0")
