"""The tank's named calibration parameters (``geometry.camera_params``): which face a
camera's wall is, and what a change of a ``tank.*`` parameter does to that wall."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.geometry.camera import Camera
from scatterscan.geometry.camera_params import TankFace, apply_tank_change
from scatterscan.geometry.refraction import FlatWall

K = [[1.5, 0.0, 255.5], [0.0, 1.5, 191.5], [0.0, 0.0, 1.0]]


def _front(wall):
    # looks along -z from z = +4000 mm: through the max_z face, whose normal is -z
    R = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
    return Camera("front", "orthographic", 512, 384, K, R, [0.0, -60.0, 4000.0], wall=wall)


def _from_min_x(wall):
    # looks along +x from x = -4000 mm: through the min_x face, whose normal is +x
    R = [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]
    return Camera("left", "orthographic", 512, 384, K, R, [0.0, -60.0, 4000.0], wall=wall)


MAX_Z = FlatWall(np.array([0.0, 0.0, -1.0]), -300.0, 9.0, 1.49, 1.333)
MIN_X = FlatWall(np.array([1.0, 0.0, 0.0]), -300.0, 9.0, 1.49, 1.333)


def test_a_wall_names_its_face():
    assert TankFace.of_wall(MAX_Z) == TankFace("max", 2) and TankFace.of_wall(MAX_Z).name == "max_z"
    assert TankFace.of_wall(MIN_X).name == "min_x"
    with pytest.raises(ValueError, match="not along a world axis"):
        TankFace.of_wall(FlatWall(np.array([1.0, 0.0, 1.0]), 0.0, 9.0, 1.49, 1.333))


def test_a_face_change_moves_only_the_wall_of_that_face():
    cam = _front(MAX_Z)
    moved = apply_tank_change(cam, "max_z", 0.5)  # max_z 300 -> 300.5: -z . X = -300.5
    assert moved.wall.inner == pytest.approx(-300.5) and moved.wall.thickness == 9.0
    assert apply_tank_change(cam, "min_z", 0.5) is cam and apply_tank_change(cam, "max_x", 0.5) is cam
    side = _from_min_x(MIN_X)  # a min face: normal . X = min moves with it
    assert apply_tank_change(side, "min_x", 0.5).wall.inner == pytest.approx(-299.5)


@pytest.mark.parametrize(("key", "field"), [("wall_thickness", "thickness"), ("n_wall", "n_wall"),
                                            ("n_medium", "n_medium")])
def test_shared_tank_values_change_every_wall(key, field):
    cam = _front(MAX_Z)
    moved = apply_tank_change(cam, key, 0.01)
    assert getattr(moved.wall, field) == pytest.approx(getattr(MAX_Z, field) + 0.01)
    assert moved.wall.inner == MAX_Z.inner


def test_a_camera_without_a_wall_is_unchanged():
    cam = _front(None)
    assert apply_tank_change(cam, "max_z", 1.0) is cam and apply_tank_change(cam, "n_medium", 0.1) is cam
