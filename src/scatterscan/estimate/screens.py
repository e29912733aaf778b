"""Occluders (screens) inferred from the object masks, for the model fit.

When the lit spot is hidden from a camera, something in that camera's mask hides
it, and that something also blocks the reflected light on its way into the
medium. Its shape is unknown, but it lies inside the visual hull of the masks
(the points that project into every camera's mask). We model it by the hull's
face seen by that camera: along each view ray of the mask, the first point that
lies inside every other camera's mask (and inside the tank). For black sheets
in front of the object this face is the sheet itself.

The face is a height field over the mask. When it is planar (90 % of its points
within 1 mm of a robustly fitted plane, the usual case of a sheet) it becomes a
polygon outline on that plane, triangulated; otherwise a coarse triangle mesh of
the height field (slower: every triangle is a blocker).
"""

from __future__ import annotations

import copy
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np
from numpy.typing import NDArray

from ..geometry.camera import Camera
from ..geometry.primitives import Surfaces, box_intervals
from ..io.hdr import as_radiance

__all__ = ["Screens", "hull_face_points", "screen_faces", "screens_from_masks", "spot_hidden"]

#: Outward offset of face outlines (px): half a pixel takes the contour of pixel centres to
#: the pixel edges.
OFFSET_PX = 0.5


def _inside_masks(X: NDArray, cams: list[Camera], masks: list[NDArray]) -> NDArray:
    ok = np.ones(X.shape[:-1], bool)
    for cam, m in zip(cams, masks, strict=True):
        uv = np.round(cam.project(X))
        good = np.isfinite(uv).all(-1)
        uv = np.where(good[..., None], uv, -1).astype(np.int64)
        inb = good & (uv[..., 0] >= 0) & (uv[..., 0] < cam.width) & (uv[..., 1] >= 0) \
            & (uv[..., 1] < cam.height)
        hit = np.zeros(X.shape[:-1], bool)
        hit[inb] = m[uv[inb][:, 1], uv[inb][:, 0]]
        ok &= hit
    return ok


def hull_face_points(cam: Camera, mask: NDArray, others: list[Camera], other_masks: list[NDArray],
                     box, stride_px: int = 4, step_mm: float = 2.0):
    """Depth of the visual hull's face seen by ``cam`` on a pixel grid of its mask.

    Returns
    -------
    uv : (N, 2) ndarray
        Grid pixels of the mask where the hull was found.
    X : (N, 3) ndarray
        The face point of each, mm.
    """
    vv, uu = np.mgrid[0 : cam.height : stride_px, 0 : cam.width : stride_px]
    sel = mask[vv, uu]
    uv = np.stack([uu[sel], vv[sel]], -1).astype(np.float64)
    if uv.size == 0:
        return uv, np.zeros((0, 3))
    o, d = cam.rays(uv)
    sn, sf = box_intervals(o, d, *box)
    n_steps = int(np.ceil(np.max(sf - sn) / step_mm)) + 1
    found = np.full(uv.shape[0], np.nan)
    for k0 in range(0, n_steps, 64):
        ks = np.arange(k0, min(n_steps, k0 + 64))
        s = sn[:, None] + ks[None, :] * step_mm
        todo = np.isnan(found)
        if not todo.any():
            break
        X = o[todo, None, :] + s[todo, :, None] * d[todo, None, :]
        inside = _inside_masks(X, others, other_masks) & (s[todo] <= sf[todo, None])
        first = np.where(inside.any(1), np.argmax(inside, axis=1), -1)
        idx = np.flatnonzero(todo)
        hit = first >= 0
        found[idx[hit]] = s[todo][hit, first[hit]]
    ok = np.isfinite(found)
    uv, o, d, sn, found = uv[ok], o[ok], d[ok], sn[ok], found[ok]
    # bisection between the last point outside and the first inside (to step/256)
    lo = np.maximum(found - step_mm, sn)
    hi = found.copy()
    for _ in range(8):
        mid = 0.5 * (lo + hi)
        ins = _inside_masks(o + mid[:, None] * d, others, other_masks)
        hi = np.where(ins, mid, hi)
        lo = np.where(ins, lo, mid)
    return uv, o + hi[:, None] * d


