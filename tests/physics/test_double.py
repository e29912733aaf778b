"""Double scattering (``physics/double.py``): linearity, symmetry, the sigma_s^2 law and a
brute-force integral (the validation against Mitsuba is ``tests/validation/test_mitsuba_double.py``)."""

import numpy as np
import pytest
from scipy.special import roots_legendre

from scatterscan.geometry.primitives import Surfaces, box_intervals, empty_surfaces
from scatterscan.physics.double import DoubleQuadrature, double_basis, double_radiance
from scatterscan.physics.halo import Lobe, halo_basis
from scatterscan.physics.medium import Medium

HALF = 60.0
BOX = (np.full(3, -HALF), np.full(3, HALF))
MED = Medium(5e-3, 1.0, 0.714)
P0 = np.array([5.0, -3.0, 2.0])
N0 = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])


def _rays():
    o = np.array([[-20.0, 25.0, -200.0], [10.0, 0.0, -200.0], [0.0, 5.0, -200.0]])
    d = np.array([[0.05, -0.1, 1.0], [0.0, 0.02, 1.0], [0.0, 0.0, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sn, sf = box_intervals(o, d, *BOX)
    return o, d, sn, sf


def _hg(g, c):
    den = 1 + g * g - 2 * g * c
    return (1 - g * g) / (4 * np.pi * den * np.sqrt(den))


def _brute(o, d, sn, sf, p0, m, med, n_dir=4000, n_r=40, n_s=48):
    """``L2 = basis . m`` of one ray, integrating over the *first* scattering point ``y`` in
    spherical coordinates about the spot (``dy = r^2 dr dOmega``, uniform Fibonacci
    directions, Gauss-Legendre in r) and then, per ``y``, along the view ray
    (phi-substituted about ``y``): a different order and parametrisation than the kernel."""
    i = np.arange(n_dir) + 0.5
    z = 1 - 2 * i / n_dir
    a = np.pi * (1 + 5 ** 0.5) * np.arange(n_dir)
    om = np.stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z], -1)
    intensity = np.maximum(om @ m, 0.0)
    om, intensity = om[intensity > 0], intensity[intensity > 0]
    with np.errstate(divide="ignore"):
        t = np.where(om > 0, (HALF - p0) / om, np.where(om < 0, (-HALF - p0) / om, np.inf))
    rmax = t.min(1)
    xr, wr = roots_legendre(n_r)
    xs, ws = roots_legendre(n_s)
    st, ss = med.sigma_t, med.sigma_s
    total = 0.0
    for k in range(om.shape[0]):
        r = 0.5 * rmax[k] * (xr + 1)
        y = p0 + r[:, None] * om[k]
        s0 = (y - o) @ d
        D = np.maximum(np.linalg.norm(o + s0[:, None] * d - y, axis=1), 1e-9)
        pa, pb = np.arctan((sn - s0) / D), np.arctan((sf - s0) / D)
        phi = 0.5 * (pb + pa)[:, None] + 0.5 * (pb - pa)[:, None] * xs
        dist = D[:, None] / np.cos(phi)
        s = s0[:, None] + D[:, None] * np.tan(phi)
        v = (o + s[..., None] * d - y[:, None]) / dist[..., None]
        inner = (0.5 * (pb - pa)[:, None] * ws / D[:, None] * ss * _hg(med.g, v @ om[k])
                 * _hg(med.g, -(v @ d)) * np.exp(-st * (dist + s - sn))).sum(1)
        total += (0.5 * rmax[k] * wr * ss * np.exp(-st * r) * inner).sum() * intensity[k]
    return total * 4 * np.pi / n_dir


def test_agrees_with_brute_force_integral():
    o, d, sn, sf = _rays()
    ours = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=N0) @ N0
    ref = np.array([_brute(o[i], d[i], sn[i], sf[i], P0, N0, MED) for i in (0, 2)])
    # measured: 0.5-1 % apart (the brute force's own error is ~0.5 %)
    np.testing.assert_allclose(ours[[0, 2]], ref, rtol=0.02)
    # and double scattering is a sizeable fraction of single here (optical depth 0.6)
    single = halo_basis(o, d, sn, sf, P0, MED, empty_surfaces(), clamp=N0) @ N0
    assert np.all(ours > 0.2 * single)


