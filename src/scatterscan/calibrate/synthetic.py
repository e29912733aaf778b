"""Synthetic images of a calibration board, rendered with the project's camera model.

Each pixel's view ray (:meth:`scatterscan.geometry.camera.Camera.rays`, so lens
distortion is exactly the model's) is intersected with the board plane and the board's
reflectance is read there. A first pass at the pixel centres uses rays interpolated
from exact ones on an 8 px grid; pixels whose 5 x 5 neighbourhood is not uniform (edges)
are re-rendered as the mean of ``ss x ss`` sub-pixel rays (box filter over the pixel;
the offsets lie on a sheared grid, see :func:`_rook_offsets`),
so edges are antialiased at a fraction of the cost of supersampling every pixel.
A camera with a tank ``wall`` sees the board through it (its rays are refracted).
:func:`plan_boards` places boards where a rig's cameras see them whole, inside the tank.
Used by the tests and handy to check a rig design before building it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from ..geometry.camera import Camera
from .board import BoardSpec

__all__ = ["BoardPlan", "PlannedBoard", "plan_boards", "render_board", "rotation_from_euler"]


def rotation_from_euler(rx_deg: float, ry_deg: float, rz_deg: float) -> NDArray[np.float64]:
    """Rotation ``Rz @ Ry @ Rx`` from angles in degrees."""
    a, b, c = np.radians([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _rook_offsets(ss: int) -> NDArray[np.float64]:
    """``ss^2`` sub-pixel offsets on a sheared grid: all x (and all y) values differ, so an edge
    parallel to the pixel grid gets ``ss^2`` coverage levels rather than the ``ss`` of a plain grid."""
    i, j = np.meshgrid(np.arange(ss), np.arange(ss), indexing="ij")
    n = ss * ss
    x = (i * ss + j + 0.5) / n - 0.5
    y = (j * ss + i + 0.5) / n - 0.5
    return np.stack([x.ravel(), y.ravel()], axis=-1)


def _interpolated_rays(camera: Camera, step: int = 8):
    """Rays of every pixel centre, bilinearly interpolated from exact rays on a ``step`` px grid
    (undistorting every pixel is the slow part; the mapping is smooth, the error ~1e-4 px)."""
    H, W = camera.height, camera.width
    gu = np.arange(0, W - 1 + step, step, dtype=np.float64)
    gv = np.arange(0, H - 1 + step, step, dtype=np.float64)
    cu, cv = np.meshgrid(gu, gv)
    o, d = camera.rays(np.stack([cu, cv], axis=-1))
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    coords = [vv / step, uu / step]
    out = []
    for a in (o, d):
        out.append(np.stack([ndimage.map_coordinates(a[..., k], coords, order=1, mode="nearest")
                             for k in range(3)], axis=-1))
    out[1] /= np.linalg.norm(out[1], axis=-1, keepdims=True)
    return out[0], out[1]


def render_board(camera: Camera, R_wb: ArrayLike, t_wb: ArrayLike, spec: BoardSpec, *, ss: int = 4,
                 noise: float = 0.0, rng: np.random.Generator | None = None, background: float = 0.35,
                 black: float = 0.08, white: float = 0.92, texture_px_per_mm: float = 8.0) -> NDArray[np.float64]:
    """Image ``(H, W)`` in ``[0, 1]`` of a board at a known pose.

    Parameters
    ----------
    camera : Camera
        The camera (orthographic or pinhole with distortion).
    R_wb, t_wb : array_like
        Board pose: ``X_world = R_wb @ X_board + t_wb`` (mm).
    spec : BoardSpec
        The board; a white margin of one square surrounds it.
    ss : int
        Sub-pixel rays per axis at edge pixels.
    noise : float
        Standard deviation of added Gaussian noise.
    rng : numpy.random.Generator, optional
        For the noise.
    background, black, white : float
        Grey levels of what lies outside the board, of black and of white squares.
    texture_px_per_mm : float
        Resolution of the ChArUco texture (checkerboards are evaluated exactly).
    """
    R_wb = np.asarray(R_wb, dtype=np.float64)
    t_wb = np.asarray(t_wb, dtype=np.float64)
    tex = None
    if spec.kind == "charuco":
        tex, offset = spec.texture(texture_px_per_mm)
        tex = black + (white - black) * tex

    def shade(uv: NDArray[np.float64], rays=None) -> NDArray[np.float64]:
        o, d = camera.rays(uv) if rays is None else rays
        ob = (o - t_wb) @ R_wb  # board-frame ray origin and direction
        db = d @ R_wb
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -ob[..., 2] / db[..., 2]
        hit = np.isfinite(s) & (s > 0)
        x = ob[..., 0] + s * db[..., 0]
        y = ob[..., 1] + s * db[..., 1]
        out = np.full(uv.shape[:-1], background)
        m = spec.square_mm
        on = hit & (x >= -2 * m) & (x <= (spec.cols) * m) & (y >= -2 * m) & (y <= (spec.rows) * m)
        if tex is None:
            val = black + (white - black) * spec.pattern_value(x, y)
            out = np.where(on, val, out)
        else:
            h, w = tex.shape
            c = np.floor((x + offset) * texture_px_per_mm).astype(np.int64)
            r = np.floor((y + offset) * texture_px_per_mm).astype(np.int64)
            inside = on & (c >= 0) & (c < w) & (r >= 0) & (r < h)
            out[inside] = tex[r[inside], c[inside]]
        return out

    H, W = camera.height, camera.width
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    uv = np.stack([uu, vv], axis=-1)
    img = shade(uv, _interpolated_rays(camera) if ss > 1 else None)
    if ss > 1:
        # edge pixels (and a 1 px margin, for the interpolated rays' tiny error) get exact sub-pixel rays
        edge = ndimage.maximum_filter(img, 5) - ndimage.minimum_filter(img, 5) > 0
        idx = np.flatnonzero(edge)
        off = _rook_offsets(ss)
        flat = img.reshape(-1)
        step = max(1, 200_000 // off.shape[0])
        for k in range(0, idx.size, step):
            sub = idx[k : k + step]
            base = np.stack([sub % W, sub // W], axis=-1).astype(np.float64)
            flat[sub] = shade(base[:, None, :] + off[None]).mean(axis=1)
    if noise > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        img = img + rng.normal(0.0, noise, img.shape)
    return img


@dataclass(frozen=True)
class BoardPlan:
    """Where :func:`plan_boards` puts boards.

    Attributes
    ----------
    own : int
        Boards per camera, each seen by that camera alone.
    shared : int
        Boards seen by every camera at once (they tie the cameras together).
    depth_mm : float
        Board centres lie within this distance of ``center`` along the viewing axis.
    spread_mm : float
        ... and across it.
    tilt_deg : float
        Largest tilt about the board's x and y axes from facing the camera (own boards).
    shared_tilt_deg : float
        The same for shared boards (turned from the world board, already oblique).
    max_obliquity_deg : float
        Largest angle between a board's normal and a camera's viewing axis.
    spin_deg : float
        Largest turn about the board's normal.
    margin_px : float
        Every square's corner at least this far inside the image.
    tank_margin_mm : float
        Every square's corner at least this far inside the tank's inner faces.
    tries : int
        Random poses tried per board before giving up.
    """

    own: int = 8
    shared: int = 0
    depth_mm: float = 150.0
    spread_mm: float = 40.0
    tilt_deg: float = 30.0
    shared_tilt_deg: float = 15.0
    max_obliquity_deg: float = 60.0
    spin_deg: float = 20.0
    margin_px: float = 10.0
    tank_margin_mm: float = 10.0
    tries: int = 200


@dataclass(frozen=True)
class PlannedBoard:
    """One board pose and the cameras that see it.

    Attributes
    ----------
    image : str
        The image name (the same in every camera that sees it).
    R_wb, t_wb : ndarray
        ``X_world = R_wb X_board + t_wb``.
    cameras : tuple of str
        The cameras that take this image.
    """

    image: str
    R_wb: NDArray[np.float64]
    t_wb: NDArray[np.float64]
    cameras: tuple[str, ...]


def _facing(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """A board rotation whose z runs along ``axis`` (away from the viewer), y as far down
    (world -y) as it can."""
    z = axis / np.linalg.norm(axis)
    down = np.array([0.0, -1.0, 0.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-6:
        y = np.array([0.0, 0.0, 1.0]) - z[2] * z
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def _board_outline(spec: BoardSpec) -> NDArray[np.float64]:
    """The board's square corners (all of them, the outer ones included), board frame."""
    m = spec.square_mm
    xs = (np.arange(spec.cols + 1) - 1.0) * m
    ys = (np.arange(spec.rows + 1) - 1.0) * m
    xx, yy = np.meshgrid(xs, ys)
    return np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=-1)


