"""Calibrating a rig through the tank wall: board images in, cameras and ``[tank]`` out.

:func:`calibrate_cameras` finds the boards, starts every camera from a closed form,
and fits all of them together by the refractive bundle adjustment of
:mod:`scatterscan.calibrate.bundle` (our one camera model, the tank wall attached):

* **Orthographic** cameras need every board at a known world pose (a positions file).
  Through a flat wall an orthographic camera is again affine, so the corners give the
  medium-side affine projection by linear least squares
  (:func:`~scatterscan.calibrate.orthographic.fit_affine`), which becomes the air
  camera behind the wall in closed form
  (:func:`~scatterscan.calibrate.orthographic.affine_through_wall`). The wall's position
  and thickness do not change an orthographic image (they only shift it), so they are
  taken from ``[tank]`` and never fitted.
* **Pinhole** cameras: OpenCV calibrates each camera as if there were no wall (the
  *apparent* camera), from its in-tank boards; the boards of known pose (the world
  board, a positions file) place it in the world, boards seen by several cameras chain
  the others. Paraxially a flat wall makes the camera look ``n_medium`` times farther
  away with a ``n_medium`` times longer focal length, which gives the start of the air
  camera; intrinsics from boards in air (``air``) replace the apparent ones. The bundle
  adjustment then fits intrinsics (unless fixed by air boards), poses, the boards of
  unknown pose and, by default, the offset of each wall a camera looks through.

With no tank (or ``RigSettings.tank = None``) the same fit runs with straight rays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.camera import Camera
from ..io.calibration import CALIBRATION_FORMAT, CalibrationRecord
from .board import BoardDetection, BoardSpec
from .bundle import (
    BoardView,
    BundleResult,
    BundleSettings,
    Pose,
    RigStart,
    TankFreedom,
    WallLimits,
    adjust_bundle,
    check_constrained,
    check_pinned,
)
from .cameras import CameraCalibration, check_found, check_name, detect_boards, orthonormal
from .errors import CalibrationError
from .orthographic import affine_through_wall, affine_to_camera, fit_affine
from .wall import TankFace, TankWalls

__all__ = ["RigCalibration", "RigSettings", "WorldBoard", "calibrate_cameras", "pose_for_image"]

ImageSource = Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike] | Sequence[str | Path]


@dataclass(frozen=True)
class WorldBoard:
    """The board image that sets the world frame, and where that board lies in it.

    Attributes
    ----------
    image : str or None
        Its name; None: the first image name with a board in every camera.
    R_wb, t_wb : array_like
        ``X_world = R_wb X_board + t_wb`` (default: the board frame is the world frame).
    """

    image: str | None = None
    R_wb: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    t_wb: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class RigSettings:
    """How :func:`calibrate_cameras` calibrates.

    Attributes
    ----------
    model : {"pinhole", "orthographic"}
        The cameras' model.
    tank : TankWalls or None
        The tank the cameras look through (None: straight rays, no wall).
    tank_free : TankFreedom or None
        The tank values to fit; None: the default (pinhole: each seen face's offset;
        orthographic: nothing, it cannot be seen).
    limits : WallLimits
        Largest standard deviations of fitted tank values (else an error).
    fix_k3 : bool
        Keep the distortion's ``k3`` at 0 (pinhole).
    refine_intrinsics : bool
        With boards in air: fit the intrinsics again through the wall (else held).
    skip_missing : bool
        Leave out images without a board instead of failing.
    min_images : int
        Fewest images with a board per camera.
    distance_mm : float
        Orthographic: where its plane ``z = 0`` lies before the boards (not observable).
    """

    model: Literal["pinhole", "orthographic"] = "pinhole"
    tank: TankWalls | None = None
    tank_free: TankFreedom | None = None
    limits: WallLimits = field(default_factory=WallLimits)
    fix_k3: bool = False
    refine_intrinsics: bool = False
    skip_missing: bool = False
    min_images: int = 4
    distance_mm: float = 4000.0

    def freedom(self) -> TankFreedom:
        """The tank values fitted (the default depends on the model)."""
        if self.tank is None:
            return TankFreedom()
        if self.tank_free is not None:
            return self.tank_free
        return TankFreedom(offsets=self.model == "pinhole")


@dataclass
class RigCalibration:
    """A calibrated rig.

    Attributes
    ----------
    cameras : dict
        ``name -> CameraCalibration`` (its ``camera`` has the wall attached; per-image
        errors through the refracted model).
    tank : TankWalls or None
        The tank the cameras were fitted through (with any fitted values).
    bundle : BundleResult
        The joint fit: parameters, covariance, board poses.
    """

    cameras: dict[str, CameraCalibration]
    tank: TankWalls | None
    bundle: BundleResult

    def record(self) -> CalibrationRecord:
        """The covariance side file's contents (:mod:`scatterscan.io.calibration`)."""
        b = self.bundle
        images = [{"camera": c, "image": i, "rms_px": _rms(r), "corners": len(r)}
                  for (c, i), r in b.residuals.items()]
        data: dict[str, Any] = {
            "format": CALIBRATION_FORMAT, "rms_px": b.rms_px(), "residual_sigma_px": b.sigma_px, "dof": b.dof,
            "parameters": list(b.parameters), "covariance": b.covariance.tolist(),
            "cameras": [c.camera.to_dict() for c in self.cameras.values()], "images": images}
        if self.tank is not None:
            data["tank"] = self.tank.to_dict()
        return CalibrationRecord.model_validate(data)

    def summary(self) -> dict[str, Any]:
        """Plain numbers for JSON output."""
        b = self.bundle
        out: dict[str, Any] = {"cameras": [c.summary() for c in self.cameras.values()], "rms_px": b.rms_px()}
        if self.tank is not None:
            out["tank"] = self.tank.to_dict()
            out["tank_sigma"] = {n: b.sigma(n) for n in b.parameters if n.startswith("tank.")}
        return out


