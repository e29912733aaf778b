"""Per-pixel rendering of one shot: halo + trail + the lit spot seen directly.

Work is tiled over rows so memory stays bounded (never pixels x quadrature
nodes at once); each pixel is the mean over an ``ss x ss`` grid of sub-pixel
rays (box filter over the pixel footprint). The physics lives in
:mod:`scatterscan.physics`; this module only builds rays and sums.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from ..constants import HALO_RADIUS_MM, REL_FLOOR
from ..geometry.camera import HALO_SUBPIXELS, Camera, subpixel_offsets
from ..geometry.primitives import Surfaces, box_intervals, first_hit, first_hits
from ..geometry.refraction import attach_wall
from ..physics.halo import Lobe, halo_radiance
from ..physics.medium import Medium
from ..physics.trail import BeamSegment, spot_irradiance, trail_radiance
from .scene import Body, LaserShot, Scene, SceneError, pack_surfaces, surface_normal

__all__ = ["ShotGeometry", "RenderSettings", "trace_shot", "render_camera", "view_rays",
           "room_light", "object_masks", "check_materials", "check_scene"]


@dataclass(frozen=True)
class RenderSettings:
    """Quadrature and antialiasing settings.

    Parameters
    ----------
    n_nodes : int
        Gauss–Legendre nodes per view ray for the halo (split over visible pieces).
    ss_halo, ss_trail : int
        Sub-pixel grid per axis for the halo (adaptive, see :func:`render_camera`)
        and for the trail / direct spot.
    tile_rows : int
        Rows rendered at once.
    edge_tol : float
        Relative jump between neighbours that marks a pixel for halo supersampling.
    spot_radius_px : float
        Pixels this close to the spot's projection are always supersampled.
    halo_stride : int
        Integrate the halo exactly on every ``halo_stride``-th pixel and interpolate
        the smooth cells in between (rough cells are integrated exactly); ``0``
        chooses 4 for pixels finer than 0.1 mm (full-size DSLR shots), 2 below 0.2 mm,
        else 1 (the default 1024 x 768 shots are integrated at every pixel).
    double_scattering : bool or "auto"
        Add the light scattered twice in the medium
        (:func:`scatterscan.physics.double.double_radiance`), integrated on every
        ``double_stride``-th pixel and interpolated (:func:`_double_halo`). ``"auto"``:
        where it is at least :data:`~scatterscan.constants.REL_FLOOR` of the single-scattered
        halo on a probe grid of ``double_probe`` pixels across the image, those of the
        medium near the spot (:func:`_double_share`; the criterion of the fit's
        ``double_scattering = "auto"``).
    double_probe : int
        Probe pixels across the image's width (and in proportion down its height).
    double_stride : int
        Grid step of the double-scattered halo, px.
    """

    n_nodes: int = 32
    ss_halo: int = HALO_SUBPIXELS
    ss_trail: int = 4
    tile_rows: int = 64
    edge_tol: float = 0.05
    spot_radius_px: float = 6.0
    halo_stride: int = 0
    double_scattering: bool | Literal["auto"] = "auto"
    double_stride: int = 8
    double_probe: int = 12


@dataclass
class ShotGeometry:
    """Where the beam of a shot goes."""

    shot: LaserShot
    origin: np.ndarray
    direction: np.ndarray
    spot: np.ndarray
    normal: np.ndarray  # on the lit side
    spot_pid: int
    body: Body
    power_at_spot: float
    segments: list[BeamSegment]
    beam_length: float


def trace_shot(scene: Scene, shot: LaserShot, surfaces: Surfaces, prim_body: list[int],
               medium: Medium, beam: int = 0) -> ShotGeometry:
    """Follow beam ``beam`` of ``shot`` to the first surface (and its mirror reflection)."""
    lo, hi = scene.box
    # "shots[0] ('p01')": the index locates the entry in the scene file; the id is quoted
    # (a bare "[p01]" would also be swallowed as a style tag by rich's console markup)
    idx = next((i for i, s in enumerate(scene.shots) if s is shot), None)
    if idx is None:
        idx = next((i for i, s in enumerate(scene.shots) if s.id == shot.id), "?")
    where = f"shots[{idx}] ({shot.id!r})"
    spec = shot.beam_list()[beam]
    if shot.beams is not None:
        where += f".beams[{beam}]"
    o = np.asarray(spec.origin, float)
    if np.any(o < lo) or np.any(o > hi):
        raise SceneError(f"{where}: origin {o.tolist()}: laser outside the tank "
                         f"{lo.tolist()}..{hi.tolist()}")
    d = spec.unit_direction()
    _, t_exit = box_intervals(o[None], d[None], lo, hi)
    t, pid = first_hit(o, d, *surfaces.astuple(), 1e-9, float(t_exit[0]))
    if pid < 0:
        raise SceneError(f"{where}: the beam misses every target")
    body = scene.bodies[prim_body[pid]]
    if body.role != "target":
        raise SceneError(f"{where}: the beam hits occluder {body.name!r} before any target")
    spot = o + t * d
    n = surface_normal(surfaces, pid, spot)
    if n @ d > 0:
        n = -n
    w = scene.beam_radius / 2.0  # 1/e^2 radius -> Gaussian standard deviation
    power_at_spot = scene.power * np.exp(-medium.sigma_t * t)
    segments = [BeamSegment(o, d, t, scene.power, w)]
    if body.material.rho_m > 0:
        r = d - 2 * (n @ d) * n
        _, t2x = box_intervals(spot[None], r[None], lo, hi)
        t2, _ = first_hit(spot, r, *surfaces.astuple(), 1e-6, float(t2x[0]))
        t2 = min(t2, float(t2x[0]))
        segments.append(BeamSegment(spot, r, t2, power_at_spot * body.material.rho_m, w))
    return ShotGeometry(shot, o, d, spot, n, pid, body, power_at_spot, segments, t)


def view_rays(camera: Camera, uv: np.ndarray, scene: Scene, surfaces: Surfaces):
    """Rays of pixel positions ``(N, 2)``: origins, dirs, s_near, s_far (tank or surface), pid."""
    o, d = camera.rays(uv)
    lo, hi = scene.box
    sn, sf = box_intervals(o, d, lo, hi)
    miss = sf <= sn
    sf = np.where(miss, sn, sf)
    th, pid = first_hits(o, d, *surfaces.astuple(), sn, sf)
    hit = pid >= 0
    sf = np.where(hit, th, sf)
    return o, d, sn, sf, pid


def beam_footprint(camera: Camera, geo: ShotGeometry, scene: Scene) -> np.ndarray:
    """Boolean ``(H, W)``: pixels within reach of the beam (8 sigma + 3 px) or the lit spot."""
    H, W = camera.height, camera.width
    near = np.zeros((H, W), np.uint8)
    w = scene.beam_radius / 2.0
    for seg in geo.segments:
        pts = seg.start + np.linspace(0.0, seg.length, 400)[:, None] * seg.direction
        uv = camera.project(pts)
        reach = camera.image_length(pts, 8 * w)
        ok = np.isfinite(uv).all(1) & np.isfinite(reach)
        if not ok.any():
            continue
        r = reach[ok].max() + 3.0
        poly = np.round(uv[ok] * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(near, [poly], False, 1, thickness=max(1, int(np.ceil(2 * r))),
                      lineType=cv2.LINE_8, shift=4)
    uv = camera.project(geo.spot)
    if np.isfinite(uv).all():
        r = int(np.ceil(camera.image_length(geo.spot, 8 * scene.beam_radius) + 3))
        cv2.circle(near, (int(round(uv[0])), int(round(uv[1]))), r, 1, -1)
    return near.astype(bool)


def render_camera(scene: Scene, camera: Camera, geo: ShotGeometry, surfaces: Surfaces,
                  medium: Medium, settings: RenderSettings = RenderSettings(),
                  progress=None) -> np.ndarray:
    """Radiance image ``(H, W)`` float32 of one shot in one camera (W/(mm^2 sr)).

    Antialiasing over the pixel footprint (box filter) is adaptive. The halo is first
    integrated at every pixel centre; pixels where it is not smooth (near the lit
    spot, where the surface seen changes, or where the value differs from a
    neighbour by more than ``edge_tol``) are then replaced by the mean of
    ``ss_halo^2`` sub-pixel rays. The trail and the directly seen spot are averaged
    over ``ss_trail^2`` rays in the pixels near the beam (:func:`beam_footprint`;
    elsewhere both are below ``exp(-32)`` of their peak).
    """
    H, W = camera.height, camera.width
    halo = np.zeros((H, W), np.float64)
    surf = np.zeros((H, W), np.int64)
    trail = np.zeros((H, W), np.float64)
    m = geo.body.material
    lobe = Lobe(m.rho_d, m.rho_g, m.exponent)
    off_t = subpixel_offsets(settings.ss_trail)
    near = beam_footprint(camera, geo, scene)

    def _halo(uv):
        o, d, sn, sf, pid = view_rays(camera, uv, scene, surfaces)
        h = halo_radiance(o, d, sn, sf, geo.spot, geo.normal, geo.direction,
                          geo.power_at_spot, lobe, medium, surfaces, settings.n_nodes)
        return h, pid

    stride = settings.halo_stride or _auto_stride(camera, geo.spot)
    exact = np.ones((H, W), bool)
    if stride > 1:
        exact = _coarse_halo(camera, geo, settings, stride, _halo, halo, surf)
    for r0 in range(0, H, settings.tile_rows):
        r1 = min(H, r0 + settings.tile_rows)
        vv, uu = np.mgrid[r0:r1, 0:W].astype(np.float64)
        base = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        sel = np.flatnonzero(exact[r0:r1].ravel())
        if sel.size:
            h, pid = _halo(base[sel])
            halo[r0:r1].reshape(-1)[sel] = h
            surf[r0:r1].reshape(-1)[sel] = pid
        idx = np.nonzero(near[r0:r1].ravel())[0]
        if idx.size:
            uv = (base[idx, None, :] + off_t[None]).reshape(-1, 2)
            o, d, sn, sf, pid = view_rays(camera, uv, scene, surfaces)
            tr = trail_radiance(o, d, sn, sf, geo.segments, medium)
            tr += _direct_spot(scene, geo, lobe, medium, o, d, sn, sf, pid, surfaces)
            trail[r0:r1].reshape(-1)[idx] = tr.reshape(idx.size, -1).mean(axis=1)
        if progress is not None:
            progress(r1 - r0)
    if settings.ss_halo > 1:
        flag = _rough_pixels(halo, surf, settings.edge_tol)
        uv0 = camera.project(geo.spot)
        if np.isfinite(uv0).all():
            vv, uu = np.mgrid[0:H, 0:W]
            flag |= np.hypot(uu - uv0[0], vv - uv0[1]) < settings.spot_radius_px
        idx = np.flatnonzero(flag)
        off_h = subpixel_offsets(settings.ss_halo)
        step = max(1, settings.tile_rows * W // off_h.shape[0])
        flat = halo.reshape(-1)
        for k in range(0, idx.size, step):
            sub = idx[k : k + step]
            base = np.stack([sub % W, sub // W], axis=-1).astype(np.float64)
            h, _ = _halo((base[:, None, :] + off_h[None]).reshape(-1, 2))
            flat[sub] = h.reshape(sub.size, -1).mean(axis=1)
    if settings.double_scattering is True or (
            settings.double_scattering == "auto"
            and _double_share(scene, camera, geo, surfaces, medium, lobe,
                              max(1, halo.shape[1] // max(settings.double_probe, 1)), halo) >= REL_FLOOR):
        halo += _double_halo(scene, camera, geo, surfaces, medium, lobe, settings.double_stride,
                             surf)
    return (halo + trail).astype(np.float32)


def _grid_lines(n: int, stride: int) -> np.ndarray:
    """``0, stride, 2 stride, ...`` and the last index ``n - 1``."""
    g = np.arange(0, n, max(1, stride))
    return g if g[-1] == n - 1 else np.append(g, n - 1)


def _grid_rays(scene, camera, surfaces, shape: tuple[int, int], stride: int):
    """The grid of every ``stride``-th pixel (and the last row / column): its rows, its
    columns and the view rays of its pixels in row-major order (:func:`view_rays`)."""
    rows, cols = _grid_lines(shape[0], stride), _grid_lines(shape[1], stride)
    vv, uu = np.meshgrid(rows.astype(float), cols.astype(float), indexing="ij")
    return rows, cols, view_rays(camera, np.stack([uu.ravel(), vv.ravel()], -1), scene, surfaces)


def _double_share(scene, camera, geo, surfaces, medium, lobe, stride, halo) -> float:
    """The light scattered twice over the single-scattered ``halo`` on every ``stride``-th
    pixel whose view ray meets no surface and passes within ``HALO_RADIUS_MM`` of the spot
    (their centre rays): the fit's pixels (it leaves the object masks out)."""
    from ..physics.double import double_radiance

    rows, cols, (o, d, sn, sf, pid) = _grid_rays(scene, camera, surfaces, halo.shape, stride)
    vv, uu = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
    # the rays' closest approach to the spot: within the fit's radius about it
    s_c = np.clip(np.einsum("ij,ij->i", geo.spot[None, :] - o, d), sn, sf)
    near = np.linalg.norm(o + s_c[:, None] * d - geo.spot[None, :], axis=1) <= HALO_RADIUS_MM
    free = (np.asarray(pid) < 0) & near
    if not free.any():
        return 0.0
    val = double_radiance(o[free], d[free], sn[free], sf[free], geo.spot, geo.normal, geo.direction,
                          geo.power_at_spot, lobe, medium, surfaces, scene.box)
    single = float(np.sum(halo[vv[free], uu[free]]))
    return float(np.sum(val)) / single if single > 0 else 0.0