def _fits(cams: Sequence[Camera], R: NDArray[np.float64], X: NDArray[np.float64], plan: BoardPlan,
          box: tuple[NDArray[np.float64], NDArray[np.float64]] | None) -> bool:
    cos_max = np.cos(np.radians(plan.max_obliquity_deg))
    if any(abs(float(R[:, 2] @ c.axis)) < cos_max for c in cams):
        return False
    if box is not None and not (np.all(X > box[0] + plan.tank_margin_mm) and np.all(X < box[1] - plan.tank_margin_mm)):
        return False
    for cam in cams:
        uv = cam.project(X)
        m = plan.margin_px
        if not (np.all(np.isfinite(uv)) and np.all(uv >= m) and np.all(uv[:, 0] <= cam.width - 1 - m)
                and np.all(uv[:, 1] <= cam.height - 1 - m)):
            return False
    return True


def _random_pose(base: NDArray[np.float64], centre: NDArray[np.float64], axis: NDArray[np.float64],
                 spec: BoardSpec, plan: BoardPlan, tilt: float, rng: np.random.Generator):
    R = base @ rotation_from_euler(*rng.uniform(-1, 1, 2) * tilt, rng.uniform(-1, 1) * plan.spin_deg)
    side = _facing(axis)
    c = (centre + rng.uniform(-1, 1) * plan.depth_mm * axis / np.linalg.norm(axis)
         + side[:, :2] @ rng.uniform(-1, 1, 2) * plan.spread_mm)
    mid = np.array([(spec.cols - 2) / 2.0, (spec.rows - 2) / 2.0, 0.0]) * spec.square_mm
    return R, c - R @ mid