def _rms(r: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(np.sum(r * r, axis=-1))))


# ---------------------------------------------------------------- detection
@dataclass
class _CameraBoards:
    found: dict[str, BoardDetection]
    missing: dict[str, str]
    size: tuple[int, int]


def _detect_all(sources: Mapping[str, ImageSource], spec: BoardSpec, settings: RigSettings
                ) -> dict[str, _CameraBoards]:
    out = {}
    for name, images in sources.items():
        check_name(name)
        found, missing, size = detect_boards(images, spec)
        check_found(found, missing, len(found) + len(missing), skip_missing=settings.skip_missing,
                     min_images=max(2, settings.min_images), who=name)
        out[name] = _CameraBoards(found, missing, size)
    return out


def pose_for_image(poses: Mapping[str, Pose], image: str) -> Pose | None:
    """The known pose of ``image``, matched by full name or by stem (``b0`` = ``b0.png``)."""
    if image in poses:
        return poses[image]
    stem = Path(image).stem
    for k, v in poses.items():
        if k == stem or Path(k).stem == stem:
            return v
    return None


# ------------------------------------------------------------------ starts
def _ortho_start(name: str, boards: _CameraBoards, known: Mapping[str, Pose], settings: RigSettings
                 ) -> tuple[Camera, TankFace | None]:
    """The air camera from its boards' corners at known poses (closed form through the wall)."""
    Xw, uv = [], []
    for img, det in boards.found.items():
        pose = pose_for_image(known, img)
        if pose is None:
            raise CalibrationError(f"{name}: {img}: no known board position for this image "
                                   "(an orthographic camera needs every board's pose)")
        Xw.append(det.object_points @ np.asarray(pose[0]).T + np.asarray(pose[1]))
        uv.append(det.image_points)
    X = np.concatenate(Xw)
    fit = fit_affine(X, np.concatenate(uv))
    w, h = boards.size
    medium = affine_to_camera(fit.P, name, w, h, distance_mm=settings.distance_mm, center=X.mean(axis=0))
    tank = settings.tank
    face = None if tank is None else tank.face_of(medium)
    if face is None or not tank.refracts:
        return medium, face
    P_air = affine_through_wall(fit.P, tank.wall(face))
    return affine_to_camera(P_air, name, w, h, distance_mm=settings.distance_mm, center=X.mean(axis=0)), face


@dataclass
class _Apparent:
    """A camera calibrated by OpenCV as if there were no wall, and its boards' poses."""

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    poses: dict[str, Pose]  # board -> camera


def _opencv(boards: Mapping[str, BoardDetection], size: tuple[int, int], fix_k3: bool, who: str) -> _Apparent:
    names = list(boards)
    obj = [boards[n].object_points.astype(np.float32) for n in names]
    img = [boards[n].image_points.astype(np.float32).reshape(-1, 1, 2) for n in names]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        _, K, dist, rv, tv = cv2.calibrateCamera(obj, img, size, None, None,
                                                 flags=cv2.CALIB_FIX_K3 if fix_k3 else 0, criteria=crit)
    except cv2.error as e:
        raise CalibrationError(f"{who}: OpenCV calibration failed: {str(e).strip().splitlines()[-1]}") from None
    K = np.asarray(K, dtype=np.float64)
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    K[0, 1] = 0.0
    K[2, 2] = 1.0
    poses = {n: (orthonormal(cv2.Rodrigues(np.asarray(r, np.float64))[0]), np.asarray(t, np.float64).reshape(3))
             for n, r, t in zip(names, rv, tv, strict=True)}
    return _Apparent(K, np.asarray(dist, np.float64).reshape(-1)[:5], poses)


