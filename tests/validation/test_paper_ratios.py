"""The paper's derivation (Section V-B, eqs. 5-9) checked against our halo integrals.

* Eq. (8): for 3D points ``P_k = P0 + k ds1 w`` on a line from the spot, seen along
  parallel view rays, our point integrand (eq. 3, read out of
  :func:`~scatterscan.physics.halo.halo_radiance` over a vanishing piece of each
  view ray) has ``Lp(P_k) / Lp(P_1) = exp(-sigma (k-1)(1 - cos theta_s) ds1) / k^2``
  exactly, and ``~ 1/k^2`` for small ``sigma ds1``.
* Eq. (9): the pixel integrals along an image ray from the spot's projection,
  ``I(p_k) / I(p_1)``, approach ``1/k`` for an orthographic camera only when the
  medium is unbounded (the paper integrates ``d theta_s`` over the whole line):
  then ``k I(p_k)`` is flat. With the medium cut by tank walls (+-300 mm, the
  paper's sigma, g = 0.714) ``k I(p_k)`` falls by more than half between k = 2 and
  k = 8 (12 px steps at 1 px/mm): the walls cut off the forward-scattering part of
  each view line, more of it the farther the line passes from the spot. That is a
  property of the geometry, not of attenuation (sigma -> 0 keeps 90-99 % of the fall).
"""

import mitsuba_scene as ms
import numpy as np
import pytest

from scatterscan.geometry.primitives import empty_surfaces
from scatterscan.physics.halo import Lobe, halo_radiance
from scatterscan.physics.medium import Medium

SPOT = np.array([3.0, -2.0, 1.0])
K = np.arange(1, 9)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _point_integrand(points, d, wall, normal, medium, eps=1e-4):
    """Eq. (3) at ``points`` for view direction ``d``, through our halo integral.

    The view rays start on the wall plane ``{x : (x - SPOT).d = -wall}``; the integral
    over ``[s - eps, s + eps]`` divided by ``2 eps`` is the integrand at ``s`` (to
    ``O(eps^2)``), and the attenuation from the wall to ``s - eps`` is put back.
    """
    d_i = (points - SPOT) @ d + wall  # distance from the wall (eq. 3's d_I)
    o = points - np.outer(d_i, d)
    dd = np.broadcast_to(d, o.shape).copy()
    lum = halo_radiance(o, dd, d_i - eps, d_i + eps, SPOT, normal, -normal, 1.0, Lobe(0.8),
                        medium, empty_surfaces(), n_nodes=64)
    return lum / (2 * eps) * np.exp(-medium.sigma_t * (d_i - eps))


@pytest.mark.parametrize("medium", [Medium(4e-3, 0.9, 0.714), Medium(1.23e-4, 1.0, 0.714),
                                    Medium(2e-3, 1.0, 0.0)])
@pytest.mark.parametrize("ds1", [2.0, 20.0])
@pytest.mark.parametrize("omega", [(1.0, 0.0, 0.2), (0.3, 0.8, 0.9), (0.5, -0.2, -0.7),
                                   (-0.2, 1.0, 0.05)])
def test_eq8_point_ratio(medium, ds1, omega):
    d = _unit([0.1, -0.05, -1.0])
    w = _unit(omega)
    normal = _unit(w + np.array([0.1, 0.2, 0.1]))  # lit side contains w
    pts = SPOT + np.outer(K * ds1, w)
    lp = _point_integrand(pts, d, 300.0, normal, medium)
    cos_s = w @ -d
    eq8 = np.exp(-medium.sigma_t * (K - 1) * (1 - cos_s) * ds1) / K**2
    np.testing.assert_allclose(lp / lp[0], eq8, rtol=1e-6)


def test_eq8_small_sigma_is_inverse_square():
    """With the paper's sigma (1.23e-4 /mm) and ds1 = 2 mm the ratio is 1/k^2 within 0.5 %."""
    medium = Medium(1.23e-4, 1.0, 0.714)
    d = _unit([0.0, 0.0, -1.0])
    for omega in [(1.0, 0.0, -0.99), (0.0, 1.0, 0.0), (0.3, 0.2, 0.9)]:
        w = _unit(omega)
        pts = SPOT + np.outer(K * 2.0, w)
        lp = _point_integrand(pts, d, 300.0, _unit(w + 0.1), medium)
        np.testing.assert_allclose(lp / lp[0] * K**2, 1.0, atol=5e-3)


def _ik_along_image_rays(half, medium, normal, psis_deg=(0, 60, 135, 240), step_px=12.0):
    """``k I(p_k) / I(p_1)`` at pixel centres ``k step_px`` from the spot's projection.

    Orthographic camera along -z at 1 px/mm; the medium fills ``[-half, half]^3``
    around the spot. Returns ``(len(psis), len(K))``.
    """
    cam = ms.look_camera(SPOT, (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 400, 400, 1.0,
                         distance=2 * half + 1000.0)
    uv0 = cam.project(SPOT)
    n = _unit(normal)
    rows = []
    for psi in np.radians(psis_deg):
        uv = uv0 + np.outer(K * step_px, [np.cos(psi), np.sin(psi)])
        o, d = cam.rays(uv)
        sn, sf = ms.box_interval(o - SPOT, d, half)
        lum = halo_radiance(o, d, sn, sf, SPOT, n, -n, 1.0, Lobe(0.8), medium, empty_surfaces(),
                            n_nodes=256)
        rows.append(K * lum / lum[0])
    return np.array(rows)


@pytest.mark.parametrize("g", [0.714, 0.0])
@pytest.mark.parametrize("normal", [(0.3, 0.2, 1.0), (0.3, 0.2, -1.0), (0.0, 1.0, 0.1)])
def test_eq9_inverse_k_in_unbounded_medium(g, normal):
    """A huge box (+-1e8 mm) and a tiny sigma: ``k I(p_k)`` is flat (measured within 1.5e-5)."""
    ik = _ik_along_image_rays(1e8, Medium(1e-10, 1.0, g), normal, psis_deg=(0, 60, 200, 300))
    ik = ik[np.isfinite(ik).all(axis=1)]  # a line wholly behind the lit side is dark
    print(np.round(ik, 5))
    assert ik.shape[0] >= 2
    np.testing.assert_allclose(ik, 1.0, atol=1e-4)


@pytest.mark.parametrize(
    "g, normal, max_ratio",
    [
        (0.714, (0.3, 0.2, 1.0), 0.6),   # lobe toward the camera: measured 0.39-0.32
        (0.714, (0.3, 0.2, -1.0), 0.92),  # lobe away from the camera: measured 0.85-0.69
        (0.0, (0.3, 0.2, 1.0), 0.9),     # isotropic: measured 0.81-0.66
    ],
)
def test_eq9_fails_with_tank_walls(g, normal, max_ratio):
    """Walls at +-300 mm (the paper's sigma): ``k I(p_k)`` falls between k = 2 and k = 8."""
    medium = Medium(1.23e-4, 1.0, g)
    ik = _ik_along_image_rays(300.0, medium, normal)
    print(np.round(ik, 4))
    drop = ik[:, 7] / ik[:, 1]  # (8 I_8) / (2 I_2)
    assert np.all(drop < max_ratio), drop
    # the walls, not the attenuation: sigma -> 0 in the same box keeps most of the fall
    # (measured: 99 % of it with the lobe toward the camera, 90 % with it away)
    ik0 = _ik_along_image_rays(300.0, Medium(1e-8, 1.0, g), normal)
    drop0 = ik0[:, 7] / ik0[:, 1]
    assert np.all(1 - drop0 > 0.8 * (1 - drop)), (drop, drop0)
