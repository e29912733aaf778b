"""Refractive bundle adjustment: cameras, board poses and the tank wall from board corners.

Every detected corner is projected by :meth:`scatterscan.geometry.camera.Camera.project`
with the camera's tank wall attached (Snell's law at both faces,
:mod:`scatterscan.geometry.refraction`: the model the simulator and the reconstruction
use), and the squared pixel residuals of all cameras are minimised together
(:func:`scipy.optimize.least_squares`, trust region) over

* each camera's free intrinsics and its world pose (:mod:`scatterscan.geometry.camera_params`);
* the world pose of every board image whose pose is not known (an image of the same
  name in several cameras is one pose of the board, seen at once);
* optionally the tank: the offset of each face a camera looks through, the walls'
  thickness, the medium's index (:class:`TankFreedom`).

Boards of known pose (the world board, or a positions file) fix the world frame. The
Jacobian is taken by forward differences in groups of columns that touch disjoint
rows (a board's parameters only move its own corners, a camera's only its own
images), so a rig of two cameras and twenty boards costs about 30 residual
evaluations per step. At the solution the problem is linearised again about the
final values, so the covariance ``s^2 (J^T J)^-1`` (``s^2``: sum of squares over the
degrees of freedom) is in the parameters that :mod:`~scatterscan.geometry.camera_params`
defines as changes of the written values; the board poses are marginalised out.

A parameter the boards cannot pin down (a wall all boards see at one depth, or the
camera's distance trading against the wall's) shows as a large standard deviation:
:func:`check_pinned` turns it into a :class:`CalibrationError` that says which poses
to add.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..geometry.camera import Camera
from ..geometry.camera_params import apply_camera_change, camera_parameter_names, rodrigues
from .board import BoardDetection
from .errors import CalibrationError
from .wall import AXES, TankFace, TankWalls

__all__ = ["BoardView", "BundleResult", "BundleSettings", "RigStart", "TankFreedom", "WallLimits",
           "adjust_bundle", "check_constrained", "check_pinned", "pose_advice", "Pose"]

#: A rigid transform ``(R, t)``: ``X_to = R @ X_from + t``.
Pose = tuple[NDArray[np.float64], NDArray[np.float64]]

#: Residual (px) given to a corner that the current parameters cannot project (behind a
#: pinhole, past total reflection): large, so that the step is refused.
_UNPROJECTABLE_PX = 1e4


@dataclass(frozen=True)
class BoardView:
    """The corners of one board image of one camera.

    Attributes
    ----------
    camera : str
        The camera's name.
    image : str
        The image's name: images of the same name in several cameras show one board pose.
    detection : BoardDetection
        Its corners (pixels and board-frame points).
    """

    camera: str
    image: str
    detection: BoardDetection


@dataclass(frozen=True)
class TankFreedom:
    """Which ``[tank]`` values the fit may change.

    Attributes
    ----------
    offsets : bool
        The coordinate of each face that a camera looks through (``tank.max_z`` ...).
    thickness : bool
        The walls' thickness (``tank.wall_thickness``).
    n_medium : bool
        The medium's refractive index (``tank.n_medium``).
    """

    offsets: bool = False
    thickness: bool = False
    n_medium: bool = False

    @property
    def any(self) -> bool:
        """Whether anything of the tank is fitted."""
        return self.offsets or self.thickness or self.n_medium


@dataclass(frozen=True)
class WallLimits:
    """The largest standard deviation of a fitted tank value before the fit is refused.

    Attributes
    ----------
    offset_mm : float
        A face's coordinate, mm.
    thickness_mm : float
        The walls' thickness, mm.
    n_medium : float
        The medium's index.
    """

    offset_mm: float = 0.5
    thickness_mm: float = 0.5
    n_medium: float = 0.005


@dataclass(frozen=True)
class BundleSettings:
    """Settings of :func:`adjust_bundle`.

    Attributes
    ----------
    tank : TankFreedom
        The tank values to fit.
    limits : WallLimits
        When a fitted tank value counts as not pinned down.
    max_steps : int
        Most trust-region steps.
    """

    tank: TankFreedom = field(default_factory=TankFreedom)
    limits: WallLimits = field(default_factory=WallLimits)
    max_steps: int = 100


@dataclass(frozen=True)
class RigStart:
    """Where the fit starts.

    Attributes
    ----------
    cameras : dict
        ``name -> Camera`` in the world frame (any ``wall`` is replaced by the tank's).
    free_intrinsics : dict
        ``name -> intrinsic names`` to fit (:data:`~scatterscan.geometry.camera_params.INTRINSICS`);
        missing: all of the model's.
    tank : TankWalls or None
        The tank (None: straight rays).
    faces : dict
        ``name -> TankFace`` each camera looks through (None or missing: no wall).
    known_poses : dict
        ``image -> (R_wb, t_wb)`` of the boards whose world pose is known.
    poses : dict
        ``image -> (R_wb, t_wb)``: starting poses of the other boards.
    """

    cameras: Mapping[str, Camera]
    free_intrinsics: Mapping[str, Sequence[str]]
    tank: TankWalls | None
    faces: Mapping[str, TankFace | None]
    known_poses: Mapping[str, Pose]
    poses: Mapping[str, Pose]


@dataclass
class BundleResult:
    """The fitted rig.

    Attributes
    ----------
    cameras : dict
        ``name -> Camera`` with its tank wall attached (the written cameras).
    tank : TankWalls or None
        The tank, with any fitted values.
    poses : dict
        ``image -> (R_wb, t_wb)`` of every board (known and fitted).
    residuals : dict
        ``(camera, image) -> (N, 2)`` projected minus detected corners, px.
    parameters : list of str
        The fitted camera and tank parameters (``<camera>.<name>``, ``tank.<name>``).
    covariance : (n, n) ndarray
        Their covariance (board poses marginalised out).
    sigma_px : float
        ``sqrt(sum of squares / dof)``, the covariance's scale.
    dof : int
        Residuals minus all fitted parameters.
    centres : dict
        ``image -> (3,)``: the world position of the middle of each board's detected corners.
    """

    cameras: dict[str, Camera]
    tank: TankWalls | None
    poses: dict[str, Pose]
    residuals: dict[tuple[str, str], NDArray[np.float64]]
    parameters: list[str]
    covariance: NDArray[np.float64]
    sigma_px: float
    dof: int
    centres: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def sigma(self, name: str) -> float:
        """Standard deviation of a fitted parameter."""
        i = self.parameters.index(name)
        return float(np.sqrt(self.covariance[i, i]))

    def rms_px(self, camera: str | None = None) -> float:
        """RMS corner distance over one camera's images (None: all), px."""
        r = [v for (c, _), v in self.residuals.items() if camera is None or c == camera]
        d2 = np.concatenate([np.sum(v * v, axis=-1) for v in r])
        return float(np.sqrt(np.mean(d2)))


# ------------------------------------------------------------------- the layout
@dataclass
class _Block:
    """One camera's, the tank's or a board's slice of the parameter vector."""

    key: str
    names: list[str]
    start: int

    @property
    def stop(self) -> int:
        return self.start + len(self.names)


class _Problem:
    """The parameter vector, the residuals and their sparsity for one fit."""

    def __init__(self, start: RigStart, views: Sequence[BoardView], tank_free: TankFreedom) -> None:
        self.start = start
        self.views = list(views)
        self.camera_names = list(dict.fromkeys(v.camera for v in self.views))
        self.free_images = [i for i in dict.fromkeys(v.image for v in self.views) if i not in start.known_poses]
        self.tank_names = self._tank_names(tank_free)
        self.blocks: list[_Block] = []
        n = 0
        for c in self.camera_names:
            cam = start.cameras[c]
            names = camera_parameter_names(cam, start.free_intrinsics.get(c))
            self.blocks.append(_Block(c, names, n))
            n += len(names)
        self.tank_block = _Block("tank", self.tank_names, n)
        n += len(self.tank_names)
        self.board_blocks = {}
        for img in self.free_images:
            self.board_blocks[img] = _Block(img, ["wx", "wy", "wz", "tx", "ty", "tz"], n)
            n += 6
        self.n = n
        self._index_rows()

    # --- layout
    def _tank_names(self, free: TankFreedom) -> list[str]:
        tank = self.start.tank
        if tank is None or not free.any:
            return []
        faces = list(dict.fromkeys(f for c in self.camera_names if (f := self.start.faces.get(c)) is not None))
        names = [f.name for f in faces] if free.offsets else []
        if faces and free.thickness:
            names.append("wall_thickness")
        if faces and free.n_medium:
            names.append("n_medium")
        return names

    def _index_rows(self) -> None:
        """Per camera: its corners' board-frame points, pose indices and rows."""
        self.images = self.free_images + [i for i in dict.fromkeys(v.image for v in self.views)
                                          if i in self.start.known_poses]
        pose_index = {img: k for k, img in enumerate(self.images)}
        self.per_camera = {}
        row = 0
        for c in self.camera_names:
            vs = [v for v in self.views if v.camera == c]
            obj = np.concatenate([v.detection.object_points for v in vs])
            uv = np.concatenate([v.detection.image_points for v in vs])
            idx = np.concatenate([np.full(len(v.detection.ids), pose_index[v.image]) for v in vs])
            spans = []
            r = row
            for v in vs:
                k = 2 * len(v.detection.ids)
                spans.append((v.image, r, r + k))
                r += k
            self.per_camera[c] = (obj, uv, idx, row, r, spans)
            row = r
        self.m = row

    # --- unpacking
    def cameras_tank(self, x: NDArray[np.float64]) -> tuple[dict[str, Camera], TankWalls | None]:
        tank = self.start.tank
        tb = self.tank_block
        for name, v in zip(tb.names, x[tb.start:tb.stop], strict=True):
            if name == "wall_thickness":
                tank = replace(tank, thickness=tank.thickness + v)
            elif name == "n_medium":
                tank = replace(tank, n_medium=tank.n_medium + v)
            else:
                face = _face_named(name)
                tank = tank.with_offset(face, tank.offset(face) + v)
        cams = {}
        for b in self.blocks:
            cam = apply_camera_change(self.start.cameras[b.key].with_wall(None), b.names, x[b.start:b.stop])
            face = self.start.faces.get(b.key)
            cams[b.key] = cam if tank is None else tank.attach(cam, face)
        return cams, tank

    def poses(self, x: NDArray[np.float64]) -> dict[str, Pose]:
        out = {}
        for img in self.free_images:
            b = self.board_blocks[img]
            w, dt = x[b.start:b.start + 3], x[b.start + 3:b.stop]
            R0, t0 = self.start.poses[img]
            out[img] = (R0 @ rodrigues(w), np.asarray(t0, float) + dt)
        for img, p in self.start.known_poses.items():
            out[img] = (np.asarray(p[0], float), np.asarray(p[1], float))
        return out

    # --- residuals
    def residuals(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        try:
            cams, _ = self.cameras_tank(x)
        except ValueError:  # a step that makes an invalid camera (centre inside the wall, ...)
            return np.full(self.m, _UNPROJECTABLE_PX)
        poses = self.poses(x)
        R = np.stack([poses[i][0] for i in self.images])
        t = np.stack([poses[i][1] for i in self.images])
        out = np.empty(self.m)
        for c in self.camera_names:
            obj, uv, idx, r0, r1, _ = self.per_camera[c]
            X = np.einsum("nij,nj->ni", R[idx], obj) + t[idx]
            with np.errstate(invalid="ignore"):
                res = (cams[c].project(X) - uv).ravel()
            out[r0:r1] = np.where(np.isfinite(res), res, _UNPROJECTABLE_PX)
        return out

    # --- sparsity
    def column_rows(self) -> list[NDArray[np.int64]]:
        """For each parameter, the residual rows it moves."""
        cols: list[NDArray[np.int64]] = [np.empty(0, np.int64)] * self.n
        walled = [c for c in self.camera_names if self.start.faces.get(c) is not None]
        for b in self.blocks:
            _, _, _, r0, r1, _ = self.per_camera[b.key]
            for j in range(b.start, b.stop):
                cols[j] = np.arange(r0, r1)
        tb = self.tank_block
        for j, name in zip(range(tb.start, tb.stop), tb.names, strict=True):
            if name in ("wall_thickness", "n_medium"):
                users = walled
            else:
                users = [c for c in walled if self.start.faces[c].name == name]
            cols[j] = np.concatenate([np.arange(self.per_camera[c][3], self.per_camera[c][4]) for c in users])
        for img, b in self.board_blocks.items():
            rows = np.concatenate([np.arange(s0, s1) for c in self.camera_names
                                   for (im, s0, s1) in self.per_camera[c][5] if im == img])
            for j in range(b.start, b.stop):
                cols[j] = rows
        return cols

    def steps(self) -> NDArray[np.float64]:
        """Finite-difference step of each parameter (its units: px, 1, rad, mm)."""
        h = np.empty(self.n)
        for b in self.blocks:
            f = float(self.start.cameras[b.key].K[0, 0])
            for j, name in zip(range(b.start, b.stop), b.names, strict=True):
                h[j] = 1e-6 * f if name in ("fx", "fy", "cx", "cy", "skew") else 1e-6
        h[self.tank_block.start:self.tank_block.stop] = 1e-6
        for b in self.board_blocks.values():
            h[b.start:b.stop] = 1e-6
        return h


def _face_named(name: str) -> TankFace:
    side, axis = name.split("_")
    return TankFace(side, AXES.index(axis))  # type: ignore[arg-type]


def _groups(cols: Sequence[NDArray[np.int64]], m: int) -> list[list[int]]:
    """Columns in groups whose rows do not overlap (greedy, in order)."""
    groups: list[list[int]] = []
    used: list[NDArray[np.bool_]] = []
    for j, rows in enumerate(cols):
        for g, mask in zip(groups, used, strict=True):
            if not np.any(mask[rows]):
                g.append(j)
                mask[rows] = True
                break
        else:
            mask = np.zeros(m, bool)
            mask[rows] = True
            groups.append([j])
            used.append(mask)
    return groups


class _Jacobian:
    """Forward differences of the residuals, a group of disjoint columns at a time (steps of
    1e-6 in the parameters' units: px, rad, mm; the residuals are exact to ~1e-12 px)."""

    def __init__(self, problem: _Problem) -> None:
        self.p = problem
        self.cols = problem.column_rows()
        self.groups = _groups(self.cols, problem.m)
        self.h = problem.steps()

    def __call__(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        J = np.zeros((self.p.m, self.p.n))
        r0 = self.p.residuals(x)
        for g in self.groups:
            e = np.zeros(self.p.n)
            e[g] = self.h[g]
            diff = self.p.residuals(x + e) - r0
            for j in g:
                rows = self.cols[j]
                J[rows, j] = diff[rows] / self.h[j]
        return J


# ------------------------------------------------------------------- the fit
def adjust_bundle(start: RigStart, views: Sequence[BoardView], settings: BundleSettings | None = None
                  ) -> BundleResult:
    """Fit cameras, unknown board poses and (optionally) the tank to board corners.

    Parameters
    ----------
    start : RigStart
        Starting cameras, tank, faces and board poses; which intrinsics are free.
    views : sequence of BoardView
        Every board image of every camera.
    settings : BundleSettings, optional
        The tank values to fit and the step limit.

    Returns
    -------
    BundleResult

    Raises
    ------
    CalibrationError
        A board image without a known or starting pose, a camera without views, or a
        fit that does not converge to valid cameras.
    """
    settings = settings or BundleSettings()
    for v in views:
        if v.image not in start.known_poses and v.image not in start.poses:
            raise CalibrationError(f"{v.camera}: {v.image}: no starting pose for this board")
    problem = _Problem(start, views, settings.tank)
    if problem.m < problem.n:
        raise CalibrationError(f"too few corners ({problem.m // 2}) for {problem.n} parameters")
    jac = _Jacobian(problem)
    x = np.zeros(problem.n)
    if problem.n:
        sol = least_squares(problem.residuals, x, jac=jac, method="lm", x_scale="jac", max_nfev=settings.max_steps,
                            ftol=1e-10, xtol=1e-10, gtol=1e-10)
        x = sol.x
    return _result(problem, x, settings)


def _result(problem: _Problem, x: NDArray[np.float64], settings: BundleSettings) -> BundleResult:
    """The fitted rig, re-linearised about the solution for the covariance."""
    cams, tank = problem.cameras_tank(x)
    poses = problem.poses(x)
    r = problem.residuals(x)
    if np.any(np.abs(r) >= _UNPROJECTABLE_PX):
        raise CalibrationError("the refractive fit did not converge: some corners cannot be projected "
                               "(a camera behind its wall or a board behind a camera)")
    # again about the final values: the covariance is then in changes of the written values
    final = RigStart({c: cams[c].with_wall(None) for c in cams}, problem.start.free_intrinsics, tank,
                     problem.start.faces, problem.start.known_poses,
                     {i: poses[i] for i in problem.free_images})
    again = _Problem(final, problem.views, settings.tank)
    J = _Jacobian(again)(np.zeros(again.n))
    dof = max(again.m - again.n, 1)
    s2 = float(r @ r) / dof
    cov_all = s2 * _pinv_normal(J)
    k = again.tank_block.stop  # cameras and tank come first
    names = [f"{b.key}.{n}" for b in again.blocks for n in b.names] + [f"tank.{n}" for n in again.tank_names]
    residuals = {}
    for c in again.camera_names:
        for img, s0, s1 in again.per_camera[c][5]:
            residuals[(c, img)] = r[s0:s1].reshape(-1, 2)
    centres = {}
    for v in again.views:
        R, t = poses[v.image]
        centres.setdefault(v.image, R @ v.detection.object_points.mean(axis=0) + t)
    return BundleResult(cams, tank, poses, residuals, names, cov_all[:k, :k], float(np.sqrt(s2)), dof, centres)


def _pinv_normal(J: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(J^T J)^-1`` with the columns scaled to unit norm first (for conditioning).

    A direction the residuals do not see at all (a singular value under 1e-12 of the
    largest) gives the parameters that take part in it (over 1e-3 of it) an infinite
    variance, rather than a silent zero; the rest is the pseudo-inverse.
    """
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    _, s, vt = np.linalg.svd(J / scale, full_matrices=False)
    null = s <= s[0] * 1e-12
    keep = vt[~null]
    C = (keep.T / s[~null] ** 2) @ keep
    C = 0.5 * (C + C.T)  # symmetric to the last bit
    free = np.any(np.abs(vt[null]) > 1e-3, axis=0) if np.any(null) else np.zeros(len(s), bool)
    C[free, :] = np.inf
    C[:, free] = np.inf
    return C / np.outer(scale, scale)


# ------------------------------------------------------------------- pinned?
def check_constrained(result: BundleResult) -> None:
    """Refuse a fit in which some camera or tank parameter is not constrained at all.

    Raises
    ------
    CalibrationError
        Naming the parameters whose variance is infinite (the boards leave them free).
    """
    free = [n for n, v in zip(result.parameters, np.diag(result.covariance), strict=True) if not np.isfinite(v)]
    if free:
        raise CalibrationError("the boards leave these parameters free: " + ", ".join(free)
                               + " (add boards tilted about both axes, at other depths and covering the image)")


def check_pinned(result: BundleResult, limits: WallLimits) -> None:
    """Refuse a fitted tank value whose standard deviation exceeds its limit.

    Parameters
    ----------
    result : BundleResult
        The fit.
    limits : WallLimits
        The largest standard deviations.

    Raises
    ------
    CalibrationError
        Naming each such value, its standard deviation and the limit, then the depths
        and tilts of each camera's boards and which poses to add (:func:`pose_advice`).
    """
    problems = []
    for name in result.parameters:
        if not name.startswith("tank."):
            continue
        key = name.split(".", 1)[1]
        limit = (limits.thickness_mm if key == "wall_thickness" else limits.n_medium if key == "n_medium"
                 else limits.offset_mm)
        s = result.sigma(name)
        if not s <= limit:
            unit = "" if key == "n_medium" else " mm"
            problems.append(f"{name} +- {s:.3g}{unit} (limit {limit:g}{unit})")
    if problems:
        raise CalibrationError("the boards cannot separate the wall from the camera poses: "
                               + "; ".join(problems) + ". " + pose_advice(result))


def pose_advice(result: BundleResult) -> str:
    """Which board poses would pin the wall down, from the depths and tilts seen so far."""
    parts = []
    for c, cam in result.cameras.items():
        if cam.wall is None:
            continue
        n = cam.wall.normal
        depths, tilts = [], []
        for (cc, img), _ in result.residuals.items():
            if cc == c:
                depths.append(float(result.centres[img] @ n - cam.wall.inner))
                tilts.append(float(np.degrees(np.arccos(min(1.0, abs(result.poses[img][0][:, 2] @ n))))))
        parts.append(f"{c}'s boards lie {min(depths):.0f}-{max(depths):.0f} mm behind the "
                     f"{TankFace.of_wall(cam.wall).name} wall, tilted up to {max(tilts):.0f} deg from it")
    return ("; ".join(parts) + ". Add boards near the wall and far from it (over at least half the tank's "
            "depth), tilted 20-40 deg about both board axes, and fix the intrinsics with boards in air (--air); "
            "a long lens sees too little of the wall's refraction to place it: then hold the wall where "
            "[tank] puts it (--fit-wall none)")