def _chain_world_poses(apparent: Mapping[str, _Apparent], known: Mapping[str, Pose]
                       ) -> tuple[dict[str, Pose], dict[str, Pose]]:
    """World poses of the apparent cameras (from known boards, then through shared boards)
    and starting world poses of every other board."""
    cams: dict[str, Pose] = {}
    boards: dict[str, Pose] = {}
    for img, p in known.items():
        boards[img] = (np.asarray(p[0], float), np.asarray(p[1], float))
    changed = True
    while changed:
        changed = False
        for c, ap in apparent.items():
            if c in cams:
                continue
            shared = [(img, boards[k]) for img in ap.poses if (k := _key(boards, img)) is not None]
            if not shared:
                continue
            img, (R_wb, t_wb) = shared[0]
            R_cb, t_cb = ap.poses[img]
            R = R_cb @ R_wb.T
            cams[c] = (R, t_cb - R @ t_wb)
            for other, (R_cb2, t_cb2) in ap.poses.items():
                if _key(boards, other) is None:
                    Rc, tc = cams[c]
                    boards[other] = (Rc.T @ R_cb2, Rc.T @ (t_cb2 - tc))
            changed = True
    lost = [c for c in apparent if c not in cams]
    if lost:
        raise CalibrationError(f"{', '.join(lost)}: no board of known pose in its images, and no image shared "
                               "with a camera that has one: the world frame cannot reach it (give the world "
                               "board the same file name in every camera's set)")
    return cams, boards


def _key(table: Mapping[str, Any], img: str) -> str | None:
    if img in table:
        return img
    stem = Path(img).stem
    return next((k for k in table if Path(k).stem == stem), None)


def _through_wall(cam: Camera, tank: TankWalls, face: TankFace) -> Camera:
    """The air camera that, paraxially, sees like the apparent ``cam`` through ``face``.

    A medium point ``b`` behind the inner face, seen from ``a`` before the outer one,
    lands at ``f x / (a + T / n_w + b / n_m)``: a pinhole ``n_m`` times farther
    (``n_m (a + T / n_w)`` before the inner face) with an ``n_m`` times longer focal length.
    """
    wall = tank.wall(face)
    n = wall.normal
    apparent = float(wall.inner - cam.center @ n)
    a = max(apparent / tank.n_medium - tank.thickness / tank.n_wall, 0.05 * apparent)
    center = cam.center + (apparent - a - tank.thickness) * n
    K = cam.K.copy()
    K[0, 0] /= tank.n_medium
    K[1, 1] /= tank.n_medium
    return replace(cam, K=K, dist=np.zeros(5), t=-cam.R @ center)


def _pinhole_starts(boards: Mapping[str, _CameraBoards], known: Mapping[str, Pose],
                    air: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]], settings: RigSettings
                    ) -> tuple[dict[str, Camera], dict[str, TankFace | None], dict[str, Pose]]:
    apparent = {c: _opencv(b.found, b.size, settings.fix_k3, c) for c, b in boards.items()}
    known_here = {img: p for img in {i for b in boards.values() for i in b.found}
                  if (p := pose_for_image(known, img)) is not None}
    cam_poses, board_poses = _chain_world_poses(apparent, known_here)
    cams, faces = {}, {}
    tank = settings.tank
    for c, ap in apparent.items():
        w, h = boards[c].size
        R, t = cam_poses[c]
        cam = Camera(c, "pinhole", w, h, ap.K, orthonormal(R), t, ap.dist)
        face = None if tank is None else tank.face_of(cam)
        if face is not None and tank.refracts:
            cam = _through_wall(cam, tank, face)
        if c in air:
            cam = replace(cam, K=air[c][0], dist=air[c][1])
        cams[c], faces[c] = cam, face
    unknown = {img: p for img, p in board_poses.items() if img not in known_here}
    return cams, faces, unknown


