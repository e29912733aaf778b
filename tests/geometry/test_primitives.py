"""Tests of scatterscan.geometry.primitives: packed surfaces and the Numba ray tests.

Every kernel is checked against a plain NumPy reference written here from the
definitions (plane intersection + point-in-convex-polygon, disk radius, sphere
roots + cap membership), on random scenes.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.geometry.primitives import (
    Surfaces,
    empty_surfaces,
    first_hit,
    first_hits,
    poly_shadow_interval,
    ray_box,
    segment_blocked_curved,
)

SETTINGS = settings(max_examples=25, deadline=None)
INF = np.inf


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rand_unit(rng) -> np.ndarray:
    return _unit(rng.normal(size=3))


def _frame(n):
    """Two unit vectors orthogonal to ``n`` and each other."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(n, a))
    return u, np.cross(n, u)


# ------------------------------------------------------------------ builders
def _rect(c, n, a, b, rng=None):
    u, v = _frame(_unit(n))
    if rng is not None:  # random in-plane rotation
        th = rng.uniform(0, 2 * np.pi)
        u, v = np.cos(th) * u + np.sin(th) * v, -np.sin(th) * u + np.cos(th) * v
    c = np.asarray(c, float)
    return np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])


def _random_poly(rng, scale=60.0):
    """A random convex polygon ``(4, 3)`` and its vertex count (3 or 4)."""
    c = rng.uniform(-scale, scale, 3)
    n = _rand_unit(rng)
    kind = rng.integers(3)
    if kind == 0:
        P = _rect(c, n, rng.uniform(5, 40), rng.uniform(5, 40), rng)
        nv = 4
    else:
        # points on an ellipse in angle order: a convex triangle or quadrilateral
        nv = 3 if kind == 1 else 4
        u, v = _frame(n)
        while True:
            th = np.sort(rng.uniform(0, 2 * np.pi, nv))
            gaps = np.diff(np.r_[th, th[0] + 2 * np.pi])
            if gaps.min() > 0.3:
                break
        ra, rb = rng.uniform(5, 40, 2)
        P = np.zeros((4, 3))
        P[:nv] = c + ra * np.cos(th)[:, None] * u + rb * np.sin(th)[:, None] * v
        if nv == 3:
            P[3] = rng.uniform(-1e6, 1e6, 3)  # the unused slot must be ignored
    if rng.random() < 0.5:  # either winding
        P[:nv] = P[:nv][::-1]
    return P, nv


def _pack(polys=(), nvs=(), groups_of=None, groups=None, disks=(), spheres=()) -> Surfaces:
    P = np.ascontiguousarray(np.array(polys, float).reshape(-1, 4, 3))
    nv = np.array(nvs, np.int64).reshape(-1)
    pg = (np.full(len(nv), -1, np.int64) if groups_of is None
          else np.array(groups_of, np.int64).reshape(-1))
    G = np.zeros((0, 6)) if groups is None else np.array(groups, float).reshape(-1, 6)
    D = np.array(disks, float).reshape(-1, 7)
    S = np.array(spheres, float).reshape(-1, 8)
    return Surfaces(P, nv, pg, np.ascontiguousarray(G), np.ascontiguousarray(D),
                    np.ascontiguousarray(S))


def _random_scene(rng) -> Surfaces:
    polys, nvs = [], []
    for _ in range(rng.integers(0, 6)):
        P, nv = _random_poly(rng)
        polys.append(P)
        nvs.append(nv)
    disks = [np.r_[rng.uniform(-60, 60, 3), _rand_unit(rng), rng.uniform(5, 40)]
             for _ in range(rng.integers(0, 4))]
    spheres = [np.r_[rng.uniform(-60, 60, 3), rng.uniform(5, 40), _rand_unit(rng),
                     rng.choice([-1.0, rng.uniform(-0.9, 0.9)])]
               for _ in range(rng.integers(0, 4))]
    return _pack(polys, nvs, disks=disks, spheres=spheres)


