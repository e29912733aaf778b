"""Pinhole camera calibration from board images (OpenCV), posed in a world frame.

* **Intrinsics and distortion**: :func:`cv2.calibrateCamera` on the corners of every
  image where the board was found (OpenCV's ``k1 k2 p1 p2 k3`` model, the one of
  :class:`~scatterscan.geometry.camera.Camera`).
* **World frame**: one image (the *world image*) shows the board lying on the tank
  floor; the world frame is that board's frame, optionally moved by a known
  board-to-world transform (``X_world = R_wb @ X_board + t_wb``). The camera's
  ``R, t`` map world to camera: with the board's pose ``(R_cb, t_cb)`` in the world
  image, ``R = R_cb @ R_wb.T`` and ``t = t_cb - R @ t_wb``.
* **Stereo / rigs**: :func:`calibrate_rig` calibrates each camera's intrinsics on its
  own images and poses every camera from its view of the same world image, so all
  cameras share one world frame; boards seen by two cameras in images of the same
  name give a consistency check (RMS 3D distance between the two cameras' corners).
* **Errors**: RMS reprojection error per image and overall, computed by projecting the
  board corners with our :class:`Camera` (so the conversion is checked as well).
"""

from __future__ import annotations

import glob
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.camera import Camera
from ..io.imageio import ImageError, read_image
from .board import BoardDetection, BoardSpec, detect_board, why_no_board
from .errors import CalibrationError

__all__ = [
    "CalibrationError",
    "CameraCalibration",
    "IMAGE_SUFFIXES",
    "Pose",
    "calibrate_camera",
    "calibrate_rig",
    "check_found",
    "check_name",
    "collect_images",
    "detect_boards",
    "load_board_images",
    "orthonormal",
    "reprojection_rms",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".npy", ".exr", ".bmp")
_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")

#: A rigid transform ``(R, t)``: ``X_to = R @ X_from + t``.
Pose = tuple[NDArray[np.float64], NDArray[np.float64]]