def _ear_clip(poly: NDArray) -> list[tuple[int, int, int]]:
    """Triangulate a simple 2D polygon (ear clipping); returns vertex index triples."""
    idx = list(range(len(poly)))
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sign = 1.0 if area > 0 else -1.0
    tris = []

    def cross(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    guard = 0
    while len(idx) > 3 and guard < 10000:
        guard += 1
        n = len(idx)
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if sign * cross(a, b, c) <= 0:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = poly[j]
                if (sign * cross(a, b, p) >= 0 and sign * cross(b, c, p) >= 0
                        and sign * cross(c, a, p) >= 0):
                    inside = True
                    break
            if inside:
                continue
            tris.append((i0, i1, i2))
            idx.pop(k)
            break
        else:
            break
    if len(idx) == 3:
        tris.append(tuple(idx))
    return tris


def _offset_polygon(poly: NDArray, dist: float) -> NDArray:
    """Move each vertex of a simple polygon ``dist`` px outward along its corner bisector."""
    n = len(poly)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sgn = 1.0 if area > 0 else -1.0
    out = poly.copy()
    for i in range(n):
        a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
        e1 = (b - a) / max(np.linalg.norm(b - a), 1e-12)
        e2 = (c - b) / max(np.linalg.norm(c - b), 1e-12)
        n1 = sgn * np.array([e1[1], -e1[0]])
        n2 = sgn * np.array([e2[1], -e2[0]])
        m = n1 + n2
        nm = np.linalg.norm(m)
        if nm < 1e-9:
            continue
        m /= nm
        cosh = max(float(m @ n1), 0.2)
        out[i] = b + dist / cosh * m
    return out


def _face_polygons(cam: Camera, mask: NDArray, uv: NDArray, X: NDArray, stride_px: int,
                   others: list[Camera], other_masks: list[NDArray]):
    """Faces of one camera: planar outlines ``[(P3 (k,3), tris, n, c)]`` and curved triangles.

    A planar face's region is the mask's pixels about the grid points on the plane (a
    ``stride_px`` grid), less the pixels near its edge where the hull is not on the
    plane (:func:`_on_plane`): there the grid's spacing would let the region spill
    into a neighbouring part of the mask at another depth, e.g. the top of the object
    seen above a sheet."""
    if X.shape[0] < 10:
        return [], []
    # robust plane: refit on the points within 1 mm (ragged mask edges give outliers)
    inl = np.ones(X.shape[0], bool)
    for _ in range(4):
        c = X[inl].mean(0)
        _, _, vt = np.linalg.svd(X[inl] - c, full_matrices=False)
        n = vt[-1]
        inl = np.abs((X - c) @ n) < 1.0
        if inl.sum() < 10:
            break
    rms = float(np.sqrt(np.mean(((X[inl] - c) @ n) ** 2))) if inl.sum() >= 10 else np.inf
    faces, tris = [], []
    if rms < 1.0 and inl.mean() > 0.9:
        uv = uv[inl]
        # planar: outline of the face region on the plane
        # the mask's pixels within a grid step of a grid point on the plane (a full
        # square about each: 9 points of a smaller one left rows out, and the face's edge
        # fell up to 2 px inside the mask's)
        region = np.zeros(mask.shape, np.uint8)
        ui = uv.astype(int)
        half = stride_px
        region[ui[:, 1], ui[:, 0]] = 1
        region = cv2.dilate(region, np.ones((2 * half + 1, 2 * half + 1), np.uint8))
        region &= mask.astype(np.uint8)
        region = cv2.morphologyEx(region, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        # the pixels within reach of the region's edge (those the square may have added
        # beyond the plane's part of the mask: up to ``half`` px from a grid point on the
        # plane), each tested
        edge_px = half + 2
        inner = cv2.erode(region, cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * edge_px + 1, 2 * edge_px + 1)))
        rows, cols = np.nonzero(region & (1 - inner))
        if rows.size:
            pix = np.stack([cols, rows], -1).astype(np.float64)
            off = ~_on_plane(cam, pix, c, n, others, other_masks)
            region[rows[off], cols[off]] = 0
        contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for cnt in contours:
            if cv2.contourArea(cnt) < 4 * stride_px**2:
                continue
            poly = cv2.approxPolyDP(cnt, 1.5, True).reshape(-1, 2).astype(np.float64)
            if len(poly) < 3:
                continue
            poly = _offset_polygon(poly, OFFSET_PX)  # contour at pixel centres -> pixel edges
            o, d = cam.rays(poly)
            s = ((c - o) @ n) / (d @ n)
            faces.append((o + s[:, None] * d, _ear_clip(poly), n, float(n @ c)))
        return faces, tris
    # curved face: coarse mesh of the height field
    step = 4 * stride_px
    lut = {(int(a), int(b)): k for k, (a, b) in enumerate(uv)}
    for (a, b), k in lut.items():
        if a % step or b % step:
            continue
        k1 = lut.get((a + step, b))
        k2 = lut.get((a, b + step))
        k3 = lut.get((a + step, b + step))
        if k1 is not None and k2 is not None:
            tris.append(X[[k, k1, k2]])
        if k1 is not None and k2 is not None and k3 is not None:
            tris.append(X[[k1, k3, k2]])
    return faces, tris


