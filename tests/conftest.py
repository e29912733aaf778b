"""Shared fixtures: small simulated scans (made here, never downloaded), and boards rendered
with our camera model (the calibration tests and the ``calibrate`` commands').
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from scatterscan.calibrate.board import BoardSpec
from scatterscan.calibrate.synthetic import render_board, rotation_from_euler
from scatterscan.geometry.camera import Camera

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def small_scan(tmp_path_factory) -> Path:
    """A 512 x 384 white-plate scan with 2 shots (noise on, seed 0)."""
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    root = tmp_path_factory.mktemp("scans")
    scan = root / "wp"
    simulate_scan(builtin_scene("white-plate", 512, 384, shots=2), scan, seed=0)
    return scan


@pytest.fixture
def scan_copy(small_scan, tmp_path) -> Path:
    """A private copy of :func:`small_scan` (with its truth) to corrupt."""
    dst = tmp_path / "wp"
    shutil.copytree(small_scan, dst)
    shutil.copy(small_scan.parent / "wp.truth.csv", tmp_path / "wp.truth.csv")
    return dst


# ------------------------------------------------- calibration: boards, a medium scan
#: sigma_t of the simulated medium test scan: the paper's 1.23e-4 /mm x 8 (see tests/medium/test_trail.py)
SIM_SIGMA_T = 8 * 1.23e-4

# board poses in the camera frame: (rx, ry, rz) degrees, (x, y, z) mm of the board origin
POSES = [(0, 0, 0, -80, -50, 600), (25, 0, 0, -80, -60, 620), (-25, 5, 0, -90, -40, 580),
         (0, 25, 10, -60, -50, 600), (0, -25, -10, -100, -50, 620), (15, 15, 20, -150, -110, 650),
         (-15, -15, -20, -20, 0, 560), (20, -20, 5, -150, 0, 640), (-20, 20, -5, -10, -110, 600),
         (10, -10, 45, -60, -80, 700)]


@dataclass
class BoardSet:
    camera: Camera  # the true camera, posed in the world
    spec: BoardSpec
    images: list[tuple[str, np.ndarray]]
    floor: tuple[np.ndarray, np.ndarray]  # R_wb, t_wb of the board in the first image (on the floor)


def _world_pose_of_floor_view() -> tuple[np.ndarray, np.ndarray]:
    # the world: z up, the floor board at the origin of a tank floor, axes x, y of the world
    R_wb = np.eye(3)
    t_wb = np.array([-100.0, -80.0, -300.0])
    return R_wb, t_wb


@pytest.fixture(scope="session")
def board_set() -> BoardSet:
    """Ten 640 x 480 images of a 9 x 6 (20 mm) checkerboard seen by a distorting pinhole camera.

    The first image's board lies on the tank floor at a known world pose; the camera's
    true world pose follows from it. Noise 0.01 (board contrast 0.84), 4x4 edge supersampling.
    """
    K = np.array([[820.0, 0, 323.0], [0, 815.0, 236.5], [0, 0, 1]])
    dist = np.array([-0.12, 0.08, 0.0008, -0.0005, 0.0])
    spec = BoardSpec("checkerboard", 9, 6, 20.0)
    local = Camera("c0", "pinhole", 640, 480, K, np.eye(3), np.zeros(3), dist)
    rng = np.random.default_rng(1)
    images = []
    for i, (rx, ry, rz, x, y, z) in enumerate(POSES):
        R = rotation_from_euler(rx, ry, rz)
        images.append((f"img{i:02d}.png", render_board(local, R, [x, y, z], spec, noise=0.01, rng=rng)))
    # world pose of the camera: board 0 (in the camera frame R_cb, t_cb) lies at R_wb, t_wb in the world
    R_cb, t_cb = rotation_from_euler(*POSES[0][:3]), np.array(POSES[0][3:], float)
    R_wb, t_wb = _world_pose_of_floor_view()
    R = R_cb @ R_wb.T
    cam = Camera("c0", "pinhole", 640, 480, K, R, t_cb - R @ t_wb, dist)
    return BoardSet(cam, spec, images, (R_wb, t_wb))


@pytest.fixture(scope="session")
def sim_scan(tmp_path_factory) -> Path:
    """A 320 x 240 white-plate scan, 1 shot, known beam written, medium sigma_t = 8x the paper's."""
    from scatterscan.simulator.scene import scene_from_dict
    from scatterscan.simulator.scenes import BUILTIN_SCENES
    from scatterscan.simulator.writer import simulate_scan

    data = BUILTIN_SCENES["white-plate"](320, 240, 1)
    data["medium"]["sigma_t"] = SIM_SIGMA_T
    root = tmp_path_factory.mktemp("calib-scans")
    simulate_scan(scene_from_dict(data, "white-plate"), root / "wp", seed=0, known_beam=True)
    return root / "wp"


