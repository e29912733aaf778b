"""Surfaces as packed arrays, and the ray tests on them (Numba kernels).

All surfaces of a scene (targets and occluders) are packed into a
:class:`Surfaces` record of plain arrays so that the kernels of
:mod:`scatterscan.physics` can test view rays and shadow rays against them:

``polys``  ``(P, 4, 3)`` convex planar polygons with ``poly_nv`` (3 or 4)
           vertices: rectangles, and the triangles of meshes;
``poly_group`` ``(P,)`` index into ``groups`` (``-1``: none), an axis-aligned
           box ``(G, 6)`` ``[lo, hi]`` used to cull the triangles of one mesh;
``disks``  ``(D, 7)`` centre, unit normal, radius;
``spheres`` ``(S, 8)`` centre, radius, unit cap axis, cap limit ``c``: a sphere
           point X belongs to the cap when ``(X - centre)/radius . axis >= c``
           (``c = -1`` is the whole sphere).

Primitive ids run over polys, then disks, then spheres.

Shadowing by polygons is computed *exactly* as an interval of the view-ray
parameter (the set of ``s`` for which the segment from the lit spot to the
point ``o + s d`` crosses a convex polygon is cut out by five linear
inequalities), so that the halo integral can be split at shadow edges; disks
and spheres are tested per quadrature node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

__all__ = ["Surfaces", "box_intervals", "empty_surfaces", "first_hit", "first_hits", "poly_shadow_interval",
           "ray_box"]

INF = np.inf
EPS_T = 1e-6


@dataclass(frozen=True)
class Surfaces:
    """Packed surfaces (see module docstring)."""

    polys: NDArray[np.float64]
    poly_nv: NDArray[np.int64]
    poly_group: NDArray[np.int64]
    groups: NDArray[np.float64]
    disks: NDArray[np.float64]
    spheres: NDArray[np.float64]

    @property
    def n_polys(self) -> int:
        return int(self.polys.shape[0])

    @property
    def n_disks(self) -> int:
        return int(self.disks.shape[0])

    @property
    def n_spheres(self) -> int:
        return int(self.spheres.shape[0])

    @property
    def n_total(self) -> int:
        return self.n_polys + self.n_disks + self.n_spheres

    def astuple(self):
        return (self.polys, self.poly_nv, self.poly_group, self.groups, self.disks, self.spheres)


def empty_surfaces() -> Surfaces:
    """A scene with no surfaces."""
    return Surfaces(
        np.zeros((0, 4, 3)),
        np.zeros(0, np.int64),
        np.zeros(0, np.int64),
        np.zeros((0, 6)),
        np.zeros((0, 7)),
        np.zeros((0, 8)),
    )


def box_intervals(o, d, lo, hi) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vectorised slab test of rays ``(..., 3)`` against a box.

    Returns
    -------
    t0, t1 : ndarray
        Entry (clipped at 0: the ray starts at ``o``) and exit parameters;
        ``t0 >= t1`` where the ray misses.
    """
    o = np.asarray(o, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - o) / d
        b = (hi - o) / d
    a = np.where(np.isnan(a), -np.inf, a)
    b = np.where(np.isnan(b), np.inf, b)
    return np.maximum(np.max(np.minimum(a, b), axis=-1), 0.0), np.min(np.maximum(a, b), axis=-1)


# --------------------------------------------------------------------------- helpers
@nb.njit(cache=True, inline="always")
def _dot(a0, a1, a2, b0, b1, b2):
    return a0 * b0 + a1 * b1 + a2 * b2


@nb.njit(cache=True)
def ray_box(o, d, lo, hi):
    """Slab test: entry and exit parameters of a ray and a box (``t0 > t1``: miss)."""
    t0 = -INF
    t1 = INF
    for k in range(3):
        if d[k] != 0.0:
            a = (lo[k] - o[k]) / d[k]
            b = (hi[k] - o[k]) / d[k]
            if a > b:
                a, b = b, a
            if a > t0:
                t0 = a
            if b < t1:
                t1 = b
        elif o[k] < lo[k] or o[k] > hi[k]:
            return INF, -INF
    return t0, t1


