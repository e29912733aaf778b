"""Orthographic (affine) camera from a board at several known positions (long-lens rigs).

The paper's cameras stand 4 m from a 60 cm tank behind long zoom lenses: over the
tank the projection is affine to a fraction of a pixel, and a pinhole calibration is
ill-conditioned (focal length and distance trade off). The affine camera

.. math:: [u, v]^T = P [X, Y, Z, 1]^T, \\qquad P \\in \\mathbb{R}^{2 \\times 4}

is linear in its 8 entries, so with known 3D points (board corners at known
positions, not all in one plane) it is the linear least-squares solution, which is
also the maximum-likelihood one for i.i.d. pixel noise. It is then decomposed
into our orthographic :class:`~scatterscan.geometry.camera.Camera`
(``u = K00 x + K01 y + K02``, ``v = K11 y + K12`` with ``(x, y, z) = R X + t``): with
``M = P[:, :3]``, the second row gives ``r2 = M1 / |M1|`` and ``K11 = |M1|``, then
``K01 = M0 . r2`` and ``K00 r1 = M0 - K01 r2`` (an RQ decomposition of ``M``);
``r3 = r1 × r2``. The principal point is put at the image centre and ``t_x, t_y``
absorb the rest of ``P[:, 3]``; ``t_z`` (which an orthographic image cannot see) puts
the plane ``z = 0``, where :meth:`Camera.rays` start, ``distance_mm`` in front of
the calibration points.

Known positions file (CSV, one row per image, ``#`` comments allowed)::

    image,x,y,z[,rx,ry,rz]

``x, y, z``: where the board's origin (its first inner corner) lies in the world,
mm; ``rx, ry, rz`` (optional, default 0): the board's rotation as a rotation vector
(Rodrigues, degrees), ``X_world = R(r) @ X_board + [x, y, z]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.camera import Camera
from ..geometry.refraction import FlatWall, refract
from .board import BoardSpec
from .cameras import CameraCalibration, Pose, check_found, check_name, detect_boards
from .csvfile import number, read_csv
from .errors import CalibrationError

__all__ = ["AffineFit", "fit_affine", "affine_to_camera", "affine_through_wall", "calibrate_orthographic",
           "read_board_positions"]


class AffineFit:
    """A fitted 2 x 4 affine projection.

    Attributes
    ----------
    P : (2, 4) ndarray
        ``[u, v] = P @ [X, Y, Z, 1]``.
    residuals : (N, 2) ndarray
        Fitted minus measured pixel positions.
    rms_px : float
        RMS of the residual norms.
    """

    def __init__(self, P: NDArray[np.float64], residuals: NDArray[np.float64]) -> None:
        self.P = P
        self.residuals = residuals
        self.rms_px = float(np.sqrt(np.mean(np.sum(residuals**2, axis=-1))))


def fit_affine(world_points: ArrayLike, image_points: ArrayLike) -> AffineFit:
    """Linear least squares for the affine projection of known 3D points.

    Parameters
    ----------
    world_points : (N, 3) array_like
        3D points, mm (not all in one plane).
    image_points : (N, 2) array_like
        Their pixel positions.

    Raises
    ------
    CalibrationError
        Fewer than 4 points, or all points (nearly) in one plane.
    """
    X = np.asarray(world_points, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
    if X.shape[0] != uv.shape[0] or X.shape[0] < 4:
        raise CalibrationError(f"an affine camera needs at least 4 point pairs, got {min(len(X), len(uv))}")
    c = X.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=-1)))) or 1.0
    A = np.hstack([(X - c) / scale, np.ones((X.shape[0], 1))])  # conditioned design matrix
    sv = np.linalg.svd(A[:, :3], compute_uv=False)
    if sv[-1] < 1e-6 * sv[0]:
        raise CalibrationError("the board positions are coplanar: an orthographic camera needs the board at "
                               "two or more depths (or tilted), not all corners in one plane")
    sol, *_ = np.linalg.lstsq(A, uv, rcond=None)  # (4, 2)
    P = np.zeros((2, 4))
    P[:, :3] = sol[:3].T / scale
    P[:, 3] = sol[3] - P[:, :3] @ c
    res = X @ P[:, :3].T + P[:, 3] - uv
    return AffineFit(P, res)


def affine_to_camera(P: ArrayLike, name: str, width: int, height: int, *, distance_mm: float = 4000.0,
                     center: ArrayLike | None = None) -> Camera:
    """Decompose an affine projection into an orthographic :class:`Camera`.

    Parameters
    ----------
    P : (2, 4) array_like
        The affine projection.
    name, width, height
        Camera name and image size.
    distance_mm : float
        Distance from ``center`` back to the plane ``z = 0`` of the camera frame.
    center : (3,) array_like, optional
        A point of the working volume (default the world origin).

    Returns
    -------
    Camera
        Orthographic, principal point at the image centre ``((W-1)/2, (H-1)/2)``.
    """
    P = np.asarray(P, dtype=np.float64)
    M = P[:, :3]
    fy = float(np.linalg.norm(M[1]))
    if fy <= 0:
        raise CalibrationError("degenerate affine projection (zero second row)")
    r2 = M[1] / fy
    s = float(M[0] @ r2)
    m0 = M[0] - s * r2
    fx = float(np.linalg.norm(m0))
    if fx <= 0:
        raise CalibrationError("degenerate affine projection (rows parallel)")
    r1 = m0 / fx
    r3 = np.cross(r1, r2)
    R = np.stack([r1, r2, r3])
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    ty = (P[1, 3] - cy) / fy
    tx = (P[0, 3] - cx - s * ty) / fx
    c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
    tz = distance_mm - float(r3 @ c)
    K = np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(name, "orthographic", int(width), int(height), K, R, np.array([tx, ty, tz]))


def affine_through_wall(P_medium: ArrayLike, wall: FlatWall) -> NDArray[np.float64]:
    """The air camera's affine projection that, seen through ``wall``, projects like ``P_medium``.

    Through a flat wall an orthographic camera's parallel rays stay parallel: in the
    medium they run along ``d2`` (Snell's law from the air direction ``d``), and a medium
    point ``X`` is seen where its light leaves the outer face,
    ``Z = X - (n.X - inner) / (n.d2) d2 - T / (n.d1) d1`` (``d1`` inside the wall). That
    is affine in ``X``, so the board corners fit an affine ``P_medium`` exactly, and the
    air camera's ``M_air`` follows from ``M_medium = M_air (I - d2 n^T / (n.d2))``: both
    agree on vectors along the wall, and ``M_air d = 0``. Its offset takes the constant
    part. The wall's position and thickness only shift the image (the offset absorbs
    them), so they cannot be measured this way, nor do they change what the camera sees.

    Parameters
    ----------
    P_medium : (2, 4) array_like
        The affine projection of medium points (:func:`fit_affine` on corners in the tank).
    wall : FlatWall
        The wall the camera looks through.

    Returns
    -------
    (2, 4) ndarray
        ``P_air``: decompose it with :func:`affine_to_camera` and attach ``wall``.

    Raises
    ------
    CalibrationError
        The projection's viewing direction does not enter the wall.
    """
    P = np.asarray(P_medium, dtype=np.float64)
    M, p = P[:, :3], P[:, 3]
    n = wall.normal
    d2 = np.cross(M[0], M[1])  # the viewing direction of an orientation-keeping affine camera
    d2 /= np.linalg.norm(d2)
    if not d2 @ n > 0:
        raise CalibrationError("the fitted camera does not look into the tank through this wall "
                               f"(viewing direction {np.round(d2, 4).tolist()}, wall normal {n.tolist()})")
    d = -refract(-d2, -n, wall.n_medium, 1.0)  # back out of the medium into air
    d1 = refract(d, n, 1.0, wall.n_wall)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    M_air = np.stack([M @ e1, M @ e2, np.zeros(2)], axis=1) @ np.linalg.inv(np.stack([e1, e2, d], axis=1))
    p_air = p - wall.inner / (d2 @ n) * (M_air @ d2) + wall.thickness / (d1 @ n) * (M_air @ d1)
    return np.hstack([M_air, p_air[:, None]])


def read_board_positions(path: str | Path) -> dict[str, Pose]:
    """Read a known-positions CSV (see the module doc) as ``image -> (R_wb, t_wb)``.

    Raises
    ------
    CalibrationError
        Missing file or column, a bad number (naming the row and column), repeated images.
    """
    p, rows = read_csv(path, ("image", "x", "y", "z"), header="image,x,y,z[,rx,ry,rz]")
    out: dict[str, Pose] = {}
    for i, row in enumerate(rows, start=2):
        vals = [0.0 if row.get(key, "") == "" and key.startswith("r") else number(p, i, row, key)
                for key in ("x", "y", "z", "rx", "ry", "rz")]
        name = row["image"]
        if name in out:
            raise CalibrationError(f"{p}: row {i}: image {name!r} appears twice")
        R = cv2.Rodrigues(np.radians(np.array(vals[3:], dtype=np.float64)))[0]
        out[name] = (R, np.array(vals[:3], dtype=np.float64))
    return out


def calibrate_orthographic(
    images: Sequence[tuple[str, ArrayLike]] | Mapping[str, ArrayLike] | Sequence[str | Path],
    spec: BoardSpec,
    positions: Mapping[str, Pose],
    *,
    name: str = "cam0",
    distance_mm: float = 4000.0,
    skip_missing: bool = False,
    min_images: int = 2,
) -> CameraCalibration:
    """Calibrate an orthographic camera from board images at known world positions.

    Parameters
    ----------
    images
        Board images (as for :func:`~scatterscan.calibrate.cameras.calibrate_camera`).
    spec : BoardSpec
        The board.
    positions : mapping
        ``image name -> (R_wb, t_wb)``, the known board poses
        (:func:`read_board_positions`). Names may be given with or without suffix.
    name : str
        Camera name.
    distance_mm : float
        Where the plane ``z = 0`` of the camera goes, in front of the board corners'
        centroid (only where rays start; an orthographic image does not fix it).
    skip_missing : bool
        Leave out images without a board instead of failing.
    min_images : int
        Fewest images with a board (at least 2: two depths).

    Returns
    -------
    CameraCalibration
        ``board_poses`` are the known poses mapped into the camera frame.

    Raises
    ------
    CalibrationError
        Images without a board, too few, an image without a known position (naming it),
        or coplanar positions.
    """
    check_name(name)
    found, missing, (w, h) = detect_boards(images, spec)
    total = len(found) + len(missing)
    check_found(found, missing, total, skip_missing=skip_missing, min_images=max(2, min_images), who=name)
    by_stem = {Path(k).stem: v for k, v in positions.items()}

    def pose_of(img_name: str) -> Pose:
        for table, key in ((positions, img_name), (positions, Path(img_name).stem), (by_stem, Path(img_name).stem)):
            if key in table:
                return table[key]
        raise CalibrationError(f"{name}: {img_name}: no known board position for this image")

    world: list[NDArray[np.float64]] = []
    pix: list[NDArray[np.float64]] = []
    per_pose: dict[str, Pose] = {}
    for n, det in found.items():
        R_wb, t_wb = pose_of(n)
        world.append(det.object_points @ np.asarray(R_wb).T + np.asarray(t_wb))
        pix.append(det.image_points)
        per_pose[n] = (np.asarray(R_wb, dtype=np.float64), np.asarray(t_wb, dtype=np.float64))
    Xw = np.concatenate(world)
    fit = fit_affine(Xw, np.concatenate(pix))
    cam = affine_to_camera(fit.P, name, w, h, distance_mm=distance_mm, center=Xw.mean(axis=0))
    per, counts, poses = {}, {}, {}
    for (n, det), X in zip(found.items(), world, strict=True):
        r = cam.project(X) - det.image_points
        per[n] = float(np.sqrt(np.mean(np.sum(r * r, axis=-1))))
        counts[n] = int(len(X))
        R_wb, t_wb = per_pose[n]
        poses[n] = (cam.R @ R_wb, cam.R @ t_wb + cam.t)
    rms = float(np.sqrt(np.mean(np.sum((cam.project(Xw) - np.concatenate(pix)) ** 2, axis=-1))))
    return CameraCalibration(cam, rms, per, poses, list(missing), None, counts,
                             {"affine_rms_px": fit.rms_px})
