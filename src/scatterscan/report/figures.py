"""Figures of the HTML report: matplotlib (Agg, no pyplot state) -> base64 PNG.

Every function returns the PNG as a base64 string, ready for
``<img src="data:image/png;base64,...">``.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

__all__ = ["png_base64", "downsample", "image_figure", "chi2_figure", "scatter3d_figure",
           "MAX_WIDTH_PX"]

#: Images are shrunk (by an integer factor) to at most this width for the figures.
MAX_WIDTH_PX = 600


def png_base64(fig: Figure, dpi: int = 100) -> str:
    """Render a figure to a base64 PNG string."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def downsample(img: np.ndarray, max_width: int = MAX_WIDTH_PX) -> tuple[np.ndarray, int]:
    """Shrink an image by an integer factor (area average) to at most ``max_width`` wide."""
    f = max(1, math.ceil(img.shape[1] / max_width))
    if f == 1:
        return img, 1
    h, w = img.shape[0] // f, img.shape[1] // f
    small = cv2.resize(np.ascontiguousarray(img[: h * f, : w * f], dtype=np.float32), (w, h),
                       interpolation=cv2.INTER_AREA)
    return small, f


def _extension(end: np.ndarray, d: np.ndarray, w: int, h: int) -> np.ndarray | None:
    """From ``end`` along ``d`` to the image border: a (2, 2) segment, or None."""
    ts = []
    for k, lim in ((0, w - 0.5), (1, h - 0.5)):
        if abs(d[k]) > 1e-12:
            for b in (-0.5, lim):
                t = (b - end[k]) / d[k]
                if t > 0:
                    ts.append(t)
    if not ts:
        return None
    t = min(ts)
    return np.array([end, end + t * d])


def image_figure(img: np.ndarray, *, title: str, mask: np.ndarray | None = None,
                 trail: Mapping[str, Any] | None = None,
                 point_uv: Sequence[float] | None = None,
                 truth_uv: Sequence[float] | None = None,
                 rejected: bool = False) -> str:
    """The input on a log scale with a colour bar, object mask contour, trail and point.

    Coordinates are those of the full-size image (the picture may be downsampled).
    """
    H, W = img.shape[:2]
    small, f = downsample(np.asarray(img, np.float32))
    pos = small[small > 0]
    vmax = float(np.percentile(pos, 99.9)) if pos.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    vmin = max(float(np.percentile(pos, 1)) if pos.size else vmax * 1e-4, vmax * 1e-5)
    vmin = min(vmin, vmax * 0.5)
    ext = (-0.5, W - 0.5, H - 0.5, -0.5)
    fig = Figure(figsize=(5.5, 5.5 * H / W + 0.6))
    ax = fig.add_subplot()
    im = ax.imshow(np.clip(small, vmin, None), cmap="inferno", norm=LogNorm(vmin, vmax),
                   extent=ext, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="radiance (log)")
    if mask is not None and mask.any():
        ms, _ = downsample(mask.astype(np.float32))
        xs = (np.arange(ms.shape[1]) + 0.5) * f - 0.5
        ys = (np.arange(ms.shape[0]) + 0.5) * f - 0.5
        ax.contour(xs, ys, ms, levels=[0.5], colors="cyan", linewidths=1.0)
    if trail:
        s, e = np.asarray(trail["start"], float), np.asarray(trail["end"], float)
        ax.plot([s[0], e[0]], [s[1], e[1]], color="lime", lw=1.5, label="trail")
        d = e - s
        n = float(np.linalg.norm(d))
        if n > 0:
            seg = _extension(e, d / n, W, H)
            if seg is not None:
                ax.plot(seg[:, 0], seg[:, 1], color="white", lw=1.0, ls="--",
                        label="extension")
    if point_uv is not None and np.all(np.isfinite(point_uv)):
        ax.plot(point_uv[0], point_uv[1], marker="x", color="red" if rejected else "magenta",
                ms=12, mew=2, ls="none",
                label="rejected point" if rejected else "reconstructed")
    if truth_uv is not None:
        ax.plot(truth_uv[0], truth_uv[1], marker="o", mfc="none", color="deepskyblue", ms=10,
                mew=1.5, ls="none", label="truth")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_title(title + (f" (shown 1/{f})" if f > 1 else ""), fontsize=10)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.6)
    return png_base64(fig)


def chi2_figure(t_grid: Sequence[float], chi2_grid: Sequence[float], *, title: str,
                t_best: float | None = None,
                per_camera: Mapping[str, float] | None = None,
                candidates: Sequence[float] | None = None,
                t_truth: float | None = None) -> str:
    """χ² along the beam with the chosen t (and per-camera t, truth) marked."""
    t = np.asarray(t_grid, float)
    c = np.asarray([np.nan if v is None else v for v in chi2_grid], float)
    fig = Figure(figsize=(6.0, 3.0))
    ax = fig.add_subplot()
    order = np.argsort(t)
    ax.plot(t[order], c[order], ".-", color="tab:blue", ms=3, lw=1)
    if candidates is not None and len(candidates) == 2:
        ax.axvspan(candidates[0], candidates[1], color="0.9", zorder=0, label="candidates")
    if t_best is not None:
        ax.axvline(t_best, color="red", lw=1.5, label=f"chosen t = {t_best:.2f} mm")
    for name, tc in (per_camera or {}).items():
        if tc is not None:
            ax.axvline(tc, color="0.4", lw=0.8, ls=":", label=f"{name}: {tc:.2f} mm")
    if t_truth is not None:
        ax.axvline(t_truth, color="deepskyblue", lw=1.2, ls="--", label=f"truth {t_truth:.2f} mm")
    finite = c[np.isfinite(c)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    ax.set_xlabel("t along the beam (mm)")
    ax.set_ylabel("χ²")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return png_base64(fig)


def _box_edges(lo: np.ndarray, hi: np.ndarray):
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                  for z in (lo[2], hi[2])])
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(c[i] != c[j]) == 1:
                yield c[[i, j]]


def scatter3d_figure(points: np.ndarray, *, box: tuple[Sequence[float], Sequence[float]],
                     truth: np.ndarray | None = None, title: str = "") -> str:
    """3D scatter of the reconstructed points (and truth) in the tank outline."""
    lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    fig = Figure(figsize=(6.0, 5.5))
    ax = fig.add_subplot(projection="3d")
    for e in _box_edges(lo, hi):
        ax.plot(e[:, 0], e[:, 1], e[:, 2], color="0.5", lw=0.8)
    pts = np.asarray(points, float).reshape(-1, 3)
    if pts.size:
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=14, c="tab:red", depthshade=False,
                   label=f"reconstructed ({len(pts)})")
    if truth is not None:
        tr = np.asarray(truth, float).reshape(-1, 3)
        if tr.size:
            ax.scatter(tr[:, 0], tr[:, 1], tr[:, 2], s=30, facecolors="none",
                       edgecolors="tab:blue", depthshade=False, label=f"truth ({len(tr)})")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1e-9)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    if title:
        ax.set_title(title, fontsize=10)
    if pts.size or truth is not None:
        ax.legend(fontsize=7, loc="upper left")
    return png_base64(fig)