def test_quadrature_converged():
    o, d, sn, sf = _rays()
    ours = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=N0)
    fine = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=N0,
                        quadrature=DoubleQuadrature(32, 128, 24, 16, 24))
    np.testing.assert_allclose(ours @ N0, fine @ N0, rtol=0.01)


def test_lambertian_radiance_equals_basis():
    """The BRDF path (``double_radiance``, Lambertian lobe) equals ``basis . m`` with the
    clamp along the normal and ``m = E rho / pi n``: the basis is linear in ``m``."""
    o, d, sn, sf = _rays()
    E, rho = 2.5, 0.7
    L = double_radiance(o, d, sn, sf, P0, N0, -N0, E, Lobe(rho), MED, empty_surfaces(), BOX)
    B = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=N0)
    np.testing.assert_allclose(L, B @ (E * rho / np.pi * N0), rtol=1e-10)
    # unclamped: the sum of the two half-spaces' clamped bases (to the quadrature: the
    # clamped rays are split at the clamp plane, the unclamped ones are not)
    Bu = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX)
    Bm = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=-N0)
    np.testing.assert_allclose(Bu, B + Bm, rtol=0.01, atol=0.01 * np.abs(Bu).max())


def test_mirror_symmetry():
    """Spot at the centre, normal +z: the ray mirrored in x gets the mirrored basis."""
    o = np.array([[15.0, 4.0, -200.0], [-15.0, 4.0, -200.0]])
    d = np.array([[0.1, 0.05, 1.0], [-0.1, 0.05, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sn, sf = box_intervals(o, d, *BOX)
    B = double_basis(o, d, sn, sf, np.zeros(3), MED, empty_surfaces(), BOX,
                     clamp=np.array([0.0, 0.0, 1.0]))
    scale = np.abs(B).max()
    np.testing.assert_allclose(B[1], B[0] * [-1, 1, 1], atol=0.01 * scale)


def test_scales_as_sigma_s_squared():
    """At fixed sigma_t, halving sigma_s halves single scattering and quarters double."""
    o, d, sn, sf = _rays()
    thin = Medium(MED.sigma_t, 0.5, MED.g)
    b1 = double_basis(o, d, sn, sf, P0, MED, empty_surfaces(), BOX, clamp=N0) @ N0
    b2 = double_basis(o, d, sn, sf, P0, thin, empty_surfaces(), BOX, clamp=N0) @ N0
    h1 = halo_basis(o, d, sn, sf, P0, MED, empty_surfaces(), clamp=N0) @ N0
    h2 = halo_basis(o, d, sn, sf, P0, thin, empty_surfaces(), clamp=N0) @ N0
    np.testing.assert_allclose(b2 / b1, 0.25, rtol=1e-9)
    np.testing.assert_allclose(h2 / h1, 0.5, rtol=1e-9)


@pytest.mark.parametrize("cut", [True, False])
def test_blocker_removes_light(cut):
    """A black sheet between the spot and part of the medium removes double-scattered light;
    with ``cut_second_leg`` it also blocks the second leg (less light still)."""
    sheet = np.array([[[-40.0, -40.0, 12.0], [40.0, -40.0, 12.0], [40.0, 40.0, 12.0],
                       [-40.0, 40.0, 12.0]]])
    e = empty_surfaces()
    surf = Surfaces(sheet, np.array([4], np.int64), np.array([-1], np.int64), e.groups, e.disks,
                    e.spheres)
    o, d, sn, sf = _rays()
    free = double_basis(o, d, sn, sf, P0, MED, e, BOX, clamp=N0) @ N0
    blocked = double_basis(o, d, sn, sf, P0, MED, surf, BOX, clamp=N0, cut_second_leg=cut) @ N0
    assert np.all(blocked < 0.9 * free)
    if cut:
        first_only = double_basis(o, d, sn, sf, P0, MED, surf, BOX, clamp=N0,
                                  cut_second_leg=False) @ N0
        assert np.all(blocked < first_only)
