"""The true surface of a scene's targets as triangles (written as ``NAME.surface.ply``).

Flat bodies are exact (a rectangle is two triangles, a mesh is itself); disks are
fans of 512 segments (the chord error is ``r (1 - cos(pi/512))``, 1e-3 mm for a
60 mm disk); spheres and caps are geodesic spheres of 81 920 faces whose
vertices lie on the sphere (the flat faces sit at most ``7.1e-5 r`` inside it,
0.005 mm for r = 70 mm). The evaluation measures a point cloud's distance to it.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .scene import Body, Cap, Disk, MeshShape, Rect, Scene, read_mesh

__all__ = ["body_triangles", "target_triangles", "icosphere"]


@lru_cache(maxsize=4)
def icosphere(subdivisions: int = 5) -> NDArray[np.float64]:
    """Triangles ``(T, 3, 3)`` of a unit geodesic sphere (20 * 4**subdivisions faces)."""
    phi = (1 + 5**0.5) / 2
    v = np.array([[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0], [0, -1, phi], [0, 1, phi],
                  [0, -1, -phi], [0, 1, -phi], [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]],
                 float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    tris = v[f]
    tris /= np.linalg.norm(tris, axis=-1, keepdims=True)
    for _ in range(subdivisions):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (a + b), (b + c), (c + a)
        ab /= np.linalg.norm(ab, axis=-1, keepdims=True)
        bc /= np.linalg.norm(bc, axis=-1, keepdims=True)
        ca /= np.linalg.norm(ca, axis=-1, keepdims=True)
        tris = np.concatenate([np.stack(t, axis=1) for t in
                               ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return tris


def _disk(center, normal, radius, n=512) -> NDArray[np.float64]:
    nrm = np.asarray(normal, float)
    nrm /= np.linalg.norm(nrm)
    u = np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    a = np.linspace(0, 2 * np.pi, n + 1)
    rim = np.asarray(center) + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    c = np.broadcast_to(np.asarray(center, float), (n, 3))
    return np.stack([c, rim[:-1], rim[1:]], axis=1)


def body_triangles(body: Body, base_dir: str | Path = ".") -> NDArray[np.float64]:
    """Triangles ``(T, 3, 3)`` of one body (mm); a mesh's file is relative to ``base_dir``."""
    g = body.geometry
    if isinstance(g, Rect):
        q = g.vertices()
        return np.stack([q[[0, 1, 2]], q[[0, 2, 3]]])
    if isinstance(g, MeshShape):
        return read_mesh(Path(base_dir) / g.file) * g.scale + np.asarray(g.translate)
    if isinstance(g, Disk):
        return _disk(g.center, g.normal, g.radius)
    t = icosphere(6)
    if isinstance(g, Cap):
        ax = np.asarray(g.axis, float) / np.linalg.norm(g.axis)
        keep = (t.mean(axis=1) @ ax) >= np.cos(np.radians(g.half_angle_deg))
        t = t[keep]
    return np.asarray(g.center) + g.radius * t


def target_triangles(scene: Scene, roles: tuple[str, ...] = ("target",)) -> NDArray[np.float64]:
    """Triangles ``(T, 3, 3)`` of the scene's bodies with the given roles (mm)."""
    out = [body_triangles(b, scene.base_dir) for b in scene.bodies if b.role in roles]
    return np.concatenate(out) if out else np.zeros((0, 3, 3))
