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

from ..detect.trail import Trail2D
from ..errors import ShotError
from ..geometry.camera import Camera
from ..geometry.lines import (
    Line3D,
    backproject_line,
    closest_point_on_line,
    fit_line_to_rays,
    intersect_planes,
    ray_line_closest,
)
from ..io.report import LineInfo
from ..io.scan import Laser

__all__ = ["Beam", "beam_from_trails", "beam_line", "lateral_covariance", "two_view_line", "MANIFEST_GAP_PX"]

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
    """

    line: Line3D
    source: Literal["manifest", "two-view"]
    trails: dict[str, Trail2D]
    spans: dict[str, list[float]]
    ray_gap_mm: dict[str, float]
    cameras: list[str] = field(default_factory=list)
    ray_fit_rms_px: float | None = None
    end_gap_mm: float | None = None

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
    if np.dot(b - a, trails[n0].direction) < 0:
        line = Line3D(line.point, -line.direction)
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
    return Beam(line, source, dict(trails), spans, gaps, names, rms)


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


def lateral_covariance(beam: Beam, cams: dict[str, Camera], point: NDArray) -> NDArray[np.float64]:
    """The 3 x 3 covariance (mm^2) of where the beam passes ``point``, from its trails' fits.

    Each of the two cameras' trail lines has a 1-sigma offset ``rms / sqrt(n)`` and slope
    ``rms sqrt(12 / n) / L`` (:func:`~scatterscan.detect.trail.line_sigma_px`'s model); the
    line is recomputed with each moved by a small step, and the covariance is the sum of
    the squared shifts of its closest point to ``point``, scaled to the 1-sigma of each
    parameter (first order). A manifest's beam has no trail error: zeros.
    """
    P = np.asarray(point, float)
    out = np.zeros((3, 3))
    if beam.source != "two-view" or len(beam.cameras) < 2:
        return out
    for n in beam.cameras[:2]:
        tr = beam.trails[n]
        m = max(int(tr.n_samples), 2)
        rms = max(float(tr.residual_rms_px), 1e-3)
        for offset, angle, sigma in ((0.1, 0.0, rms / np.sqrt(m)),
                                     (0.0, 1e-4, rms * np.sqrt(12.0 / m) / max(tr.length_px, 1.0))):
            moved = dict(beam.trails)
            moved[n] = _shifted(tr, offset, angle)
            try:
                line, _ = two_view_line(cams, moved, beam.cameras[:2])
            except ValueError:
                continue
            X = line.at(float(line.param(P)))
            step = (np.asarray(X, float).reshape(3) - P) / (offset + angle)
            out += sigma**2 * np.outer(step, step)
    return out
