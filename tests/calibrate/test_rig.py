"""Calibrating a rig from board images through the tank wall (calibrate.rig.calibrate_cameras)."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.board import BoardSpec
from scatterscan.calibrate.bundle import TankFreedom
from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.rig import RigSettings, WorldBoard, calibrate_cameras, pose_for_image
from scatterscan.calibrate.synthetic import BoardPlan, plan_boards, render_board
from scatterscan.calibrate.wall import TankWalls
from scatterscan.io.scan import CameraSpec
from scatterscan.simulator.scenes import rig_cameras

SPEC = BoardSpec("checkerboard", 9, 6, 20.0)
CENTER = np.array([0.0, -60.0, 0.0])


TANK = TankWalls([-300.0] * 3, [300.0] * 3, 9.0, 1.49, 1.333)


def _oblique_cameras():
    cams = [CameraSpec(**c).to_camera() for c in rig_cameras(512, 384, yaw_deg=20.0)]
    return [TANK.attach(c, TANK.face_of(c)) for c in cams]


def _projection_error(cal, true, n=400):
    X = CENTER + np.random.default_rng(0).uniform(-1, 1, (n, 3)) * [150, 110, 150]
    X = X[true.sees(X)]
    return np.linalg.norm(cal.project(X) - true.project(X), axis=1)


def test_orthographic_rig_through_the_wall(oblique_boards):
    """Boards behind the wall at known poses: the air cameras behind the [tank] wall project
    medium points within 0.02 px of the truth; fitted without the wall and then given the
    scan's wall (what the reconstruction does), they miss by tens of px (the issue's 30 mm)."""
    rb = oblique_boards
    rig = calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=rb.tank), known_poses=rb.poses)
    assert set(rig.cameras) == {"front", "side"} and rig.tank.same_as(rb.tank)
    for true in rb.cameras:
        cal = rig.cameras[true.name]
        assert cal.camera.wall is not None and cal.extra["wall"] == rb.tank.face_of(true).name
        assert cal.rms_px < 0.05 and set(cal.per_image_rms) == {n for n, _ in rb.images[true.name]}
        d = _projection_error(cal.camera, true)
        assert np.median(d) < 0.01 and np.max(d) < 0.02  # observed ~0.003 and ~0.01 px
    assert [n for n in rig.bundle.parameters if n.startswith("tank")] == []  # nothing of the wall is seen
    plain = calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=None), known_poses=rb.poses)
    for true in rb.cameras:
        cam = plain.cameras[true.name].camera
        assert cam.wall is None and plain.cameras[true.name].rms_px < 0.05
        assert np.median(_projection_error(cam.with_wall(true.wall), true)) > 10.0


def test_record_and_summary(oblique_boards):
    rb = oblique_boards
    rig = calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=rb.tank), known_poses=rb.poses)
    rec = rig.record()
    assert rec.parameters == [f"{c}.{n}" for c in ("front", "side")
                              for n in ("fx", "fy", "skew", "rx", "ry", "rz", "tx", "ty")]
    assert rec.matrix.shape == (16, 16) and np.all(np.diag(rec.matrix) > 0)
    assert rec.tank is not None and rec.tank.wall_thickness == 9.0
    assert {(i.camera, i.image) for i in rec.images} == {(c, n) for c, im in rb.images.items() for n, _ in im}
    s = rig.summary()
    assert s["tank"]["max"] == [300.0, 300.0, 300.0] and s["tank_sigma"] == {}
    assert s["cameras"][0]["wall"] == "max_z"


def test_rig_input_errors(oblique_boards):
    rb = oblique_boards
    some = dict(list(rb.poses.items())[1:])  # the world board's pose left out
    with pytest.raises(CalibrationError, match=r"front: world.png: no known board position for this image "
                                               r"\(an orthographic camera needs every board's pose\)"):
        calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=rb.tank), known_poses=some)
    with pytest.raises(CalibrationError, match=r"world image 'nope.png': no such image"):
        calibrate_cameras(rb.images, SPEC, RigSettings(tank=rb.tank), world=WorldBoard("nope.png"))
    blank = {"front": rb.images["front"][:3] + [("dark.png", np.zeros((384, 512)))]}
    with pytest.raises(CalibrationError, match=r"front: no board found in 1 of 4 images: dark.png \(a uniform image"):
        calibrate_cameras(blank, SPEC, RigSettings("orthographic", tank=rb.tank), known_poses=rb.poses)
    alone = {"front": rb.images["front"][1:], "side": rb.images["side"][1:]}  # no shared image, no known pose
    with pytest.raises(CalibrationError, match="no image shows the board in every camera"):
        calibrate_cameras(alone, SPEC, RigSettings(tank=rb.tank))
    assert pose_for_image({"b0": 1}, "b0.png") == 1 and pose_for_image({"b0.png": 2}, "b0") == 2
    assert pose_for_image({"b1": 1}, "b0.png") is None


def test_pinhole_rig_through_the_wall(perspective_boards):
    """The perspective rig (1 m away, through 9 mm of acrylic and the water), the wall's
    offset held (a long lens cannot place it): with intrinsics from boards in air, and
    from the tank's boards alone, medium points project within 0.05 px (median) of the
    truth (observed 0.010-0.033 px); the boards both cameras see tie them together."""
    rb, air = perspective_boards
    w = rb.boards[0]
    world = WorldBoard("world.png", w.R_wb, w.t_wb)
    for extra in ({"air": air}, {}):
        rig = calibrate_cameras(rb.images, SPEC, RigSettings(tank=rb.tank, tank_free=TankFreedom(), fix_k3=True),
                                world=world, **extra)
        for true in rb.cameras:
            cal = rig.cameras[true.name]
            assert cal.camera.wall is not None and cal.rms_px < 0.05
            assert np.median(_projection_error(cal.camera, true)) < 0.05
        intrinsics = () if "air" in extra else ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")  # air: held
        assert rig.bundle.parameters == [f"{c}.{n}" for c in ("front", "side")
                                         for n in (*intrinsics, "rx", "ry", "rz", "tx", "ty", "tz")]


def test_pinhole_rig_with_positions_and_refined_intrinsics(perspective_boards):
    """Boards of known pose from a positions table (the world board and a shared one) instead
    of --world, and intrinsics from air refined through the wall."""
    rb, air = perspective_boards
    known = {name: pose for name, pose in rb.poses.items() if name in ("world.png", "shared00.png")}
    rig = calibrate_cameras(rb.images, SPEC, RigSettings(tank=rb.tank, tank_free=TankFreedom(), fix_k3=True,
                                                         refine_intrinsics=True), known_poses=known, air=air)
    assert "front.fx" in rig.bundle.parameters  # refined
    for name in known:  # held where the table puts them
        assert np.array_equal(rig.bundle.poses[name][0], known[name][0])
        assert np.array_equal(rig.bundle.poses[name][1], known[name][1])
    for true in rb.cameras:
        assert np.median(_projection_error(rig.cameras[true.name].camera, true)) < 0.05


def test_pinhole_wall_fit_by_default_is_refused_for_a_long_lens(perspective_boards):
    """By default the wall's offset is fitted; these boards cannot place it: a clear error."""
    rb, air = perspective_boards
    w = rb.boards[0]
    with pytest.raises(CalibrationError, match=r"the boards cannot separate the wall from the camera poses: "
                                               r"tank.max_z \+- .* mm \(limit 0.5 mm\); tank.max_x \+- .*"
                                               r"front's boards lie \d+-\d+ mm behind the max_z wall"):
        calibrate_cameras(rb.images, SPEC, RigSettings(tank=rb.tank, fix_k3=True),
                          world=WorldBoard("world.png", w.R_wb, w.t_wb), air=air)


def test_charuco_boards_through_the_wall():
    """ChArUco boards (corners identified by their markers) through the oblique rig's walls."""
    spec = BoardSpec("charuco", 9, 6, 20.0)
    rb_cams = _oblique_cameras()
    boards = plan_boards(rb_cams, spec, CENTER, BoardPlan(own=3, spread_mm=60, tries=2000),
                         box=([-300.0] * 3, [300.0] * 3))
    rng = np.random.default_rng(4)
    images = {c.name: [(f"{b.image}.png", render_board(c, b.R_wb, b.t_wb, spec, noise=0.01, rng=rng,
                                                       texture_px_per_mm=12.0))
                       for b in boards if c.name in b.cameras] for c in rb_cams}
    poses = {f"{b.image}.png": (b.R_wb, b.t_wb) for b in boards}
    rig = calibrate_cameras(images, spec, RigSettings("orthographic", tank=TANK, min_images=2), known_poses=poses)
    for true in rb_cams:
        assert np.median(_projection_error(rig.cameras[true.name].camera, true)) < 0.03
