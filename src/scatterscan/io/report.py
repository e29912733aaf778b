"""The schema of ``report.json``: what a reconstruction reports about every shot.

One pydantic model per noun of the data flow. The reconstruction builds these from its
stage objects and writes them (:func:`write_report`); the HTML report, the benchmarks
and :func:`read_report` read them back through the same models, so a key is named in
one place. ``docs/report.md`` describes the file for users.

A shot has ``beams``, one entry per laser beam (``n_beams`` of them, one for an
ordinary shot): its 3D line, candidate range, estimate and status. The shot's
``status`` is ``ok`` when every beam's point is, ``partial`` when some are, else the
first failure. Numbers are floats; a value the reconstruction could not compute is
``null``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from ..fileutil import atomic_write_text

__all__ = [
    "REPORT_FORMAT",
    "MaskInfo",
    "TrailInfo",
    "LineInfo",
    "TankInfo",
    "MediumInfo",
    "MediumFromTrail",
    "ScanMedium",
    "LobeInfo",
    "OtherBeamInfo",
    "ScreenInfo",
    "FitEstimate",
    "RegionInfo",
    "SigmaInfo",
    "PaperCamera",
    "PaperEstimate",
    "MirrorEstimate",
    "Estimate",
    "BeamReport",
    "JointFitInfo",
    "MatchingInfo",
    "ShotReport",
    "ScanReport",
    "read_report",
    "report_text",
    "write_report",
]

#: The ``format`` of ``report.json``.
REPORT_FORMAT = "scatterscan-results/2"


def _null_is_nan(v: Any) -> Any:
    return float("nan") if v is None else v


#: A float that JSON's ``null`` reads back as NaN (NaN is written as ``null``).
Real = Annotated[float, BeforeValidator(_null_is_nan)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MaskInfo(_Model):
    """How a camera's object mask was made (``masks.<camera>``)."""

    source: Literal["file", "subtraction"]
    fraction: Real
    file: str | None = None
    #: background subtraction: its statistic, noise, threshold and morphology
    method: str | None = None
    statistic: str | None = None
    sigma: float | None = None
    centre: float | None = None
    k_sigma: float | None = None
    threshold: float | None = None
    raw_fraction: float | None = None
    open_px: int | None = None
    close_px: int | None = None
    margin_px: int = 0


class TrailInfo(_Model):
    """A trail found in one image (image coordinates, px)."""

    point: list[Real]
    direction: list[Real]
    start: list[Real]
    end: list[Real]
    width_px: Real
    hough_votes: int
    residual_rms_px: Real
    #: not found in the image: a known beam's projection (its band left out of the fit)
    predicted: bool = False


class LineInfo(_Model):
    """A beam's 3D line and how it was found (mm)."""

    source: Literal["manifest", "two-view"]
    point: list[Real]
    direction: list[Real]
    #: each camera's visible trail as an interval of the beam parameter
    spans: dict[str, list[Real]] = {}
    #: each camera's largest distance between its trail's view rays and the line
    ray_gap_mm: dict[str, Real] = {}
    cameras: list[str] = []
    #: two-view lines through refracted or distorted rays: the line fitted to the rays
    ray_fit_rms_px: float | None = None
    #: several unknown beams: the distance between the two trails' ends along the line
    end_gap_mm: float | None = None


class TankInfo(_Model):
    """The medium box used (mm)."""

    min: list[Real]
    max: list[Real]
    source: Literal["manifest", "paper default"]


class MediumInfo(_Model):
    """The medium the estimators used."""

    sigma_t: Real
    albedo: Real
    g: Real
    source: Literal["manifest", "paper default"]


class MediumFromTrail(_Model):
    """``sigma_t`` (and ``g``) measured from one shot's trail, or why not."""

    sigma_t: float | None = None
    sigma_t_std: float | None = None
    g: float | None = None
    g_std: float | None = None
    g_estimated: bool | None = None
    reduced_chi2: float | None = None
    n_slices: int | None = None
    usable: bool = False
    mirror_shot: bool = False
    note: str | None = None
    error: str | None = None


class ScanMedium(_Model):
    """The scan's ``sigma_t`` (and ``g``) from its shots' usable estimates."""

    sigma_t: float | None
    sigma_t_std: float | None = None
    sigma_t_spread: float | None = None
    g: float | None = None
    g_std: float | None = None
    n_shots: int
    n_rejected: int
    note: str | None = None


class LobeInfo(_Model):
    """The glossy model's fitted lobe."""

    normal: list[Real]
    exponent: Real
    amplitude: Real
    beam: Literal["incident", "reflected"]
    sigma_inflation: float | None


