"""A beam's 3D line: given (the manifest's ``laser``), or where two views' trail planes meet.

Two cameras' trails each back-project to a plane of view rays (orthographic cameras
through flat walls, or pinholes without walls and distortion); the beam is their
intersection. Where a camera's rays through a line are no plane (a pinhole behind a
refracting wall, a distorted lens), that line is then refined to the one closest to the
rays through both trails (:func:`~scatterscan.geometry.lines.fit_line_to_rays`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..detect.trail import Trail2D, line_fit_sigmas
from ..errors import ShotError
from ..geometry.camera import Camera
from ..geometry.lines import (
    Line3D,
    backproject_line,
    closest_point_on_line,
    fit_line_to_rays,
    intersect_planes,
    line_covariance_at,
    ray_line_closest,
)
from ..io.report import LineInfo
from ..io.scan import Laser

__all__ = ["Beam", "beam_from_trails", "beam_line", "lateral_covariance", "two_view_covariance",
           "two_view_line", "MANIFEST_GAP_PX"]

#: A known beam's trail may lie at most this many pixels (at the beam's point) from the
#: manifest's ``laser``: else the laser or the cameras are wrong (``beam_mismatch``).
MANIFEST_GAP_PX = 20.0


@dataclass(frozen=True)
class Beam:
    """A beam's 3D line, oriented along its travel, and the trails that show it.

    Attributes
    ----------
    line : Line3D
    source : {"manifest", "two-view"}
    trails : dict
        ``camera name -> Trail2D`` of this beam.
    spans : dict
        ``camera name -> [t0, t1]``: the camera's visible trail on the line (mm, sorted).
    ray_gap_mm : dict
        ``camera name ->`` the largest distance of its trail's end rays from the line.
    cameras : list of str
        Two-view: the two cameras whose trails give the line.
    ray_fit_rms_px : float, optional
        Two-view through rays that are no plane: the residual of the refined line.
    end_gap_mm : float, optional
        Several unknown beams: how far apart the two trails' ends lie along the line.
    covariance : (6, 6) ndarray, optional
        A manifest's laser's ``covariance`` of ``line``'s point and direction (as
        oriented here); None for a two-view line (:func:`two_view_covariance`) or an
        exact laser.
    """

    line: Line3D
    source: Literal["manifest", "two-view"]
    trails: dict[str, Trail2D]
    spans: dict[str, list[float]]
    ray_gap_mm: dict[str, float]
    cameras: list[str] = field(default_factory=list)
    ray_fit_rms_px: float | None = None
    end_gap_mm: float | None = None
    covariance: NDArray[np.float64] | None = None

    def info(self) -> LineInfo:
        """The line as ``report.json`` gives it."""
        return LineInfo(source=self.source, point=self.line.point.tolist(),
                        direction=self.line.direction.tolist(), spans=self.spans,
                        ray_gap_mm=self.ray_gap_mm, cameras=self.cameras,
                        ray_fit_rms_px=self.ray_fit_rms_px, end_gap_mm=self.end_gap_mm)


def laser_line(laser: Laser) -> Line3D:
    """The manifest's ``laser`` as a line (unit direction)."""
    d = np.asarray(laser.direction, float)
    return Line3D(np.asarray(laser.origin, float), d / np.linalg.norm(d))


def end_point(cam: Camera, tr: Trail2D) -> NDArray[np.float64]:
    """A point on the view ray through the trail's end, inside the tank (the point of the
    two planes' intersection is taken nearest to it)."""
    o, d = cam.rays(np.asarray(tr.end, float))
    if cam.wall is not None:  # the ray starts on the tank wall: take a point inside
        return o + 300.0 * d
    return o + 4000.0 * d if cam.model == "orthographic" else o + 1000.0 * d


def planar_rays(cam: Camera) -> bool:
    """Whether the view rays through an image line form a plane (else: fit the beam)."""
    if cam.model == "orthographic":
        return True  # parallel rays stay parallel through flat walls
    return cam.wall is None and not np.any(cam.dist != 0)