# ------------------------------------------------- calibration: rigs of boards through the tank wall


@dataclass
class RigBoards:
    """Board images of a simulated rig, rendered through its tank wall by our renderer."""

    cameras: list[Camera]  # the true cameras, walls attached
    tank: object  # TankWalls
    boards: list  # PlannedBoard, the world board first
    images: dict[str, list[tuple[str, np.ndarray]]]  # camera -> (image name, image)

    @property
    def poses(self) -> dict:
        return {f"{b.image}.png": (b.R_wb, b.t_wb) for b in self.boards}


def rig_boards(model: str, yaw: float, width: int, height: int, plan, seed: int = 0,
               cameras: tuple[str, ...] = ("front", "side")) -> RigBoards:
    from scatterscan.calibrate.synthetic import plan_boards
    from scatterscan.calibrate.wall import TankWalls
    from scatterscan.io.scan import CameraSpec
    from scatterscan.simulator.scenes import rig_cameras

    tank = TankWalls([-300.0] * 3, [300.0] * 3, 9.0, 1.49, 1.333)
    cams = [CameraSpec(**c).to_camera() for c in rig_cameras(width, height, model=model, yaw_deg=yaw)]
    cams = [tank.attach(c, tank.face_of(c)) for c in cams if c.name in cameras]
    spec = BoardSpec("checkerboard", 9, 6, 20.0)
    boards = plan_boards(cams, spec, [0.0, -60.0, 0.0], plan, box=(tank.min, tank.max),
                         rng=np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    images = {c.name: [(f"{b.image}.png", render_board(c, b.R_wb, b.t_wb, spec, noise=0.01, rng=rng))
                       for b in boards if c.name in b.cameras] for c in cams}
    return RigBoards(cams, tank, boards, images)


@pytest.fixture(scope="session")
def oblique_boards() -> RigBoards:
    """The ``white-plate-oblique`` rig (orthographic, 20 deg off the walls) at 512 x 384: a world
    board at 45 deg to both cameras and 5 tilted boards per camera, through the wall."""
    from scatterscan.calibrate.synthetic import BoardPlan

    return rig_boards("orthographic", 20.0, 512, 384, BoardPlan(own=5, spread_mm=80, tries=2000))


@pytest.fixture(scope="session")
def perspective_boards() -> tuple[RigBoards, dict]:
    """The ``white-plate-perspective`` rig (pinhole 1 m away, through the walls) at 384 x 288:
    the world board, 3 boards both cameras see and 4 per camera in the tank, and 6 boards
    per camera in air (before the wall), ``(in-tank boards, camera -> air images)``."""
    from scatterscan.calibrate.synthetic import BoardPlan, plan_boards

    rb = rig_boards("pinhole", 0.0, 384, 288, BoardPlan(own=4, shared=3, spread_mm=90, tries=5000))
    spec = BoardSpec("checkerboard", 9, 6, 20.0)
    rng = np.random.default_rng(9)
    air = {}
    for cam in rb.cameras:
        bare = cam.with_wall(None)
        boards = plan_boards([bare], spec, bare.center + 900 * bare.axis,
                             BoardPlan(own=6, spread_mm=120, depth_mm=300, tilt_deg=45, tries=5000))
        air[cam.name] = [(f"air{k}.png", render_board(bare, b.R_wb, b.t_wb, spec, noise=0.01, rng=rng))
                         for k, b in enumerate(boards)]
    return rb, air
