"""Refraction through a flat tank wall: air | wall | medium (Snell's law).

A camera outside the tank looks through one flat wall of thickness ``T`` and index
``n_wall`` into the medium of index ``n_medium``. Its rays are straight in air (where
the lens model of :mod:`scatterscan.geometry.camera` applies), bend at the wall's outer
face and again at its inner face, and are straight again in the medium, where all the
physics happens. :class:`FlatWall` holds the wall; :func:`refract_rays` maps air rays
to medium rays and :func:`unrefract_points` maps medium points to the point on the
wall's outer face where their light leaves the tank toward the camera (for an
orthographic camera, along its fixed direction; for a pinhole, toward its centre),
which the ordinary projection then takes to a pixel.

For a pinhole camera the path from the centre ``C`` to a medium point ``X`` lies in the
plane holding ``C``, ``X`` and the wall normal. With the air angle ``theta_a`` from the
normal, ``sin theta_a = n_wall sin theta_w = n_medium sin theta_m``, and the lateral
offset ``rho`` of ``X`` from ``C`` is::

    rho = a tan(theta_a) + T tan(theta_w) + b tan(theta_m)

(``a``: distance of ``C`` to the outer face, ``b``: depth of ``X`` past the inner face),
increasing in ``sin theta_a``: it is solved by safeguarded Newton iteration.

Radiance is carried unchanged across the faces: the n^2 factor and Fresnel transmission
(a near-constant factor over a camera's view) are left out, so images are in units of
the medium's radiance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FlatWall", "attach_wall", "refract", "refract_rays", "unrefract_points",
           "wall_facing"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FlatWall:
    """One flat tank wall between air (index 1) and the medium.

    Parameters
    ----------
    normal : (3,) array_like
        Unit normal pointing from the air into the medium.
    inner : float
        The inner face (medium side) is the plane ``normal . X = inner``; the outer face
        (air side) is ``normal . X = inner - thickness``.
    thickness : float
        Wall thickness, mm (0: a single air-medium interface).
    n_wall, n_medium : float
        Refractive indices of the wall and the medium (air is 1).
    """

    normal: FloatArray
    inner: float
    thickness: float
    n_wall: float
    n_medium: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ValueError("wall normal must be 3 finite numbers, not all zero")
        object.__setattr__(self, "normal", n / np.linalg.norm(n))
        for k in ("inner", "thickness", "n_wall", "n_medium"):
            object.__setattr__(self, k, float(getattr(self, k)))
        if self.thickness < 0:
            raise ValueError(f"wall thickness must be >= 0, got {self.thickness}")
        if self.n_wall < 1 or self.n_medium < 1:
            raise ValueError("refractive indices must be >= 1")

    @property
    def outer(self) -> float:
        """Offset of the outer face, ``normal . X = outer``."""
        return self.inner - self.thickness

    def to_dict(self) -> dict:
        """Plain values (for reports)."""
        return {"normal": self.normal.tolist(), "inner": self.inner,
                "thickness": self.thickness, "n_wall": self.n_wall, "n_medium": self.n_medium}


def refract(d: ArrayLike, normal: ArrayLike, n1: float, n2: float) -> FloatArray:
    """Refract unit directions ``(..., 3)`` at a face with unit ``normal`` (along travel).

    Parameters
    ----------
    d : (..., 3) array_like
        Unit directions with ``d . normal > 0``.
    normal : (3,) array_like
        Unit face normal on the side the light travels to.
    n1, n2 : float
        Indices before and after the face.

    Returns
    -------
    (..., 3) ndarray
        Refracted unit directions; NaN where light is totally reflected or
        ``d . normal <= 0``.
    """
    d = np.asarray(d, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    eta = n1 / n2
    cos_i = d @ n
    sin2_t = eta * eta * (1.0 - cos_i * cos_i)
    with np.errstate(invalid="ignore"):
        cos_t = np.sqrt(1.0 - sin2_t)
        out = eta * d + (cos_t - eta * cos_i)[..., None] * n
    bad = ~((cos_i > 0) & (sin2_t <= 1.0))
    return np.where(bad[..., None], np.nan, out)


def refract_rays(origins: ArrayLike, dirs: ArrayLike, wall: FlatWall
                 ) -> tuple[FloatArray, FloatArray]:
    """Air rays to medium rays through ``wall``.

    Parameters
    ----------
    origins, dirs : (..., 3) array_like
        Air rays (unit directions), starting on the air side of the wall.

    Returns
    -------
    origins, dirs : (..., 3) ndarray
        Medium rays starting on the inner face; NaN for rays that do not reach the wall.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    n = wall.normal
    cos_a = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cos_a > 0, (wall.outer - o @ n) / cos_a, np.nan)
    p1 = o + s[..., None] * d
    d1 = refract(d, n, 1.0, wall.n_wall)
    with np.errstate(invalid="ignore"):
        p2 = p1 + (wall.thickness / (d1 @ n))[..., None] * d1
    d2 = refract(d1, n, wall.n_wall, wall.n_medium)
    return p2, d2


