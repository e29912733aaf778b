"""Board images rendered by Mitsuba 3 behind a real dielectric tank wall (its refraction,
not ours): their corners land where our refraction model puts them, and the calibration
through the wall recovers the camera from them."""

import numpy as np
import pytest

from scatterscan.calibrate.board import BoardSpec, detect_board
from scatterscan.calibrate.rig import RigSettings, calibrate_cameras
from scatterscan.calibrate.synthetic import BoardPlan, plan_boards
from scatterscan.calibrate.wall import TankWalls
from scatterscan.io.scan import CameraSpec
from scatterscan.simulator.mitsuba.boards import BoardRender, MitsubaTank, render_board_mitsuba
from scatterscan.simulator.scenes import rig_cameras

pytestmark = pytest.mark.mitsuba

SPEC = BoardSpec("checkerboard", 9, 6, 20.0)
TANK = TankWalls([-300.0] * 3, [300.0] * 3, 9.0, 1.49, 1.333)
MTANK = MitsubaTank(tuple(TANK.min), tuple(TANK.max), TANK.thickness, TANK.n_wall, TANK.n_medium)
CENTER = np.array([0.0, -60.0, 0.0])


def _camera(model, yaw, width, height):
    cam = CameraSpec(**rig_cameras(width, height, model=model, yaw_deg=yaw)[0]).to_camera()
    return TANK.attach(cam, TANK.face_of(cam))


def _corner_error(mi, cam, board, spp):
    img = render_board_mitsuba(mi, cam, board.R_wb, board.t_wb, SPEC, MTANK, BoardRender(spp=spp))
    det = detect_board(img, SPEC)
    assert det is not None
    X = det.object_points @ board.R_wb.T + board.t_wb
    return img, det, np.linalg.norm(det.image_points - cam.project(X), axis=1)


def test_orthographic_boards_behind_the_wall(mi):
    """The oblique front camera (20 deg off the wall) at 256 x 192, 16 samples per pixel:
    Mitsuba's corners are within 0.08 px (median; Monte Carlo noise, about 0.02 px at 64
    samples) of our refracted projection, with a mean offset under 0.03 px (Mitsuba's own
    rays are moved about 0.01 mm by its float32 ray offset at the faces, see
    ``simulator/mitsuba/boards.py``), and over 8 px
    from the straight one; calibrated through the wall from 4 such boards, the camera
    projects medium points within 0.05 px of the truth."""
    cam = _camera("orthographic", 20.0, 256, 192)
    boards = plan_boards([cam], SPEC, CENTER, BoardPlan(own=3, spread_mm=50, depth_mm=150, tries=2000),
                         box=(TANK.min, TANK.max), rng=np.random.default_rng(1))
    images, offsets = [], []
    for b in boards:
        img, det, err = _corner_error(mi, cam, b, 16)
        assert np.median(err) < 0.08, np.median(err)
        X = det.object_points @ b.R_wb.T + b.t_wb
        offsets.append(det.image_points - cam.project(X))
        assert np.median(np.linalg.norm(det.image_points - cam.with_wall(None).project(X), axis=1)) > 8.0
        images.append((f"{b.image}.png", img))
    assert np.all(np.abs(np.concatenate(offsets).mean(axis=0)) < 0.03)
    poses = {f"{b.image}.png": (b.R_wb, b.t_wb) for b in boards}
    rig = calibrate_cameras({"front": images}, SPEC, RigSettings("orthographic", tank=TANK, min_images=2),
                            known_poses=poses)
    fitted = rig.cameras["front"].camera
    X = CENTER + np.random.default_rng(0).uniform(-120, 120, (300, 3))
    assert np.median(np.linalg.norm(fitted.project(X) - cam.project(X), axis=1)) < 0.05


def test_pinhole_board_behind_the_wall(mi):
    """The perspective front camera (distortion applied by resampling Mitsuba's finer
    distortion-free render) at 256 x 192: corners within 0.08 px (median) of ours."""
    cam = _camera("pinhole", 0.0, 256, 192)
    board = plan_boards([cam], SPEC, CENTER, BoardPlan(own=0), box=(TANK.min, TANK.max))[0]
    _, _, err = _corner_error(mi, cam, board, 8)
    assert np.median(err) < 0.08, np.median(err)
