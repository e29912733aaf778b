"""Rig calibration: cameras from board images, beams, a galvanometer, the medium.

* :mod:`~scatterscan.calibrate.board`: checkerboard / ChArUco boards and their detection.
* :mod:`~scatterscan.calibrate.rig`: a rig's cameras from board images, through the tank wall
  of ``[tank]`` (orthographic and pinhole), by the joint refractive fit of
  :mod:`~scatterscan.calibrate.bundle`; :mod:`~scatterscan.calibrate.wall` (the tank's faces)
  and :mod:`~scatterscan.geometry.camera_params` (the named parameters of the covariance).
* :mod:`~scatterscan.calibrate.cameras`: pinhole intrinsics + distortion (OpenCV) without a
  wall, a world frame from a board on the tank floor, rigs of several cameras.
* :mod:`~scatterscan.calibrate.orthographic`: affine / orthographic cameras for long-lens rigs,
  and the closed form of one behind a flat wall.
* :mod:`~scatterscan.calibrate.beam`: a calibration shot's 3D beam from two views.
* :mod:`~scatterscan.calibrate.galvo`: a two-mirror galvanometer model, fitted to known beams.
* ``sigma_t`` (and ``g``) from a trail image: :func:`scatterscan.medium.estimate_medium`.
* :mod:`~scatterscan.calibrate.manifest_edit`: cameras, ``[tank]``, the covariance file and the
  medium written into ``scan.toml`` in place.
* :mod:`~scatterscan.calibrate.synthetic`: board images rendered with the project's camera model
  (through the wall), and board poses for a rig.
* The ``scatterscan calibrate`` commands are in :mod:`scatterscan.cli.calibrate`.

See ``docs/calibration.md``.
"""

from __future__ import annotations

from ..detect.mask import spot_mask
from ..medium.trail import MediumEstimate, estimate_medium
from .beam import BeamMeasurement, beam_from_scan, beam_from_views
from .board import BoardDetection, BoardSpec, detect_board
from .cameras import CameraCalibration, calibrate_camera, calibrate_rig, collect_images
from .errors import CalibrationError
from .galvo import GalvoFit, GalvoModel, fit_galvo, sweep_lasers
from .manifest_edit import set_medium, update_cameras, update_rig
from .orthographic import affine_through_wall, calibrate_orthographic, fit_affine, read_board_positions
from .rig import RigCalibration, RigSettings, WorldBoard, calibrate_cameras
from .synthetic import BoardPlan, plan_boards, render_board
from .wall import TankFace, TankWalls

__all__ = [
    "BeamMeasurement",
    "BoardPlan",
    "BoardDetection",
    "BoardSpec",
    "CalibrationError",
    "CameraCalibration",
    "GalvoFit",
    "GalvoModel",
    "MediumEstimate",
    "RigCalibration",
    "RigSettings",
    "TankFace",
    "TankWalls",
    "WorldBoard",
    "affine_through_wall",
    "beam_from_scan",
    "beam_from_views",
    "calibrate_camera",
    "calibrate_cameras",
    "calibrate_orthographic",
    "calibrate_rig",
    "collect_images",
    "detect_board",
    "estimate_medium",
    "fit_affine",
    "fit_galvo",
    "plan_boards",
    "read_board_positions",
    "render_board",
    "set_medium",
    "spot_mask",
    "sweep_lasers",
    "update_cameras",
    "update_rig",
]