@dataclass
class CameraCalibration:
    """A calibrated camera and how well it fits.

    Attributes
    ----------
    camera : Camera
        The camera, posed in the world frame.
    rms_px : float
        RMS reprojection error over every corner of every used image, px.
    per_image_rms : dict
        ``image name -> RMS reprojection error (px)``.
    board_poses : dict
        ``image name -> (R_cb, t_cb)``: the board frame to the camera frame.
    skipped : list of str
        Images where no board was found (only with ``skip_missing``).
    world_image : str or None
        The image that defined the world frame.
    n_corners : dict
        ``image name -> corners used``.
    extra : dict
        Further numbers (e.g. the rig's stereo consistency).
    """

    camera: Camera
    rms_px: float
    per_image_rms: dict[str, float]
    board_poses: dict[str, Pose]
    skipped: list[str] = field(default_factory=list)
    world_image: str | None = None
    n_corners: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Plain numbers for JSON output."""
        return {
            "camera": self.camera.name,
            "model": self.camera.model,
            "rms_px": self.rms_px,
            "per_image_rms_px": dict(self.per_image_rms),
            "n_corners": dict(self.n_corners),
            "skipped": list(self.skipped),
            "world_image": self.world_image,
            **self.extra,
        }


# ------------------------------------------------------------------------ input
def collect_images(source: str | Path) -> list[Path]:
    """Image files of a folder (sorted, by suffix) or of a glob pattern (sorted).

    Raises
    ------
    CalibrationError
        Nothing matches.
    """
    p = Path(source)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise CalibrationError(f"{p}: no image files ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        return files
    if p.is_file():
        return [p]
    files = sorted(Path(f) for f in glob.glob(str(source)) if Path(f).is_file())
    if not files:
        raise CalibrationError(f"{source}: no such folder, and the pattern matches no file")
    return files


def load_board_images(files: Sequence[str | Path]) -> list[tuple[str, NDArray[np.float64]]]:
    """Read image files as ``(name, image)`` pairs (name = file name); errors name the file."""
    out = []
    for f in files:
        try:
            out.append((Path(f).name, read_image(f).data))
        except ImageError as e:
            raise CalibrationError(str(e)) from None
    return out


def _as_named(images: Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike]
              ) -> list[tuple[str, NDArray[np.float64]]]:
    items = list(images.items()) if isinstance(images, Mapping) else list(images)
    out = []
    for it in items:
        if isinstance(it, str | Path):
            out.extend(load_board_images([it]))
        else:
            name, img = it
            out.append((str(name), np.asarray(img)))
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise CalibrationError(f"image names must be unique, repeated: {', '.join(dup)}")
    return out


def detect_boards(images: Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike], spec: BoardSpec
                  ) -> tuple[dict[str, BoardDetection], dict[str, str], tuple[int, int]]:
    """Find the board in every image.

    Returns
    -------
    detections : dict
        ``name -> BoardDetection`` for the images with a board, in input order.
    missing : dict
        ``name -> why no board was found`` (:func:`~scatterscan.calibrate.board.why_no_board`),
        in input order.
    size : (int, int)
        ``(width, height)`` of the images.

    Raises
    ------
    CalibrationError
        No images, or images of different sizes (naming the first odd one).
    """
    named = _as_named(images)
    if not named:
        raise CalibrationError("no calibration images")
    h0, w0 = np.asarray(named[0][1]).shape[:2]
    found: dict[str, BoardDetection] = {}
    missing: dict[str, str] = {}
    for name, img in named:
        h, w = np.asarray(img).shape[:2]
        if (h, w) != (h0, w0):
            raise CalibrationError(f"{name}: image is {w}x{h}, the first ({named[0][0]}) is {w0}x{h0}")
        det = detect_board(img, spec)
        if det is None:
            missing[name] = why_no_board(img, spec)
        else:
            found[name] = det
    return found, missing, (int(w0), int(h0))


def check_found(found: Mapping[str, BoardDetection], missing: Mapping[str, str], total: int, *,
                 skip_missing: bool, min_images: int, who: str = "") -> None:
    """Refuse images without a board (unless ``skip_missing``) and too few images with one.

    Raises
    ------
    CalibrationError
        Naming each image without a board and why (``missing``: name -> reason).
    """
    pre = f"{who}: " if who else ""
    named = "; ".join(f"{n} ({why})" if why else n for n, why in missing.items())
    if missing and not skip_missing:
        raise CalibrationError(f"{pre}no board found in {len(missing)} of {total} images: {named} "
                               "(remove them, or skip them with --skip-missing)")
    if len(found) < min_images:
        extra = f"; no board found in: {named}" if missing else ""
        raise CalibrationError(f"{pre}too few images with a board: {len(found)} of {total}, need at least "
                               f"{min_images}{extra}")


# ---------------------------------------------------------------------- helpers
def reprojection_rms(camera: Camera, R_cb: ArrayLike, t_cb: ArrayLike, det: BoardDetection) -> float:
    """RMS distance (px) between detected corners and board corners projected with ``camera``.

    ``camera``'s own pose is ignored: the board frame is mapped into the camera by
    ``(R_cb, t_cb)``.
    """
    cam = Camera(camera.name, camera.model, camera.width, camera.height, camera.K, R_cb, t_cb,
                 camera.dist if camera.model == "pinhole" else np.zeros(5))
    r = cam.project(det.object_points) - det.image_points
    return float(np.sqrt(np.mean(np.sum(r * r, axis=-1))))


def check_name(name: str) -> str:
    if not _NAME_RE.fullmatch(name):
        raise CalibrationError(f"camera name must match [A-Za-z0-9_-]+, got {name!r}")
    return name


def _world_pose(R_cb: NDArray[np.float64], t_cb: NDArray[np.float64], board_to_world: Pose | None) -> Pose:
    if board_to_world is None:
        return R_cb, t_cb
    R_wb = np.asarray(board_to_world[0], dtype=np.float64)
    t_wb = np.asarray(board_to_world[1], dtype=np.float64).reshape(3)
    R = R_cb @ R_wb.T
    return R, t_cb - R @ t_wb


def orthonormal(R: NDArray[np.float64]) -> NDArray[np.float64]:
    u, _, vt = np.linalg.svd(R)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] *= -1
        out = u @ vt
    return out


# ---------------------------------------------------------------- calibration
def calibrate_camera(
    images: Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike] | Sequence[str | Path],
    spec: BoardSpec,
    *,
    name: str = "cam0",
    world_image: str | None = None,
    board_to_world: Pose | None = None,
    skip_missing: bool = False,
    min_images: int = 4,
    fix_k3: bool = False,
    detections: tuple[dict[str, BoardDetection], list[str], tuple[int, int]] | None = None,
) -> CameraCalibration:
    """Calibrate one pinhole camera (intrinsics, distortion, world pose) from board images.

    Parameters
    ----------
    images : sequence of (name, image), mapping, or sequence of paths
        The board images.
    spec : BoardSpec
        The board.
    name : str
        Camera name (``[A-Za-z0-9_-]+``).
    world_image : str, optional
        Name of the image whose board defines the world frame (the board on the tank
        floor); default the first image with a board.
    board_to_world : (R_wb, t_wb), optional
        Where that board lies in the world: ``X_world = R_wb @ X_board + t_wb``;
        default the board frame is the world frame.
    skip_missing : bool
        Leave out images without a board instead of failing.
    min_images : int
        Fewest images with a board (at least 3).
    fix_k3 : bool
        Keep ``k3 = 0`` (a simpler distortion model for weakly distorting lenses).
    detections : optional
        Output of :func:`detect_boards` for these images, to avoid detecting twice.

    Returns
    -------
    CameraCalibration

    Raises
    ------
    CalibrationError
        Images without a board (naming them) unless ``skip_missing``, too few images
        left, an unknown ``world_image``, or OpenCV failing.
    """
    check_name(name)
    found, missing, (w, h) = detections if detections is not None else detect_boards(images, spec)
    total = len(found) + len(missing)
    check_found(found, missing, total, skip_missing=skip_missing, min_images=max(3, min_images), who=name)
    names = list(found)
    obj = [found[n].object_points.astype(np.float32) for n in names]
    img = [found[n].image_points.astype(np.float32).reshape(-1, 1, 2) for n in names]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        _, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags, criteria=crit)
    except cv2.error as e:
        raise CalibrationError(f"{name}: OpenCV calibration failed: {str(e).strip().splitlines()[-1]}") from None
    K = np.asarray(K, dtype=np.float64)
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    K[2, 2] = 1.0
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)[:5]
    poses: dict[str, Pose] = {}
    for n, rv, tv in zip(names, rvecs, tvecs, strict=True):
        R_cb = orthonormal(cv2.Rodrigues(np.asarray(rv, dtype=np.float64))[0])
        poses[n] = (R_cb, np.asarray(tv, dtype=np.float64).reshape(3))
    world = names[0] if world_image is None else world_image
    if world not in poses:
        why = "no board was found in it" if world in missing else "no such image"
        raise CalibrationError(f"{name}: world image {world!r}: {why}")
    R, t = _world_pose(*poses[world], board_to_world)
    cam = Camera(name, "pinhole", w, h, K, orthonormal(R), t, dist)
    per = {n: reprojection_rms(cam, *poses[n], found[n]) for n in names}
    counts = {n: int(found[n].image_points.shape[0]) for n in names}
    sq = sum(per[n] ** 2 * counts[n] for n in names)
    rms = float(np.sqrt(sq / sum(counts.values())))
    return CameraCalibration(cam, rms, per, poses, list(missing), world, counts)


def calibrate_rig(
    cameras: Mapping[str, Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike] | Sequence[str | Path]],
    spec: BoardSpec,
    *,
    world_image: str | None = None,
    board_to_world: Pose | None = None,
    skip_missing: bool = False,
    min_images: int = 4,
    fix_k3: bool = False,
) -> dict[str, CameraCalibration]:
    """Calibrate several cameras in one world frame (the board of the same world image in each).

    Parameters
    ----------
    cameras : mapping
        ``camera name -> its board images`` (as for :func:`calibrate_camera`). Images
        taken at the same time must have the same name in every camera's set.
    world_image : str, optional
        Name of the world image, which every camera must show with the board; default
        the first image name with a board in every camera.
    board_to_world, skip_missing, min_images, fix_k3
        As for :func:`calibrate_camera`.

    Returns
    -------
    dict
        ``name -> CameraCalibration``; with two or more cameras each one's ``extra``
        holds ``stereo_rms_mm`` (RMS 3D distance between the board corners placed by
        this camera and by the first camera, over their common images other than the
        world image; NaN if none).

    Raises
    ------
    CalibrationError
        As :func:`calibrate_camera`, or no image name common to every camera.
    """
    dets = {n: detect_boards(imgs, spec) for n, imgs in cameras.items()}
    if world_image is None and len(dets) > 1:
        common = [k for k in next(iter(dets.values()))[0] if all(k in d[0] for d in dets.values())]
        if not common:
            raise CalibrationError("no image shows the board in every camera: name the world image "
                                   "the same in every camera's set")
        world_image = common[0]
    out = {n: calibrate_camera((), spec, name=n, world_image=world_image, board_to_world=board_to_world,
                               skip_missing=skip_missing, min_images=min_images, fix_k3=fix_k3, detections=d)
           for n, d in dets.items()}
    names = list(out)
    if len(names) > 1:
        ref = out[names[0]]
        for n in names[1:]:
            out[n].extra["stereo_rms_mm"] = _stereo_rms(ref, out[n], dets[names[0]][0], world_image)
    return out


def _stereo_rms(a: CameraCalibration, b: CameraCalibration, det_a: Mapping[str, BoardDetection],
                world_image: str | None) -> float:
    common = [k for k in a.board_poses if k in b.board_poses and k != world_image]
    if not common:
        return float("nan")
    d2 = []
    for k in common:
        X = det_a[k].object_points
        pts = []
        for c in (a, b):
            R_cb, t_cb = c.board_poses[k]
            Xc = X @ R_cb.T + t_cb
            pts.append((Xc - c.camera.t) @ c.camera.R)  # camera -> world
        d2.append(np.sum((pts[0] - pts[1]) ** 2, axis=-1))
    return float(np.sqrt(np.mean(np.concatenate(d2))))
