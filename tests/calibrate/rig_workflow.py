"""The whole calibration workflow on a simulated rig: board images in, points out.

Shared by ``tests/calibrate/test_workflow.py`` and ``benchmarks/bench_calibration.py``
(plain functions, no pytest): simulate a built-in scene, render board images of its
cameras (our renderer through the wall, or Mitsuba behind a dielectric tank), write
them as 16-bit PNGs the way a rig would, run ``scatterscan calibrate cameras`` into a
copy of the scan, and reconstruct and evaluate with the ``scatterscan`` command line.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scatterscan.calibrate.board import BoardSpec
from scatterscan.calibrate.synthetic import BoardPlan, PlannedBoard, plan_boards, render_board
from scatterscan.calibrate.wall import TankWalls
from scatterscan.geometry.camera import Camera
from scatterscan.io.imageio import write_png
from scatterscan.io.scan import load_scan

#: The board of the workflow: 11 x 8 squares of 22 mm (33 px at the 512 x 384 rigs' 1.5 px/mm),
#: 70 inner corners over 220 x 154 mm: about two thirds of the field, as a calibration board
#: should cover (a 9 x 6 board of 20 mm left the pinhole rig's points 0.01-0.04 mm off,
#: depending on where the boards happened to be; this one 0.006-0.009 mm)
SPEC = BoardSpec("checkerboard", 11, 8, 22.0)
#: The centre of the rigs' working volume (where ``rig_cameras`` aim)
CENTER = np.array([0.0, -60.0, 0.0])


@dataclass
class SimulatedRig:
    """A simulated scan, its truth, and the true cameras (walls attached)."""

    scan: Path
    truth: Path
    cameras: list[Camera]
    tank: TankWalls


def simulate(scene: str, width: int, height: int, shots: int, root: Path, seed: int = 0) -> SimulatedRig:
    """``scatterscan simulate`` of a built-in scene into ``root / scene``."""
    scan = root / scene
    _cli("simulate", scene, "-o", str(scan), "--resolution", f"{width}x{height}", "--shots", str(shots),
         "--seed", str(seed), "--quiet", "--force")
    s = load_scan(scan)
    tank = TankWalls.from_mapping(s.tank)
    return SimulatedRig(scan, root / f"{scene}.truth.csv", s.cameras(), tank)


def board_plan(rig: SimulatedRig, plan: BoardPlan, seed: int = 0) -> list[PlannedBoard]:
    """Board poses for the rig (the world board first)."""
    return plan_boards(rig.cameras, SPEC, CENTER, plan, box=(rig.tank.min, rig.tank.max),
                       rng=np.random.default_rng(seed))


Renderer = Callable[[Camera, np.ndarray, np.ndarray], np.ndarray]


def ours(noise: float = 0.01, seed: int = 1) -> Renderer:
    """Our board renderer (:func:`render_board`, rays refracted by the camera's wall)."""
    rng = np.random.default_rng(seed)

    def render(cam: Camera, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return render_board(cam, R, t, SPEC, noise=noise, rng=rng)

    return render


def write_boards(rig: SimulatedRig, boards: Sequence[PlannedBoard], out: Path, render: Renderer,
                 air: bool = False) -> dict[str, Path]:
    """Render every board in every camera that sees it; ``out/<camera>/<image>.png`` (16-bit).

    ``air``: the cameras without their walls (boards in air, for the intrinsics).
    """
    folders = {}
    for cam in rig.cameras:
        d = out / cam.name
        d.mkdir(parents=True, exist_ok=True)
        c = cam.with_wall(None) if air else cam
        for b in boards:
            if cam.name in b.cameras:
                img = render(c, b.R_wb, b.t_wb)
                peak = max(float(np.max(img)), 1e-12)
                write_png(d / f"{b.image}.png", np.clip(np.round(img / peak * 60000), 0, 65535).astype(np.uint16),
                          bits=16)
        folders[cam.name] = d
    return folders


def write_positions(boards: Sequence[PlannedBoard], path: Path) -> Path:
    """The known-positions CSV (``image,x,y,z,rx,ry,rz``, rotation vectors in degrees)."""
    lines = ["image,x,y,z,rx,ry,rz"]
    for b in boards:
        rv = np.degrees(cv2.Rodrigues(b.R_wb)[0].ravel())
        lines.append(",".join([f"{b.image}.png", *(f"{v:.12g}" for v in (*b.t_wb, *rv))]))
    path.write_text("\n".join(lines) + "\n")
    return path


def world_options(board: PlannedBoard) -> list[str]:
    """``--world ... --board-origin ... --board-rotvec ...`` for the world board."""
    rv = np.degrees(cv2.Rodrigues(board.R_wb)[0].ravel())
    return ["--world", f"{board.image}.png", "--board-origin", ",".join(f"{v:.12g}" for v in board.t_wb),
            "--board-rotvec", ",".join(f"{v:.12g}" for v in rv)]


def board_options() -> list[str]:
    return ["--cols", str(SPEC.cols), "--rows", str(SPEC.rows), "--square-mm", str(SPEC.square_mm)]


def copy_scan(rig: SimulatedRig, dst: Path) -> Path:
    """A copy of the scan (and its truth beside it) to calibrate into."""
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(rig.scan, dst)
    shutil.copy(rig.truth, dst.parent / f"{dst.name}.truth.csv")
    return dst


def calibrate(folders: dict[str, Path], *options: str) -> subprocess.CompletedProcess:
    """``scatterscan calibrate cameras NAME=DIR ... OPTIONS`` (board options added)."""
    return _cli("calibrate", "cameras", *[f"{n}={d}" for n, d in folders.items()], *board_options(), *options,
                check=False)


def reconstruct(scan: Path, out: Path, *options: str) -> dict:
    """``scatterscan reconstruct`` then ``evaluate --json`` against the scan's truth."""
    _cli("reconstruct", str(scan), "-o", str(out), "--quiet", *options)
    r = _cli("evaluate", str(out / "points.csv"), str(scan.parent / f"{scan.name}.truth.csv"), "--json")
    return json.loads(r.stdout)


def median_3d(evaluation: dict) -> float:
    """The median 3D error (mm) of an ``evaluate --json`` result."""
    return float(evaluation["summary"]["median_3d_mm"])


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "scatterscan.cli", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"scatterscan {' '.join(args[:2])} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
    return r