def _on_plane(cam: Camera, uv: NDArray, c: NDArray, n: NDArray, others: list[Camera],
              other_masks: list[NDArray], depth_mm: float = 1.0) -> NDArray:
    """Whether the hull is on the plane ``(x - c) . n = 0`` at the pixels ``uv``: the
    point ``depth_mm`` beyond the plane along each pixel's ray lies inside every other
    camera's mask. (The plane's own point lies on those masks' edges: a hull face is
    where the rays enter the other cameras' silhouettes.) Where the object behind the
    face's part of the mask is elsewhere, e.g. far behind a sheet, it does not."""
    o, d = cam.rays(uv)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((c - o) @ n) / (d @ n)
    X = o + (s + depth_mm)[:, None] * d
    ok = np.isfinite(X).all(-1)
    out = np.zeros(uv.shape[0], bool)
    out[ok] = _inside_masks(X[ok], others, other_masks)
    return out


def close_seams(faces, tol_mm: float = 2.0, overlap_mm: float = 0.5) -> None:
    """Where a face's corner lies within ``tol_mm`` of another face's plane, push it across.

    Two hull faces meet along an edge; pixel quantisation leaves a slit between their
    outlines through which light would leak. Each such corner moves within its own
    plane until it is ``overlap_mm`` past the other plane (on the side away from its
    own face's centre; a corner already that far past stays); corners far from every
    other face (the outer edges that set the shadows) do not move.
    """
    for i, (P, _, n_a, _) in enumerate(faces):
        centre = P.mean(0)
        for j, (Q, _, n_b, c_b) in enumerate(faces):
            if i == j or abs(float(n_a @ n_b)) > 0.98:
                continue
            lo, hi = Q.min(0) - tol_mm, Q.max(0) + tol_mm
            u = n_b - (n_b @ n_a) * n_a  # in-plane direction of a towards b's normal
            un = np.linalg.norm(u)
            if un < 1e-6:
                continue
            u /= un
            # the face's side of b's plane (its centre's); past the plane is the other side
            side = 1.0 if float(centre @ n_b - c_b) >= 0 else -1.0
            for k in range(len(P)):
                h = float(P[k] @ n_b - c_b)
                if abs(h) < tol_mm and np.all(P[k] >= lo) and np.all(P[k] <= hi) \
                        and -side * h < overlap_mm:
                    # along u the distance to b's plane changes by u . n_b per mm
                    P[k] = P[k] + (-side * overlap_mm - h) / float(u @ n_b) * u


@dataclass(frozen=True)
class Screens:
    """The blockers inferred from the masks, with the camera whose hull face each is.

    The masks fix a face's outline in its camera's image, not its depth: the visual hull
    only bounds an occluder (and a hull cut by the other cameras' image frames puts the
    face at a frame's edge). :meth:`shifted` moves each camera's face along that camera's
    rays, which keeps its outline in the image and so the spot hidden, for a fit of the
    depth to the shadow the occluder casts on the halo.

    Attributes
    ----------
    surfaces : Surfaces
        Triangles (``poly_nv = 3``).
    owner : (P,) int ndarray
        Per triangle, the index (into :attr:`cameras`) of the camera whose face it is.
    cameras : list of Camera
    """

    surfaces: Surfaces
    owner: NDArray[np.int64]
    cameras: list[Camera]

    def faces(self) -> list[int]:
        """The indices of the cameras that have a face."""
        return sorted({int(k) for k in self.owner})

    def shifted(self, offsets_mm: Sequence[float]) -> Surfaces:
        """The triangles with camera ``i``'s moved ``offsets_mm[i]`` along that camera's ray
        through each vertex (away from the camera where positive)."""
        polys = self.surfaces.polys.copy()
        for i, cam in enumerate(self.cameras):
            sel = self.owner == i
            if not sel.any() or offsets_mm[i] == 0:
                continue
            X = polys[sel].reshape(-1, 3)
            _, d = cam.rays(cam.project(X))
            polys[sel] = (X + float(offsets_mm[i]) * d).reshape(-1, 4, 3)
        s = self.surfaces
        return Surfaces(polys, s.poly_nv, s.poly_group, s.groups, s.disks, s.spheres)

    def depth_range(self, i: int, point: NDArray, box, margin_mm: float) -> tuple[float, float]:
        """The offsets of camera ``i``'s face that keep every vertex inside ``box`` and the
        face ``margin_mm`` in front of ``point`` (the spot it hides) along the camera's ray
        through ``point``."""
        X = self.surfaces.polys[self.owner == i, :3].reshape(-1, 3)
        cam = self.cameras[i]
        _, d = cam.rays(cam.project(X))
        lo_b, hi_b = np.asarray(box[0], float), np.asarray(box[1], float)
        # how far each vertex may move along its ray, and back along it, inside the box
        lo = -float(np.min(box_intervals(X, -d, lo_b, hi_b)[1]))
        hi = float(np.min(box_intervals(X, d, lo_b, hi_b)[1]))
        o, dp = cam.rays(cam.project(np.asarray(point, float)[None]))
        n = np.cross(X[1] - X[0], X[2] - X[0])
        denom = float(dp[0] @ n)
        if abs(denom) > 1e-12:  # the face's plane along the spot's ray, then the spot's
            s_face = float((X[0] - o[0]) @ n) / denom
            s_point = float((np.asarray(point, float) - o[0]) @ dp[0])
            hi = min(hi, s_point - s_face - margin_mm)
        return min(lo, 0.0), max(hi, 0.0)