def plan_boards(cameras: Sequence[Camera], spec: BoardSpec, center: ArrayLike, plan: BoardPlan | None = None, *,
                box: tuple[ArrayLike, ArrayLike] | None = None, rng: np.random.Generator | None = None
                ) -> list[PlannedBoard]:
    """Board poses for calibrating a rig: a world board, shared boards, each camera's own.

    The first board (``world``) stands at ``center`` facing along the mean of the
    cameras' viewing axes, so that every camera sees it (between two cameras 90 deg
    apart it is at 45 deg to both); ``shared`` boards are turned from it at random; each
    camera's ``own`` boards face that camera, tilted and moved at random. Every pose is
    kept only if all the board's square corners project at least ``margin_px`` inside
    the images of the cameras that see it (through their walls), lie inside ``box``, and
    its normal is within ``max_obliquity_deg`` of each such camera's axis.

    Parameters
    ----------
    cameras : sequence of Camera
        The rig (with its walls attached).
    spec : BoardSpec
        The board.
    center : (3,) array_like
        The middle of the working volume, mm.
    plan : BoardPlan, optional
        How many boards, and how far they move and tilt.
    box : (min, max), optional
        The tank's inner faces.
    rng : numpy.random.Generator, optional
        The randomness (default seed 0).

    Raises
    ------
    ValueError
        A board that fits nowhere after ``plan.tries`` poses (smaller board, or less motion).
    """
    plan = plan or BoardPlan()
    rng = np.random.default_rng(0) if rng is None else rng
    centre = np.asarray(center, dtype=np.float64)
    bx = None if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
    outline = _board_outline(spec)
    mean_axis = np.mean([c.axis for c in cameras], axis=0)
    base = _facing(mean_axis)
    mid = np.array([(spec.cols - 2) / 2.0, (spec.rows - 2) / 2.0, 0.0]) * spec.square_mm
    out = [PlannedBoard("world", base, centre - base @ mid, tuple(c.name for c in cameras))]
    if not _fits(cameras, base, outline @ base.T + out[0].t_wb, plan, bx):
        raise ValueError("the world board does not fit every camera's view at the centre: use a smaller board")
    jobs = [(f"shared{k:02d}", tuple(cameras), base, mean_axis, plan.shared_tilt_deg) for k in range(plan.shared)]
    jobs += [(f"{c.name}{k:02d}", (c,), _facing(c.axis), c.axis, plan.tilt_deg)
             for c in cameras for k in range(plan.own)]
    for name, cams, rot, axis, tilt in jobs:
        for _ in range(plan.tries):
            R, t = _random_pose(rot, centre, axis, spec, plan, tilt, rng)
            if _fits(cams, R, outline @ R.T + t, plan, bx):
                out.append(PlannedBoard(name, R, t, tuple(c.name for c in cams)))
                break
        else:
            raise ValueError(f"board {name}: no pose in {plan.tries} tries fits the views and the tank")
    return out
