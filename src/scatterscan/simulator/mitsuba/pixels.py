"""Our cameras' pixels as Mitsuba rays, and the pass loop that averages samples per pixel.

The rays come from our camera model (:meth:`scatterscan.geometry.camera.Camera.rays`, in
air, without our wall refraction: Mitsuba's walls refract them), evaluated at the pixel
corners and blended bilinearly inside each pixel. A pixel's value is the mean over its
samples' sub-pixel positions, stratified on an ``n x n`` grid (``n = isqrt(spp)``): the box
filter over the pixel's footprint, as our renderer's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...geometry.camera import Camera

__all__ = ["PixelRays", "pixel_rays", "new_sampler", "sample_rays", "render_pixels"]


@dataclass(frozen=True)
class PixelRays:
    """Rays of a camera at its pixel corners, in air (before any wall), ``(H+1, W+1, 3)``.

    A sample at sub-pixel position ``(fx, fy)`` of pixel ``(row, col)`` gets the bilinear
    blend of its pixel's four corner origins and directions (directions scaled to unit
    depth along the camera axis, so that the blend is exact for orthographic and
    undistorted pinhole cameras, and within ``O(pixel^2)`` of the lens model otherwise).
    """

    width: int
    height: int
    origins: np.ndarray
    directions: np.ndarray


def pixel_rays(camera: Camera) -> PixelRays:
    """:class:`PixelRays` of ``camera`` from its own model (:meth:`Camera.rays`, no wall)."""
    bare = camera.with_wall(None)
    vv, uu = np.mgrid[0 : camera.height + 1, 0 : camera.width + 1].astype(np.float64) - 0.5
    o, d = bare.rays(np.stack([uu, vv], axis=-1))
    depth = d @ bare.axis
    return PixelRays(camera.width, camera.height, o, d / depth[..., None])


def new_sampler(mi, seed: int, n: int):
    """Mitsuba's ``independent`` sampler for ``n`` paths, seeded with ``seed``."""
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed) & 0xFFFFFFFF, n)
    return sampler


def sample_rays(mi, rays: PixelRays, px, fx, fy, r0: int = 0):
    """Mitsuba rays at sub-pixel positions ``(fx, fy)`` in ``[0, 1)^2`` of pixels ``px``
    (row-major indices counted from row ``r0``)."""
    import drjit as dr

    W = rays.width
    co = [mi.Float(rays.origins[..., i].ravel()) for i in range(3)]
    cd = [mi.Float(rays.directions[..., i].ravel()) for i in range(3)]
    row = px // W + r0
    col = px % W
    stride = W + 1
    i00 = row * stride + col
    weights = ((i00, (1 - fx) * (1 - fy)), (i00 + 1, fx * (1 - fy)),
               (i00 + stride, (1 - fx) * fy), (i00 + stride + 1, fx * fy))
    o = [mi.Float(0.0)] * 3
    d = [mi.Float(0.0)] * 3
    for i, w in weights:
        for c in range(3):
            o[c] = o[c] + w * dr.gather(mi.Float, co[c], i)
            d[c] = d[c] + w * dr.gather(mi.Float, cd[c], i)
    return mi.Ray3f(mi.Point3f(*o), dr.normalize(mi.Vector3f(*d)))


def render_pixels(mi, rays: PixelRays, spp: int, wavefront: int, seed: int,
                  trace: Callable, names) -> dict[str, np.ndarray]:
    """Mean over ``spp`` samples per pixel of what ``trace`` collects, per name.

    ``trace(ray, lane, seed, acc)`` traces the samples ``ray`` and adds their values to
    ``acc[name][lane]`` (Mitsuba Float arrays, one entry per sample). Samples are traced
    in passes of at most ``wavefront`` (whole pixels' worth of samples); pass ``i`` gets
    the seed ``seed * 1000003 + i``. Returns ``(H, W)`` float64 images.
    """
    import drjit as dr

    H, W = rays.height, rays.width
    out = {c: np.zeros(H * W) for c in names}
    n = int(math.isqrt(spp))
    block = max(1, min(spp, wavefront // max(1, W * H)))
    rows = max(1, min(H, wavefront // max(1, W * block)))
    pass_id = 0
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        npx = (r1 - r0) * W
        for j0 in range(0, spp, block):
            nb = min(block, spp - j0)
            lanes = npx * nb
            pass_seed = seed * 1000003 + pass_id
            pass_id += 1
            lane = dr.arange(mi.UInt32, lanes)
            px = lane // nb
            j = lane % nb + j0
            u = new_sampler(mi, pass_seed * 64 + 63, lanes).next_2d()
            strat = j < n * n
            fx = dr.select(strat, (mi.Float(j % n) + u.x) / n, u.x)
            fy = dr.select(strat, (mi.Float(j // n) + u.y) / n, u.y)
            ray = sample_rays(mi, rays, px, fx, fy, r0)
            acc = {c: dr.zeros(mi.Float, lanes) for c in names}
            dr.eval(ray, acc)
            trace(ray, lane, pass_seed, acc)
            for c in names:
                img = dr.zeros(mi.Float, npx)
                dr.scatter_reduce(dr.ReduceOp.Add, img, acc[c], px)
                out[c][r0 * W : r1 * W] += np.asarray(img, dtype=np.float64)
    return {c: (v / spp).reshape(H, W) for c, v in out.items()}