# ---------------------------------------------------------------- references
def _ref_poly(o, d, P, nv, tmin, tmax):
    """(t, margin): hit parameter (inf: none) and the distance of the plane hit to the
    nearest edge line (for skipping near-degenerate rays)."""
    V = P[:nv]
    n = np.cross(V[1] - V[0], V[2] - V[0])
    n /= np.linalg.norm(n)
    den = n @ d
    if abs(den) < 1e-12:
        return INF, 0.0
    t = n @ (V[0] - o) / den
    X = o + t * d
    u, v = _frame(n)
    q = np.c_[(V - X) @ u, (V - X) @ v]  # polygon around X in 2D
    cross = [q[i, 0] * q[(i + 1) % nv, 1] - q[i, 1] * q[(i + 1) % nv, 0] for i in range(nv)]
    edge = [np.linalg.norm(q[(i + 1) % nv] - q[i]) for i in range(nv)]
    dist = np.abs(cross) / np.array(edge)
    margin = min(dist.min(), abs(t - tmin), abs(t - tmax))
    inside = all(c > 0 for c in cross) or all(c < 0 for c in cross)
    if not inside or not (tmin < t < tmax):
        return INF, margin
    return t, margin


def _ref_disk(o, d, D, tmin, tmax):
    c, n, r = D[:3], D[3:6], D[6]
    den = n @ d
    if abs(den) < 1e-12:
        return INF, 0.0
    t = n @ (c - o) / den
    rho = np.linalg.norm(o + t * d - c)
    margin = min(abs(rho - r), abs(t - tmin), abs(t - tmax))
    if rho > r or not (tmin < t < tmax):
        return INF, margin
    return t, margin


def _ref_sphere(o, d, S, tmin, tmax):
    c, r, axis, cap = S[:3], S[3], S[4:7], S[7]
    oc = o - c
    a, b, cc = d @ d, oc @ d, oc @ oc - r * r
    disc = b * b - a * cc
    if disc < 0:
        return INF, np.sqrt(-disc) / a
    sq = np.sqrt(disc)
    margin = sq / a
    for t in ((-b - sq) / a, (-b + sq) / a):
        h = (oc + t * d) @ axis / r
        if cap > -1:
            margin = min(margin, abs(h - cap) * r)
        margin = min(margin, abs(t - tmin), abs(t - tmax))
        if tmin < t < tmax and h >= cap:
            return t, margin
    return INF, margin


def _ref_first_hit(o, d, s: Surfaces, tmin, tmax):
    """(t, pid, ok): ok is False where the ray grazes an edge or two hits nearly tie."""
    hits, margins = [], []
    for i in range(s.n_polys):
        t, m = _ref_poly(o, d, s.polys[i], s.poly_nv[i], tmin, tmax)
        hits.append(t)
        margins.append(m)
    for i in range(s.n_disks):
        t, m = _ref_disk(o, d, s.disks[i], tmin, tmax)
        hits.append(t)
        margins.append(m)
    for i in range(s.n_spheres):
        t, m = _ref_sphere(o, d, s.spheres[i], tmin, tmax)
        hits.append(t)
        margins.append(m)
    if not hits:
        return INF, -1, True
    hits = np.array(hits)
    ok = min(margins) > 1e-6
    order = np.sort(hits[np.isfinite(hits)])
    if order.size > 1 and order[1] - order[0] < 1e-6:
        ok = False
    pid = int(np.argmin(hits)) if np.isfinite(hits).any() else -1
    return (hits[pid] if pid >= 0 else INF), pid, ok


def _random_rays(rng, n, target=80.0, radius=400.0):
    o = np.array([_rand_unit(rng) * radius for _ in range(n)])
    tgt = rng.uniform(-target, target, (n, 3))
    return o, _unit(tgt - o)


