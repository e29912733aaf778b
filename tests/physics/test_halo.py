"""The halo (eqs. 1-4): Gauss–Legendre in phi against adaptive quadrature of eq. (3) in s.

The reference integrates, along the view ray ``o + s d`` with ``s_near <= s <= s_far``,

    sigma_s p(omega . -d) E f(l_i, omega) max(n . omega, 0) / d_s^2
        exp(-sigma_t (d_s + s - s_near)) V(s)

(the docstring of :mod:`scatterscan.physics.halo`) with ``scipy.integrate.quad``,
independently of the kernel's change of variable, node allocation and shadow cuts.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import integrate

from scatterscan.geometry.primitives import Surfaces, empty_surfaces
from scatterscan.physics.halo import Lobe, gauss_legendre_table, halo_basis, halo_radiance
from scatterscan.physics.medium import Medium, hg_phase

MEDIUM = Medium(sigma_t=1.23e-4, albedo=0.9, g=0.714)
THICK = Medium(sigma_t=5e-3, albedo=0.6, g=0.5)
SPOT = np.array([10.0, -20.0, 30.0])
NORMAL = np.array([1.0, 0.4, 1.0]) / np.linalg.norm([1.0, 0.4, 1.0])
INCIDENT = -np.array([0.3, 0.9, 0.5]) / np.linalg.norm([0.3, 0.9, 0.5])
POWER = 2.0
LO, HI = -300.0, 300.0


def _box(o, d):
    with np.errstate(divide="ignore"):
        a = (LO - o) / d
        b = (HI - o) / d
    return max(float(np.max(np.minimum(a, b))), 0.0), float(np.min(np.maximum(a, b)))


def _ray_near_spot(rng, dist):
    """A random view ray passing ``dist`` mm from the spot, with its tank interval."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    e = rng.normal(size=3)
    e -= (e @ d) * d
    e /= np.linalg.norm(e)
    o = SPOT + dist * e - 1000.0 * d
    sn, sf = _box(o, d)
    return o, d, sn, sf


def _reference(o, d, sn, sf, lobe, medium, visible=None, breaks=(), spot=SPOT, normal=NORMAL,
               incident=INCIDENT, power=POWER):
    """Adaptive quadrature of eq. (3) over ``s`` (eq. 4)."""

    def f(s):
        x = o + s * d
        r = x - spot
        ds = np.linalg.norm(r)
        w = r / ds
        cn = w @ normal
        if cn <= 0 or (visible is not None and not visible(x)):
            return 0.0
        fr = lobe.evaluate(normal, incident, w)
        return (medium.sigma_s * hg_phase(w @ -d, medium.g) * power * fr * cn / ds**2
                * np.exp(-medium.sigma_t * (ds + s - sn)))

    s0 = (spot - o) @ d
    D = np.linalg.norm(o + s0 * d - spot)
    pts = [s0 + k * D for k in (-100, -10, -3, -1, 0, 1, 3, 10, 100)]
    nd = normal @ d
    if abs(nd) > 1e-12:
        pts.append((normal @ (spot - o)) / nd)  # the kink at the tangent plane
    pts += list(breaks)
    pts = sorted(p for p in pts if sn < p < sf)
    v, _ = integrate.quad(f, sn, sf, points=pts or None, limit=4000, epsabs=0, epsrel=1e-11)
    return v


def _halo(o, d, sn, sf, lobe, medium=MEDIUM, surfaces=None, n_nodes=64):
    return halo_radiance(o[None], d[None], [sn], [sf], SPOT, NORMAL, INCIDENT, POWER, lobe,
                         medium, surfaces or empty_surfaces(), n_nodes=n_nodes)[0]


def _rect_surfaces(corners) -> Surfaces:
    s = empty_surfaces()
    return Surfaces(np.asarray(corners, float).reshape(1, 4, 3), np.array([4]), np.array([-1]),
                    s.groups, s.disks, s.spheres)


LOBES = {
    "lambert": Lobe(0.8),
    "glossy": Lobe(0.3, 0.5, 50.0),
    "sharp-glossy": Lobe(0.1, 0.8, 200.0),
}