@nb.njit(cache=True)
def _poly_normal(poly, nv):
    e1 = poly[1] - poly[0]
    e2 = poly[nv - 1] - poly[0]
    n = np.cross(e1, e2)
    return n / np.sqrt(np.sum(n * n))


@nb.njit(cache=True)
def _hit_poly(o, d, poly, nv, tmin, tmax):
    n = _poly_normal(poly, nv)
    den = _dot(n[0], n[1], n[2], d[0], d[1], d[2])
    if den == 0.0:
        return INF
    t = _dot(n[0], n[1], n[2], poly[0, 0] - o[0], poly[0, 1] - o[1], poly[0, 2] - o[2]) / den
    if t <= tmin or t >= tmax:
        return INF
    x0 = o[0] + t * d[0]
    x1 = o[1] + t * d[1]
    x2 = o[2] + t * d[2]
    for i in range(nv):
        a = poly[i]
        b = poly[(i + 1) % nv]
        e0, e1, e2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        w0, w1, w2 = x0 - a[0], x1 - a[1], x2 - a[2]
        c0 = e1 * w2 - e2 * w1
        c1 = e2 * w0 - e0 * w2
        c2 = e0 * w1 - e1 * w0
        if _dot(c0, c1, c2, n[0], n[1], n[2]) < 0.0:
            return INF
    return t


@nb.njit(cache=True)
def _hit_disk(o, d, disk, tmin, tmax):
    den = disk[3] * d[0] + disk[4] * d[1] + disk[5] * d[2]
    if den == 0.0:
        return INF
    t = (disk[3] * (disk[0] - o[0]) + disk[4] * (disk[1] - o[1]) + disk[5] * (disk[2] - o[2])) / den
    if t <= tmin or t >= tmax:
        return INF
    r2 = 0.0
    for k in range(3):
        x = o[k] + t * d[k] - disk[k]
        r2 += x * x
    if r2 > disk[6] * disk[6]:
        return INF
    return t


@nb.njit(cache=True)
def _hit_sphere(o, d, sph, tmin, tmax):
    oc0 = o[0] - sph[0]
    oc1 = o[1] - sph[1]
    oc2 = o[2] - sph[2]
    a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    b = oc0 * d[0] + oc1 * d[1] + oc2 * d[2]
    r = sph[3]
    c = oc0 * oc0 + oc1 * oc1 + oc2 * oc2 - r * r
    disc = b * b - a * c
    if disc < 0.0:
        return INF
    sq = np.sqrt(disc)
    for root in ((-b - sq) / a, (-b + sq) / a):
        if root <= tmin or root >= tmax:
            continue
        x0 = oc0 + root * d[0]
        x1 = oc1 + root * d[1]
        x2 = oc2 + root * d[2]
        if (x0 * sph[4] + x1 * sph[5] + x2 * sph[6]) / r >= sph[7]:
            return root
    return INF


@nb.njit(cache=True)
def _group_hit(o, d, groups, g, tmax):
    if g < 0:
        return True
    t0, t1 = ray_box(o, d, groups[g, :3], groups[g, 3:])
    return t1 >= max(t0, 0.0) and t0 <= tmax


@nb.njit(cache=True)
def first_hit(o, d, polys, poly_nv, poly_group, groups, disks, spheres, tmin, tmax):
    """First surface along ``o + t d`` with ``tmin < t < tmax``.

    Returns
    -------
    t : float
        Ray parameter of the hit (``inf`` when none).
    pid : int
        Primitive id (``-1`` when none).
    """
    best = INF
    pid = -1
    ng = groups.shape[0]
    gok = np.empty(ng, np.bool_)
    for g in range(ng):
        gok[g] = _group_hit(o, d, groups, g, tmax)
    for i in range(polys.shape[0]):
        g = poly_group[i]
        if g >= 0 and not gok[g]:
            continue
        t = _hit_poly(o, d, polys[i], poly_nv[i], tmin, min(best, tmax))
        if t < best:
            best = t
            pid = i
    off = polys.shape[0]
    for i in range(disks.shape[0]):
        t = _hit_disk(o, d, disks[i], tmin, min(best, tmax))
        if t < best:
            best = t
            pid = off + i
    off += disks.shape[0]
    for i in range(spheres.shape[0]):
        t = _hit_sphere(o, d, spheres[i], tmin, min(best, tmax))
        if t < best:
            best = t
            pid = off + i
    return best, pid


