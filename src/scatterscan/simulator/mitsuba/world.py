"""A scene of ours as a loaded Mitsuba scene: bodies, tank walls, medium, room light.

* Bodies: a ``rect`` is Mitsuba's ``rectangle``, a ``disk`` its ``disk``, a ``sphere`` its
  ``sphere`` (all exact); a ``cap`` is the triangles of
  :func:`scatterscan.simulator.surface.body_triangles` (a geodesic sphere's faces, vertices on
  the sphere) with the sphere's normals at the vertices, a ``mesh`` its file's triangles.
  The geometry comes from the scene's own shapes (``Rect.vertices``, ``body_triangles``).
* Tank walls (``[tank]`` with ``refraction = true``): the medium box's inner faces and the
  walls' outer faces are Mitsuba ``dielectric`` interfaces (air | ``n_wall`` | ``n_medium``),
  all six walls, so Mitsuba refracts (and Fresnel-reflects) every ray itself. Without
  refraction the tank has no interface (index 1 everywhere).
* The medium (homogeneous, ``hg`` phase) is attached to the inner box only in the scenes
  that Mitsuba's ``volpath`` renders (room light); the laser's transport
  (:mod:`.transport`) computes the medium itself, inside :attr:`MitsubaWorld.box`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ...physics.medium import Medium
from ..scene import Body, Cap, Disk, Rect, Scene, Sphere
from ..surface import body_triangles
from .bsdfs import bsdf_dict, register_plugins, room_bsdf_dict

__all__ = ["Interface", "MitsubaWorld", "tank_interfaces", "build_world"]

Purpose = Literal["laser", "room-foreground", "room-background"]


@dataclass(frozen=True)
class Interface:
    """A dielectric box face set: the box ``[lo, hi]`` with index ``inside`` / ``outside``."""

    lo: np.ndarray
    hi: np.ndarray
    inside: float
    outside: float


@dataclass
class MitsubaWorld:
    """A loaded Mitsuba scene and what the transport needs to know about it.

    Attributes
    ----------
    scene : mitsuba.Scene
        The loaded scene.
    box : (lo, hi)
        The medium box (the tank's inner faces), mm.
    medium : Medium
        The medium.
    interfaces : list of Interface
        The tank's dielectric faces (empty: no refraction).
    n_medium : float
        Index of the medium (1 without interfaces).
    body_shapes : list of (Shape, int)
        Each body's Mitsuba shape and the body's index in ``Scene.bodies``.
    walls : mitsuba.Scene or None
        The tank's interfaces alone (``purpose="laser"``; None without interfaces): a
        path outside the medium box meets nothing else (the bodies are inside it), so
        it crosses the walls in this small scene.
    """

    scene: object
    box: tuple[np.ndarray, np.ndarray]
    medium: Medium
    interfaces: list[Interface]
    n_medium: float
    body_shapes: list
    walls: object = None

    @property
    def radiance_scale(self) -> float:
        """Factor from radiance in air (at the camera) to the medium's radiance units, in
        which our simulator writes images: ``n_medium^2`` (radiance / n^2 is invariant along
        a ray; Fresnel losses at the walls stay in the image)."""
        return self.n_medium**2


def tank_interfaces(scene: Scene) -> list[Interface]:
    """The dielectric faces of the tank: outer wall faces (air | wall) and inner faces
    (wall | medium), leaving out faces with the same index on both sides."""
    if not scene.refraction:
        return []
    t = scene.tank
    lo, hi = np.array(t.min, float), np.array(t.max, float)
    faces = []
    if t.wall_thickness > 0:
        faces.append(Interface(lo - t.wall_thickness, hi + t.wall_thickness, t.n_wall, 1.0))
        faces.append(Interface(lo, hi, t.n_medium, t.n_wall))
    else:
        faces.append(Interface(lo, hi, t.n_medium, 1.0))
    return [f for f in faces if f.inside != f.outside]


def _box_transform(mi, lo, hi):
    c = (np.asarray(lo) + np.asarray(hi)) / 2
    h = (np.asarray(hi) - np.asarray(lo)) / 2
    return mi.ScalarTransform4f().translate(c.tolist()).scale(h.tolist())


def _frame(n):
    """Unit ``e1, e2`` with ``e1 x e2 = n``."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(a, n)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1), n


def _matrix(mi, cols, origin):
    m = np.eye(4)
    for i, c in enumerate(cols):
        m[:3, i] = c
    m[:3, 3] = origin
    return mi.ScalarTransform4f(m.tolist())


def _mesh(mi, name: str, tris: np.ndarray, bsdf, normals: np.ndarray | None = None):
    """A Mitsuba mesh of triangles ``(T, 3, 3)`` (unshared vertices), optional vertex normals."""
    props = mi.Properties()
    props["bsdf"] = bsdf
    v = tris.reshape(-1, 3)
    mesh = mi.Mesh(name, v.shape[0], tris.shape[0], props=props,
                   has_vertex_normals=normals is not None)
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(v.ravel().astype(np.float32))
    p["faces"] = mi.UInt32(np.arange(v.shape[0], dtype=np.uint32))
    if normals is not None:
        p["vertex_normals"] = mi.Float(normals.reshape(-1).astype(np.float32))
    p.update()
    return mesh


def _body_shape(mi, scene: Scene, body: Body, name: str, bsdf: dict):
    """The Mitsuba shape of ``body`` (a dict, or a mesh object) with ``bsdf``."""
    g = body.geometry
    if isinstance(g, Rect):
        q = g.vertices()
        eu, ev = (q[1] - q[0]) / 2, (q[3] - q[0]) / 2
        n = np.cross(eu, ev)
        return {"type": "rectangle", "to_world": _matrix(mi, (eu, ev, n / np.linalg.norm(n)),
                                                           q.mean(axis=0)), "bsdf": bsdf}
    if isinstance(g, Disk):
        e1, e2, n = _frame(g.normal)
        return {"type": "disk", "to_world": _matrix(mi, (g.radius * e1, g.radius * e2, n), g.center),
                "bsdf": bsdf}
    if isinstance(g, Sphere):
        return {"type": "sphere", "center": [float(x) for x in g.center], "radius": g.radius,
                "bsdf": bsdf}
    tris = body_triangles(body, scene.base_dir)
    normals = None
    if isinstance(g, Cap):  # smooth: the sphere's own normals at the vertices
        normals = (tris - np.asarray(g.center)) / g.radius
    return _mesh(mi, name, tris, mi.load_dict(bsdf), normals)


def build_world(mi, scene: Scene, purpose: Purpose = "laser") -> MitsubaWorld:
    """Load ``scene`` into Mitsuba for one purpose.

    Parameters
    ----------
    mi : module
        Mitsuba (:func:`scatterscan.simulator.mitsuba.load_mitsuba`).
    purpose : {"laser", "room-foreground", "room-background"}
        ``laser``: bodies with their materials, tank walls, no medium object (the transport
        computes the medium). ``room-*``: a uniform environment of radiance
        ``scene.room_light``, the medium inside the tank, bodies as Lambertian of their
        ``albedo_room`` (``room-background``: no bodies), rendered by ``volpath``.
    """
    register_plugins(mi)
    medium = scene.medium.medium()
    faces = tank_interfaces(scene)
    n_medium = scene.tank.n_medium if faces else 1.0
    room = purpose != "laser"
    d: dict = {"type": "scene"}
    if room:
        d["integrator"] = {"type": "volpath", "max_depth": -1, "rr_depth": 16}
        d["room"] = {"type": "constant", "radiance": {"type": "uniform", "value": scene.room_light}}
        d["tank_medium"] = {"type": "homogeneous", "sigma_t": medium.sigma_t, "albedo": medium.albedo,
                            "phase": {"type": "hg", "g": medium.g}}
    lo, hi = scene.box
    for i, f in enumerate(faces):
        shape = {"type": "cube", "to_world": _box_transform(mi, f.lo, f.hi),
                 "bsdf": {"type": "dielectric", "int_ior": f.inside, "ext_ior": f.outside}}
        if room and np.allclose(f.lo, lo) and np.allclose(f.hi, hi):
            shape["interior"] = {"type": "ref", "id": "tank_medium"}
        d[f"tank_face_{i}"] = shape
    if room and not any(np.allclose(f.lo, lo) and np.allclose(f.hi, hi) for f in faces):
        d["tank_box"] = {"type": "cube", "to_world": _box_transform(mi, lo, hi),
                         "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "tank_medium"}}
    names = []
    if purpose != "room-background":
        for bi, body in enumerate(scene.bodies):
            name = f"body_{bi}"
            bsdf = room_bsdf_dict(body.material) if room else bsdf_dict(body.material, n_medium)
            d[name] = _body_shape(mi, scene, body, name, bsdf)
            names.append((name, bi))
    # optimize=False: no merging of bodies that share a material (each body keeps its shape)
    loaded = mi.load_dict(d, optimize=False)
    by_id = {s.id(): s for s in loaded.shapes()}
    body_shapes = [(by_id[name], bi) for name, bi in names]
    walls = None
    if faces and not room:
        walls = mi.load_dict({"type": "scene", **{k: v for k, v in d.items()
                                                  if k.startswith("tank_face_")}})
    return MitsubaWorld(loaded, (lo, hi), medium, faces, n_medium, body_shapes, walls)
