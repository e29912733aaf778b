"""Built-in scenes reproducing the paper's Section VI.

All share the paper's rig: a 60 cm tank (medium box ``[-300, 300]^3`` mm, 9 mm
acrylic walls), the medium ``sigma_t = 1.23e-4 /mm``, ``g = 0.714``, and two
orthographic cameras 4 m away looking orthogonally through two tank walls
(``front`` along -z, ``side`` along -x; image y is world -y). The default
resolution 1024 x 768 covers a 341 x 256 mm field (3 px/mm); other resolutions
keep the same horizontal field (``4948x3280`` is the paper's DSLR size).

* ``white-plate``: 170 x 210 mm white Lambertian plate, 12 laser points on a
  3 x 4 grid (Fig. 8); occlusion simulated by a mask file, as the paper did.
* ``white-plate-perspective``: the same, seen by pinhole cameras 1 m away (lens
  distortion, refraction at the walls), with the same field at the plate.
* ``glossy-plate``: the same plate with a glossy finish (``rho_d = 0.3`` + a normalised
  Blinn-Phong lobe ``rho_g = 0.5``, exponent 20, no mirror part): most of the spot's
  light goes into a lobe about the beam's mirror direction.
* ``white-plate-oblique``: the same, seen by the orthographic cameras turned 20 deg off
  their walls' normals, so view rays bend at the walls (Snell's law).
* ``white-plate-2beams``, ``white-plate-4beams``: the same 12 points lit 2 (or 4)
  at a time by beams from one laser unit (6 or 3 shots with ``beams = 2`` or 4).
* ``occluded-plate``: the same plate hidden from both cameras by black matte
  sheets covering the tank below y = -10 mm (like Fig. 9b), at the plate's top edge
  (its top corner rises 1.8 mm above them, seen by both cameras);
  6 points 30-70 mm below the sheets' top edge; no mask file, only bright
  ``background``/``foreground`` images for background subtraction.
* ``spoon``: a concave metal bowl (spherical cap, glossy and partly mirror-like).
* ``cd-r``: a tilted 120 mm disk, near-mirror with a weak diffuse part.
* ``sweep``: a galvanometer sweeping the beam over a white sphere (r = 70 mm) in a
  16 x 16 raster of mirror angles (256 shots), masked like ``white-plate``; its
  points make a point cloud, evaluated against ``NAME.surface.ply``.
* ``sweep-16beams``: the same raster lit 16 beams at a time, a 4 x 4 grid of beams four
  raster steps apart (as a diffractive beam splitter would make) stepped by the
  galvanometer (16 shots of ``beams = 16``).
"""

from __future__ import annotations

import numpy as np

from ..constants import (
    N_ACRYLIC,
    N_WATER,
    PAPER_ALBEDO,
    PAPER_G,
    PAPER_SIGMA_T,
    PAPER_TANK_HALF_MM,
    PAPER_WALL_MM,
)
from .scene import Scene, scene_from_dict

__all__ = ["BUILTIN_SCENES", "builtin_scene", "rig_cameras", "galvo_directions"]