# -------------------------------------------------------------------- ray_box
def test_ray_box_by_hand():
    lo, hi = np.zeros(3), np.ones(3)
    assert ray_box(np.array([-1.0, 0.5, 0.5]), np.array([1.0, 0.0, 0.0]), lo, hi) == (1.0, 2.0)
    assert ray_box(np.array([2.0, 0.5, 0.5]), np.array([1.0, 0.0, 0.0]), lo, hi) == (-2.0, -1.0)
    t0, t1 = ray_box(np.array([0.5, 0.5, 0.5]), _unit([1.0, 1.0, 0.0]), lo, hi)
    assert t0 < 0 < t1
    # parallel to a slab and outside it: a miss
    t0, t1 = ray_box(np.array([-1.0, 2.0, 0.5]), np.array([1.0, 0.0, 0.0]), lo, hi)
    assert t0 > t1
    # oblique miss
    t0, t1 = ray_box(np.array([-1.0, 0.5, 0.5]), _unit([1.0, 3.0, 0.0]), lo, hi)
    assert t0 > t1


@given(seed=st.integers(0, 2**32 - 1))
@SETTINGS
def test_ray_box_property(seed):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-50, 0, 3)
    hi = lo + rng.uniform(1, 60, 3)
    for _ in range(20):
        o = rng.uniform(-100, 100, 3)
        d = _rand_unit(rng)
        t0, t1 = ray_box(o, d, lo, hi)
        ts = np.linspace(-300, 300, 6001)
        X = o + ts[:, None] * d
        inside = np.all((X >= lo) & (X <= hi), axis=1)
        h = ts[1] - ts[0]
        if t0 > t1:
            assert not inside.any()
        else:
            assert np.all(inside[(ts > t0 + h) & (ts < t1 - h)])
            assert not np.any(inside[(ts < t0 - h) | (ts > t1 + h)])


# ------------------------------------------------------------------ first_hit
def _call_first_hit(o, d, s: Surfaces, tmin=1e-6, tmax=INF):
    return first_hit(np.asarray(o, float), np.asarray(d, float), *s.astuple(), tmin, tmax)


def test_empty_scene():
    s = empty_surfaces()
    assert s.n_total == 0
    assert _call_first_hit([0, 0, 0], [0, 0, 1], s) == (INF, -1)


def test_first_hit_by_hand():
    rect = _rect([0, 0, 0], [0, 0, 1], 1.0, 1.0)
    disk = [0.0, 0.0, -2.0, 0.0, 0.0, 1.0, 1.0]
    sph = [0.0, 0.0, -10.0, 1.0, 0.0, 0.0, 1.0, -1.0]
    s = _pack([rect], [4], disks=[disk], spheres=[sph])
    assert s.n_polys == s.n_disks == s.n_spheres == 1 and s.n_total == 3
    down = [0.0, 0.0, -1.0]
    assert _call_first_hit([0, 0, 5], down, s) == (5.0, 0)
    assert _call_first_hit([0, 0, 5], down, s, tmax=4.0) == (INF, -1)
    assert _call_first_hit([0, 0, 5], down, s, tmin=5.0) == (7.0, 1)  # t > tmin, strictly
    assert _call_first_hit([0, 0, 5], down, s, tmin=8.0) == (14.0, 2)  # ids: polys, disks, spheres
    assert _call_first_hit([0, 0, -1], down, s) == (1.0, 1)  # from below the rect
    assert _call_first_hit([1.5, 0, 5], down, s) == (INF, -1)  # beside everything
    assert _call_first_hit([0, 0, 5], [1.0, 0.0, 0.0], s) == (INF, -1)  # parallel
    # the rect seen from behind (either side counts)
    assert _call_first_hit([0.5, 0.5, -1], [0.0, 0.0, 1.0], s) == (1.0, 0)


def test_triangle_ignores_fourth_vertex():
    tri = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [1e9, -1e9, 3.0]], float)
    s = _pack([tri], [3])
    assert _call_first_hit([0.4, 0.4, 1], [0, 0, -1.0], s) == (1.0, 0)
    assert _call_first_hit([1.2, 1.2, 1], [0, 0, -1.0], s) == (INF, -1)  # beyond the hypotenuse


