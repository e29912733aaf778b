"""Refraction through a flat tank wall (geometry/refraction.py) and cameras that use it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.geometry.camera import Camera
from scatterscan.geometry.lines import Line3D, fit_line_to_rays, ray_line_distance
from scatterscan.geometry.refraction import FlatWall, attach_wall, refract, refract_rays, unrefract_points, wall_facing

LO, HI = np.full(3, -300.0), np.full(3, 300.0)
WALL = FlatWall(np.array([0.0, 0.0, -1.0]), -300.0, 9.0, 1.49, 1.333)


def _look(C, target, up=(0.0, -1.0, 0.0)):
    z = np.asarray(target, float) - np.asarray(C, float)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(C, float)


def _pinhole(yaw_deg=20.0, dist=(-0.08, 0.02, 0.0, 0.0, 0.0), wall=WALL):
    a = np.radians(yaw_deg)
    C = np.array([1000 * np.sin(a), -60.0, 1000 * np.cos(a)])
    R, t = _look(C, [0.0, -60.0, 0.0])
    cam = Camera("p", "pinhole", 640, 480, [[2000, 0, 319.5], [0, 2000, 239.5], [0, 0, 1]], R, t,
                 dist=dist)
    return cam.with_wall(wall)


def _ortho(yaw_deg=20.0, wall=WALL):
    a = np.radians(yaw_deg)
    C = np.array([4000 * np.sin(a), -60.0, 4000 * np.cos(a)])
    R, t = _look(C, [0.0, -60.0, 0.0])
    cam = Camera("o", "orthographic", 640, 480, [[2.0, 0, 319.5], [0, 2.0, 239.5], [0, 0, 1]], R, t)
    return cam.with_wall(wall)


def test_refract_normal_incidence_and_snell():
    n = np.array([0.0, 0.0, 1.0])
    assert np.allclose(refract(n, n, 1.0, 1.333), n)
    d = np.array([np.sin(0.5), 0.0, np.cos(0.5)])
    t = refract(d, n, 1.0, 1.333)
    assert np.isclose(np.linalg.norm(t), 1.0)
    assert np.isclose(np.sin(0.5), 1.333 * t[0])  # n1 sin(i) = n2 sin(t)
    assert t[1] == 0.0  # stays in the plane of incidence


def test_refract_total_internal_reflection_is_nan():
    n = np.array([0.0, 0.0, 1.0])
    d = np.array([np.sin(1.2), 0.0, np.cos(1.2)])
    assert np.all(np.isnan(refract(d, n, 1.49, 1.0)))
    assert np.all(np.isnan(refract(-d, n, 1.0, 1.49)))  # travelling away from the face


def test_refract_rays_known_values():
    """A ray 20 deg off the normal: bends to asin(sin 20 / 1.333) in water, starts inside."""
    d = np.array([np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20))])
    o = np.array([0.0, 0.0, 1000.0])
    p, dm = refract_rays(o, d, WALL)
    assert np.isclose(p[2], 300.0)
    assert np.isclose(np.degrees(np.arcsin(dm[0])), np.degrees(np.arcsin(np.sin(np.radians(20)) / 1.333)))
    # lateral offset: 691 mm in air, 9 mm in acrylic
    tw = np.arcsin(np.sin(np.radians(20)) / 1.49)
    assert np.isclose(p[0], 691 * np.tan(np.radians(20)) + 9 * np.tan(tw))


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0, 639), v=st.floats(0, 479), s=st.floats(1, 550),
       yaw=st.floats(-30, 30), model=st.sampled_from(["pinhole", "orthographic"]))
def test_project_inverts_rays(u, v, s, yaw, model):
    cam = _pinhole(yaw) if model == "pinhole" else _ortho(yaw)
    o, d = cam.rays(np.array([u, v]))
    X = o + s * d
    assert np.allclose(cam.project(X), [u, v], atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-250, 250), y=st.floats(-250, 250), z=st.floats(-290, 290),
       yaw=st.floats(-30, 30))
def test_exit_point_path_obeys_snell(x, y, z, yaw):
    """The path X -> inner face -> outer face -> camera centre bends by Snell's law."""
    cam = _pinhole(yaw, dist=(0, 0, 0, 0, 0))
    X = np.array([x, y, z])
    Z = unrefract_points(X, WALL, center=cam.center)
    assert np.isclose(Z[2], 309.0)
    n = WALL.normal
    # air leg from the centre to Z, then the medium leg must continue by refraction
    da = Z - cam.center
    da /= np.linalg.norm(da)
    p, dm = refract_rays(cam.center, da, WALL)
    w = X - p
    w /= np.linalg.norm(w)
    assert np.allclose(w, dm, atol=1e-9)
    assert np.isclose(np.linalg.norm(np.cross(da, n)), 1.333 * np.linalg.norm(np.cross(dm, n)))