def refine_line(beam: Line3D, cams: list[Camera], trails: list[Trail2D],
                n: int = 32) -> tuple[Line3D, float]:
    """The beam meeting every view ray through the visible trails (residuals in px)."""
    os_, ds, ws = [], [], []
    for cam, tr in zip(cams, trails, strict=True):
        f = np.linspace(0.0, 1.0, n)[:, None]
        uv = tr.start + f * (tr.end - tr.start)
        o, d = cam.rays(uv)
        X, _ = closest_point_on_line(beam, o, d)
        os_.append(o)
        ds.append(d)
        ws.append(cam.image_length(X, 1.0))
    return fit_line_to_rays(np.concatenate(os_), np.concatenate(ds), np.concatenate(ws), beam)


def two_view_line(cams: dict[str, Camera], trails: dict[str, Trail2D],
                  names: list[str]) -> tuple[Line3D, float | None]:
    """The line where the first two of ``names``' trail planes meet (refined where their
    rays are no plane), and the refined line's ray residual (px; None unrefined).

    Raises
    ------
    ValueError
        The planes are parallel (the views see the beam from the same direction).
    """
    a, b = names[:2]
    planes = [backproject_line(cams[n], trails[n].point, trails[n].direction) for n in (a, b)]
    line = intersect_planes(planes[0], planes[1], near=end_point(cams[a], trails[a]))
    if all(planar_rays(cams[n]) for n in (a, b)):
        return line, None
    return refine_line(line, [cams[a], cams[b]], [trails[a], trails[b]])


def beam_line(cams: dict[str, Camera], trails: dict[str, Trail2D], laser: Laser | None,
              shot_id: str) -> tuple[Line3D, str, list[str], float | None]:
    """The beam's line (not yet oriented): ``laser``'s, or from the first two trails.

    Returns
    -------
    line, source, cameras, ray_fit_rms_px

    Raises
    ------
    ShotError
        ``no_beam``: one trail and no laser; ``beam_mismatch``: parallel planes.
    """
    if laser is not None:
        return laser_line(laser), "manifest", [], None
    names = list(trails)
    if len(names) < 2:
        raise ShotError("no_beam", f"shot {shot_id}: one camera needs the shot's `laser` "
                        "(the beam is unknown)")
    try:
        line, rms = two_view_line(cams, trails, names)
    except ValueError as e:
        raise ShotError("beam_mismatch", f"shot {shot_id}: {e}") from None
    return line, "two-view", names[:2], rms