@pytest.mark.parametrize("lobe_name", list(LOBES))
@pytest.mark.parametrize("medium", [MEDIUM, THICK], ids=["paper", "thick"])
def test_halo_matches_quadrature_on_random_rays(lobe_name, medium):
    lobe = LOBES[lobe_name]
    rng = np.random.default_rng(7)
    n_nodes = 128 if lobe_name == "sharp-glossy" else 64
    for i in range(16):
        o, d, sn, sf = _ray_near_spot(rng, [0.1, 1.0, 10.0, 120.0][i % 4])
        ref = _reference(o, d, sn, sf, lobe, medium)
        got = _halo(o, d, sn, sf, lobe, medium, n_nodes=n_nodes)
        if ref == 0.0:  # the ray is entirely behind the spot's tangent plane
            assert got == 0.0
        else:
            assert got == pytest.approx(ref, rel=1e-4), (i, o, d)


@pytest.mark.parametrize("lobe_name", ["lambert", "glossy"])
def test_halo_ray_passing_0p1_mm_from_the_spot(lobe_name):
    lobe = LOBES[lobe_name]
    # in front of the spot, crossing the specular direction of the incident beam
    refl = INCIDENT - 2 * (INCIDENT @ NORMAL) * NORMAL
    d = np.cross(refl, [0.0, 0.0, 1.0])
    d /= np.linalg.norm(d)
    e = NORMAL - (NORMAL @ d) * d
    e /= np.linalg.norm(e)
    o = SPOT + 0.1 * e - 1000.0 * d
    sn, sf = _box(o, d)
    ref = _reference(o, d, sn, sf, lobe, MEDIUM)
    assert ref > 0
    for n_nodes in (32, 64):
        assert _halo(o, d, sn, sf, lobe, n_nodes=n_nodes) == pytest.approx(ref, rel=1e-4)


def test_halo_ray_stopping_short_of_the_spot():
    """``s_far`` before the closest approach (the ray stops at a surface)."""
    rng = np.random.default_rng(3)
    lobe = LOBES["glossy"]
    for _ in range(6):
        o, d, sn, sf = _ray_near_spot(rng, 5.0)
        s0 = (SPOT - o) @ d
        for stop in (s0 - 50.0, s0 - 2.0, s0 + 3.0):
            ref = _reference(o, d, sn, stop, lobe, MEDIUM)
            got = _halo(o, d, sn, stop, lobe)
            assert got == pytest.approx(ref, rel=1e-4, abs=1e-300)


def test_halo_is_zero_for_an_empty_interval_and_linear_in_power():
    rng = np.random.default_rng(5)
    o, d, sn, sf = _ray_near_spot(rng, 3.0)
    lobe = LOBES["lambert"]
    assert _halo(o, d, sn, sn, lobe) == 0.0
    assert _halo(o, d, sf, sn, lobe) == 0.0
    a = halo_radiance(o[None], d[None], [sn], [sf], SPOT, NORMAL, INCIDENT, 1.0, lobe, MEDIUM,
                      empty_surfaces())[0]
    assert _halo(o, d, sn, sf, lobe) == pytest.approx(POWER * a, rel=1e-14)


def test_many_rays_at_once_equal_one_by_one():
    rng = np.random.default_rng(11)
    rays = [_ray_near_spot(rng, r) for r in rng.uniform(0.1, 100.0, size=600)]
    o, d, sn, sf = (np.array(x) for x in zip(*rays, strict=True))
    lobe = LOBES["glossy"]
    many = halo_radiance(o, d, sn, sf, SPOT, NORMAL, INCIDENT, POWER, lobe, MEDIUM,
                         empty_surfaces())
    one = [_halo(o[i], d[i], sn[i], sf[i], lobe) for i in range(0, 600, 37)]
    np.testing.assert_array_equal(many[::37], one)


