"""Figures of the HTML report: matplotlib (Agg, no pyplot state) -> base64 PNG.

Every function returns the PNG as a base64 string, ready for
``<img src="data:image/png;base64,...">`` (``base64.b64decode`` gives the PNG file that
``scatterscan report --png DIR`` writes). Image coordinates are those of the full-size
image ``(u, v) = (column, row)``, whatever the picture's downsampling.

- :func:`image_figure`: the input on a log scale with a colour bar, the object and trail
  masks, the trail and its extension, the point, the truth and the profile rays
  (the paper's Fig. 10a);
- :func:`candidates_figure`: the candidates coloured by score, the winner marked (Fig. 8e);
- :func:`chi2_figure`, :func:`score_figure`: the score along the beam;
- :func:`profiles_figure`: intensity along rays from the spot with the model (Fig. 10b-g);
- :func:`scatter3d_figure`: the points in the tank (static; the report's own view is
  the interactive one of :mod:`scatterscan.report.interactive`).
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
from matplotlib.patches import Patch

__all__ = ["png_base64", "downsample", "image_figure", "chi2_figure", "scatter3d_figure",
           "candidates_figure", "score_figure", "profiles_figure", "RAY_COLOURS", "MAX_WIDTH_PX"]

#: Images are shrunk (by an integer factor) to at most this width for the figures.
MAX_WIDTH_PX = 600

#: Colours of the profile rays, in the image figure and in the profile panels alike.
RAY_COLOURS = ("#00e5ff", "#ff4fd8", "#ffd400", "#7cff4f", "#ff8c1a", "#b388ff")


def png_base64(fig: Figure, dpi: int = 100, tight: bool = True) -> str:
    """Render a figure to a base64 PNG string (``tight``: cropped to its content)."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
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


def _log_limits(small: np.ndarray) -> tuple[float, float]:
    pos = small[small > 0]
    vmax = float(np.percentile(pos, 99.9)) if pos.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    vmin = max(float(np.percentile(pos, 1)) if pos.size else vmax * 1e-4, vmax * 1e-5)
    return min(vmin, vmax * 0.5), vmax


def _mask_overlay(ax, mask: np.ndarray, f: int, ext, rgb: tuple[float, float, float],
                  alpha: float) -> None:
    """A bool mask as a translucent colour layer (a thin band survives the downsampling)."""
    m = mask.astype(np.float32)
    if f > 1:
        h, w = m.shape[0] // f, m.shape[1] // f
        m = m[: h * f, : w * f].reshape(h, f, w, f).max(axis=(1, 3))
    rgba = np.zeros(m.shape + (4,), np.float32)
    rgba[..., :3] = rgb
    rgba[..., 3] = alpha * (m > 0)
    ax.imshow(rgba, extent=ext, interpolation="nearest")


def image_figure(img: np.ndarray, *, title: str, mask: np.ndarray | None = None,
                 trail: Mapping[str, Any] | None = None,
                 point_uv: Sequence[float] | None = None,
                 truth_uv: Sequence[float] | None = None,
                 rejected: bool = False,
                 trail_mask: np.ndarray | None = None,
                 rays: Sequence[tuple[np.ndarray, str]] = ()) -> str:
    """The input on a log scale with a colour bar, the masks, the trail, the point (Fig. 10a).

    Parameters
    ----------
    img : ndarray, shape (H, W)
        Linear radiance.
    title : str
        Figure title.
    mask : ndarray of bool, optional
        The object mask: a translucent cyan layer with its contour.
    trail : mapping, optional
        ``start`` and ``end`` of the detected trail (``report.json``'s ``trails``): drawn
        in green, its extension to the image border dashed white.
    point_uv, truth_uv : (u, v), optional
        The reconstructed (or rejected) point and the truth.
    rejected : bool
        The point is a rejected one (``poor_fit``).
    trail_mask : ndarray of bool, optional
        The trail band left out of the estimate: a translucent green layer.
    rays : sequence of ((2, 2) ndarray, colour)
        Segments of the profile rays (:func:`profiles_figure`), in their colours.
    """
    H, W = img.shape[:2]
    small, f = downsample(np.asarray(img, np.float32))
    vmin, vmax = _log_limits(small)
    # the picture covers the pixels the integer downsampling kept
    ext = (-0.5, small.shape[1] * f - 0.5, small.shape[0] * f - 0.5, -0.5)
    fig = Figure(figsize=(5.5, 5.5 * H / W + 0.6))
    ax = fig.add_subplot()
    im = ax.imshow(np.clip(small, vmin, None), cmap="inferno", norm=LogNorm(vmin, vmax),
                   extent=ext, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="radiance (log)")
    if trail_mask is not None and trail_mask.any():
        _mask_overlay(ax, trail_mask, f, ext, (0.2, 1.0, 0.2), 0.3)
    if mask is not None and mask.any():
        _mask_overlay(ax, mask, f, ext, (0.0, 0.9, 1.0), 0.18)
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
    for k, (seg, colour) in enumerate(rays):
        seg = np.asarray(seg, float)
        ax.plot(seg[:, 0], seg[:, 1], color=colour, lw=1.0, alpha=0.9,
                label="profile rays" if k == 0 else None)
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
    handles, _ = ax.get_legend_handles_labels()
    if mask is not None and mask.any():
        handles.append(Patch(facecolor=(0.0, 0.9, 1.0, 0.4), edgecolor="cyan", label="object mask"))
    if trail_mask is not None and trail_mask.any():
        handles.append(Patch(facecolor=(0.2, 1.0, 0.2, 0.5), label="trail mask"))
    if handles:  # below the picture: on a small image a legend inside hides too much
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=4,
                  fontsize=7, facecolor="0.55", framealpha=1.0)
    return png_base64(fig)