FIELD_MM = 1024 / 3.0
CAMERA_DISTANCE = 4000.0
R_FRONT = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
R_SIDE = [[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]


#: pinhole rig: distance from ``center`` and lens distortion (a DSLR with a ~100 mm lens)
PINHOLE_DISTANCE = 1000.0
PINHOLE_DIST = [-0.08, 0.02, 0.0, 0.0, 0.0]
#: apparent distance of the field centre through 9 mm of acrylic and 300 mm of water,
#: which sets the pinhole's focal length for the same field as the orthographic rig
PINHOLE_APPARENT = (PINHOLE_DISTANCE - PAPER_TANK_HALF_MM - PAPER_WALL_MM + PAPER_WALL_MM / N_ACRYLIC
                    + PAPER_TANK_HALF_MM / N_WATER)


def _yaw(R, deg: float) -> list[list[float]]:
    """``R`` turned by ``deg`` about world +y (the camera swings around the vertical)."""
    a = np.radians(deg)
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return (np.asarray(R) @ Ry.T).tolist()


def rig_cameras(width: int = 1024, height: int = 768, center=(0.0, -60.0, 0.0),
                model: str = "orthographic", yaw_deg: float = 0.0) -> list[dict]:
    """The paper's two cameras (``front`` along -z, ``side`` along -x), aimed at ``center``.

    Parameters
    ----------
    model : {"orthographic", "pinhole"}
        Orthographic 4 m away (the paper's rig), or pinhole 1 m away with lens
        distortion (``PINHOLE_DIST``) and the same field at ``center``.
    yaw_deg : float
        Both cameras turned by this angle about the vertical: their view is that many
        degrees off the normal of the wall they look through (refraction).
    """
    cams = []
    for name, R in (("front", R_FRONT), ("side", R_SIDE)):
        Rm = np.asarray(_yaw(R, yaw_deg))
        axis = Rm[2]
        if model == "orthographic":
            f = width / FIELD_MM
            C = np.asarray(center) - CAMERA_DISTANCE * axis
            extra = {}
        else:
            f = width * PINHOLE_APPARENT / FIELD_MM
            C = np.asarray(center) - PINHOLE_DISTANCE * axis
            extra = {"dist": list(PINHOLE_DIST)}
        K = [[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]]
        t = (-Rm @ C).tolist()
        cams.append(dict(name=name, model=model, width=width, height=height,
                         K=K, R=Rm.tolist(), t=t, **extra))
    return cams


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


PLATE_C = np.array([0.0, -90.0, 0.0])
PLATE_N = _unit([1.0, 0.4, 1.0])
PLATE_U = _unit([1.0, 0.0, -1.0])
PLATE_V = np.cross(PLATE_N, PLATE_U)
# a fixed laser unit (galvanometer-like) above and in front of the plate
LASER_ORIGIN = [190.0, 290.0, 190.0]


def _plate_points(n_cols=4, n_rows=3):
    us = np.linspace(-65, 65, n_cols)
    vs = np.linspace(-55, 55, n_rows)
    return [PLATE_C + u * PLATE_U + v * PLATE_V for v in vs for u in us]


def _plate(material=None):
    return dict(name="plate", role="target",
                geometry=dict(shape="rect", center=PLATE_C.tolist(), normal=PLATE_N.tolist(),
                              u=PLATE_U.tolist(), size=[210.0, 170.0]),
                material=material or dict(rho_d=0.8))


def _shots(points, origin=LASER_ORIGIN, prefix="p"):
    return [dict(id=f"{prefix}{i + 1:02d}", origin=list(origin), aim=np.round(p, 4).tolist())
            for i, p in enumerate(points)]


def _base(name, bodies, shots, occlusion="mask", width=1024, height=768, center=(0, -60, 0),
          **rig):
    half = PAPER_TANK_HALF_MM
    return dict(name=name, medium=dict(sigma_t=PAPER_SIGMA_T, albedo=PAPER_ALBEDO, g=PAPER_G),
                tank=dict(min=[-half] * 3, max=[half] * 3, wall_thickness=PAPER_WALL_MM,
                          n_wall=N_ACRYLIC, n_medium=N_WATER),
                power=1.0, beam_radius=0.5, occlusion=occlusion, bodies=bodies,
                cameras=rig_cameras(width, height, center, **rig), shots=shots)


def white_plate(width=1024, height=768, shots=None):
    pts = _plate_points()
    return _base("white-plate", [_plate()], _shots(pts[: shots or len(pts)]), "mask", width, height)


#: the ``glossy-plate`` finish
GLOSSY_MATERIAL = dict(rho_d=0.3, rho_g=0.5, exponent=20.0)


def glossy_plate(width=1024, height=768, shots=None):
    pts = _plate_points()
    return _base("glossy-plate", [_plate(dict(GLOSSY_MATERIAL))], _shots(pts[: shots or len(pts)]),
                 "mask", width, height)


def white_plate_perspective(width=1024, height=768, shots=None):
    pts = _plate_points()
    return _base("white-plate-perspective", [_plate()], _shots(pts[: shots or len(pts)]), "mask",
                 width, height, model="pinhole")


#: how far the ``white-plate-oblique`` cameras look off their walls' normals
OBLIQUE_DEG = 20.0


def white_plate_oblique(width=1024, height=768, shots=None):
    pts = _plate_points()
    return _base("white-plate-oblique", [_plate()], _shots(pts[: shots or len(pts)]), "mask",
                 width, height, yaw_deg=OBLIQUE_DEG)


#: the multi-beam projector above the plate, and which of the 12 plate points share a
#: shot: groups chosen (random search) so that every two beams of a shot are at least
#: 29 px (2 beams) or 19 px (4 beams) apart in both views at 512 x 384, where they
#: cross y = 60 .. -20 mm (the trails' visible part)
MULTI_ORIGIN = [0.0, 290.0, 150.0]
MULTI_GROUPS = {2: [[8, 6], [5, 7], [11, 1], [9, 10], [4, 2], [3, 0]],
                4: [[1, 2, 9, 7], [6, 8, 11, 0], [10, 3, 4, 5]]}


def _multi_shots(points, groups, origin=MULTI_ORIGIN, prefix="m"):
    """One shot per group of point indices, with one beam per point."""
    return [dict(id=f"{prefix}{i + 1:02d}",
                 beams=[dict(origin=list(origin), aim=np.round(points[j], 4).tolist())
                        for j in g]) for i, g in enumerate(groups)]


def white_plate_beams(k: int):
    """The white plate's 12 points lit ``k`` at a time (``12 / k`` shots of ``k`` beams)."""
    def scene(width=1024, height=768, shots=None):
        sh = _multi_shots(_plate_points(), MULTI_GROUPS[k])
        return _base(f"white-plate-{k}beams", [_plate()], sh[: shots or len(sh)], "mask",
                     width, height)
    scene.__doc__ = f"white-plate, {k} beams per shot"
    return scene


def occluded_plate(width=1024, height=768, shots=None):
    # black sheets up to y = -10 mm, at the plate's top edge: they hide the plate (but for
    # its top corner, 1.8 mm above them) from both cameras; the halo is seen above them,
    # 30-70 mm from the spots
    black = dict(rho_d=0.03, room_albedo=0.03)
    top, bottom = -10.0, -300.0
    h = top - bottom
    sheets = [
        dict(name="sheet-front", role="occluder", material=black,
             geometry=dict(shape="rect", center=[-20.0, bottom + h / 2, 110.0], normal=[0, 0, 1.0],
                           u=[1.0, 0, 0], size=[260.0, h])),
        dict(name="sheet-side", role="occluder", material=black,
             geometry=dict(shape="rect", center=[110.0, bottom + h / 2, -20.0], normal=[1.0, 0, 0],
                           u=[0, 0, 1.0], size=[260.0, h])),
    ]
    us = np.linspace(-60, 60, 3)
    pts = [PLATE_C + u * PLATE_U + v * PLATE_V for v in (25.0, 55.0) for u in us]
    return _base("occluded-plate", [_plate()] + sheets, _shots(pts[: shots or len(pts)]),
                 "subtraction", width, height)


def spoon(width=1024, height=768, shots=None):
    # bowl opening towards +x+z+y (the cameras and the laser), radius 45 mm, 55 deg cap
    opening = _unit([1.0, 0.8, 1.0])
    c = np.array([0.0, -40.0, 0.0])
    R = 45.0
    bowl = dict(name="spoon", role="target",
                geometry=dict(shape="cap", center=c.tolist(), radius=R, axis=(-opening).tolist(),
                              half_angle_deg=55.0),
                material=dict(rho_d=0.15, rho_g=0.35, exponent=20.0, rho_m=0.2))
    pts = []
    for a, b in [(0, 0), (20, 0), (-20, 0), (0, 20), (0, -20), (15, 15)]:
        # points on the bowl at angles (a, b) degrees from its bottom
        u = _unit(np.cross(opening, [0, 1, 0]))
        v = np.cross(opening, u)
        dvec = -opening * np.cos(np.radians(np.hypot(a, b))) + np.sin(np.radians(a)) * u \
            + np.sin(np.radians(b)) * v
        pts.append(c + R * _unit(dvec))
    origin = (c + 330 * _unit([0.35, 0.85, 0.4])).tolist()
    origin[1] = min(origin[1], 290.0)
    return _base("spoon", [bowl], _shots(pts[: shots or len(pts)], origin, "s"), "mask",
                 width, height)


def cd_r(width=1024, height=768, shots=None):
    n = _unit([1.0, 0.9, 0.6])
    c = np.array([0.0, -50.0, 0.0])
    disk = dict(name="cd-r", role="target",
                geometry=dict(shape="disk", center=c.tolist(), normal=n.tolist(), radius=60.0),
                material=dict(rho_d=0.2, rho_g=0.2, exponent=200.0, rho_m=0.4))
    u = _unit(np.cross(n, [0, 1, 0]))
    v = np.cross(n, u)
    pts = [c + r * (np.cos(a) * u + np.sin(a) * v)
           for r, a in [(20, 0.0), (40, 1.0), (30, 2.2), (45, 3.5), (25, 4.6), (50, 5.5)]]
    return _base("cd-r", [disk], _shots(pts[: shots or len(pts)], LASER_ORIGIN, "c"), "mask",
                 width, height)


SWEEP_CENTER = np.array([0.0, -70.0, 0.0])
SWEEP_RADIUS = 70.0


def galvo_directions(origin, target, angles_deg) -> list[np.ndarray]:
    """Beam directions of an ideal two-axis galvanometer at ``origin`` aimed at ``target``.

    Mirror angles ``(a, b)`` (degrees) tilt the beam by ``tan a`` and ``tan b`` along two
    axes orthogonal to the central direction (both pivots at ``origin``).
    """
    d0 = _unit(np.subtract(target, origin))
    u = _unit(np.cross(d0, [0.0, 1.0, 0.0]))
    v = np.cross(u, d0)
    return [_unit(d0 + np.tan(np.radians(a)) * u + np.tan(np.radians(b)) * v) for a, b in angles_deg]


def _sweep_sphere():
    return dict(name="sphere", role="target",
                geometry=dict(shape="sphere", center=SWEEP_CENTER.tolist(), radius=SWEEP_RADIUS),
                material=dict(rho_d=0.8))


def sweep(width=1024, height=768, shots=None, n=16, half_angle=5.0):
    a = np.linspace(-half_angle, half_angle, n)
    angles = [(x, y) for y in a for x in a]
    dirs = galvo_directions(LASER_ORIGIN, SWEEP_CENTER, angles)
    sh = [dict(id=f"g{i + 1:03d}", origin=list(LASER_ORIGIN), direction=np.round(d, 9).tolist())
          for i, d in enumerate(dirs)]
    return _base("sweep", [_sweep_sphere()], sh[: shots or len(sh)], "mask", width, height)


def sweep_16beams(width=1024, height=768, shots=None, n=16, half_angle=5.0, k=4):
    """The ``sweep`` raster lit ``k x k`` beams at a time: shot ``(i, j)`` holds the raster's
    directions ``(i + k p, j + k q)`` (a grid of beams ``k`` raster steps apart, as a
    diffractive beam splitter would make, stepped by the galvanometer)."""
    a = np.linspace(-half_angle, half_angle, n)
    sh = []
    for i0 in range(k):
        for j0 in range(k):
            angles = [(a[i0 + k * p], a[j0 + k * q]) for q in range(n // k) for p in range(n // k)]
            dirs = galvo_directions(LASER_ORIGIN, SWEEP_CENTER, angles)
            sh.append(dict(id=f"b{len(sh) + 1:02d}",
                           beams=[dict(origin=list(LASER_ORIGIN), direction=np.round(d, 9).tolist())
                                  for d in dirs]))
    return _base("sweep-16beams", [_sweep_sphere()], sh[: shots or len(sh)], "mask", width, height)


BUILTIN_SCENES = {
    "white-plate": white_plate,
    "glossy-plate": glossy_plate,
    "white-plate-perspective": white_plate_perspective,
    "white-plate-oblique": white_plate_oblique,
    "white-plate-2beams": white_plate_beams(2),
    "white-plate-4beams": white_plate_beams(4),
    "occluded-plate": occluded_plate,
    "spoon": spoon,
    "cd-r": cd_r,
    "sweep": sweep,
    "sweep-16beams": sweep_16beams,
}


def builtin_scene(name: str, width: int = 1024, height: int = 768,
                  shots: int | None = None) -> Scene:
    """A built-in scene by name (see module docstring) as a validated :class:`Scene`."""
    if name not in BUILTIN_SCENES:
        raise KeyError(name)
    return scene_from_dict(BUILTIN_SCENES[name](width, height, shots), name)