def _double_halo(scene, camera, geo, surfaces, medium, lobe, stride, surf) -> np.ndarray:
    """The double-scattered halo ``(H, W)``: exact on a grid of every ``stride``-th pixel
    (and the last row / column), bilinear in between over the cell's corners that see the
    same surface as the pixel (``surf``; all four where none does), so that the values of
    a silhouette's two sides are not mixed."""
    from ..physics.double import double_radiance

    H, W = surf.shape
    rows, cols, (o, d, sn, sf, pid) = _grid_rays(scene, camera, surfaces, surf.shape, stride)
    val = double_radiance(o, d, sn, sf, geo.spot, geo.normal, geo.direction, geo.power_at_spot,
                          lobe, medium, surfaces, scene.box).reshape(rows.size, cols.size)
    gpid = pid.reshape(rows.size, cols.size)
    ir = np.clip(np.searchsorted(rows, np.arange(H), side="right") - 1, 0, rows.size - 2)
    ic = np.clip(np.searchsorted(cols, np.arange(W), side="right") - 1, 0, cols.size - 2)
    fr = (np.arange(H) - rows[ir]) / (rows[ir + 1] - rows[ir])
    fc = (np.arange(W) - cols[ic]) / (cols[ic + 1] - cols[ic])
    num = np.zeros((H, W))
    den = np.zeros((H, W))
    num_all = np.zeros((H, W))
    for dr, wr in ((0, 1.0 - fr), (1, fr)):
        for dc, wc in ((0, 1.0 - fc), (1, fc)):
            w = wr[:, None] * wc[None, :]
            v = val[(ir + dr)[:, None], (ic + dc)[None, :]]
            same = gpid[(ir + dr)[:, None], (ic + dc)[None, :]] == surf
            num_all += w * v
            num += np.where(same, w * v, 0.0)
            den += np.where(same, w, 0.0)
    return np.where(den > 1e-9, num / np.maximum(den, 1e-300), num_all)