class OtherBeamInfo(_Model):
    """The glossy fit repeated without the image of the spot's other beam."""

    direction: list[Real]
    excluded_px: dict[str, int]
    reduced_chi2_before: Real
    kept: bool


class ScreenInfo(_Model):
    """The occluders inferred from one camera's mask (hidden spots)."""

    camera: str
    #: a camera whose spot is seen: no triangles
    triangles: int | None = None
    #: a camera whose spot is hidden: its visual-hull faces, planar and curved, and the
    #: hull points they were found from
    planar_faces: int | None = None
    curved_triangles: int | None = None
    face_points: int | None = None
    #: the fitted offset of the face along the camera's rays (mm, away from the camera
    #: where positive) from where the visual hull put it; None: the hull's face
    depth_offset_mm: float | None = None


class RegionInfo(_Model):
    """Whether the image's regions agree about the point (the fit's test of its model)."""

    q: Real
    dof: int
    p_value: Real
    tau_mm: Real
    #: one pixel of the beam's image at the point, mm along the beam
    pixel_mm: Real | None = None
    #: the point's model term: the random-effects standard error beyond the fixed-effect one
    model_mm: Real | None = None
    labels: list[str]
    t_mm: list[Real]
    sigma_mm: list[Real]


class SigmaInfo(_Model):
    """The point's 1-sigma parts (mm) and its 3 x 3 covariance (mm^2): ``total_mm`` is
    along the beam, ``hypot(stat_mm, model_mm)`` (``points.csv``'s ``sigma_mm``); ``beam_mm``
    is across it, the RMS of the beam's part of ``covariance``; ``calibration_mm`` the RMS of
    the calibration's part (None: the scan has no calibration covariance)."""

    total_mm: float | None
    stat_mm: float | None
    model_mm: float | None
    beam_mm: float | None
    calibration_mm: float | None = None
    covariance: list[list[Real]]


class FitEstimate(_Model):
    """The model fit's estimate (``--model fit``)."""

    model: Literal["fit"] = "fit"
    t_mm: Real
    reduced_chi2: Real
    chi2: Real
    dof: int
    normal: list[Real]
    m: list[Real]
    per_camera_t_mm: dict[str, Real]
    disagreement_mm: float | None
    sigma_mm: float | None
    n_pixels: dict[str, int]
    noise_gain: dict[str, Real]
    spot_hidden: dict[str, bool] = {}
    screens: list[ScreenInfo] = []
    #: the chi-square with the visual hull's faces, where their depth was fitted
    screen_chi2_hull: float | None = None
    #: the screens' depth fit: the point's width over the width with the faces held fixed
    screen_sigma_inflation: float | None = None
    glossy: bool = False
    lobe: LobeInfo | None = None
    joint: dict[str, Real] = {}
    t_grid: list[Real] = []
    chi2_grid: list[Real] = []
    other_beam: OtherBeamInfo | None = None
    regions: RegionInfo | None = None
    #: the light scattered twice over the single-scattered halo (``double_scattering =
    #: "auto"``), and whether the fit modelled it
    double_fraction: float | None = None
    double: bool = False
    #: several beams: how much the joint fit widened this beam's sigma
    sigma_inflation: float | None = None


class PaperCamera(_Model):
    """One camera's best candidate of the paper's score."""

    uv: list[Real]
    score: Real
    ray_gap_mm: Real
    n_candidates: int
    falloff: str


class PaperEstimate(_Model):
    """The paper's score (``--model paper``)."""

    model: Literal["paper"] = "paper"
    per_camera: dict[str, PaperCamera]
    disagreement_mm: float | None
    fusion: str


class MirrorEstimate(_Model):
    """Where a mirror's incident and reflected trails cross."""

    model: Literal["mirror"] = "mirror"
    mode: Literal["two-view", "ray-plane"]
    uv: dict[str, list[Real]]
    reprojection_px: dict[str, Real]
    sigma_mm: float | None
    #: NaN (null) where the two views cannot tell the beams apart, and in ``ray-plane`` mode
    normal: list[Real]
    ray_gap_mm: float | None
    disagreement_mm: float | None
    trails: dict[str, list[int]]


#: An estimate, told apart by its ``model``.
Estimate = Annotated[FitEstimate | PaperEstimate | MirrorEstimate, Field(discriminator="model")]