def test_lambertian_basis_times_intensity_vector_is_the_radiance():
    rng = np.random.default_rng(21)
    rays = [_ray_near_spot(rng, r) for r in [0.1, 0.5, 2.0, 10.0, 50.0, 200.0] * 8]
    o, d, sn, sf = (np.array(x) for x in zip(*rays, strict=True))
    rho = 0.7
    m = POWER * rho / np.pi * NORMAL
    for n_nodes in (16, 64):
        rad = halo_radiance(o, d, sn, sf, SPOT, NORMAL, INCIDENT, POWER, Lobe(rho), MEDIUM,
                            empty_surfaces(), n_nodes=n_nodes)
        basis = halo_basis(o, d, sn, sf, SPOT, MEDIUM, empty_surfaces(), clamp=NORMAL,
                           n_nodes=n_nodes)
        assert basis.shape == (len(rays), 3)
        np.testing.assert_allclose(basis @ m, rad, rtol=1e-12, atol=0)
    assert np.count_nonzero(rad) > len(rays) // 4
    assert np.count_nonzero(rad == 0) > 0  # some rays are behind the tangent plane


def test_unclamped_basis_is_the_linear_integral():
    """``clamp=None``: ``int w omega ds`` with no half-space cut."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        o, d, sn, sf = _ray_near_spot(rng, 4.0)
        b = halo_basis(o[None], d[None], [sn], [sf], SPOT, MEDIUM, empty_surfaces(),
                       n_nodes=256)[0]
        for k in range(3):
            def f(s, k=k, o=o, d=d, sn=sn):
                r = o + s * d - SPOT
                ds = np.linalg.norm(r)
                w = r / ds
                return (MEDIUM.sigma_s * hg_phase(w @ -d, MEDIUM.g) * w[k] / ds**2
                        * np.exp(-MEDIUM.sigma_t * (ds + s - sn)))
            s0 = (SPOT - o) @ d
            pts = [p for p in (s0 - 40, s0 - 4, s0, s0 + 4, s0 + 40) if sn < p < sf]
            ref, _ = integrate.quad(f, sn, sf, points=pts, limit=2000, epsabs=1e-14,
                                    epsrel=1e-10)
            assert b[k] == pytest.approx(ref, rel=1e-6, abs=1e-10 * np.abs(b).max())


# ------------------------------------------------------------------------- shadows
#: A 60 x 40 mm sheet 40 mm in front of the spot, tilted.
_C = SPOT + 40.0 * NORMAL + np.array([5.0, 0.0, -3.0])
_U = np.cross(NORMAL, [0.0, 1.0, 0.0])
_U /= np.linalg.norm(_U)
_V = np.cross(NORMAL + np.array([0.2, 0.0, 0.0]), _U)
_V -= (_V @ _U) * _U
_V /= np.linalg.norm(_V)
_N = np.cross(_U, _V)
SHEET = np.array([_C - 30 * _U - 20 * _V, _C + 30 * _U - 20 * _V, _C + 30 * _U + 20 * _V,
                  _C - 30 * _U + 20 * _V])


def _sheet_visible(x):
    """Brute force: does the segment spot -> x miss the sheet?"""
    den = _N @ (x - SPOT)
    if den == 0:
        return True
    t = _N @ (_C - SPOT) / den
    if not 0 < t < 1:
        return True
    q = SPOT + t * (x - SPOT) - _C
    return not (abs(q @ _U) <= 30 and abs(q @ _V) <= 20)


def _shadow_edges(o, d, sn, sf, n=20001):
    """Where the brute-force visibility switches along the ray (sampled, then bisected)."""
    s = np.linspace(sn, sf, n)
    v = np.array([_sheet_visible(o + si * d) for si in s])
    edges = []
    for i in np.flatnonzero(v[1:] != v[:-1]):
        a, b = s[i], s[i + 1]
        va = v[i]
        for _ in range(60):
            m = 0.5 * (a + b)
            if _sheet_visible(o + m * d) == va:
                a = m
            else:
                b = m
        edges.append(0.5 * (a + b))
    return edges


def _rays_through_the_shadow(rng, count):
    """Rays passing near the spot, many of them through the sheet's shadow."""
    out = []
    while len(out) < count:
        target = _C + rng.uniform(-25, 25) * _U + rng.uniform(-15, 15) * _V
        far = SPOT + rng.uniform(1.5, 4.0) * (target - SPOT)  # a point in the shadow
        d = rng.normal(size=3)
        d -= (d @ NORMAL) * NORMAL * 0.5
        d /= np.linalg.norm(d)
        o = far - 800.0 * d
        sn, sf = _box(o, d)
        out.append((o, d, sn, sf))
    return out


