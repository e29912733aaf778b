"""2D/3D lines: planes back-projected from image lines, plane intersection, closest points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .camera import Camera

__all__ = ["Line3D", "Plane", "backproject_line", "intersect_planes", "closest_points",
           "closest_point_on_line", "closest_point_to_lines", "ray_line_closest", "ray_line_distance",
           "fit_line_to_rays", "line_covariance_at"]


@dataclass(frozen=True)
class Plane:
    """The plane ``normal . X = offset`` (unit normal)."""

    normal: NDArray[np.float64]
    offset: float

    def distance(self, X: ArrayLike) -> NDArray[np.float64]:
        """Signed distance of points ``(..., 3)``."""
        return np.asarray(X, dtype=np.float64) @ self.normal - self.offset


@dataclass(frozen=True)
class Line3D:
    """The line ``point + t direction`` (unit direction)."""

    point: NDArray[np.float64]
    direction: NDArray[np.float64]

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Points at parameters ``t`` (mm from ``point``)."""
        return self.point + np.asarray(t, dtype=np.float64)[..., None] * self.direction

    def param(self, X: ArrayLike) -> NDArray[np.float64]:
        """Parameter of the closest point on the line to ``X (..., 3)``."""
        return (np.asarray(X, dtype=np.float64) - self.point) @ self.direction

    def distance(self, X: ArrayLike) -> NDArray[np.float64]:
        """Distance of points ``(..., 3)`` to the line."""
        X = np.asarray(X, dtype=np.float64)
        return np.linalg.norm(X - self.at(self.param(X)), axis=-1)


def backproject_line(camera: Camera, point2d: ArrayLike, dir2d: ArrayLike,
                     span_px: float = 200.0) -> Plane:
    """The plane holding every view ray through an image line.

    Parameters
    ----------
    camera : Camera
        The camera (orthographic or pinhole; with distortion the plane is the one
        through the rays of two points ``span_px`` apart on each side of ``point2d``).
    point2d, dir2d : (2,) array_like
        A point of the image line and its direction, px.
    span_px : float
        Distance of the two points used, px.

    Returns
    -------
    Plane
    """
    p = np.asarray(point2d, float)
    u = np.asarray(dir2d, float)
    u = u / np.linalg.norm(u)
    uv = np.array([p - span_px * u, p + span_px * u])
    o, d = camera.rays(uv)
    pts = np.array([o[0], o[0] + 1000 * d[0], o[1], o[1] + 1000 * d[1]])
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c)
    n = vt[-1]
    return Plane(n, float(n @ c))


def intersect_planes(a: Plane, b: Plane, near: ArrayLike | None = None,
                     min_angle_deg: float = 1.0) -> Line3D:
    """Line of intersection of two planes.

    Parameters
    ----------
    a, b : Plane
    near : (3,) array_like, optional
        The returned ``point`` is the line's closest point to this (default origin).
    min_angle_deg : float
        Planes closer to parallel than this raise ``ValueError``.
    """
    d = np.cross(a.normal, b.normal)
    s = np.linalg.norm(d)
    if s < np.sin(np.radians(min_angle_deg)):
        raise ValueError(f"planes are parallel within {min_angle_deg} deg: no stable intersection")
    d = d / s
    q = np.zeros(3) if near is None else np.asarray(near, float)
    # minimise |X - q|^2 subject to both plane equations (KKT system)
    M = np.zeros((5, 5))
    M[:3, :3] = 2 * np.eye(3)
    M[:3, 3] = a.normal
    M[:3, 4] = b.normal
    M[3, :3] = a.normal
    M[4, :3] = b.normal
    rhs = np.concatenate([2 * q, [a.offset, b.offset]])
    X = np.linalg.solve(M, rhs)[:3]
    return Line3D(X, d)


