"""Tests of scatterscan.geometry.lines: planes, 3D lines, closest points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from scatterscan.geometry.camera import Camera
from scatterscan.geometry.lines import (
    Line3D,
    Plane,
    backproject_line,
    closest_point_on_line,
    closest_points,
    intersect_planes,
    line_covariance_at,
    ray_line_closest,
)

SETTINGS = settings(max_examples=50, deadline=None)

K_SAMPLE = [[3.2, 0.0, 319.5], [0.0, 3.2, 239.5], [0.0, 0.0, 1.0]]
FRONT = Camera("front", "orthographic", 640, 480, K_SAMPLE,
               [[1, 0, 0], [0, -1, 0], [0, 0, -1]], [0, 0, 4000])
SIDE = Camera("side", "orthographic", 640, 480, K_SAMPLE,
              [[0, 0, -1], [0, -1, 0], [-1, 0, 0]], [0, 0, 4000])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _look_at(center, target=(0.0, 0.0, 0.0), up=(0.0, -1.0, 0.0), dist=None) -> Camera:
    C = np.asarray(center, float)
    z = _unit(np.asarray(target, float) - C)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-3:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x = _unit(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = [[1000.0, 0.0, 319.5], [0.0, 1000.0, 239.5], [0.0, 0.0, 1.0]]
    return Camera("p", "pinhole", 640, 480, K, R, -R @ C, np.zeros(5) if dist is None else dist)


# ----------------------------------------------------------------- strategies
_unit_vec = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2).map(_unit)
_point = st.tuples(*[st.floats(-100, 100)] * 3).map(np.array)


@st.composite
def camera_pairs(draw):
    if draw(st.booleans()):
        return FRONT, SIDE
    c1 = draw(_unit_vec) * draw(st.floats(800, 3000))
    c2 = draw(_unit_vec) * draw(st.floats(800, 3000))
    assume(np.linalg.norm(np.cross(_unit(c1), _unit(c2))) > 0.3)  # a real baseline
    return _look_at(c1), _look_at(c2)


# ---------------------------------------------------------------- Plane/Line3D
def test_plane_distance_signed():
    p = Plane(np.array([0.0, 0.0, 1.0]), 2.0)
    assert p.distance([[0, 0, 5.0], [1, 1, 2.0], [3, 4, -1.0]]).tolist() == [3.0, 0.0, -3.0]


def test_line_at_shapes():
    L = Line3D(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]))
    assert L.at(2.0).tolist() == [1.0, 2.0, 5.0]
    assert L.at(np.zeros((2, 4))).shape == (2, 4, 3)
    assert L.param(np.zeros((5, 3))).shape == (5,)
    assert L.distance(np.zeros((5, 3))).shape == (5,)
    assert L.distance([4.0, 6.0, -7.0]) == pytest.approx(5.0)


@given(p=_point, d=_unit_vec, t=st.floats(-500, 500), w=_point)
@SETTINGS
def test_line_param_distance_consistent(p, d, t, w):
    L = Line3D(p, d)
    assert L.param(L.at(t)) == pytest.approx(t, abs=1e-9)
    assert L.distance(L.at(t)) == pytest.approx(0.0, abs=1e-9)
    w_perp = w - (w @ d) * d  # offset orthogonal to the line
    X = L.at(t) + w_perp
    assert L.param(X) == pytest.approx(t, abs=1e-9)
    assert L.distance(X) == pytest.approx(np.linalg.norm(w_perp), abs=1e-9)
    # the parameter gives the closest point: no other parameter is closer
    ts = L.param(X) + np.linspace(-3, 3, 13)
    assert np.all(np.linalg.norm(L.at(ts) - X, axis=-1) >= L.distance(X) - 1e-9)


# ---------------------------------------------------------------- intersect
def test_intersect_planes_by_hand():
    a = Plane(np.array([1.0, 0.0, 0.0]), 1.0)  # x = 1
    b = Plane(np.array([0.0, 1.0, 0.0]), 2.0)  # y = 2
    L = intersect_planes(a, b)
    assert L.point == pytest.approx([1.0, 2.0, 0.0])
    assert L.direction == pytest.approx([0.0, 0.0, 1.0])
    L = intersect_planes(a, b, near=[10.0, -3.0, 5.0])
    assert L.point == pytest.approx([1.0, 2.0, 5.0])


@pytest.mark.parametrize("angle_deg", [0.0, 0.5, 180.0, 179.7])
def test_intersect_parallel_planes(angle_deg):
    th = np.radians(angle_deg)
    a = Plane(np.array([0.0, 0.0, 1.0]), 0.0)
    b = Plane(np.array([np.sin(th), 0.0, np.cos(th)]), 5.0)
    with pytest.raises(ValueError, match="parallel"):
        intersect_planes(a, b)


def test_intersect_min_angle():
    th = np.radians(0.5)
    a = Plane(np.array([0.0, 0.0, 1.0]), 0.0)
    b = Plane(np.array([np.sin(th), 0.0, np.cos(th)]), 0.0)
    L = intersect_planes(a, b, min_angle_deg=0.1)
    assert abs(L.direction[1]) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        intersect_planes(a, b, min_angle_deg=1.0)


@given(n1=_unit_vec, n2=_unit_vec, o1=st.floats(-500, 500), o2=st.floats(-500, 500), q=_point)
@SETTINGS
def test_intersect_planes_property(n1, n2, o1, o2, q):
    assume(np.linalg.norm(np.cross(n1, n2)) > 0.05)
    a, b = Plane(n1, o1), Plane(n2, o2)
    L = intersect_planes(a, b, near=q)
    assert np.linalg.norm(L.direction) == pytest.approx(1.0)
    pts = L.at(np.array([-300.0, 0.0, 300.0]))
    assert np.allclose(a.distance(pts), 0.0, atol=1e-7)
    assert np.allclose(b.distance(pts), 0.0, atol=1e-7)
    # point is the line's closest point to `near`
    assert (L.point - q) @ L.direction == pytest.approx(0.0, abs=1e-7)


# ---------------------------------------------------------------- backproject
def test_backproject_orthographic_by_hand():
    # a horizontal image line in the front view: world y constant, any x and z
    P = backproject_line(FRONT, [100.0, 239.5 - 32.0], [1.0, 0.0])  # y = 10 mm
    assert abs(P.normal[1]) == pytest.approx(1.0)
    assert P.distance([[5.0, 10.0, 0.0], [-50.0, 10.0, 777.0]]) == pytest.approx([0.0, 0.0])


@given(cams=camera_pairs(), P=_point, d=_unit_vec, near=_point)
@SETTINGS
def test_backproject_and_intersect_recover_line(cams, P, d, near):
    planes = []
    for cam in cams:
        uv0, uv1 = cam.project([P, P + 50.0 * d])
        assume(np.linalg.norm(uv1 - uv0) > 5.0)  # not seen end-on
        plane = backproject_line(cam, uv0, uv1 - uv0)
        assert np.linalg.norm(plane.normal) == pytest.approx(1.0)
        if cam.model == "pinhole":
            assert plane.distance(cam.center) == pytest.approx(0.0, abs=1e-6)
        else:
            assert plane.normal @ cam.axis == pytest.approx(0.0, abs=1e-9)
        planes.append(plane)
    assume(np.linalg.norm(np.cross(planes[0].normal, planes[1].normal)) > np.sin(np.radians(3)))
    L = intersect_planes(*planes, near=near)
    assert np.linalg.norm(np.cross(L.direction, d)) < 1e-6
    for s in (-100.0, 0.0, 100.0):
        assert L.distance(P + s * d) < 1e-6
    # and every point of the true line projects onto the image lines
    for cam in cams:
        assert np.allclose(cam.project(L.at(L.param(P))), cam.project(P), atol=1e-6)


def test_backproject_distorted_holds_the_two_rays():
    cam = _look_at([0.0, 0.0, -1500.0], dist=[-0.1, 0.02, 1e-3, -1e-3, 0.0])
    p, u = np.array([300.0, 200.0]), _unit([1.0, 0.3])
    P = backproject_line(cam, p, u, span_px=150.0)
    o, d = cam.rays(np.array([p - 150 * u, p + 150 * u]))
    for k in range(2):
        assert P.distance([o[k], o[k] + 2000 * d[k]]) == pytest.approx([0.0, 0.0], abs=1e-6)


# ------------------------------------------------------------- closest points
def test_closest_points_by_hand():
    t1, t2 = map(float, closest_points([0, 0, 0], [1, 0, 0], [5, 3, 2], [0, 1, 0]))
    assert (t1, t2) == pytest.approx((5.0, -3.0))


def test_closest_points_parallel():
    t1, t2 = closest_points([0, 0, 0], [1, 0, 0], [3, 4, 0], [-1, 0, 0])
    assert t1 == 0.0
    assert t2 == pytest.approx(3.0)  # p2 + 3 * (-1, 0, 0) = (0, 4, 0): closest to p1


@given(p1=_point, d1=_unit_vec, p2=_point, d2=_unit_vec)
@SETTINGS
def test_closest_points_property(p1, d1, p2, d2):
    n = np.cross(d1, d2)
    assume(np.linalg.norm(n) > 0.05)
    t1, t2 = map(float, closest_points(p1, d1, p2, d2))
    s2, s1 = map(float, closest_points(p2, d2, p1, d1))
    assert (s1, s2) == pytest.approx((t1, t2), abs=1e-7)  # symmetric
    X1, X2 = p1 + t1 * d1, p2 + t2 * d2
    gap = X1 - X2
    assert gap @ d1 == pytest.approx(0.0, abs=1e-7)  # orthogonal to both lines
    assert gap @ d2 == pytest.approx(0.0, abs=1e-7)
    ref = abs((p1 - p2) @ n) / np.linalg.norm(n)
    assert np.linalg.norm(gap) == pytest.approx(ref, abs=1e-7)
    L = Line3D(p1, d1)
    X, g = closest_point_on_line(L, p2, d2)
    assert X == pytest.approx(X1, abs=1e-7)
    assert g == pytest.approx(ref, abs=1e-7)


def test_closest_points_broadcast():
    rng = np.random.default_rng(0)
    p2 = rng.normal(size=(7, 3)) * 10
    d2 = _unit(rng.normal(size=(7, 3)))
    t1, t2 = closest_points([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], p2, d2)
    assert t1.shape == t2.shape == (7,)
    for k in range(7):
        a, b = closest_points([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], p2[k], d2[k])
        assert t1[k] == pytest.approx(float(a)) and t2[k] == pytest.approx(float(b))


@pytest.mark.parametrize("cam", [FRONT, SIDE, _look_at([300.0, -200.0, -1500.0])],
                         ids=["front", "side", "pinhole"])
def test_ray_line_closest(cam):
    L = Line3D(np.array([5.0, -3.0, 8.0]), _unit([1.0, 2.0, 0.5]))
    X = L.at(np.array([-20.0, 0.0, 35.0]))
    Y, gap = ray_line_closest(L, cam, cam.project(X))
    assert np.allclose(Y, X, atol=1e-6)
    assert np.allclose(gap, 0.0, atol=1e-6)
    # a pixel off the image of the line: positive gap, the point is still on the line
    uv = cam.project(X[1]) + np.array([0.0, 10.0])
    Y, gap = ray_line_closest(L, cam, uv)
    assert gap > 0.1
    assert L.distance(Y) == pytest.approx(0.0, abs=1e-9)


def test_line_covariance_at_a_point():
    d = np.array([0.0, 0.6, 0.8])
    line = Line3D(np.array([1.0, 2.0, 3.0]), d)
    across = np.eye(3) - np.outer(d, d)
    # the origin's error alone passes unchanged, less its part along the line
    C = np.zeros((6, 6))
    C[:3, :3] = 0.04 * np.eye(3)
    np.testing.assert_allclose(line_covariance_at(line, C, line.at(7.0)), 0.04 * across, atol=1e-15)
    # the direction's error grows with the distance from the origin: (s sigma)^2
    C = np.zeros((6, 6))
    C[3:, 3:] = 1e-6 * np.eye(3)
    np.testing.assert_allclose(line_covariance_at(line, C, line.at(-50.0)), 2500e-6 * across, atol=1e-15)
    # a point off the line is taken at its parameter
    np.testing.assert_allclose(line_covariance_at(line, C, line.at(-50.0) + 3.0 * across[0]),
                               2500e-6 * across, atol=1e-15)


@SETTINGS
@given(st.lists(st.floats(-1, 1), min_size=36, max_size=36), st.floats(-200, 200), st.floats(-200, 200),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_line_covariance_does_not_depend_on_where_the_origin_sits(a, slide, t, dv):
    d = np.asarray(dv, float)
    assume(np.linalg.norm(d) > 0.1)
    d /= np.linalg.norm(d)
    A = np.array(a).reshape(6, 6)
    C = A @ A.T
    line = Line3D(np.array([5.0, -3.0, 10.0]), d)
    P = line.at(t)
    out = line_covariance_at(line, C, P)
    assert abs(d @ out @ d) <= 1e-9 * (1.0 + np.trace(out))  # across the line only
    assert np.linalg.eigvalsh(out)[0] >= -1e-9 * (1.0 + np.trace(out))
    # the same line with its origin slid along it: the origin's error becomes dp + u dd
    M = np.eye(6)
    M[:3, 3:] = slide * np.eye(3)
    moved = Line3D(line.at(slide), d)
    np.testing.assert_allclose(line_covariance_at(moved, M @ C @ M.T, P), out, atol=1e-9 * (1.0 + np.abs(out).max()),
                               rtol=1e-7)
