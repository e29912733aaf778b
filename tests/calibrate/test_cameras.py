"""Pinhole calibration on boards rendered with our camera model at known poses."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.board import BoardSpec, detect_board
from scatterscan.calibrate.cameras import CalibrationError, calibrate_camera, calibrate_rig
from scatterscan.calibrate.synthetic import render_board, rotation_from_euler
from scatterscan.geometry.camera import Camera


def _rot_err_deg(A, B):
    c = (np.trace(A @ B.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def test_detection_subpixel(board_set):
    """The corners found are within 0.05 px RMS of their exact projections (our model)."""
    img = board_set.images[5][1]
    det = detect_board(img, board_set.spec)
    R_cb, t_cb = rotation_from_euler(15, 15, 20), np.array([-150.0, -110, 650])
    cam = board_set.camera
    true = Camera("c", "pinhole", 640, 480, cam.K, R_cb, t_cb, cam.dist).project(det.object_points)
    assert det.ids.tolist() == list(range(40))
    assert np.sqrt(np.mean(np.sum((det.image_points - true) ** 2, axis=1))) < 0.05


def test_recovers_intrinsics_and_world_pose(board_set):
    cal = calibrate_camera(board_set.images, board_set.spec, name="c0", board_to_world=board_set.floor)
    true = board_set.camera
    cam = cal.camera
    # reprojection: observed ~0.018 px overall, every image < 0.03 px
    assert cal.rms_px < 0.1
    assert max(cal.per_image_rms.values()) < 0.1
    assert cal.world_image == "img00.png"
    # intrinsics: observed fx, fy within 0.02 %, principal point within ~1 px
    assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 5e-3
    assert abs(cam.K[1, 1] / true.K[1, 1] - 1) < 5e-3
    assert np.all(np.abs(cam.K[:2, 2] - true.K[:2, 2]) < 3.0)
    # world pose: observed 0.07 deg and 0.7 mm (camera 600 mm away)
    assert _rot_err_deg(cam.R, true.R) < 0.2
    assert np.linalg.norm(cam.center - true.center) < 3.0
    # what matters downstream: points of the working volume project where the true camera puts them
    rng = np.random.default_rng(0)
    X = true.center + (rng.uniform(-120, 120, (200, 3)) + [0, 0, 600]) @ true.R  # in front of the camera
    X = X[true.sees(X)]
    d = np.linalg.norm(cam.project(X) - true.project(X), axis=1)
    assert np.sqrt(np.mean(d**2)) < 0.3


def test_images_without_board_are_named(board_set):
    blank = np.full((480, 640), 0.4)
    imgs = board_set.images[:5] + [("empty_a.png", blank), ("empty_b.png", blank + 0.1)]
    with pytest.raises(CalibrationError, match=r"no board found in 2 of 7 images: empty_a.png \(a uniform image: "
                                              r"nothing in view\); empty_b.png \(a uniform"):
        calibrate_camera(imgs, board_set.spec)
    cal = calibrate_camera(imgs, board_set.spec, skip_missing=True)
    assert cal.skipped == ["empty_a.png", "empty_b.png"]
    assert len(cal.per_image_rms) == 5


def test_too_few_images(board_set):
    blank = np.full((480, 640), 0.4)
    imgs = board_set.images[:2] + [("blank.png", blank)]
    with pytest.raises(CalibrationError, match=r"too few images with a board: 2 of 3, need at least 4; "
                                              r"no board found in: blank.png \(a uniform image"):
        calibrate_camera(imgs, board_set.spec, skip_missing=True)
    with pytest.raises(CalibrationError, match="world image 'nope.png': no such image"):
        calibrate_camera(board_set.images[:4], board_set.spec, world_image="nope.png")


def test_image_size_mismatch(board_set):
    imgs = board_set.images[:4] + [("small.png", np.zeros((240, 320)))]
    with pytest.raises(CalibrationError, match=r"small.png: image is 320x240"):
        calibrate_camera(imgs, board_set.spec)


def test_rig_two_cameras_share_the_world(board_set):
    """A second camera sees the same floor board and poses: both land in one world frame."""
    K2 = np.array([[700.0, 0, 315.0], [0, 700.0, 245.0], [0, 0, 1]])
    # camera 2: about 90 mm to the side of camera 1, turned 8 deg towards the boards
    R12 = rotation_from_euler(0, 8, 0)
    t12 = np.array([-90.0, 5.0, 30.0])
    local2 = Camera("c1", "pinhole", 640, 480, K2, R12, t12, [-0.05, 0.01, 0, 0, 0])
    from ..conftest import POSES

    rng = np.random.default_rng(5)
    imgs2 = []
    for i in (0, 1, 2, 3, 5, 6):
        rx, ry, rz, x, y, z = POSES[i]
        imgs2.append((f"img{i:02d}.png", render_board(local2, rotation_from_euler(rx, ry, rz), [x, y, z],
                                                      board_set.spec, noise=0.01, rng=rng)))
    res = calibrate_rig({"c0": board_set.images, "c1": imgs2}, board_set.spec, board_to_world=board_set.floor)
    c0, c1 = res["c0"].camera, res["c1"].camera
    # relative pose of the two cameras as built (observed: 0.03 deg, 0.7 mm)
    R_rel = c1.R @ c0.R.T
    t_rel = c1.t - R_rel @ c0.t
    assert _rot_err_deg(R_rel, R12) < 0.2
    assert np.linalg.norm(t_rel - t12) < 3.0
    assert res["c1"].rms_px < 0.1
    assert res["c1"].extra["stereo_rms_mm"] < 1.0


def test_charuco_detection(board_set):
    spec = BoardSpec("charuco", 9, 6, 20.0)
    cam = board_set.camera
    local = Camera("c", "pinhole", 640, 480, cam.K, np.eye(3), np.zeros(3), cam.dist)
    R, t = rotation_from_euler(15, 15, 20), np.array([-150.0, -110, 650])
    det = detect_board(render_board(local, R, t, spec, noise=0.01), spec)
    assert det is not None and len(det.ids) == 40
    true = Camera("c", "pinhole", 640, 480, cam.K, R, t, cam.dist).project(det.object_points)
    assert np.sqrt(np.mean(np.sum((det.image_points - true) ** 2, axis=1))) < 0.1


def test_board_spec_errors():
    with pytest.raises(ValueError, match="looks the same turned by 180"):
        BoardSpec("checkerboard", 8, 6, 20.0)
    with pytest.raises(ValueError, match="at least 3 x 3"):
        BoardSpec("checkerboard", 2, 5, 20.0)