def screens_from_masks(cams: list[Camera], masks: list[NDArray], hidden: list[bool], box,
                       stride_px: int | None = None, margins_px: list[int] | None = None
                       ) -> tuple[Surfaces, list[dict]]:
    """Blockers of reflected light: the hull faces seen by the cameras where the spot is
    hidden (:func:`screen_faces`'s triangles)."""
    screens, info = screen_faces(cams, masks, hidden, box, stride_px, margins_px)
    return screens.surfaces, info


def screen_faces(cams: list[Camera], masks: list[NDArray], hidden: list[bool], box,
                 stride_px: int | None = None, margins_px: list[int] | None = None
                 ) -> tuple[Screens, list[dict]]:
    """Blockers of reflected light: the hull faces seen by the cameras where the spot is hidden.

    ``margins_px``: how much each mask was dilated beyond the object (a generous mask
    is right for excluding pixels, but the blockers' edges set the shadow edges, so
    the masks are eroded back by that much first). ``stride_px``: the grid of each
    camera's mask on which the hull's depth is found (default: 4 px per 1024 px of the
    camera's width, at least 4: the same grid on the scene at every resolution; a planar
    face's edges are then refined pixel by pixel).

    The scan's masks are the same for every shot, so the result of the last few calls
    is kept (per process, by the content of the cameras, masks and arguments): the
    shots after the first get it at the cost of hashing their masks.

    Returns
    -------
    screens : Screens
    info : list of dict
        Per camera: number of triangles, planarity.
    """
    key = _screens_key(cams, masks, hidden, box, stride_px, margins_px)
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            screens, info = _CACHE[key]
            return screens, copy.deepcopy(info)
    screens, info = _screens_from_masks(cams, masks, hidden, box, stride_px, margins_px)
    with _CACHE_LOCK:
        _CACHE[key] = (screens, copy.deepcopy(info))
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return screens, info


#: screens of the last calls of :func:`screen_faces`, by :func:`_screens_key`
_CACHE: OrderedDict[bytes, tuple[Screens, list[dict]]] = OrderedDict()
_CACHE_SIZE = 4
_CACHE_LOCK = threading.Lock()


def clear_screens_cache() -> None:
    """Forget the kept screens (:func:`screen_faces`)."""
    with _CACHE_LOCK:
        _CACHE.clear()


def cached_screens() -> int:
    """How many results of :func:`screen_faces` are kept."""
    with _CACHE_LOCK:
        return len(_CACHE)


def _screens_key(cams, masks, hidden, box, stride_px, margins_px) -> bytes:
    """A digest of everything :func:`screen_faces` depends on."""
    h = hashlib.blake2b(digest_size=20)
    for cam, m in zip(cams, masks, strict=True):
        h.update(repr((cam.name, cam.model, cam.width, cam.height, cam.wall)).encode())
        for a in (cam.K, cam.R, cam.t, cam.dist):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        m = np.ascontiguousarray(m, bool)
        h.update(repr(m.shape).encode())
        h.update(m.tobytes())
    h.update(repr(([bool(x) for x in hidden], stride_px, margins_px)).encode())
    for b in box:
        h.update(np.ascontiguousarray(b, np.float64).tobytes())
    return h.digest()