@pytest.mark.parametrize("lobe_name", ["lambert", "glossy"])
def test_rect_shadow_matches_brute_force_visibility(lobe_name):
    lobe = LOBES[lobe_name]
    surfaces = _rect_surfaces(SHEET)
    rng = np.random.default_rng(13)
    cut = 0
    for o, d, sn, sf in _rays_through_the_shadow(rng, 10):
        edges = _shadow_edges(o, d, sn, sf)
        cut += bool(edges)
        ref = _reference(o, d, sn, sf, lobe, MEDIUM, visible=_sheet_visible, breaks=edges)
        free = _reference(o, d, sn, sf, lobe, MEDIUM)
        got = _halo(o, d, sn, sf, lobe, surfaces=surfaces)
        assert got == pytest.approx(ref, rel=1e-6, abs=1e-9 * free)
        if edges:
            assert ref < free
    assert cut >= 6  # most rays do cross the shadow


def test_sheet_beside_the_ray_casts_no_shadow():
    far_sheet = SHEET + 500.0 * _U  # outside the tank, nowhere between spot and rays
    rng = np.random.default_rng(17)
    for o, d, sn, sf in _rays_through_the_shadow(rng, 4):
        lobe = LOBES["lambert"]
        a = _halo(o, d, sn, sf, lobe)
        b = _halo(o, d, sn, sf, lobe, surfaces=_rect_surfaces(far_sheet))
        assert a == b