def test_perpendicular_orthographic_camera_is_unchanged_by_the_wall():
    cam = _ortho(0.0)
    bare = cam.with_wall(None)
    X = np.random.default_rng(1).uniform(-200, 200, (50, 3))
    assert np.allclose(cam.project(X), bare.project(X), atol=1e-9)
    uv = np.random.default_rng(2).uniform(0, 400, (20, 2))
    assert np.allclose(cam.rays(uv)[1], bare.rays(uv)[1])


def test_wall_facing_picks_the_entered_face():
    w = wall_facing([0, 0, 4000], [0, 0, -1], LO, HI, 9, 1.49, 1.333)
    assert np.allclose(w.normal, [0, 0, -1]) and w.inner == -300.0 and w.outer == -309.0
    w = wall_facing([-2000, 10, 5], [1, 0, 0.1], LO, HI, 9, 1.49, 1.333)
    assert np.allclose(w.normal, [1, 0, 0]) and w.inner == -300.0
    assert wall_facing([0, 0, 0], [0, 0, -1], LO, HI, 9, 1.49, 1.333) is None  # inside
    assert wall_facing([0, 2000, 4000], [0, 0, -1], LO, HI, 9, 1.49, 1.333) is None  # misses


def test_attach_wall_and_bad_walls():
    bare = _ortho(20.0, wall=None)
    cam = attach_wall(bare, LO, HI, 9.0, 1.49, 1.333)
    assert cam.wall is not None and np.allclose(cam.wall.normal, [0, 0, -1])
    assert attach_wall(bare, LO, HI, 9.0, 1.0, 1.0).wall is None  # no index change
    with pytest.raises(ValueError, match="outside the tank wall"):
        Camera("p", "pinhole", 64, 48, np.diag([50.0, 50, 1]), np.eye(3), [0, 0, 0],
               wall=FlatWall(np.array([0, 0, 1.0]), -300.0, 9.0, 1.49, 1.333))
    with pytest.raises(ValueError, match="thickness"):
        FlatWall(np.array([0, 0, 1.0]), 0.0, -1.0, 1.49, 1.333)


def test_fit_line_to_rays_recovers_a_line_through_refracting_cameras():
    """The beam seen by two pinholes behind a wall: not planes, but the ray fit is exact."""
    beam = Line3D(np.array([30.0, -20.0, 10.0]), np.array([0.6, -0.64, 0.48]))
    cams = [_pinhole(15.0), attach_wall(_pinhole(-70.0, wall=None), LO, HI, 9.0, 1.49, 1.333)]
    assert np.allclose(cams[1].wall.normal, [1, 0, 0])
    os_, ds = [], []
    for cam in cams:
        uv = cam.project(beam.at(np.linspace(-150, 150, 20)))
        o, d = cam.rays(uv)
        os_.append(o)
        ds.append(d)
    o, d = np.concatenate(os_), np.concatenate(ds)
    init = Line3D(beam.point + [3.0, -2.0, 1.0], beam.direction + [0.02, 0.0, -0.01])
    init = Line3D(init.point, init.direction / np.linalg.norm(init.direction))
    line, rms = fit_line_to_rays(o, d, np.ones(len(o)), init)
    assert rms < 1e-8
    assert abs(abs(line.direction @ beam.direction) - 1) < 1e-12
    assert beam.distance(line.point) < 1e-6
    assert np.max(np.abs(ray_line_distance(o, d, line))) < 1e-6
