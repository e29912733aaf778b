"""The trail's fall-off along the beam and its level, from our renderer alone (no Mitsuba).

* Seen by rays crossing the beam axis, the trail falls as ``exp(-sigma_t t)`` along
  the beam (the beam's own attenuation, eq. 1), times the attenuation of the view ray
  from the tank wall to the beam: both are exact here (to 1e-9).
* Integrated across the trail (perpendicular to it, in the image plane), the radiance
  is ``sigma_s p(theta) Phi(t) exp(-sigma_t (s - s_near)) / sin(alpha)`` whatever the
  beam width: the beam's power crossing the view rays.
"""

import mitsuba_scene as ms
import numpy as np
import pytest
from scipy.integrate import trapezoid

from scatterscan.physics.medium import Medium, hg_phase
from scatterscan.physics.trail import BeamSegment, trail_radiance

HALF = 100.0


def _rays_through(points, cam):
    o, d = cam.rays(cam.project(points))
    sn, sf = ms.box_interval(o, d, HALF)
    s = np.sum((points - o) * d, axis=1)
    return o, d, sn, sf, s


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, 0.2, 0.5), (0.6, -0.5, -0.4)])
@pytest.mark.parametrize("medium", [Medium(5e-3, 0.9, 0.714), Medium(1.23e-4, 1.0, 0.0)])
def test_falloff_along_beam(direction, medium):
    cam = ms.look_camera((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 400, 400, 2.0)
    b = np.asarray(direction) / np.linalg.norm(direction)
    s0, s1 = ms.box_interval(np.array([[0.0, 5.0, 3.0]]), b[None], HALF)
    start = np.array([0.0, 5.0, 3.0]) + s0[0] * b
    length = float(s1[0] - s0[0])
    seg = BeamSegment(start, b, length, 0.7, 1.2)
    t = np.linspace(0.05, 0.95, 19) * length
    pts = start + np.outer(t, b)
    o, d, sn, sf, s = _rays_through(pts, cam)
    lum = trail_radiance(o, d, sn, sf, [seg], medium)
    sig = medium.sigma_t
    expected = np.exp(-sig * (t - t[0])) * np.exp(-sig * ((s - sn) - (s[0] - sn[0])))
    np.testing.assert_allclose(lum / lum[0], expected, rtol=1e-9)
    if direction == (1.0, 0.0, 0.0):
        # beam parallel to the front wall: the view paths are all equal, pure exp(-sigma t)
        np.testing.assert_allclose(lum / lum[0], np.exp(-sig * (t - t[0])), rtol=1e-9)


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, 0.2, 0.5), (0.3, 0.1, 0.9)])
@pytest.mark.parametrize("width", [0.3, 2.0])
def test_cross_section_integral(direction, width):
    medium = Medium(4e-3, 0.8, 0.714)
    cam = ms.look_camera((0.0, 0.0, 0.0), (0.2, 0.1, -1.0), (0.0, 1.0, 0.0), 64, 64, 1.0)
    d = cam.axis
    b = np.asarray(direction) / np.linalg.norm(direction)
    start = np.array([-10.0, -4.0, 2.0])
    power = 0.9
    seg = BeamSegment(start, b, 60.0, power, width)
    e = np.cross(d, b)
    sin_a = np.linalg.norm(e)
    e /= sin_a
    t = 25.0
    p = start + t * b
    delta = np.linspace(-8.5 * width, 8.5 * width, 4001)
    pts = p + np.outer(delta, e)  # lines through these points, along d, miss the axis by |delta|
    o = pts - 500.0 * d
    dd = np.broadcast_to(d, o.shape).copy()
    sn, sf = ms.box_interval(o, dd, HALF)
    lum = trail_radiance(o, dd, sn, sf, [seg], medium)
    integral = trapezoid(lum, delta)
    view = 500.0 - sn[len(delta) // 2]
    expected = (medium.sigma_s * hg_phase(-(b @ d), medium.g) * power
                * np.exp(-medium.sigma_t * t) * np.exp(-medium.sigma_t * view) / sin_a)
    np.testing.assert_allclose(integral, expected, rtol=1e-6)