def _screens_from_masks(cams, masks, hidden, box, stride_px, margins_px):
    """:func:`screen_faces`, computed."""
    if margins_px is not None:
        masks = [cv2.erode(m.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))).astype(bool) if k > 0 else m
            for m, k in zip(masks, margins_px, strict=True)]
    tris: list[NDArray] = []
    owner: list[int] = []
    faces = []
    face_owner: list[int] = []
    info = []
    for i, cam in enumerate(cams):
        if not hidden[i]:
            info.append({"camera": cam.name, "triangles": 0})
            continue
        others = [c for j, c in enumerate(cams) if j != i]
        om = [m for j, m in enumerate(masks) if j != i]
        stride = int(stride_px) if stride_px else max(4, int(round(4 * cam.width / 1024)))
        uv, X = hull_face_points(cam, masks[i], others, om, box, stride)
        f, t = _face_polygons(cam, masks[i], uv, X, stride, others, om)
        info.append({"camera": cam.name, "planar_faces": len(f), "curved_triangles": len(t),
                     "face_points": int(X.shape[0])})
        faces.extend(f)
        face_owner.extend([i] * len(f))
        tris.extend(t)
        owner.extend([i] * len(t))
    close_seams(faces)
    for (P, tri_idx, _, _), i in zip(faces, face_owner, strict=True):
        for i0, i1, i2 in tri_idx:
            tris.append(P[[i0, i1, i2]])
            owner.append(i)
    polys = np.zeros((len(tris), 4, 3))
    for k, t in enumerate(tris):
        polys[k, :3] = t
        polys[k, 3] = t[2]
    own = np.asarray(owner, np.int64)
    # drop degenerate triangles
    if len(tris):
        area = np.linalg.norm(np.cross(polys[:, 1] - polys[:, 0], polys[:, 2] - polys[:, 0]), axis=1)
        polys, own = polys[area > 1e-6], own[area > 1e-6]
    n = polys.shape[0]
    surfaces = Surfaces(polys, np.full(n, 3, np.int64), np.full(n, -1, np.int64), np.zeros((0, 6)),
                        np.zeros((0, 7)), np.zeros((0, 8)))
    return Screens(surfaces, own, list(cams)), info


def spot_hidden(image: NDArray, mask: NDArray, trail_mask: NDArray, ratio: float = 100.0,
                trail_box: tuple[slice, slice] | None = None) -> bool:
    """Whether the lit spot is hidden: nothing in the mask outshines the trail ``ratio``-fold.

    A directly visible spot is ~1e5 times brighter than the trail; a hidden one
    leaves the mask no brighter than the halo. ``trail_box``: slices that hold every
    pixel of ``trail_mask`` (e.g. :attr:`~scatterscan.detect.trail.Trail2D.mask_slices`);
    the trail's pixels are then looked for there only, and the mask's on its bounding
    box (the same result: a 16 Mpx image is not scanned twice).
    """
    image = np.ascontiguousarray(as_radiance(image))  # float32 or float64, not copied
    mask = np.ascontiguousarray(mask, bool)
    trail_mask = np.ascontiguousarray(trail_mask, bool)
    if trail_box is None:
        band, inside, any_mask = band_and_mask_max(image, mask, trail_mask)
    else:
        band = band_and_mask_max(image[trail_box], mask[trail_box], trail_mask[trail_box])[0]
        x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
        box = (slice(y, y + h), slice(x, x + w))
        _, inside, any_mask = band_and_mask_max(image[box], mask[box], np.zeros((h, w), bool))
    if band.size == 0:
        return True
    trail_level = float(np.percentile(band, 99))
    inside = float(inside) if any_mask else 0.0
    return not inside > ratio * max(trail_level, 1e-300)


@nb.njit(cache=True, nogil=True)
def band_and_mask_max(image: NDArray, mask: NDArray, trail_mask: NDArray):  # pragma: no cover
    """One pass: ``image[trail_mask & ~mask]`` (row-major), ``image[mask].max()`` and
    whether the mask holds a pixel."""
    h, w = image.shape
    n = 0
    for r in range(h):
        for c in range(w):
            if trail_mask[r, c] and not mask[r, c]:
                n += 1
    band = np.empty(n)
    k = 0
    mx = -np.inf
    seen = False
    for r in range(h):
        for c in range(w):
            if mask[r, c]:
                x = image[r, c]
                if np.isnan(x) or (not np.isnan(mx) and (not seen or x > mx)):
                    mx = x  # as np.max: NaN wins
                seen = True
            elif trail_mask[r, c]:
                band[k] = image[r, c]
                k += 1
    return band, mx, seen