def _crop(W: int, H: int, pts: np.ndarray, pad: float, min_size: float) -> tuple[float, float, float, float]:
    """A window ``(u0, u1, v0, v1)`` around points, padded, at least ``min_size``, height
    between 0.6 and 1.2 times its width (before it is clipped to the image)."""
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    c, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 0.5 * min_size)
    half[0] = max(half[0], half[1] / 1.2)  # not much taller than wide, nor much flatter
    half[1] = max(half[1], half[0] * 0.6)
    lo, hi = c - half, c + half
    u0, u1 = max(-0.5, lo[0]), min(W - 0.5, hi[0])
    v0, v1 = max(-0.5, lo[1]), min(H - 0.5, hi[1])
    return u0, u1, v0, v1


def candidates_figure(img: np.ndarray, candidates: np.ndarray, scores: Sequence[float], *,
                      title: str, best_uv: Sequence[float] | None = None,
                      truth_uv: Sequence[float] | None = None,
                      score_label: str = "score (lower is better)",
                      mask: np.ndarray | None = None) -> str:
    """The candidates on the image, coloured by score, the winner marked (the paper's Fig. 8e).

    The picture is cropped to the candidates (the extension of the trail inside the
    mask); a score spanning more than two decades gets a log colour scale.

    Parameters
    ----------
    img : ndarray, shape (H, W)
        Linear radiance (drawn in grey, log scale).
    candidates : ndarray, shape (K, 2)
        Candidate positions ``(u, v)`` (px).
    scores : sequence of float, length K
        Their scores (NaN: not scored, drawn as small grey dots).
    title : str
        Figure title.
    best_uv, truth_uv : (u, v), optional
        The winner (a star) and the truth (an open circle).
    score_label : str
        Label of the colour bar.
    mask : ndarray of bool, optional
        The object mask (its contour).
    """
    H, W = img.shape[:2]
    cand = np.asarray(candidates, float).reshape(-1, 2)
    sc = np.asarray([np.nan if v is None else v for v in scores], float).reshape(-1)
    extra = [p for p in (best_uv, truth_uv) if p is not None and np.all(np.isfinite(p))]
    pts = np.vstack([cand, np.asarray(extra, float).reshape(-1, 2)])
    u0, u1, v0, v1 = _crop(W, H, pts, pad=max(8.0, 0.04 * max(W, H)), min_size=0.15 * max(W, H))
    c0, c1 = int(np.floor(u0 + 0.5)), int(np.ceil(u1 + 0.5))
    r0, r1 = int(np.floor(v0 + 0.5)), int(np.ceil(v1 + 0.5))
    sub = np.asarray(img[r0:r1, c0:c1], np.float32)
    fig = Figure(figsize=(5.0, max(2.5, 5.0 * (v1 - v0) / max(u1 - u0, 1e-9)) + 0.6))
    ax = fig.add_subplot()
    vmin, vmax = _log_limits(sub)
    ax.imshow(np.clip(sub, vmin, None), cmap="gray", norm=LogNorm(vmin, vmax),
              extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5), interpolation="nearest")
    if mask is not None and mask[r0:r1, c0:c1].any():
        ax.contour(np.arange(c0, c1), np.arange(r0, r1), mask[r0:r1, c0:c1].astype(float),
                   levels=[0.5], colors="cyan", linewidths=0.8)
    ok = np.isfinite(sc)
    if (~ok).any():
        ax.plot(cand[~ok, 0], cand[~ok, 1], ".", color="0.6", ms=2, label="not scored")
    if ok.any():
        s_ok = sc[ok]
        norm = None
        if s_ok.min() > 0 and s_ok.max() / s_ok.min() > 100:
            norm = LogNorm(s_ok.min(), s_ok.max())
        pc = ax.scatter(cand[ok, 0], cand[ok, 1], c=s_ok, cmap="viridis_r", norm=norm, s=14,
                        edgecolors="none", label=f"candidates ({len(cand)})")
        fig.colorbar(pc, ax=ax, fraction=0.046, pad=0.02, label=score_label)
    if best_uv is not None and np.all(np.isfinite(best_uv)):
        ax.plot(best_uv[0], best_uv[1], marker="*", color="red", mec="white", ms=16, ls="none",
                label="winner")
    if truth_uv is not None and np.all(np.isfinite(truth_uv)):
        ax.plot(truth_uv[0], truth_uv[1], marker="o", mfc="none", color="deepskyblue", ms=11,
                mew=1.5, ls="none", label="truth")
    ax.set_xlim(u0, u1)
    ax.set_ylim(v1, v0)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.legend(loc="best", fontsize=7, framealpha=0.6)
    return png_base64(fig)