# ------------------------------------------------------------------ the rig
def calibrate_cameras(sources: Mapping[str, ImageSource], spec: BoardSpec, settings: RigSettings | None = None,
                      *, known_poses: Mapping[str, Pose] | None = None, world: WorldBoard | None = None,
                      air: Mapping[str, ImageSource] | None = None) -> RigCalibration:
    """Calibrate every camera of a rig, through the tank wall when a tank is given.

    Parameters
    ----------
    sources : mapping
        ``camera name -> board images`` taken in the (filled) tank. Images of the same
        name in several cameras show one board pose, taken at once.
    spec : BoardSpec
        The board.
    settings : RigSettings, optional
        Model, tank, what to fit.
    known_poses : mapping, optional
        ``image name -> (R_wb, t_wb)``, ``X_world = R_wb X_board + t_wb``: boards of known
        world pose (every board for orthographic cameras). Names match with or without
        suffix.
    world : WorldBoard, optional
        The world board (pinhole); default, without ``known_poses``: the first image
        name with a board in every camera, its board frame the world frame.
    air : mapping, optional
        ``camera name -> board images in air`` (pinhole): OpenCV's intrinsics from them
        are held in the fit (unless ``refine_intrinsics``).

    Returns
    -------
    RigCalibration

    Raises
    ------
    CalibrationError
        Images without a board (naming them and why), too few, a camera the world frame
        cannot reach, an orthographic image without a known pose, a fit that fails, or
        a fitted wall the boards cannot pin down (saying which poses to add).
    """
    settings = settings or RigSettings()
    boards = _detect_all(sources, spec, settings)
    views = [BoardView(c, img, det) for c, b in boards.items() for img, det in b.found.items()]
    known = _known_poses(boards, known_poses or {}, world)
    free: dict[str, tuple[str, ...]] = {}
    if settings.model == "orthographic":
        starts = {c: _ortho_start(c, b, known, settings) for c, b in boards.items()}
        cams = {c: s[0] for c, s in starts.items()}
        faces = {c: s[1] for c, s in starts.items()}
        unknown: dict[str, Pose] = {}
    else:
        air_k = _air_intrinsics(air or {}, spec, settings)
        cams, faces, unknown = _pinhole_starts(boards, known, air_k, settings)
        for c in cams:
            if c in air_k and not settings.refine_intrinsics:
                free[c] = ()
            elif settings.fix_k3:
                free[c] = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    tank_free = settings.freedom()
    start = RigStart(cams, free, settings.tank, faces, known, unknown)
    result = adjust_bundle(start, views, BundleSettings(tank=tank_free, limits=settings.limits))
    _check_faces(result, faces)
    if tank_free.any:
        check_pinned(result, settings.limits)
    check_constrained(result)
    calibrations = {c: _camera_summary(c, result, boards[c]) for c in cams}
    return RigCalibration(calibrations, result.tank, result)


def _known_poses(boards: Mapping[str, _CameraBoards], known_poses: Mapping[str, Pose],
                 world: WorldBoard | None) -> dict[str, Pose]:
    """The known board poses of these images: the positions given and the world board."""
    names = list(dict.fromkeys(i for b in boards.values() for i in b.found))
    known = {img: p for img in names if (p := pose_for_image(known_poses, img)) is not None}
    if world is None and known:
        return known
    world = world or WorldBoard()
    image = world.image
    if image is None:
        image = next((i for i in names if all(i in b.found for b in boards.values())), None)
        if image is None:
            raise CalibrationError("no image shows the board in every camera: name the world image "
                                   "the same in every camera's set")
    key = _key({i: None for i in names}, image)
    if key is None:
        why = [f"{c}: {b.missing[k]}" for c, b in boards.items() if (k := _key(b.missing, image)) is not None]
        raise CalibrationError(f"world image {image!r}: " + ("; ".join(why) if why else "no such image"))
    known[key] = (np.asarray(world.R_wb, float), np.asarray(world.t_wb, float).reshape(3))
    return known


def _air_intrinsics(air: Mapping[str, ImageSource], spec: BoardSpec, settings: RigSettings
                    ) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    out = {}
    for c, images in air.items():
        found, missing, size = detect_boards(images, spec)
        check_found(found, missing, len(found) + len(missing), skip_missing=settings.skip_missing,
                     min_images=max(3, settings.min_images), who=f"{c} (in air)")
        ap = _opencv(found, size, settings.fix_k3, f"{c} (in air)")
        out[c] = (ap.K, ap.dist)
    return out


def _check_faces(result: BundleResult, faces: Mapping[str, TankFace | None]) -> None:
    """The fitted cameras must look through the faces they were fitted through."""
    if result.tank is None:
        return
    for c, cam in result.cameras.items():
        now = result.tank.face_of(cam.with_wall(None))
        if now != faces.get(c):
            raise CalibrationError(f"{c}: fitted through the tank's {faces.get(c) and faces[c].name} face, but "
                                   f"its central ray now enters {now and now.name}: check [tank]'s box")


def _camera_summary(name: str, result: BundleResult, boards: _CameraBoards) -> CameraCalibration:
    cam = result.cameras[name]
    per = {img: _rms(r) for (c, img), r in result.residuals.items() if c == name}
    counts = {img: len(r) for (c, img), r in result.residuals.items() if c == name}
    poses = {}
    for img in per:
        R_wb, t_wb = result.poses[img]
        poses[img] = (cam.R @ R_wb, cam.R @ t_wb + cam.t)
    extra: dict[str, Any] = {}
    if cam.wall is not None:
        extra["wall"] = TankFace.of_wall(cam.wall).name
    return CameraCalibration(cam, result.rms_px(name), per, poses, list(boards.missing), None, counts, extra)
