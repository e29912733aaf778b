"""The tank's faces, the named calibration parameters, and the orthographic camera behind a wall."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.orthographic import affine_through_wall, affine_to_camera, fit_affine
from scatterscan.calibrate.synthetic import rotation_from_euler
from scatterscan.calibrate.wall import TankFace, TankWalls, wall_problems
from scatterscan.geometry.camera import Camera
from scatterscan.geometry.camera_params import apply_camera_change, camera_parameter_names, rodrigues, rotation_vector
from scatterscan.geometry.refraction import FlatWall
from scatterscan.io.scan import CameraSpec
from scatterscan.simulator.scenes import rig_cameras

TANK = TankWalls([-300.0, -300.0, -300.0], [300.0, 300.0, 300.0], 9.0, 1.49, 1.333)


def _rig(model="orthographic", yaw=20.0):
    return [CameraSpec(**c).to_camera() for c in rig_cameras(512, 384, model=model, yaw_deg=yaw)]


# ------------------------------------------------------------------ the tank
def test_faces_of_the_rig_cameras():
    front, side = _rig()
    assert TANK.face_of(front) == TankFace("max", 2) and TANK.face_of(front).name == "max_z"
    assert TANK.face_of(side) == TankFace("max", 0)
    w = TANK.wall(TankFace("max", 2))
    assert w.normal.tolist() == [0.0, 0.0, -1.0] and w.inner == -300.0 and w.thickness == 9.0
    w = TANK.wall(TankFace("min", 1))
    assert w.normal.tolist() == [0.0, 1.0, 0.0] and w.inner == -300.0
    assert TankFace.of_wall(w) == TankFace("min", 1)
    inside = Camera("in", "pinhole", 64, 48, [[50, 0, 32], [0, 50, 24], [0, 0, 1]], np.eye(3), [0, 0, 0])
    assert TANK.face_of(inside) is None and TANK.attach(inside, None).wall is None


def test_tank_values_and_offsets():
    moved = TANK.with_offset(TankFace("max", 2), 301.5)
    assert moved.max.tolist() == [300.0, 300.0, 301.5] and TANK.max.tolist() == [300.0, 300.0, 300.0]
    assert moved.value("max_z") == 301.5 and moved.value("min_x") == -300.0
    assert moved.value("wall_thickness") == 9.0 and moved.value("n_medium") == 1.333
    assert moved.to_dict() == {"min": [-300.0] * 3, "max": [300.0, 300.0, 301.5], "wall_thickness": 9.0,
                               "n_wall": 1.49, "n_medium": 1.333}
    assert TankWalls.from_mapping(moved.to_dict()).same_as(moved) and not moved.same_as(TANK)
    assert not TankWalls([0, 0, 0], [1, 1, 1], 1.0, 1.0, 1.0).refracts
    with pytest.raises(ValueError, match="must exceed min"):
        TankWalls([0, 0, 0], [1, 0, 1], 1.0, 1.5, 1.33)
    with pytest.raises(ValueError, match="not along a world axis"):
        TankFace.of_wall(FlatWall([1.0, 1.0, 0.0], 0.0, 9.0, 1.49, 1.333))


def test_wall_problems_name_each_mismatch():
    front, side = _rig()
    fitted = [TANK.attach(c, TANK.face_of(c)) for c in (front, side)]
    assert wall_problems(fitted, TANK) == []
    assert wall_problems([front, side], None) == []
    straight = wall_problems([front], TANK)
    assert straight == ["front was fitted with straight rays, but [tank] puts it behind the max_z wall "
                        "(the reconstruction would refract its rays there)"]
    assert wall_problems(fitted[:1], None) == ["front was fitted through a tank wall, but there is no [tank]"]
    thicker = TankWalls(TANK.min, TANK.max, 12.0, 1.49, 1.333)
    assert wall_problems(fitted[:1], thicker) == [
        "front was fitted through the wall max_z at 300 mm, 9 mm thick, n_wall 1.49, n_medium 1.333, "
        "but [tank] gives max_z at 300 mm, 12 mm thick, n_wall 1.49, n_medium 1.333"]


# ---------------------------------------------------------------- parameters
def test_parameter_names():
    front, _ = _rig()
    pin = _rig("pinhole", 0.0)[0]
    assert camera_parameter_names(front) == ["fx", "fy", "skew", "rx", "ry", "rz", "tx", "ty"]
    assert camera_parameter_names(pin, ()) == ["rx", "ry", "rz", "tx", "ty", "tz"]
    assert camera_parameter_names(pin, ("k1", "fx"), pose=False) == ["fx", "k1"]
    with pytest.raises(ValueError, match="orthographic camera has no intrinsic parameter"):
        camera_parameter_names(front, ("k1",))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.01, 0.01), min_size=15, max_size=15))
def test_parameter_changes_move_the_camera_exactly(d):
    pin = _rig("pinhole", 0.0)[0]
    names = camera_parameter_names(pin)
    moved = apply_camera_change(pin, names, d)
    K = pin.K.copy()
    K[0, 0] += d[0]
    K[1, 1] += d[1]
    K[0, 2] += d[2]
    K[1, 2] += d[3]
    assert np.array_equal(moved.K, K)
    assert np.array_equal(moved.dist, pin.dist + np.asarray(d[4:9]))
    np.testing.assert_allclose(moved.R, pin.R @ rodrigues(d[9:12]), atol=1e-15)
    assert np.array_equal(moved.t, pin.t + np.asarray(d[12:15]))
    same = apply_camera_change(pin, names, np.zeros(15))
    assert all(np.array_equal(getattr(same, k), getattr(pin, k)) for k in ("K", "R", "t", "dist"))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(1e-9, 3.1))
def test_rotation_vector_inverts_rodrigues(axis, angle):
    a = np.asarray(axis)
    if np.linalg.norm(a) < 1e-3:
        a = np.array([0.0, 0.0, 1.0])
    w = a / np.linalg.norm(a) * angle
    np.testing.assert_allclose(rotation_vector(rodrigues(w)), w, rtol=1e-6, atol=1e-12)


def test_parameter_change_errors():
    pin = _rig("pinhole", 0.0)[0]
    with pytest.raises(ValueError, match="2 parameter names but 1 values"):
        apply_camera_change(pin, ["fx", "fy"], [1.0])
    with pytest.raises(ValueError, match="unknown camera parameter 'zz'"):
        apply_camera_change(pin, ["zz"], [1.0])


# ------------------------------------------------- orthographic behind a wall
@settings(max_examples=30, deadline=None)
@given(yaw=st.floats(-35, 35), pitch=st.floats(-15, 15), roll=st.floats(-10, 10),
       thickness=st.floats(0, 20), n_wall=st.floats(1.0, 1.8), n_medium=st.floats(1.0, 1.6),
       skew=st.floats(-0.01, 0.01))
def test_affine_through_wall_is_exact(yaw, pitch, roll, thickness, n_wall, n_medium, skew):
    """Medium-side affine fit of a camera behind a wall -> the air camera, exactly."""
    R = rotation_from_euler(pitch, yaw, roll) @ np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    K = np.array([[1.5, skew, 255.5], [0, 1.49, 191.5], [0, 0, 1]])
    wall = FlatWall([0.0, 0.0, -1.0], -300.0, thickness, n_wall, n_medium)
    true = Camera("c", "orthographic", 512, 384, K, R, [3.0, -60.0, 4000.0], wall=wall)
    X = np.random.default_rng(0).uniform(-150, 150, (60, 3))
    P = fit_affine(X, true.project(X)).P
    cam = affine_to_camera(affine_through_wall(P, wall), "c", 512, 384, center=X.mean(axis=0)).with_wall(wall)
    Y = np.random.default_rng(1).uniform(-290, 290, (50, 3))
    np.testing.assert_allclose(cam.project(Y), true.project(Y), atol=1e-8)
    np.testing.assert_allclose(cam.K, K, atol=1e-10)
    np.testing.assert_allclose(cam.R, R, atol=1e-10)


def test_affine_through_wall_refuses_a_camera_looking_away():
    wall = FlatWall([0.0, 0.0, 1.0], -300.0, 9.0, 1.49, 1.333)
    true = Camera("c", "orthographic", 64, 48, np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), [0, 0, 4000])
    X = np.random.default_rng(0).uniform(-100, 100, (20, 3))
    with pytest.raises(CalibrationError, match="does not look into the tank through this wall"):
        affine_through_wall(fit_affine(X, true.project(X)).P, wall)
