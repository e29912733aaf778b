"""The 3D beam of a calibration shot from two calibrated views.

The same steps as the reconstruction (:mod:`scatterscan.beam`), with the same
functions: each view's trail is found by :func:`scatterscan.detect.trail.detect_trail`,
back-projected to the plane of view rays holding it
(:func:`scatterscan.geometry.lines.backproject_line`), and the two planes meet in the
beam (:func:`scatterscan.geometry.lines.intersect_planes`). The beam is oriented along
the light's travel (the trail's direction, from where it enters toward the object),
and its ``point`` is the middle of what the first camera sees of it. Images and masks
of a scan are read by the reconstruction's own :func:`~scatterscan.shot.images.camera_radiance`
and :func:`~scatterscan.detect.mask.scan_masks`.

A calibration shot needs a *lit spot* in each view for the trail's orientation: the
object mask of the scan, or (:func:`spot_mask`) the pixels of the image's brightest
blob, e.g. where the beam meets the tank floor or a target.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..beam.line import two_view_covariance, two_view_line
from ..detect.mask import scan_masks, spot_mask
from ..detect.trail import Trail2D, TrailError, detect_trail
from ..geometry.camera import Camera
from ..geometry.lines import Line3D, line_covariance_at, ray_line_closest
from ..io.hdr import HDRError
from ..io.imageio import ImageError
from ..io.scan import Scan, ScanError
from ..shot.images import camera_radiance
from .errors import CalibrationError

__all__ = ["BeamMeasurement", "beam_from_views", "beam_from_scan", "shot_radiance"]


@dataclass
class BeamMeasurement:
    """A beam measured from two views.

    Attributes
    ----------
    line : Line3D
        The beam, ``direction`` along the light's travel, ``point`` in the middle of the
        first camera's visible trail, mm.
    trails : dict
        ``camera -> Trail2D`` used.
    spans_mm : dict
        ``camera -> (t0, t1)``: the part of ``line`` each camera's trail covers, mm.
    ray_gap_mm : dict
        ``camera -> distance`` between the beam and the view rays of its trail's ends
        (0 for the two cameras that define it; a check for further cameras), mm.
    info : dict
        Anything else worth reporting.
    covariance : (6, 6) ndarray
        The covariance of ``line``'s point and unit direction stacked (mm^2, mm, 1), from
        the two trails' fits (:func:`~scatterscan.beam.line.two_view_covariance`, as the
        reconstruction's own two-view beams); a manifest ``laser``'s ``covariance``.
    """

    line: Line3D
    trails: dict[str, Trail2D]
    spans_mm: dict[str, tuple[float, float]]
    ray_gap_mm: dict[str, float]
    info: dict[str, Any] = field(default_factory=dict)
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.zeros((6, 6)))

    @property
    def sigma_lateral_mm(self) -> float:
        """The RMS (``sqrt`` of the trace) of where the beam passes its point, across it."""
        return float(np.sqrt(max(np.trace(line_covariance_at(self.line, self.covariance, self.line.point)), 0.0)))

    @property
    def sigma_angle_mrad(self) -> float:
        """The RMS of the direction's error (``sqrt`` of the trace of its block), mrad."""
        return 1e3 * float(np.sqrt(max(np.trace(self.covariance[3:, 3:]), 0.0)))

    def row(self) -> dict[str, float]:
        """``px, py, pz, dx, dy, dz``, the length seen and the 1-sigma across the beam and
        of its direction, for CSV output."""
        p, d = self.line.point, self.line.direction
        lengths = [b - a for a, b in self.spans_mm.values()]
        return {"px": float(p[0]), "py": float(p[1]), "pz": float(p[2]), "dx": float(d[0]),
                "dy": float(d[1]), "dz": float(d[2]), "seen_mm": float(min(lengths)),
                "sigma_lateral_mm": self.sigma_lateral_mm, "sigma_angle_mrad": self.sigma_angle_mrad}

    def laser(self) -> dict[str, Any]:
        """The beam as a manifest ``laser`` entry: ``origin``, ``direction`` and (extension)
        ``covariance``."""
        return {"origin": [float(x) for x in self.line.point],
                "direction": [float(x) for x in self.line.direction],
                "covariance": self.covariance.tolist()}