def test_sphere_caps_by_hand():
    up = [0.0, 0.0, 1.0]
    hemi = _pack(spheres=[[0, 0, 0, 1.0, 0, 0, 1, 0.0]])  # upper hemisphere (z >= 0)
    assert _call_first_hit([0, 0, 10], [0, 0, -1.0], hemi) == (9.0, 0)  # outside of the cap
    assert _call_first_hit([0, 0, -10], up, hemi) == (11.0, 0)  # through the open side
    assert _call_first_hit([0, 0, 0], up, hemi) == (1.0, 0)  # from the centre
    assert _call_first_hit([0, 0, 0], [0, 0, -1.0], hemi) == (INF, -1)
    small = _pack(spheres=[[0, 0, 0, 1.0, 0, 0, 1, 0.9]])  # cap z >= 0.9
    assert _call_first_hit([0.5, 0, -10], up, small) == (INF, -1)  # z = 0.866 < 0.9
    t, pid = _call_first_hit([0.3, 0, -10], up, small)
    assert pid == 0 and t == pytest.approx(10 + np.sqrt(1 - 0.09))
    full = _pack(spheres=[[1, 2, 3, 2.0, 1, 0, 0, -1.0]])
    t, pid = _call_first_hit([1, 2, -7], up, full)
    assert (t, pid) == (pytest.approx(8.0), 0)
    # tmin/tmax select the far root
    assert _call_first_hit([1, 2, -7], up, full, tmin=8.5)[0] == pytest.approx(12.0)
    assert _call_first_hit([1, 2, -7], up, full, tmax=8.0) == (INF, -1)


@given(seed=st.integers(0, 2**32 - 1))
@SETTINGS
def test_sphere_cap_membership(seed):
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(-10, 10, 3), rng.uniform(1, 20)
    axis, cap = _rand_unit(rng), rng.uniform(-1, 1)
    s = _pack(spheres=[np.r_[c, r, axis, cap]])
    o, d = _random_rays(rng, 30, target=r, radius=60.0)
    o = o + c
    for k in range(len(o)):
        t, pid = _call_first_hit(o[k], d[k], s)
        ref, margin = _ref_sphere(o[k], d[k], s.spheres[0], 1e-6, INF)
        if margin < 1e-6:
            continue
        if ref == INF:
            assert (t, pid) == (INF, -1)
            continue
        assert pid == 0
        X = o[k] + t * d[k]
        assert np.linalg.norm(X - c) == pytest.approx(r, rel=1e-9)
        assert (X - c) @ axis / r >= cap
        assert t == pytest.approx(ref, rel=1e-9)


@given(seed=st.integers(0, 2**32 - 1))
@SETTINGS
def test_first_hit_matches_reference(seed):
    rng = np.random.default_rng(seed)
    s = _random_scene(rng)
    n = 40
    o, d = _random_rays(rng, n)
    tmin = rng.choice([1e-6, 100.0], n)
    tmax = rng.choice([INF, 450.0, 500.0], n)
    ts, ids = first_hits(o, d, *s.astuple(), tmin, tmax)
    checked = 0
    for k in range(n):
        t, pid = _call_first_hit(o[k], d[k], s, tmin[k], tmax[k])
        assert (ts[k], ids[k]) == (t, pid)  # first_hits == first_hit
        rt, rpid, ok = _ref_first_hit(o[k], d[k], s, tmin[k], tmax[k])
        if not ok:
            continue
        checked += 1
        assert pid == rpid
        if rpid < 0:
            assert t == INF
        else:
            assert t == pytest.approx(rt, rel=1e-9, abs=1e-9)
    assert checked > n // 2


