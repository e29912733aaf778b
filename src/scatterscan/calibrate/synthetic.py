"""Synthetic images of a calibration board, rendered with the project's camera model.

Each pixel's view ray (:meth:`scatterscan.geometry.camera.Camera.rays`, so lens
distortion is exactly the model's) is intersected with the board plane and the board's
reflectance is read there. A first pass at the pixel centres uses rays interpolated
from exact ones on an 8 px grid; pixels whose 5 x 5 neighbourhood is not uniform (edges)
are re-rendered as the mean of ``ss x ss`` sub-pixel rays (box filter over the pixel;
the offsets lie on a sheared grid, see :func:`_rook_offsets`),
so edges are antialiased at a fraction of the cost of supersampling every pixel.
Used by the tests and handy to check a rig design before building it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from ..geometry.camera import Camera
from .board import BoardSpec

__all__ = ["render_board", "rotation_from_euler"]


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