class BeamReport(_Model):
    """One beam of a shot: its line, range, estimate and status."""

    beam: int
    status: str = "ok"
    reason: str | None = None
    #: the cameras whose trail of this beam was found
    trail_cameras: list[str] = []
    line: LineInfo | None = None
    #: where the line failed but a mirror's crossing did not need it
    line_error: str | None = None
    candidates_t_mm: list[Real] | None = None
    estimate: Estimate | None = None
    #: the point's uncertainty, in parts
    sigma: SigmaInfo | None = None
    #: a ``poor_fit`` or ``suspect`` point, kept here (not in ``points.csv``)
    point_rejected: list[Real] | None = None


class JointFitInfo(_Model):
    """The joint fit of several beams' halos."""

    rounds: int
    moves_mm: list[Real]
    independent_t_mm: list[Real]
    #: whether the rounds stopped on the tolerance (or on the searches' own fixed point),
    #: not on their number; None where the report does not say
    converged: bool | None = None
    newton_mm: list[Real] = []
    sigma_inflation: list[Real] = []
    n_pixels: dict[str, int] = {}
    start: str | None = None
    start_t_mm: list[Real] | None = None


class MatchingInfo(_Model):
    """How several beams' trails were matched across the cameras."""

    by: Literal["known beams (lasers)", "geometry", "model fit"]
    cameras: list[str] = []
    assignments: int | None = None
    losses: list[Real] | None = None
    #: by the model: the chosen assignment and those fitted alike (1-based, as ``losses``)
    chosen: int | None = None
    fitted: list[int] | None = None
    #: by the model: the chosen one's loss below its closest fitted rival's, in noise units
    #: (``beam.pairing.Ranking.lead``; None: no rival was fitted)
    lead: Real | None = None
    #: by the model: the lead the choice needed (``beam.pairing.MATCH_EVIDENCE`` of the run)
    lead_needed: Real | None = None
    #: by the model: the beams (0-based, in the matched order) whose pairing a close rival
    #: contests, with the reason their points are ``suspect``
    doubted: dict[int, str] = {}


class ShotReport(_Model):
    """Everything the reconstruction reports about one shot (``shots[]``)."""

    shot: str
    status: str
    reason: str | None = None
    n_beams: int = 1
    timings_s: dict[str, Real] = {}
    #: every trail found per camera, brightest first
    trails: dict[str, list[TrailInfo]] = {}
    #: the index (in ``trails``) of each beam's trail per camera
    beam_trails: list[dict[str, int]] = []
    medium: MediumInfo | None = None
    tank: TankInfo | None = None
    medium_from_scan: MediumFromTrail | None = None
    matching: MatchingInfo | None = None
    joint_fit: JointFitInfo | None = None
    beams: list[BeamReport] = []

    def beam(self, k: int = 1) -> BeamReport | None:
        """Beam ``k`` (1-based), or None when the shot failed before its beams."""
        return next((b for b in self.beams if b.beam == k), None)

    @property
    def estimate(self) -> FitEstimate | PaperEstimate | MirrorEstimate | None:
        """The first beam's estimate (the shot's, for an ordinary shot)."""
        b = self.beam(1)
        return None if b is None else b.estimate


class ScanReport(_Model):
    """``report.json``: the settings, the masks, every shot and the scan's medium."""

    format: Literal["scatterscan-results/2"] = REPORT_FORMAT
    scan: str
    settings: dict[str, Any]
    masks: dict[str, MaskInfo]
    shots: list[ShotReport] = []
    medium_from_scan: ScanMedium | None = None

    def shot(self, shot_id: str) -> ShotReport:
        """The report of ``shot_id``.

        Raises
        ------
        KeyError
            No such shot.
        """
        for s in self.shots:
            if s.shot == shot_id:
                return s
        raise KeyError(shot_id)


def _finite(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def report_text(report: ScanReport) -> str:
    """``report`` as ``report.json``'s text (NaN as null, 2-space indent)."""
    return json.dumps(_finite(report.model_dump(mode="json")), indent=2, allow_nan=False,
                      ensure_ascii=False) + "\n"


def write_report(path: str | os.PathLike[str], report: ScanReport) -> Path:
    """Write ``report`` to ``path`` atomically."""
    return atomic_write_text(path, report_text(report))


def read_report(path: str | os.PathLike[str]) -> ScanReport:
    """Read ``report.json`` through the schema.

    Raises
    ------
    ValueError
        The file is not a ``scatterscan-results/2`` report (the message names the file
        and the first wrong key).
    """
    p = Path(path)
    try:
        return ScanReport.model_validate_json(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{p}: not a scatterscan report ({first})") from None
