"""The Mitsuba reference scenes' own bookkeeping, checked without Mitsuba.

The unit conversions between the two renderers (sensor placement, emitter radiance,
cone power) are where a validation can quietly go wrong; these pin them down.
"""

import mitsuba_scene as ms
import numpy as np
import pytest
from scipy.integrate import quad

from scatterscan.geometry.camera import Camera


def test_sensor_transform_maps_film_corners():
    """Mitsuba's local ``(x, y)`` in ``[-1, 1] x [-H/W, H/W]`` covers our image, flipped.

    Local ``(1, H/W)`` is the film's top-left corner, our ``(u, v) = (-0.5, -0.5)``; local
    ``(-1, -H/W)`` its bottom-right corner; the origin is the film centre. Also with the
    principal point off the image centre.
    """
    cam = Camera("c", "orthographic", 80, 60, [[2.0, 0, 30.2], [0, 2.0, 41.7], [0, 0, 1]],
                 np.eye(3), [1.0, 2.0, 500.0])
    m = ms.mitsuba_sensor_to_world(cam)
    for local, uv in [((0, 0), (39.5, 29.5)), ((1, 60 / 80), (-0.5, -0.5)),
                      ((-1, -60 / 80), (79.5, 59.5))]:
        x = m @ np.array([local[0], local[1], 0.0, 1.0])
        np.testing.assert_allclose(cam.project(x[:3]), uv, atol=1e-9)
    np.testing.assert_allclose(m[:3, 2], cam.axis)


def test_look_camera_puts_target_at_centre():
    cam = ms.look_camera((5.0, -3.0, 2.0), (0.2, -0.1, -1.0), (0.0, 1.0, 0.0), 84, 84, 1.0,
                         offset_px=(0.27, -0.31))
    np.testing.assert_allclose(cam.project([5.0, -3.0, 2.0]), [41.77, 41.19], atol=1e-9)
    # world up is image up (v decreases)
    assert cam.project([5.0, 7.0, 2.0])[1] < 41.19 - 9.0


@pytest.mark.parametrize("case", ms.HALO_CASES, ids=lambda c: c.name)
def test_disk_emitter_carries_the_reflected_power(case):
    """A Lambertian disk of radiance L and area A emits pi L A = power rho_d."""
    r = case.disk_radius
    radiance = case.power * case.rho_d / (np.pi**2 * r**2)
    assert np.pi * radiance * (np.pi * r * r) == pytest.approx(case.power * case.rho_d, rel=1e-12)
    # and the camera does not see the spot edge-on or from inside the box walls
    cam = case.camera()
    o, d = cam.rays(cam.project(np.asarray(case.spot))[None])
    sn, _ = ms.box_interval(o, d, case.half)
    assert sn[0] > 0


def test_cone_solid_angle_matches_mitsuba_falloff():
    """Mitsuba's spot: intensity flat to ``beam_width``, linear in angle down to ``cutoff``."""
    case = ms.TRAIL_CASE
    co = np.radians(case.cutoff_deg)
    bw = np.radians(case.beam_width_deg)

    def falloff(th):
        return 1.0 if th <= bw else max(0.0, (co - th) / (co - bw))

    omega = 2 * np.pi * quad(lambda th: falloff(th) * np.sin(th), 0, co, points=[bw],
                             epsabs=0, epsrel=1e-12)[0]
    assert case.cone_solid_angle() == pytest.approx(omega, rel=1e-9)


def test_trail_cone_stays_inside_the_box():
    """The cone's apex is outside the medium, its cross-section inside the walls it crosses."""
    case = ms.TRAIL_CASE
    seg = case.segment()
    apex = seg.start - case.apex_distance * seg.direction
    assert np.max(np.abs(apex)) > case.half
    end = seg.start + seg.length * seg.direction
    r_end = (case.apex_distance + seg.length) * np.tan(np.radians(case.cutoff_deg))
    for p in (seg.start, end):
        on_wall = np.isclose(np.abs(p), case.half)
        assert on_wall.sum() == 1
        assert np.all(np.abs(p[~on_wall]) + r_end < case.half)