def _auto_stride(camera: Camera, spot: np.ndarray) -> int:
    """Halo grid stride: 4 for pixels finer than 0.1 mm (4948 px over 341 mm), 2 below 0.2 mm."""
    px_per_mm = float(camera.image_length(spot, 1.0))
    if not np.isfinite(px_per_mm):
        px_per_mm = 0.0
    return 4 if px_per_mm > 10.0 else 2 if px_per_mm > 5.0 else 1


def _coarse_halo(camera, geo, settings, stride, halo_fn, halo, surf) -> np.ndarray:
    """Halo on a grid of every ``stride``-th pixel, bilinearly interpolated in between.

    Fills ``halo``/``surf`` and returns the pixels that still need an exact value:
    those in a coarse cell that is not smooth (:func:`_rough_pixels` on the coarse
    grid, or within ``8 * stride`` px of the spot, where 1/D varies fastest), and
    the pixels beyond the last grid line.
    """
    from scipy.ndimage import map_coordinates

    H, W = halo.shape
    rows = np.arange(0, H, stride)
    cols = np.arange(0, W, stride)
    ch = np.empty((rows.size, cols.size))
    cs = np.empty((rows.size, cols.size), np.int64)
    block = max(1, settings.tile_rows // stride)
    for i0 in range(0, rows.size, block):
        rr = rows[i0 : i0 + block]
        vv, uu = np.meshgrid(rr.astype(float), cols.astype(float), indexing="ij")
        h, pid = halo_fn(np.stack([uu.ravel(), vv.ravel()], -1))
        ch[i0 : i0 + rr.size] = h.reshape(rr.size, cols.size)
        cs[i0 : i0 + rr.size] = pid.reshape(rr.size, cols.size)
    rough = _rough_pixels(ch, cs, settings.edge_tol / 4)
    rough = cv2.dilate(rough.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    vv, uu = np.mgrid[0:H, 0:W]
    halo[:] = map_coordinates(ch, [vv / stride, uu / stride], order=1, mode="nearest")
    surf[:] = cs[np.minimum(vv // stride, rows.size - 1), np.minimum(uu // stride, cols.size - 1)]
    exact = rough[np.minimum(vv // stride, rows.size - 1), np.minimum(uu // stride, cols.size - 1)]
    exact |= (vv > rows[-1]) | (uu > cols[-1])
    uv0 = camera.project(geo.spot)
    if np.isfinite(uv0).all():
        exact |= np.hypot(uu - uv0[0], vv - uv0[1]) < 8 * stride * max(1.0, settings.spot_radius_px
                                                                       / 6.0) * 3
    return exact


def _rough_pixels(img: np.ndarray, surf: np.ndarray, tol: float) -> np.ndarray:
    """Pixels whose 4-neighbours differ in surface id or by more than ``tol`` relative."""
    flag = np.zeros(img.shape, bool)
    a = np.log(np.maximum(img, 1e-300))
    for axis in (0, 1):
        n = img.shape[axis]
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis] = slice(0, n - 1)
        hi[axis] = slice(1, n)
        lo, hi = tuple(lo), tuple(hi)
        diff = (np.abs(a[hi] - a[lo]) > tol) | (surf[hi] != surf[lo])
        diff |= (img[hi] > 0) != (img[lo] > 0)
        flag[lo] |= diff
        flag[hi] |= diff
    return flag


def _direct_spot(scene, geo, lobe, medium, o, d, sn, sf, pid, surfaces=None) -> np.ndarray:
    """Radiance of the lit spot where a view ray sees it (``L = f E``, attenuated).

    The spot's footprint (a few beam radii) may spread over several triangles of a
    mesh: a view ray sees it on any primitive of the spot's body group, not only on
    the primitive the beam axis hit.
    """
    out = np.zeros(o.shape[0])
    same = pid == geo.spot_pid
    if surfaces is not None and 0 <= geo.spot_pid < surfaces.n_polys:
        group = surfaces.poly_group[geo.spot_pid]
        if group >= 0:
            is_poly = (pid >= 0) & (pid < surfaces.n_polys)
            same |= is_poly & (surfaces.poly_group[np.where(is_poly, pid, 0)] == group)
    sel = np.nonzero(same)[0]
    if not sel.size:
        return out
    x = o[sel] + sf[sel, None] * d[sel]
    wo = -d[sel]
    keep = (np.linalg.norm(x - geo.spot, axis=1) < 8 * scene.beam_radius) & (wo @ geo.normal > 0)
    sel, x, wo = sel[keep], x[keep], wo[keep]
    if sel.size:
        E = spot_irradiance(x, geo.origin, geo.direction, geo.power_at_spot,
                            scene.beam_radius / 2, geo.normal)
        L = lobe.evaluate(geo.normal, geo.direction, wo) * E
        out[sel] = L * np.exp(-medium.sigma_t * (sf[sel] - sn[sel]))
    return out


def outline_points(surfaces: Surfaces, prim_body: list[int], keep: np.ndarray,
                    n: int = 64) -> np.ndarray:
    """Points ``(N, 3)`` on the outlines of every primitive whose body is kept
    (``keep[body]``): a polygon's edges, a disk's rim, and the edges of a sphere's (or
    cap's) bounding box, ``n`` points to an edge or rim; empty when there is none.

    A ray that meets such a primitive but not its inside (a polygon's or disk's face,
    the box's inside) touches that outline: a ray tangent to a convex shape touches its
    boundary, which for a flat one is its edge. The image of the primitive is therefore
    bounded by the image of its outline.
    """
    P, D = surfaces.n_polys, surfaces.n_disks
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = [np.zeros((0, 3))]
    for pid, b in enumerate(prim_body):
        if not keep[b]:
            continue
        if pid < P:
            v = surfaces.polys[pid, : int(surfaces.poly_nv[pid])]
            pts += [v[i] + s * (v[(i + 1) % len(v)] - v[i]) for i in range(len(v))]
        elif pid < P + D:
            c, nrm, r = surfaces.disks[pid - P, :3], surfaces.disks[pid - P, 3:6], surfaces.disks[pid - P, 6]
            e1 = np.cross(nrm, [1.0, 0, 0] if abs(nrm[0]) < 0.9 else [0, 1.0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(nrm, e1)
            a = np.linspace(0.0, 2 * np.pi, 4 * n)[:, None]
            pts.append(c + r * (np.cos(a) * e1 + np.sin(a) * e2))
        else:
            c, r = surfaces.spheres[pid - P - D, :3], surfaces.spheres[pid - P - D, 3]
            lo, hi = c - r, c + r
            corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                                for i in (0, 1) for j in (0, 1) for k in (0, 1)])
            pts += [corners[i] + s * (corners[j] - corners[i])
                    for i in range(8) for j in range(i + 1, 8)
                    if int(np.sum(corners[i] != corners[j])) == 1]
    return np.concatenate(pts)


def outline_image_bounds(camera: Camera, pts: np.ndarray, margin_px: float = 4.0
                          ) -> tuple[int, int, int, int] | None:
    """Pixel rows ``r0:r1`` and columns ``c0:c1`` (half-open, clipped to the image) that
    hold the image of the outline points ``pts`` (projected through the wall, with
    distortion), widened by ``margin_px`` (the curve between the points) and the pixel's
    half-width; None when that is outside the image."""
    if not len(pts):
        return None
    uv = camera.project(pts)
    if not np.isfinite(uv).all():
        return 0, camera.height, 0, camera.width  # behind a pinhole: no bound
    pad = margin_px + 0.5
    c0 = max(0, int(np.floor(uv[:, 0].min() - pad)))
    c1 = min(camera.width, int(np.ceil(uv[:, 0].max() + pad)) + 1)
    r0 = max(0, int(np.floor(uv[:, 1].min() - pad)))
    r1 = min(camera.height, int(np.ceil(uv[:, 1].max() + pad)) + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    return r0, r1, c0, c1


def object_masks(scene: Scene, camera: Camera, surfaces: Surfaces, prim_body: list[int],
                 roles=("target",), ss: int = 4, cull: bool = True) -> np.ndarray:
    """Boolean ``(H, W)``: pixels where any sub-pixel ray hits a body of the given roles.

    With ``cull`` only the pixels within the bounds of those bodies' image are traced
    (:func:`outline_points`, :func:`outline_image_bounds`; no other pixel's ray can
    meet them): the same mask, for less work.
    """
    H, W = camera.height, camera.width
    out = np.zeros((H, W), bool)
    keep = np.array([b.role in roles for b in scene.bodies] + [False])
    body_role = np.array([keep[b] for b in prim_body] + [False])
    rows, cols = (0, H), (0, W)
    if cull:
        bounds = outline_image_bounds(camera, outline_points(surfaces, prim_body, keep))
        if bounds is None:
            return out
        rows, cols = bounds[:2], bounds[2:]
    off = subpixel_offsets(ss)
    for r0 in range(rows[0], rows[1], 128):
        r1 = min(rows[1], r0 + 128)
        vv, uu = np.mgrid[r0:r1, cols[0]:cols[1]].astype(np.float64)
        base = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        # a pixel whose first sub-pixel ray hits is in the mask; the others' rest decide
        hit = body_role[view_rays(camera, base + off[0], scene, surfaces)[4]]  # pid -1: False
        rest = np.flatnonzero(~hit)
        if rest.size and len(off) > 1:
            uv = (base[rest, None, :] + off[None, 1:]).reshape(-1, 2)
            pid = view_rays(camera, uv, scene, surfaces)[4]
            hit[rest] = body_role[pid].reshape(rest.size, len(off) - 1).any(axis=1)
        out[r0:r1, cols[0]:cols[1]] = hit.reshape(r1 - r0, cols[1] - cols[0])
    return out


def _normals_at(surfaces: Surfaces, pid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Unit normals ``(N, 3)`` of primitives ``pid`` at points ``x`` (vectorised)."""
    n = np.zeros_like(x)
    P, D = surfaces.n_polys, surfaces.n_disks
    if P:
        p = surfaces.polys
        last = p[np.arange(P), surfaces.poly_nv - 1]
        pn = np.cross(p[:, 1] - p[:, 0], last - p[:, 0])
        pn /= np.linalg.norm(pn, axis=1, keepdims=True)
        m = pid < P
        n[m] = pn[pid[m]]
    if D:
        m = (pid >= P) & (pid < P + D)
        n[m] = surfaces.disks[pid[m] - P, 3:6]
    if surfaces.n_spheres:
        m = pid >= P + D
        c = surfaces.spheres[pid[m] - P - D, :3]
        v = x[m] - c
        n[m] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return n


def room_light(scene: Scene, camera: Camera, surfaces: Surfaces, prim_body: list[int],
               with_objects: bool) -> np.ndarray:
    """Bright room-light image (background or foreground), arbitrary linear units.

    A uniformly lit tank seen against a bright backdrop (radiance ``room_light``);
    a body reflects ``albedo * room_light * (0.35 + 0.65 |n . d|)``. Room light
    images are only used for background subtraction, so this simple shading is
    enough.
    """
    H, W = camera.height, camera.width
    if not with_objects:
        return np.full((H, W), np.float32(scene.room_light), np.float32)
    img = np.empty((H, W))
    albedo = np.array([scene.bodies[b].material.albedo_room for b in prim_body] + [1.0])
    for r0 in range(0, H, 128):
        r1 = min(H, r0 + 128)
        vv, uu = np.mgrid[r0:r1, 0:W].astype(np.float64)
        uv = np.stack([uu.ravel(), vv.ravel()], axis=-1)
        o, d, sn, sf, pid = view_rays(camera, uv, scene, surfaces)
        val = np.full(uv.shape[0], scene.room_light)
        hit = np.nonzero(pid >= 0)[0]
        x = o[hit] + sf[hit, None] * d[hit]
        n = _normals_at(surfaces, pid[hit], x)
        shade = 0.35 + 0.65 * np.abs(np.sum(n * d[hit], axis=1))
        val[hit] = albedo[pid[hit]] * scene.room_light * shade
        img[r0:r1] = val.reshape(r1 - r0, W)
    return img.astype(np.float32)


def check_materials(scene: Scene) -> None:
    """Refuse the materials that this renderer does not render (the microfacet models).

    Raises
    ------
    SceneError
        Naming the first body whose ``material.model`` is a microfacet model.
    """
    for i, body in enumerate(scene.bodies):
        if body.material.microfacet:
            raise SceneError(f"bodies[{i}] ({body.name!r}).material.model: {body.material.model!r} "
                             "is rendered only by the Mitsuba renderer (--renderer mitsuba); "
                             "ours renders model 'blinn-phong'")


def check_scene(scene: Scene, own_materials: bool = True
                ) -> tuple[Surfaces, list[int], Medium, list[Camera]]:
    """Validate the geometry of a scene (cameras see the tank, beams hit targets).

    ``own_materials``: also refuse materials that our renderer does not render
    (:func:`check_materials`); the Mitsuba renderer checks its own.
    """
    if own_materials:
        check_materials(scene)
    medium = scene.medium.medium()
    surfaces, prim_body = pack_surfaces(scene)
    cams = []
    for i, cs in enumerate(scene.cameras):
        try:
            cam = cs.camera()
            if scene.refraction:
                t = scene.tank
                cam = attach_wall(cam, t.min, t.max, t.wall_thickness, t.n_wall, t.n_medium)
        except ValueError as e:
            raise SceneError(f"cameras[{i}] ({cs.name}): {e}") from None
        vv, uu = np.mgrid[0 : cam.height : complex(0, 17), 0 : cam.width : complex(0, 17)]
        o, d = cam.rays(np.stack([uu.ravel(), vv.ravel()], -1))
        sn, sf = box_intervals(o, d, *scene.box)
        if not np.any(sf > sn):
            raise SceneError(f"cameras[{i}] ({cs.name}): does not see the tank")
        cams.append(cam)
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise SceneError("cameras: names must be unique")
    ids = [s.id for s in scene.shots]
    if len(set(ids)) != len(ids):
        raise SceneError("shots: ids must be unique")
    if not any(b.role == "target" for b in scene.bodies):
        raise SceneError("bodies: no target")
    for shot in scene.shots:
        for b in range(len(shot.beam_list())):
            trace_shot(scene, shot, surfaces, prim_body, medium, b)
    return surfaces, prim_body, medium, cams