@nb.njit(cache=True, parallel=True)
def first_hits(origins, dirs, polys, poly_nv, poly_group, groups, disks, spheres, tmin, tmax):
    """:func:`first_hit` for many rays ``(N, 3)``; returns ``t (N,)`` and ``pid (N,)``."""
    n = origins.shape[0]
    ts = np.empty(n)
    ids = np.empty(n, np.int64)
    for i in nb.prange(n):
        t, p = first_hit(
            origins[i], dirs[i], polys, poly_nv, poly_group, groups, disks, spheres, tmin[i], tmax[i]
        )
        ts[i] = t
        ids[i] = p
    return ts, ids


@nb.njit(cache=True)
def segment_blocked_curved(p0, x, disks, spheres):
    """Whether the open segment ``p0 -> x`` crosses a disk or a sphere (cap)."""
    d = x - p0
    length = np.sqrt(np.sum(d * d))
    if length == 0.0:
        return False
    tmin = 1e-4 / length
    for i in range(disks.shape[0]):
        if _hit_disk(p0, d, disks[i], tmin, 1.0 - tmin) < INF:
            return True
    for i in range(spheres.shape[0]):
        if _hit_sphere(p0, d, spheres[i], tmin, 1.0 - tmin) < INF:
            return True
    return False


@nb.njit(cache=True)
def _clip_linear(lo, hi, alpha, beta):
    """Intersect ``[lo, hi]`` with ``{s : alpha + beta s >= 0}``."""
    if beta > 0.0:
        s = -alpha / beta
        if s > lo:
            lo = s
    elif beta < 0.0:
        s = -alpha / beta
        if s < hi:
            hi = s
    elif alpha < 0.0:
        return 1.0, 0.0
    return lo, hi


@nb.njit(cache=True)
def poly_shadow_interval(p0, o, d, poly, nv, lo, hi):
    """Sub-interval of ``[lo, hi]`` where the segment ``p0 -> o + s d`` crosses a polygon.

    Returns ``(a, b)``; empty when ``a >= b``.
    """
    n = _poly_normal(poly, nv)
    h = n[0] * poly[0, 0] + n[1] * poly[0, 1] + n[2] * poly[0, 2]
    f0 = n[0] * p0[0] + n[1] * p0[1] + n[2] * p0[2] - h
    if abs(f0) < 1e-4:  # the spot lies on this polygon's plane (0.1 um): it cannot shadow
        return 1.0, 0.0
    # (1) o + s d on the far side of the plane: -sign(f0) * f(s) >= 0
    sg = -1.0 if f0 > 0 else 1.0
    fa = n[0] * o[0] + n[1] * o[1] + n[2] * o[2] - h
    fb = n[0] * d[0] + n[1] * d[1] + n[2] * d[2]
    lo, hi = _clip_linear(lo, hi, sg * fa, sg * fb)
    if lo >= hi:
        return lo, hi
    # (2) v(s) = (o - p0) + s d inside the cone over the polygon
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for i in range(nv):
        cx += poly[i, 0] / nv
        cy += poly[i, 1] / nv
        cz += poly[i, 2] / nv
    a0 = o[0] - p0[0]
    a1 = o[1] - p0[1]
    a2 = o[2] - p0[2]
    for i in range(nv):
        va = poly[i] - p0
        vb = poly[(i + 1) % nv] - p0
        c0 = va[1] * vb[2] - va[2] * vb[1]
        c1 = va[2] * vb[0] - va[0] * vb[2]
        c2 = va[0] * vb[1] - va[1] * vb[0]
        if c0 * (cx - p0[0]) + c1 * (cy - p0[1]) + c2 * (cz - p0[2]) < 0.0:
            c0, c1, c2 = -c0, -c1, -c2
        lo, hi = _clip_linear(lo, hi, c0 * a0 + c1 * a1 + c2 * a2, c0 * d[0] + c1 * d[1] + c2 * d[2])
        if lo >= hi:
            return lo, hi
    return lo, hi