def beam_from_trails(cams: dict[str, Camera], trails: dict[str, Trail2D], laser: Laser | None,
                     shot_id: str, gap_tol: float) -> Beam:
    """The 3D beam of ``trails`` (one per camera): ``laser``'s line or the two views'.

    The line is oriented along the beam's travel as the first camera sees it; the
    cameras' visible trails must cover overlapping parts of a two-view line (up to
    ``gap_tol`` of the shorter one), and lie within :data:`MANIFEST_GAP_PX` of a
    manifest's line.

    Raises
    ------
    ShotError
        ``no_beam`` or ``beam_mismatch`` (the message says why).
    """
    line, source, names, rms = beam_line(cams, trails, laser, shot_id)
    n0 = next(iter(trails))
    a, b = cams[n0].project(line.at(np.array([0.0, 100.0])))
    cov = None if laser is None or laser.covariance is None else np.array(laser.covariance, float)
    if np.dot(b - a, trails[n0].direction) < 0:
        line = Line3D(line.point, -line.direction)
        if cov is not None:  # the direction's sign flips: so do its cross terms with the point
            flip = np.diag([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
            cov = flip @ cov @ flip
    spans, gaps = {}, {}
    for n, tr in trails.items():
        X, gap = ray_line_closest(line, cams[n], np.array([tr.start, tr.end]))
        spans[n] = sorted(line.param(X).tolist())
        gaps[n] = float(np.max(gap))
    if len(spans) >= 2 and source == "two-view":
        (a0, a1), (b0, b1) = list(spans.values())[:2]
        overlap = min(a1, b1) - max(a0, b0)
        shorter = min(a1 - a0, b1 - b0)
        if overlap < -gap_tol * shorter:
            raise ShotError("beam_mismatch", f"shot {shot_id}: the trails of "
                            f"{' and '.join(spans)} cover different parts of the 3D beam "
                            f"(gap {-overlap:.1f} mm)")
    elif source == "manifest":
        for n, g in gaps.items():
            px = float(cams[n].image_length(line.point, 1.0))
            if g * px > MANIFEST_GAP_PX:
                raise ShotError("beam_mismatch", f"shot {shot_id}: the trail in {n} is "
                                f"{g:.1f} mm from the manifest's laser")
    return Beam(line, source, dict(trails), spans, gaps, names, rms, covariance=cov)


def _shifted(tr: Trail2D, offset_px: float, angle_rad: float) -> Trail2D:
    """``tr``'s line moved by ``offset_px`` along its normal and turned by ``angle_rad``
    about its point (its ends moved with it)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    d = np.array([c * tr.direction[0] - s * tr.direction[1], s * tr.direction[0] + c * tr.direction[1]])
    n = np.array([-d[1], d[0]])
    p = tr.point + offset_px * tr.normal

    def moved(x: NDArray) -> NDArray:
        return p + float((x - tr.point) @ tr.direction) * d

    return replace(tr, point=p, direction=d, normal=n, start=moved(tr.start), end=moved(tr.end))


def two_view_covariance(cams: dict[str, Camera], trails: dict[str, Trail2D], names: list[str],
                        line: Line3D) -> NDArray[np.float64]:
    """The 6 x 6 covariance of ``line``'s point and unit direction (the line of the first
    two of ``names``' trails), from its trails' fits
    (:func:`~scatterscan.detect.trail.line_fit_sigmas`).

    Each trail line is moved by a small step of its offset and of its angle, the line
    recomputed (:func:`two_view_line`), and the moved line's point taken nearest to
    ``line.point`` and its direction on ``line``'s side; the covariance is the sum of
    the outer products of those changes per unit step, scaled to each parameter's
    1-sigma (first order)."""
    out = np.zeros((6, 6))
    for n in names[:2]:
        tr = trails[n]
        sig_offset, sig_angle = line_fit_sigmas(tr.residual_rms_px, tr.n_samples, tr.length_px)
        for offset, angle, sigma in ((0.1, 0.0, sig_offset), (0.0, 1e-4, sig_angle)):
            moved = dict(trails)
            moved[n] = _shifted(tr, offset, angle)
            try:
                other, _ = two_view_line(cams, moved, names[:2])
            except ValueError:
                continue
            d = other.direction if float(other.direction @ line.direction) >= 0 else -other.direction
            p = other.at(float(other.param(line.point)))
            step = np.concatenate([p - line.point, d - line.direction]) / (offset + angle)
            out += sigma**2 * np.outer(step, step)
    return out


def lateral_covariance(beam: Beam, cams: dict[str, Camera], point: NDArray) -> NDArray[np.float64]:
    """The 3 x 3 covariance (mm^2) of where the beam passes ``point``, across it
    (:func:`~scatterscan.geometry.lines.line_covariance_at`): a two-view line's from its
    trails' fits (:func:`two_view_covariance`), a manifest's laser's from its
    ``covariance`` (zeros for a laser without one)."""
    P = np.asarray(point, float)
    if beam.source == "manifest":
        if beam.covariance is None:
            return np.zeros((3, 3))
        return line_covariance_at(beam.line, beam.covariance, P)
    if len(beam.cameras) < 2:
        return np.zeros((3, 3))
    return line_covariance_at(beam.line, two_view_covariance(cams, beam.trails, beam.cameras, beam.line), P)