def score_figure(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *, title: str,
                 best: Mapping[str, float] | None = None, t_truth: float | None = None,
                 xlabel: str = "t along the beam (mm)",
                 ylabel: str = "score Err(pc), eq. (12)") -> str:
    """Scores along the beam, one curve per camera, each camera's winner and the truth marked.

    Parameters
    ----------
    series : mapping of camera -> (t, score)
        Positions along the beam (mm) of the candidates and their scores (NaN gaps).
    title : str
        Figure title.
    best : mapping of camera -> t, optional
        Each camera's winner.
    t_truth : float, optional
        The true point's position along the beam.
    xlabel, ylabel : str
        Axis labels.
    """
    fig = Figure(figsize=(6.0, 3.0))
    ax = fig.add_subplot()
    all_s = []
    for k, (name, (t, sc)) in enumerate(series.items()):
        tt = np.asarray(t, float)
        ss = np.asarray([np.nan if v is None else v for v in sc], float)
        order = np.argsort(tt)
        colour = f"C{k}"
        ax.plot(tt[order], ss[order], ".-", color=colour, ms=3, lw=1, label=name)
        all_s.append(ss[np.isfinite(ss)])
        if best and best.get(name) is not None:
            ax.axvline(best[name], color=colour, lw=1.2, ls=":",
                       label=f"{name} winner {best[name]:.2f} mm")
    if t_truth is not None:
        ax.axvline(t_truth, color="deepskyblue", lw=1.2, ls="--", label=f"truth {t_truth:.2f} mm")
    finite = np.concatenate(all_s) if all_s else np.zeros(0)
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return png_base64(fig)


def profiles_figure(panels: Sequence[Mapping[str, Any]], *, title: str,
                    model_label: str = "fitted 1/k", xlabel: str = "k: distance from the point (px)",
                    ylabel: str = "intensity", ncols: int = 3) -> str:
    """Intensity along rays from the (candidate) point with the model's curve (Fig. 10b-g).

    Parameters
    ----------
    panels : sequence of mapping
        One panel per ray: ``k`` (distances, px), ``measured`` (intensities at ``k``),
        ``model`` (the model's curve at ``k``, or None), ``label`` (the panel's title)
        and ``colour`` (the ray's colour in :func:`image_figure`).
    title : str
        Figure title.
    model_label : str
        Legend of the model curve (red), e.g. ``"fitted 1/k"`` or ``"model"``.
    xlabel, ylabel : str
        Axis labels.
    ncols : int
        Panels per row.
    """
    n = max(1, len(panels))
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    # a fixed layout (no layout engine, no tight crop): a third of the cost of those
    width, height = 3.0 * ncols + 0.4, 2.4 * nrows + 0.6
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=0.62 / width, right=1 - 0.12 / width, bottom=0.5 / height,
                        top=1 - 0.5 / height, wspace=0.3, hspace=0.45)
    for i, p in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        k = np.asarray(p["k"], float)
        y = np.asarray(p["measured"], float)
        ax.plot(k, y, ".", color="tab:blue", ms=2.5, label="observed")
        if p.get("model") is not None:
            ax.plot(k, np.asarray(p["model"], float), "-", color="red", lw=1.2, label=model_label)
        pos = y[np.isfinite(y) & (y > 0)]
        if pos.size and pos.max() / max(pos.min(), 1e-300) > 1e3:
            ax.set_yscale("log")
        ax.set_title(str(p.get("label", "")), fontsize=8, loc="right")
        for sp in ax.spines.values():
            sp.set_edgecolor(p.get("colour", "0.3"))
            sp.set_linewidth(2.0)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if i % ncols == 0:
            ax.set_ylabel(ylabel, fontsize=8)
        if i >= n - ncols:
            ax.set_xlabel(xlabel, fontsize=8)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right")
    if not panels:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no usable ray", ha="center", va="center")
        ax.set_axis_off()
    fig.suptitle(title, fontsize=10, y=1 - 0.12 / height, va="top")
    return png_base64(fig, tight=False)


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