@given(seed=st.integers(0, 2**32 - 1))
@SETTINGS
def test_group_culling_is_transparent(seed):
    """Triangles of a mesh grouped under their bounding box hit exactly as ungrouped."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-40, 40, 3)
    verts = c + rng.normal(size=(6, 3)) * 20
    tris = [(0, 1, 2), (0, 2, 3), (1, 3, 4), (2, 4, 5), (0, 4, 5), (1, 2, 5)]
    polys = np.zeros((len(tris), 4, 3))
    for i, tri in enumerate(tris):
        polys[i, :3] = verts[list(tri)]
    nvs = [3] * len(tris)
    box = np.r_[verts.min(axis=0) - 1e-9, verts.max(axis=0) + 1e-9]
    rect, _ = _random_poly(rng)
    plain = _pack([*polys, rect], [*nvs, 4])
    grouped = _pack([*polys, rect], [*nvs, 4], groups_of=[0] * len(tris) + [-1], groups=[box])
    o, d = _random_rays(rng, 60)
    # and rays starting inside the box (from the mesh's inside)
    o = np.r_[o, verts.mean(axis=0) + rng.normal(size=(30, 3))]
    d = np.r_[d, _unit(rng.normal(size=(30, 3)))]
    tmin, tmax = np.full(90, 1e-6), np.full(90, INF)
    a = first_hits(o, d, *plain.astuple(), tmin, tmax)
    b = first_hits(o, d, *grouped.astuple(), tmin, tmax)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # a box that the ray misses culls its triangles
    away = [1e4, 1e4, 1e4, 1e4 + 1, 1e4 + 1, 1e4 + 1]
    far = _pack(polys, nvs, groups_of=[0] * len(tris), groups=[away])
    t, ids = first_hits(o, d, *far.astuple(), tmin, tmax)
    assert np.all(ids == -1) and np.all(t == INF)


# ----------------------------------------------------- segment_blocked_curved
def test_segment_blocked_curved_by_hand():
    disk = np.array([[0, 0, 0, 0, 0, 1, 1.0]])
    sph = np.array([[0, 0, 10, 1.0, 0, 0, 1, -1.0]])
    none_d, none_s = np.zeros((0, 7)), np.zeros((0, 8))
    p0 = np.array([0.0, 0.0, -5.0])
    assert segment_blocked_curved(p0, np.array([0, 0, 5.0]), disk, none_s)
    assert not segment_blocked_curved(p0, np.array([0, 0, -1.0]), disk, none_s)  # stops short
    assert not segment_blocked_curved(p0, np.array([3, 0, 5.0]), disk, none_s)  # passes beside
    assert not segment_blocked_curved(p0, np.array([0, 0, 0.0]), disk, none_s)  # ends on it
    assert not segment_blocked_curved(p0, p0.copy(), disk, none_s)  # zero length
    assert segment_blocked_curved(p0, np.array([0, 0, 20.0]), none_d, sph)
    assert not segment_blocked_curved(p0, np.array([0, 0, 8.0]), none_d, sph)
    # the end point inside a sphere: the segment crosses it once, blocked
    assert segment_blocked_curved(p0, np.array([0, 0, 10.0]), none_d, sph)
    # a cap that the segment misses
    cap = np.array([[0, 0, 10, 1.0, 1, 0, 0, 0.5]])
    assert not segment_blocked_curved(p0, np.array([0, 0, 20.0]), none_d, cap)


@given(seed=st.integers(0, 2**32 - 1))
@SETTINGS
def test_segment_blocked_curved_matches_reference(seed):
    rng = np.random.default_rng(seed)
    s = _random_scene(rng)
    for _ in range(30):
        p0 = rng.uniform(-100, 100, 3)
        x = rng.uniform(-100, 100, 3)
        seg = x - p0
        L = np.linalg.norm(seg)
        tmin = 1e-4 / L
        margins, hit = [], False
        for D in s.disks:
            t, m = _ref_disk(p0, seg, D, tmin, 1 - tmin)
            hit |= t < INF
            margins.append(m)
        for S in s.spheres:
            t, m = _ref_sphere(p0, seg, S, tmin, 1 - tmin)
            hit |= t < INF
            margins.append(m)
        if margins and min(margins) * L < 1e-6:
            continue
        assert segment_blocked_curved(p0, x, s.disks, s.spheres) == hit


# ------------------------------------------------------- poly_shadow_interval
def _segments_cross(p0, X, P, nv):
    """Whether each segment ``p0 -> X[k]`` crosses the convex polygon (vectorised
    plane intersection + point-in-polygon, as :func:`_ref_poly`)."""
    V = P[:nv]
    n = _unit(np.cross(V[1] - V[0], V[2] - V[0]))
    seg = X - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((V[0] - p0) @ n) / (seg @ n)
    Y = p0 + t[:, None] * seg
    u, v = _frame(n)
    q = np.stack([(V[None] - Y[:, None]) @ u, (V[None] - Y[:, None]) @ v], axis=-1)
    qn = np.roll(q, -1, axis=1)
    cross = q[..., 0] * qn[..., 1] - q[..., 1] * qn[..., 0]
    inside = np.all(cross > 0, axis=1) | np.all(cross < 0, axis=1)
    return inside & (t > 0) & (t < 1)


def test_poly_shadow_interval_by_hand():
    # square |x|, |y| <= 1 at z = 0, lit spot above it; view ray along x at depth z = -1
    P = _rect([0, 0, 0], [0, 0, 1], 1.0, 1.0)
    p0 = np.array([0.0, 0.0, 1.0])
    o, d = np.array([-10.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    # the segment p0 -> (x, 0, -1) meets z = 0 at x / 2: crosses for |x| <= 2
    a, b = poly_shadow_interval(p0, o, d, P, 4, -100.0, 100.0)
    assert (a, b) == (pytest.approx(8.0), pytest.approx(12.0))
    a, b = poly_shadow_interval(p0, o, d, P, 4, 9.0, 10.0)  # clipped to [lo, hi]
    assert (a, b) == (pytest.approx(9.0), pytest.approx(10.0))
    a, b = poly_shadow_interval(p0, o, d, P, 4, 13.0, 20.0)
    assert a >= b
    # view ray on the lit side: never shadowed
    a, b = poly_shadow_interval(p0, np.array([-10.0, 0.0, 0.5]), d, P, 4, -100.0, 100.0)
    assert a >= b
    # lit spot in the polygon's plane: empty
    a, b = poly_shadow_interval(np.array([5.0, 0.0, 0.0]), o, d, P, 4, -100.0, 100.0)
    assert a >= b
    # view ray through the centre, perpendicular to the plane: shadowed until it crosses
    a, b = poly_shadow_interval(p0, np.array([0.0, 0.0, -3.0]), np.array([0.0, 0.0, 1.0]),
                                P, 4, -100.0, 100.0)
    assert (a, b) == (pytest.approx(-100.0), pytest.approx(3.0))
    # view rays parallel to the plane, beside and behind it
    up = np.array([0.0, 1.0, 0.0])
    a, b = poly_shadow_interval(p0, np.array([0.5, -10.0, -1.0]), up, P, 4, -100.0, 100.0)
    assert (a, b) == (pytest.approx(8.0), pytest.approx(12.0))
    a, b = poly_shadow_interval(p0, np.array([-10.0, -10.0, -1.0]), up, P, 4, -100.0, 100.0)
    assert a >= b


@given(seed=st.integers(0, 2**32 - 1), behind=st.booleans())
@SETTINGS
def test_poly_shadow_interval_matches_grid(seed, behind):
    rng = np.random.default_rng(seed)
    for _ in range(4):
        P, nv = _random_poly(rng, scale=30.0)
        V = P[:nv]
        cen = V.mean(axis=0)
        n = _unit(np.cross(V[1] - V[0], V[2] - V[0]))
        p0 = cen + rng.uniform(-60, 60, 3)
        if abs((p0 - cen) @ n) < 1.0:
            p0 = p0 + 5.0 * n
        if behind:
            # aim the view ray at a point behind the polygon as seen from p0
            Q = cen + rng.normal(size=3) * 20
            Q -= ((Q - cen) @ n) * n
            T = p0 + rng.uniform(1.2, 3.0) * (Q - p0)
        else:
            T = cen + rng.uniform(-80, 80, 3)
        d = _rand_unit(rng)
        lo, hi = -150.0, 150.0
        o = T - rng.uniform(lo / 2, hi / 2) * d
        a, b = poly_shadow_interval(p0, o, d, P, nv, lo, hi)
        s = np.linspace(lo, hi, 3001)
        h = s[1] - s[0]
        brute = _segments_cross(p0, o + s[:, None] * d, P, nv)
        if a >= b:
            assert not brute.any()
            continue
        assert lo <= a < b <= hi
        assert np.all(brute[(s > a + h) & (s < b - h)])
        assert not np.any(brute[(s < a - h) | (s > b + h)])
        assert brute.any() or b - a < 2 * h
