"""The trail (single scattering of the beam) and the lit spot's irradiance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from scatterscan.physics.medium import Medium, hg_phase
from scatterscan.physics.trail import BeamSegment, spot_irradiance, trail_radiance

MEDIUM = Medium(sigma_t=1.23e-4, albedo=0.95, g=0.714)
THICK = Medium(sigma_t=5e-3, albedo=0.7, g=0.5)
A = np.array([190.0, 290.0, 190.0])
B = np.array([-0.5, -0.8, -0.3]) / np.linalg.norm([-0.5, -0.8, -0.3])
LENGTH = 420.0
POWER = 1.5
W = 0.25  # Gaussian standard deviation, mm


def _segment(**kw):
    args = dict(start=A, direction=B, length=LENGTH, power=POWER, width=W)
    args.update(kw)
    return BeamSegment(**args)


def _reference(o, d, sn, sf, medium, seg=None):
    """Single scattering of a Gaussian beam along the view ray, integrated numerically.

    ``sigma_s p(b . -d) Phi(t) G(r) exp(-sigma_t (s - s_near))`` with ``t``, ``r`` the
    position of ``o + s d`` along and across the beam, ``Phi(t) = Phi_A exp(-sigma_t t)``
    on ``0 <= t <= length``, ``G`` the normalised 2D Gaussian of the profile.
    """
    seg = seg or _segment()
    b, a0, w = seg.direction, seg.start, seg.width
    ph = hg_phase(b @ -d, medium.g)

    def f(s):
        x = o + s * d - a0
        t = x @ b
        if t < 0 or t > seg.length:
            return 0.0
        r2 = x @ x - t * t
        prof = np.exp(-0.5 * r2 / w**2) / (2 * np.pi * w**2)
        return (medium.sigma_s * ph * seg.power * np.exp(-medium.sigma_t * t) * prof
                * np.exp(-medium.sigma_t * (s - sn)))

    # closest approach to the axis, where the integrand peaks (width ~ w / sin(alpha))
    c = d @ b
    r = o - a0
    s_star = (c * (r @ b) - r @ d) / (1 - c * c)
    width = w / np.sqrt(1 - c * c)
    lo, hi = max(sn, s_star - 12 * width), min(sf, s_star + 12 * width)
    if hi <= lo:
        return 0.0
    v, _ = integrate.quad(f, lo, hi, points=[s_star] if lo < s_star < hi else None,
                          epsabs=0, epsrel=1e-11, limit=200)
    return v


def _crossing_ray(rng, t, beta):
    """A random view ray crossing the axis at ``t`` with closest distance ``beta``."""
    while True:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if abs(d @ B) < 0.9:
            break
    perp = np.cross(d, B)
    perp /= np.linalg.norm(perp)
    x = A + t * B + beta * perp
    o = x - rng.uniform(300.0, 700.0) * d
    return o, d


@pytest.mark.parametrize("medium", [MEDIUM, THICK], ids=["paper", "thick"])
def test_trail_matches_numeric_integration(medium):
    rng = np.random.default_rng(4)
    seg = _segment()
    for k in range(40):
        t = rng.uniform(20.0, LENGTH - 20.0)
        beta = [0.0, 0.3 * W, W, 2.5 * W][k % 4]
        o, d = _crossing_ray(rng, t, beta)
        sn, sf = 10.0, 1500.0
        got = trail_radiance(o[None], d[None], [sn], [sf], [seg], medium)[0]
        ref = _reference(o, d, sn, sf, medium, seg)
        assert got == pytest.approx(ref, rel=1e-4), (k, t, beta)


def test_trail_falls_off_as_exp_minus_sigma_d_along_the_beam():
    """Identical view geometry at different distances along the beam: ratio exp(-sigma dt)."""
    perp = np.cross(B, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    ts = np.array([0.0, 10.0, 55.5, 100.0, 250.0, 399.0])
    for medium in (MEDIUM, THICK):
        o = A + ts[1:, None] * B - 200.0 * perp  # rays along +perp, perpendicular to the beam
        o = np.vstack([A + 1.0 * B - 200.0 * perp, o])
        t_cross = np.concatenate([[1.0], ts[1:]])
        d = np.broadcast_to(perp, o.shape)
        L = trail_radiance(o, d, np.full(len(o), 50.0), np.full(len(o), 900.0), [_segment()],
                           medium)
        np.testing.assert_allclose(L / L[0], np.exp(-medium.sigma_t * (t_cross - 1.0)),
                                   rtol=1e-12)
        # and the same falloff along the view ray, for the same crossing
        L2 = trail_radiance(o[:1], d[:1], [50.0 + 77.0], [900.0], [_segment()], medium)
        assert L2[0] / L[0] == pytest.approx(np.exp(medium.sigma_t * 77.0), rel=1e-12)


def test_closed_form_value_at_the_axis():
    """Perpendicular view through the axis: sigma_s p(0) Phi / (sqrt(2 pi) w)."""
    perp = np.cross(B, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    o = A + 100.0 * B - 200.0 * perp
    L = trail_radiance(o[None], perp[None], [200.0], [900.0], [_segment()], MEDIUM)[0]
    expect = (MEDIUM.sigma_s * hg_phase(0.0, MEDIUM.g) * POWER * np.exp(-MEDIUM.sigma_t * 100.0)
              / (np.sqrt(2 * np.pi) * W))
    assert L == pytest.approx(expect, rel=1e-13)


def test_trail_is_cut_at_the_segment_ends_and_where_the_view_ray_stops():
    rng = np.random.default_rng(8)
    seg = _segment()
    for t, inside in ((-5.0, False), (LENGTH + 5.0, False), (5.0, True), (LENGTH - 5.0, True)):
        o, d = _crossing_ray(rng, t, 0.0)
        L = trail_radiance(o[None], d[None], [0.0], [2000.0], [seg], MEDIUM)[0]
        assert (L > 0) == inside
    o, d = _crossing_ray(rng, 200.0, 0.0)
    s_star = (A + 200.0 * B - o) @ d
    L = trail_radiance(np.stack([o] * 3), np.stack([d] * 3), [0.0, 0.0, s_star + 1.0],
                       [s_star - 1.0, s_star + 1.0, 2000.0], [seg], MEDIUM)
    assert L[0] == 0.0 and L[1] > 0 and L[2] == 0.0


def test_segments_add_up():
    rng = np.random.default_rng(9)
    seg1 = _segment()
    seg2 = BeamSegment(A + 300 * B, [0.2, 1.0, -0.4], 150.0, 0.3, W)
    o = rng.uniform(-300, 300, size=(200, 3)) + [0, 0, -900.0]
    aim = (A + 300 * B) + rng.normal(scale=2.0, size=(200, 3))
    d = aim - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sn, sf = np.zeros(200), np.full(200, 3000.0)
    both = trail_radiance(o, d, sn, sf, [seg1, seg2], MEDIUM)
    one = trail_radiance(o, d, sn, sf, [seg1], MEDIUM) + trail_radiance(o, d, sn, sf, [seg2],
                                                                          MEDIUM)
    np.testing.assert_allclose(both, one, rtol=1e-14)
    assert np.count_nonzero(both) > 20
    assert np.all(trail_radiance(o, d, sn, sf, [], MEDIUM) == 0)


# --------------------------------------------------------------------------- spot
@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 60.0, 75.0])
def test_spot_irradiance_integrates_to_the_power(tilt_deg):
    """Over the (tilted) surface plane the Gaussian footprint carries all the power."""
    n = np.array([0.0, 0.0, 1.0])
    a = np.radians(tilt_deg)
    b = np.array([np.sin(a), 0.0, -np.cos(a)])  # travel direction, angle tilt_deg to -n
    hit = np.array([3.0, -2.0, 0.0])
    w = 0.3
    h = w / 12
    ext = 9 * w / np.cos(a)
    xs = np.arange(-ext, ext + h / 2, h)
    ys = np.arange(-9 * w, 9 * w + h / 2, h)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([hit[0] + X.ravel(), hit[1] + Y.ravel(), np.zeros(X.size)], axis=-1)
    E = spot_irradiance(pts, hit - 50.0 * b, b, 0.8, w, n)
    assert E.sum() * h * h == pytest.approx(0.8, rel=1e-9)
    # peak on the axis: Phi / (2 pi w^2) cos(i)
    peak = spot_irradiance(hit[None], hit - 50.0 * b, b, 0.8, w, n)[0]
    assert peak == pytest.approx(0.8 / (2 * np.pi * w**2) * np.cos(a), rel=1e-12)
    # either orientation of the normal
    np.testing.assert_array_equal(spot_irradiance(pts[:50], hit - 50.0 * b, b, 0.8, w, -n), E[:50])
