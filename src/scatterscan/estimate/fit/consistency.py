"""Whether the image's regions agree about the point: the fit's own test of its model.

The fit's loss is a sum over pixels, so it splits into regions: each camera's pixels, in
rings of distance from the spot (how far a pixel's view ray passes from the point) and on
either side of the beam's image. Each region's loss along the beam has its own minimum
``t_r`` with its own statistical width ``sigma_r`` (the curvature of its share of the loss,
the noise model rescaled by the region's own chi-square per pixel). Where the model explains the images, the
regions' minima scatter about the fit's point within their widths: the heterogeneity
``Q = sum_r (t_r - t)^2 / sigma_r^2`` follows a chi-square of ``R - 1`` degrees of freedom.
Light the model lacks (light scattered twice, reflected by other surfaces, a lens's glare,
a wrong BRDF) reaches the regions unequally, moves their minima apart and raises ``Q``.

:func:`region_check` gives ``Q``, its p-value and ``tau``, the between-region standard
deviation of the minima (DerSimonian-Laird): the spread of the point that the images
themselves show beyond photon noise. What it adds to the uncertainty of the pooled
minimum, the random-effects standard error beyond the fixed-effect one, is the point's
model term (``docs/estimator-fit.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

__all__ = ["RING_EDGES_MM", "RegionCheck", "region_check", "region_labels", "widened"]

#: Ring edges (mm): a pixel's ring is how far its view ray passes from the point. The
#: rings are spaced by a factor 3, from the spot's neighbourhood, where the halo's 1/d^2
#: peak carries most of the information, to the fit's outer radius.
RING_EDGES_MM = (5.0, 15.0, 45.0)


@dataclass(frozen=True)
class RegionCheck:
    """The regions' minima along the beam and their agreement.

    Attributes
    ----------
    t_mm, sigma_mm : list of float
        Each used region's minimum along the beam and its statistical width.
    labels : list of str
        ``camera:ring:side`` of each used region.
    q : float
        Heterogeneity ``sum ((t_r - t) / sigma_r)^2``.
    dof : int
        Used regions less one.
    p_value : float
        ``P(chi2(dof) >= q)``: small where the regions disagree beyond their noise.
    tau_mm : float
        Between-region standard deviation of the minima (0 where ``q <= dof``).
    pixel_mm : float
        One pixel of the beam's image at the point, in mm along the beam (the cameras
        combined, as the width's floor): the scale the images resolve.
    model_mm : float
        What the regions' spread adds to the uncertainty of their pooled minimum: the
        random-effects standard error less the fixed-effect one in quadrature,
        ``sqrt(1 / sum 1/(sigma_r^2 + tau^2) - 1 / sum 1/sigma_r^2)``.
    """

    t_mm: list[float]
    sigma_mm: list[float]
    labels: list[str]
    q: float
    dof: int
    p_value: float
    tau_mm: float
    pixel_mm: float = 0.0
    model_mm: float = 0.0


def region_labels(o: NDArray, d: NDArray, cam: NDArray, point: NDArray, beam_dir: NDArray
                  ) -> tuple[NDArray[np.int64], int]:
    """Each pixel's region (camera x ring x side) for rays ``o + s d`` about ``point``.

    The side is that of the ray's closest approach to the point, across the plane of the
    beam and the ray; the region of camera index ``c`` (``cam``), ring ``k`` and side ``s``
    is ``(c * (len(RING_EDGES_MM) + 1) + k) * 2 + s``. Returns the labels and their count.
    """
    P = np.asarray(point, float)
    s0 = np.sum((P - o) * d, axis=1)
    e = o + s0[:, None] * d - P
    ring = np.searchsorted(RING_EDGES_MM, np.linalg.norm(e, axis=1))
    across = np.cross(np.asarray(beam_dir, float)[None, :], d)
    side = (np.sum(e * across, axis=1) > 0).astype(np.int64)
    n_rings = len(RING_EDGES_MM) + 1
    cams = np.unique(cam)
    idx = np.searchsorted(cams, cam)
    return (idx * n_rings + ring) * 2 + side, int(cams.size * n_rings * 2)


def _name(label: int, names: list[str]) -> str:
    n_rings = len(RING_EDGES_MM) + 1
    c, rest = divmod(label, 2 * n_rings)
    ring, side = divmod(rest, 2)
    edges = (0.0, *RING_EDGES_MM, np.inf)
    return f"{names[c]}:{edges[ring]:g}-{edges[ring + 1]:g}mm:{'+-'[side]}"


def region_check(ts: NDArray, losses: NDArray, scale: float | NDArray, names: list[str],
                 max_offset_mm: float, floor_mm: dict[str, float] | None = None, pixel_mm: float = 0.0
                 ) -> RegionCheck | None:
    """The regions' agreement from their losses on the fine lattice.

    Parameters
    ----------
    ts : (K,) ndarray
        The evaluated beam parameters (mm), at least 3.
    losses : (K, R) ndarray
        Each region's loss there.
    scale : float or (R,) ndarray
        The noise model's scale (its chi-square per pixel), for all regions or for each:
        each region's width is rescaled by it, as the point's width is by the fit's
        reduced chi-square.
    names : list of str
        The cameras, in the order of the region labels.
    max_offset_mm : float
        A region whose parabola has its vertex farther than this from the lattice's
        middle is left out (an extrapolation, not a minimum).
    floor_mm : dict, optional
        Per camera, the floor of a width (mm; the fit's
        :data:`~scatterscan.estimate.fit.search.SIGMA_FLOOR_PX` in that camera's pixels
        along the beam), added in quadrature to each of its regions' widths: model errors
        on the scale of a pixel are in every region and no number of photons averages
        them away.
    pixel_mm : float, optional
        :attr:`RegionCheck.pixel_mm`, passed through.

    Returns
    -------
    RegionCheck or None
        None with fewer than two usable regions.
    """
    ts = np.asarray(ts, float)
    if ts.size < 3:
        return None
    scales = np.broadcast_to(np.asarray(scale, float), (losses.shape[1],))
    centre = float(np.median(ts))
    x = ts - centre
    t_r, s_r, lab = [], [], []
    for r in range(losses.shape[1]):
        y = losses[:, r]
        if not np.any(y > 0):
            continue
        a, b, _ = np.polyfit(x, y, 2)
        if not a > 0:
            continue
        vertex = -b / (2 * a)
        if abs(vertex) > max_offset_mm:
            continue
        label = _name(r, names)
        floor = 0.0 if floor_mm is None else floor_mm.get(label.split(":")[0], 0.0)
        t_r.append(centre + vertex)
        s_r.append(float(np.hypot(np.sqrt(max(float(scales[r]), 1e-12) / a), floor)))
        lab.append(label)
    if len(t_r) < 2:
        return None
    return _agreement([float(v) for v in t_r], s_r, lab, float(pixel_mm))


def _agreement(t_r: list[float], s_r: list[float], labels: list[str], pixel_mm: float) -> RegionCheck:
    """The test, the spread and the model term of regions' minima ``t_r`` of widths ``s_r``."""
    t = np.asarray(t_r)
    w = 1.0 / np.asarray(s_r) ** 2
    mean = float(w @ t / w.sum())
    q = float(w @ (t - mean) ** 2)
    dof = len(t_r) - 1
    tau2 = max(0.0, (q - dof) / (w.sum() - (w @ w) / w.sum()))
    random = 1.0 / np.sum(1.0 / (np.asarray(s_r) ** 2 + tau2))
    model = float(np.sqrt(max(random - 1.0 / w.sum(), 0.0)))
    return RegionCheck(list(t_r), list(s_r), labels, q, dof, float(stats.chi2.sf(q, dof)), float(np.sqrt(tau2)),
                       pixel_mm, model)


def widened(check: RegionCheck | None, factor: float) -> RegionCheck | None:
    """``check`` with every region's width times ``factor``: where the point's width is
    widened from the one with other parameters held (a glossy lobe, the screens' depth,
    the other beams) to the marginal one, each region's is by the same factor, as its
    minimum moves with those parameters too. A factor that is not finite or below 1
    leaves it."""
    if check is None or not np.isfinite(factor) or factor <= 1.0:
        return check
    return _agreement(check.t_mm, [s * float(factor) for s in check.sigma_mm], check.labels, check.pixel_mm)