def unrefract_points(X: ArrayLike, wall: FlatWall, *, center: ArrayLike | None = None,
                     direction: ArrayLike | None = None, iterations: int = 60) -> FloatArray:
    """Where light from medium points leaves the wall's outer face toward the camera.

    Give ``center`` for a pinhole camera (its optical centre) or ``direction`` for an
    orthographic one (its viewing direction in air, toward the wall).

    Parameters
    ----------
    X : (..., 3) array_like
        Points in the medium (on the inner side of the wall), mm.

    Returns
    -------
    (..., 3) ndarray
        Exit points on the outer face (which the ordinary projection maps to pixels);
        points on the air side of the inner face are returned unchanged.
    """
    X = np.asarray(X, dtype=np.float64)
    n = wall.normal
    b = X @ n - wall.inner  # depth past the inner face
    inside = b > 0
    b = np.maximum(b, 0.0)
    T = wall.thickness
    if direction is not None:
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        d1 = refract(d, n, 1.0, wall.n_wall)
        d2 = refract(d1, n, wall.n_wall, wall.n_medium)
        if not np.all(np.isfinite(d2)):
            raise ValueError("the camera's viewing direction does not enter the wall")
        Y = X - (b / (d2 @ n))[..., None] * d2
        Z = Y - (T / (d1 @ n)) * d1
        return np.where(inside[..., None], Z, X)
    if center is None:
        raise ValueError("give center (pinhole) or direction (orthographic)")
    C = np.asarray(center, dtype=np.float64)
    a = wall.outer - C @ n
    if not a > 0:
        raise ValueError("the camera centre is not on the air side of the wall")
    r = X - C
    rv = r - (r @ n)[..., None] * n
    rho = np.linalg.norm(rv, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(rho[..., None] > 0, rv / rho[..., None], 0.0)
    s = _solve_sin_air(rho, a, T, b, wall.n_wall, wall.n_medium, iterations)
    Z = C + a * n + (a * s / np.sqrt(1.0 - s * s))[..., None] * e
    return np.where(inside[..., None], Z, X)


def _offset(s, a, T, b, nw, nm):
    """Lateral offset rho(s) and d rho / d s for the air sine ``s``."""
    sw, sm = s / nw, s / nm
    cw, cm, ca = np.sqrt(1 - sw * sw), np.sqrt(1 - sm * sm), np.sqrt(1 - s * s)
    f = a * s / ca + T * sw / cw + b * sm / cm
    df = a / ca**3 + T / nw / cw**3 + b / nm / cm**3
    return f, df


def _solve_sin_air(rho, a, T, b, nw, nm, iterations):
    rho = np.asarray(rho, dtype=np.float64)
    b = np.broadcast_to(b, rho.shape)
    lo = np.zeros_like(rho)
    hi = np.full_like(rho, 1.0 - 1e-12)
    # start from the straight line's sine (a lower bound: bending toward the normal
    # inside needs a steeper air ray)
    s = rho / np.sqrt(rho * rho + (a + T + b) ** 2)
    for _ in range(iterations):
        f, df = _offset(s, a, T, b, nw, nm)
        g = f - rho
        lo = np.where(g <= 0, np.maximum(lo, s), lo)
        hi = np.where(g > 0, np.minimum(hi, s), hi)
        step = s - g / df
        ok = (step > lo) & (step < hi)
        s_new = np.where(ok, step, 0.5 * (lo + hi))
        if np.all(np.abs(s_new - s) <= 1e-15):
            s = s_new
            break
        s = s_new
    return s


def wall_facing(center: ArrayLike, direction: ArrayLike, lo: ArrayLike, hi: ArrayLike,
                thickness: float, n_wall: float, n_medium: float) -> FlatWall | None:
    """The wall of the box ``[lo, hi]`` (inner faces) that a ray from outside enters.

    Parameters
    ----------
    center, direction : (3,) array_like
        A camera's central ray in air (for an orthographic camera, any point of it).
    lo, hi : (3,) array_like
        Inner faces of the medium box.
    thickness, n_wall, n_medium : float
        The walls' thickness and indices.

    Returns
    -------
    FlatWall or None
        The wall whose outer face the ray crosses first; None when the ray starts
        inside the outer box or misses it.
    """
    o = np.asarray(center, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    lo_o = np.asarray(lo, dtype=np.float64) - thickness
    hi_o = np.asarray(hi, dtype=np.float64) + thickness
    if np.all(o > lo_o) and np.all(o < hi_o):
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo_o - o) / d
        tb = (hi_o - o) / d
    t_in = np.where(np.isnan(np.minimum(ta, tb)), -np.inf, np.minimum(ta, tb))
    t_out = np.where(np.isnan(np.maximum(ta, tb)), np.inf, np.maximum(ta, tb))
    axis = int(np.argmax(t_in))
    if not (t_in[axis] < np.min(t_out) and t_in[axis] > 0):
        return None
    normal = np.zeros(3)
    if d[axis] < 0:  # enters through the max face, travelling toward -axis
        normal[axis] = -1.0
        inner = -float(np.asarray(hi, dtype=np.float64)[axis])
    else:
        normal[axis] = 1.0
        inner = float(np.asarray(lo, dtype=np.float64)[axis])
    return FlatWall(normal, inner, thickness, n_wall, n_medium)


def attach_wall(camera, lo: ArrayLike, hi: ArrayLike, thickness: float, n_wall: float,
                n_medium: float):
    """``camera`` looking through the tank wall its central ray enters (refraction).

    Parameters
    ----------
    camera : Camera
        A camera outside the tank (its ``wall`` is replaced).
    lo, hi : (3,) array_like
        Inner faces of the medium box, mm.
    thickness, n_wall, n_medium : float
        The walls' thickness (mm) and refractive indices.

    Returns
    -------
    Camera
        With ``wall`` set; unchanged (no wall) when the camera sits inside the tank's
        outer box or its central ray misses the tank.

    Notes
    -----
    Every ray of the camera is refracted by that one wall's planes, as in a rig whose
    cameras each look through one wall (rays through a neighbouring wall near the
    image border are not modelled).
    """
    bare = camera.with_wall(None)
    c = np.array([(camera.width - 1) / 2.0, (camera.height - 1) / 2.0])
    o, d = bare.rays(c)
    wall = wall_facing(o, d, lo, hi, thickness, n_wall, n_medium)
    if wall is None or (wall.n_wall == 1.0 and wall.n_medium == 1.0):
        return bare
    return bare.with_wall(wall)