def closest_points(p1: ArrayLike, d1: ArrayLike, p2: ArrayLike, d2: ArrayLike):
    """Parameters ``(t1, t2)`` of the closest points of lines ``p1 + t1 d1`` and ``p2 + t2 d2``.

    Works on broadcastable ``(..., 3)`` inputs (unit directions); parallel lines give
    ``t1 = 0``.
    """
    p1, d1, p2, d2 = (np.asarray(x, dtype=np.float64) for x in (p1, d1, p2, d2))
    r = p1 - p2
    c = np.sum(d1 * d2, axis=-1)
    e = np.sum(d1 * r, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    den = 1.0 - c * c
    safe = np.abs(den) > 1e-12
    t1 = np.where(safe, (c * f - e) / np.where(safe, den, 1.0), 0.0)
    t2 = f + c * t1
    return t1, t2


def closest_point_on_line(line: Line3D, origin: ArrayLike, direction: ArrayLike):
    """Point of ``line`` closest to the ray ``origin + s direction`` and the gap (mm)."""
    t1, t2 = closest_points(line.point, line.direction, origin, direction)
    X = line.at(t1)
    Y = np.asarray(origin, float) + np.asarray(t2)[..., None] * np.asarray(direction, float)
    return X, np.linalg.norm(X - Y, axis=-1)


def ray_line_closest(line: Line3D, camera: Camera, uv: ArrayLike):
    """3D point on ``line`` seen at pixel ``uv`` (closest approach) and the gap (mm)."""
    o, d = camera.rays(np.asarray(uv, float))
    return closest_point_on_line(line, o, d)


def ray_line_distance(origins: ArrayLike, dirs: ArrayLike, line: Line3D) -> NDArray[np.float64]:
    """Signed shortest distance between rays (as infinite lines) ``(N, 3)`` and ``line``.

    The sign is that of ``(o - line.point) . (d x line.direction)``; rays parallel to
    the line give their (unsigned) distance.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    c = np.cross(d, line.direction)
    s = np.linalg.norm(c, axis=-1)
    r = o - line.point
    par = s < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.where(par, 0.0, np.sum(r * c, axis=-1) / np.where(par, 1.0, s))
    if np.any(par):
        perp = r - (r @ line.direction)[..., None] * line.direction
        dist = np.where(par, np.linalg.norm(perp, axis=-1), dist)
    return dist


def fit_line_to_rays(origins: ArrayLike, dirs: ArrayLike, weights: ArrayLike,
                     init: Line3D) -> tuple[Line3D, float]:
    """The 3D line closest to a bundle of rays (weighted least squares).

    Used for the beam when view rays through an image line do not form a plane
    (a pinhole camera behind a refracting wall, lens distortion): each camera's rays
    through its trail must meet the beam.

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        The rays (unit directions).
    weights : (N,) array_like
        Multipliers of each ray's distance (e.g. px per mm, for residuals in pixels).
    init : Line3D
        Starting line (e.g. from intersected planes); the result keeps its
        orientation and its ``point`` is the foot of ``init.point``.

    Returns
    -------
    line : Line3D
    rms : float
        RMS of the weighted residuals at the solution.
    """
    from scipy.optimize import least_squares

    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    u0 = init.direction / np.linalg.norm(init.direction)
    a = np.cross(u0, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 0.5:
        a = np.cross(u0, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u0, a)
    p0 = init.point

    def line_of(x):
        u = u0 + x[2] * a + x[3] * b
        u = u / np.linalg.norm(u)
        return Line3D(p0 + x[0] * a + x[1] * b, u)

    def resid(x):
        return w * ray_line_distance(o, d, line_of(x))

    sol = least_squares(resid, np.zeros(4), x_scale=[1.0, 1.0, 1e-3, 1e-3], xtol=1e-14,
                        ftol=1e-14, gtol=1e-14, max_nfev=200)
    line = line_of(sol.x)
    # keep the point nearest the initial one
    foot = line.at(line.param(p0))
    rms = float(np.sqrt(np.mean(sol.fun**2))) if sol.fun.size else 0.0
    return Line3D(foot, line.direction), rms


def closest_point_to_lines(points: ArrayLike, dirs: ArrayLike) -> NDArray[np.float64]:
    """The point nearest (least squares) to the lines ``points[i] + s dirs[i]`` (unit
    ``dirs``): the solution of ``sum (I - d d^T) X = sum (I - d d^T) p``."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, d in zip(np.asarray(points, float), np.asarray(dirs, float), strict=True):
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ p
    return np.linalg.lstsq(A, b, rcond=None)[0]


def line_covariance_at(line: Line3D, covariance: ArrayLike, point: ArrayLike) -> NDArray[np.float64]:
    """The 3 x 3 covariance (mm^2) of where ``line`` passes ``point``, across the line.

    ``covariance`` is the 6 x 6 covariance of the line's ``point`` (mm) and unit
    ``direction`` stacked. To first order the line's crossing of the plane through
    ``point`` across it moves by ``Pi (dp + s dd)``, with ``s`` the point's parameter
    on the line and ``Pi = I - d d^T`` (a slide of ``point`` along the line and a change
    of the direction's length move nothing); the result is ``J C J^T`` with
    ``J = Pi [I, s I]``.
    """
    C = np.asarray(covariance, dtype=np.float64).reshape(6, 6)
    d = np.asarray(line.direction, dtype=np.float64)
    s = float(line.param(np.asarray(point, dtype=np.float64)))
    pi = np.eye(3) - np.outer(d, d)
    J = np.hstack([pi, s * pi])
    return J @ C @ J.T