def beam_from_views(images: Mapping[str, ArrayLike], cameras: Mapping[str, Camera],
                    masks: Mapping[str, ArrayLike] | None = None, *, use: Sequence[str] | None = None
                    ) -> BeamMeasurement:
    """Measure a beam from the trails in two (or more) calibrated views.

    Parameters
    ----------
    images : mapping
        ``camera name -> linear radiance image``.
    cameras : mapping
        ``camera name -> Camera``.
    masks : mapping, optional
        ``camera name -> object mask`` (where the trail ends); default :func:`spot_mask`.
    use : sequence of str, optional
        The two cameras that define the beam (default the first two with a trail).
        Trails of further cameras are checked against it (``ray_gap_mm``).

    Returns
    -------
    BeamMeasurement

    Raises
    ------
    CalibrationError
        A camera without a trail (naming it and why), fewer than two trails, or
        parallel planes (the views see the beam from the same direction).
    """
    names = [n for n in images if n in cameras]
    missing = [n for n in images if n not in cameras]
    if missing:
        raise CalibrationError(f"no camera named {', '.join(missing)}")
    trails: dict[str, Trail2D] = {}
    for n in names:
        img = np.asarray(images[n], dtype=np.float64)
        m = np.asarray(masks[n], bool) if masks is not None and n in masks else spot_mask(img)
        try:
            trails[n] = detect_trail(img, m)
        except TrailError as e:
            raise CalibrationError(f"{n}: {e.reason}: {e}") from None
    pair = list(use) if use is not None else names[:2]
    if len(pair) < 2 or any(p not in trails for p in pair):
        raise CalibrationError(f"a beam needs trails in two views, got {', '.join(trails) or 'none'}")
    a, b = pair[:2]
    ca = cameras[a]
    try:
        line, _ = two_view_line(dict(cameras), trails, [a, b])
    except ValueError as e:
        raise CalibrationError(f"{a} and {b}: {e}") from None
    # orient along the travel seen by camera a
    p0, p1 = ca.project(line.at(np.array([0.0, 100.0])))
    if np.dot(p1 - p0, trails[a].direction) < 0:
        line = Line3D(line.point, -line.direction)
    spans, gaps = {}, {}
    for n, tr in trails.items():
        X, gap = ray_line_closest(line, cameras[n], np.array([tr.start, tr.end]))
        t = line.param(X)
        spans[n] = (float(min(t)), float(max(t)))
        gaps[n] = float(np.max(gap))
    # the point: the middle of camera a's visible part
    ta = spans[a]
    line = Line3D(line.at(0.5 * (ta[0] + ta[1])), line.direction)
    spans = {n: (s0 - 0.5 * (ta[0] + ta[1]), s1 - 0.5 * (ta[0] + ta[1])) for n, (s0, s1) in spans.items()}
    cov = two_view_covariance(dict(cameras), trails, [a, b], line)
    return BeamMeasurement(line, trails, spans, gaps, {"cameras": [a, b]}, cov)


def beam_from_scan(scan_dir: str | Path, shot_id: str, *, use: Sequence[str] | None = None
                   ) -> BeamMeasurement:
    """Measure the beam of one shot of a scan folder (its cameras must be calibrated).

    The object masks are the scan's (mask files or background subtraction); a camera
    without either uses :func:`spot_mask`.

    Raises
    ------
    CalibrationError
        Unknown shot, unreadable images, or as :func:`beam_from_views`.
    """
    from ..io.scan import ScanError, load_scan

    try:
        scan = load_scan(scan_dir)
    except ScanError as e:
        raise CalibrationError(str(e)) from None
    images, masks = shot_radiance(scan, shot_id)
    meas = beam_from_views(images, {c.name: c for c in scan.cameras()}, masks or None, use=use)
    meas.info["shot"] = shot_id
    return meas


def shot_radiance(scan: Scan, shot_id: str) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.bool_]]]:
    """A calibration shot's radiance per camera (float64) and the scan's object masks of
    those cameras (none where the scan has neither mask files nor room-light images).

    Raises
    ------
    CalibrationError
        Unknown shot or unreadable images.
    """
    if shot_id not in scan.shot_ids:
        raise CalibrationError(f"{scan.manifest_path}: no shot {shot_id!r} (shots: {', '.join(scan.shot_ids)})")
    cams = {c.name: c for c in scan.cameras()}
    try:
        masks = scan_masks(scan).masks
    except ScanError:
        masks = {}
    images = {}
    for n, f in scan.shot_files(shot_id).items():
        try:
            images[n] = np.asarray(camera_radiance(scan, f, cams[n]).radiance, dtype=np.float64)
        except (ImageError, HDRError) as e:
            raise CalibrationError(str(e)) from None
    return images, {n: masks[n] for n in images if n in masks}