def test_the_lit_surface_does_not_shadow_its_own_spot():
    """The target's own polygon contains the spot: it must not cut the halo."""
    u = np.cross(NORMAL, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(NORMAL, u)
    plate = [SPOT - 80 * u - 60 * v, SPOT + 80 * u - 60 * v, SPOT + 80 * u + 60 * v,
             SPOT - 80 * u + 60 * v]
    rng = np.random.default_rng(19)
    for _ in range(8):
        o, d, sn, sf = _ray_near_spot(rng, rng.uniform(0.5, 40))
        lobe = LOBES["glossy"]
        assert _halo(o, d, sn, sf, lobe, surfaces=_rect_surfaces(plate)) == pytest.approx(
            _halo(o, d, sn, sf, lobe), rel=1e-14, abs=0)


def test_sphere_occluder_tested_per_node():
    """Curved blockers are tested per quadrature node: close to the exact shadow."""
    c = SPOT + 35.0 * NORMAL
    r = 12.0
    s = empty_surfaces()
    surfaces = Surfaces(s.polys, s.poly_nv, s.poly_group, s.groups, s.disks,
                        np.array([[*c, r, 0.0, 0.0, 1.0, -1.0]]))

    def visible(x):
        dd = x - SPOT
        t = np.clip((c - SPOT) @ dd / (dd @ dd), 0, 1)
        return np.linalg.norm(SPOT + t * dd - c) > r

    rng = np.random.default_rng(23)
    lobe = LOBES["lambert"]
    for _ in range(5):
        far = SPOT + 3.0 * (c - SPOT) + rng.uniform(-8, 8, size=3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        o = far - 800.0 * d
        sn, sf = _box(o, d)
        sgrid = np.linspace(sn, sf, 40001)
        vis = np.array([visible(o + x * d) for x in sgrid])
        edges = list(sgrid[1:][vis[1:] != vis[:-1]])
        ref = _reference(o, d, sn, sf, lobe, MEDIUM, visible=visible, breaks=edges)
        free = _reference(o, d, sn, sf, lobe, MEDIUM)
        got = _halo(o, d, sn, sf, lobe, surfaces=surfaces, n_nodes=512)
        assert got == pytest.approx(ref, rel=2e-2, abs=1e-3 * free)


# ---------------------------------------------------------------------- quadrature
def test_gauss_legendre_table_rows():
    x, w = gauss_legendre_table(40)
    assert x.shape == w.shape == (41, 40)
    for k in (1, 2, 7, 40):
        xr, wr = np.polynomial.legendre.leggauss(k)
        np.testing.assert_allclose(x[k, :k], xr, atol=1e-14)
        np.testing.assert_allclose(w[k, :k], wr, rtol=1e-11)
        assert np.all(x[k, k:] == 0) and np.all(w[k, k:] == 0)
        # exact for polynomials of degree 2k - 1
        assert w[k, :k] @ x[k, :k] ** (2 * k - 2) == pytest.approx(2 / (2 * k - 1), rel=1e-12)


def test_importing_the_halo_module_is_fast():
    """The 512-order Gauss–Legendre table used to be built at import (20-80 s)."""
    code = ("import time; t = time.perf_counter(); import scatterscan.physics.halo; "
            "print(time.perf_counter() - t)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert float(r.stdout) < 10.0


# ------------------------------------------- the basis over a pixel's footprint


def _edge_pixel(yv, p=0.3):
    """A pixel's 3 x 3 sub-rays (``p`` mm apart) along -z at ``x = 60``, ``y = yv``: the
    rays run parallel to the top edge (``y = 0``, along z) of a sheet in the plane
    ``x = 50``, seen from a spot behind it at ``(0, -30, 0)``; a ray is in the sheet's
    shadow exactly where ``y < 6``."""
    from scatterscan.geometry.camera import subpixel_offsets

    off = subpixel_offsets(3) * 3 * p  # sub-rays p apart
    o = np.array([[60.0 + du, yv + dv, 300.0] for du, dv in off])
    d = np.tile([0.0, 0.0, -1.0], (9, 1))
    sn = np.zeros(9)
    sf = np.full(9, 600.0)
    return o, d, sn, sf


_EDGE_SPOT = np.array([0.0, -30.0, 0.0])
_EDGE_SHEET = [[50.0, 0.0, -400.0], [50.0, 0.0, 400.0], [50.0, -400.0, 400.0],
               [50.0, -400.0, -400.0]]  # wider than the tank: a ray is all lit or all dark


def test_footprint_basis_is_the_centre_ray_away_from_shadow_edges():
    from scatterscan.physics.halo import halo_basis_footprint

    surfaces = _rect_surfaces(_EDGE_SHEET)
    for yv in (20.0, -20.0):  # lit / in the shadow, all sub-rays alike
        o, d, sn, sf = _edge_pixel(yv)
        got = halo_basis_footprint(o[None], d[None], sn[None], sf[None], _EDGE_SPOT, MEDIUM,
                                   surfaces, n_nodes=32)
        want = halo_basis(o[4:5], d[4:5], sn[4:5], sf[4:5], _EDGE_SPOT, MEDIUM, surfaces,
                          n_nodes=32)
        np.testing.assert_array_equal(got, want)
    assert np.all(want == 0.0)  # the last one is dark


def test_footprint_basis_is_the_mean_of_the_sub_rays_across_an_edge():
    """Where the shadow's edge runs along the pixel, the centre ray's basis is a step of
    the spot's position (all lit or all dark); the footprint's is the mean of its 9
    sub-rays: the lit one times the fraction of its sub-rays above the shadow's edge
    (``y >= 0.6 x - 30``: it slants across the pixel's columns)."""
    from scatterscan.physics.halo import halo_basis_footprint

    surfaces = _rect_surfaces(_EDGE_SHEET)
    lit = halo_basis(*(a[4:5] for a in _edge_pixel(6.5)), _EDGE_SPOT, MEDIUM, surfaces,
                     n_nodes=32)[0]
    assert np.all(lit != 0.0)
    fractions, expected = [], []
    for yv in (5.5, 5.8, 6.05, 6.2, 6.5):  # sub-rows at yv - 0.3, yv, yv + 0.3
        o, d, sn, sf = _edge_pixel(yv)
        got = halo_basis_footprint(o[None], d[None], sn[None], sf[None], _EDGE_SPOT, MEDIUM,
                                   surfaces, n_nodes=32)[0]
        each = halo_basis(o, d, sn, sf, _EDGE_SPOT, MEDIUM, surfaces, n_nodes=32)
        centre = each[4]
        if 5.7 < yv < 6.3:
            np.testing.assert_allclose(got, each.mean(axis=0), rtol=1e-12)
        else:
            np.testing.assert_array_equal(got, centre)
        fractions.append(float(got[0] / lit[0]))
        expected.append(float(np.mean(o[:, 1] >= 0.6 * o[:, 0] - 30.0)))
    assert 0.0 < expected[1] < expected[2] < expected[3] < 1.0  # the edge crosses the pixel
    np.testing.assert_allclose(fractions, expected, atol=0.02)
