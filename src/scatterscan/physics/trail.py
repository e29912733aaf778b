"""Single scattering of the laser beam itself (the trail), and the lit spot seen directly.

A beam segment is ``A + t b`` for ``t0 <= t <= t1`` with a Gaussian irradiance
profile of standard deviation ``w`` (mm) and power ``Phi(t) = Phi_A
exp(-sigma_t t)``. A view ray ``o + s d`` at closest distance ``beta`` from the
beam axis, crossing it at angle ``alpha``, collects (the profile integrated
along the view ray, in closed form)

.. math::

    L = \\sigma_s\\, p(b . (-d))\\, \\frac{\\Phi(t^*)}{\\sqrt{2\\pi}\\, w \\sin\\alpha}
        e^{-\\beta^2 / 2 w^2}\\, e^{-\\sigma_t (s^* - s_n)}

where ``(s*, t*)`` are the parameters of the closest points; the trail ends where
the beam meets the surface (``t1``), and the view ray must reach ``s*``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["BeamSegment", "trail_radiance", "spot_irradiance"]


class BeamSegment:
    """A straight piece of beam inside the medium.

    Parameters
    ----------
    start : (3,) array_like
        Point where the segment starts (``t = 0``), mm.
    direction : (3,) array_like
        Travel direction (normalised here).
    length : float
        Segment length, mm (the beam stops at a surface or a wall).
    power : float
        Power at ``start``, W.
    width : float
        Gaussian standard deviation of the irradiance profile, mm.
    """

    def __init__(self, start, direction, length, power, width):
        self.start = np.asarray(start, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        self.direction = d / np.linalg.norm(d)
        self.length = float(length)
        self.power = float(power)
        self.width = float(width)

    def as_row(self) -> np.ndarray:
        return np.concatenate([self.start, self.direction, [self.length, self.power, self.width]])


def pack_segments(segments: list[BeamSegment]) -> np.ndarray:
    """Segments as a ``(K, 9)`` array for the kernel."""
    if not segments:
        return np.zeros((0, 9))
    return np.stack([s.as_row() for s in segments])


@nb.njit(cache=True, parallel=True)
def _trail_many(origins, dirs, s_near, s_far, segs, sigma_t, sigma_s, g):
    N = origins.shape[0]
    out = np.zeros(N)
    for i in nb.prange(N):
        o = origins[i]
        d = dirs[i]
        acc = 0.0
        for k in range(segs.shape[0]):
            A = segs[k, 0:3]
            b = segs[k, 3:6]
            L = segs[k, 6]
            P = segs[k, 7]
            w = segs[k, 8]
            # closest points between o + s d and A + t b
            c = d[0] * b[0] + d[1] * b[1] + d[2] * b[2]
            r0 = o[0] - A[0]
            r1 = o[1] - A[1]
            r2 = o[2] - A[2]
            sin2 = 1.0 - c * c
            if sin2 < 1e-8:
                sin2 = 1e-8
            rd = r0 * d[0] + r1 * d[1] + r2 * d[2]
            rb = r0 * b[0] + r1 * b[1] + r2 * b[2]
            s = (c * rb - rd) / sin2
            t = (rb - c * rd) / sin2
            if t < 0.0 or t > L:
                continue
            if s < s_near[i] or s > s_far[i]:
                continue
            q0 = r0 + s * d[0] - t * b[0]
            q1 = r1 + s * d[1] - t * b[1]
            q2 = r2 + s * d[2] - t * b[2]
            beta2 = q0 * q0 + q1 * q1 + q2 * q2
            if beta2 > 64.0 * w * w:
                continue
            den = 1.0 + g * g + 2.0 * g * c  # cos(theta) = b . (-d) = -c
            ph = (1.0 - g * g) / (4.0 * math.pi * den * math.sqrt(den))
            line = P * math.exp(-sigma_t * t) / (math.sqrt(2.0 * math.pi) * w * math.sqrt(sin2))
            acc += (sigma_s * ph * line * math.exp(-0.5 * beta2 / (w * w))
                    * math.exp(-sigma_t * (s - s_near[i])))
        out[i] = acc
    return out


def trail_radiance(origins, dirs, s_near, s_far, segments: list[BeamSegment], medium) -> np.ndarray:
    """Radiance of single scattering of beam segments along view rays.

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        View rays, mm (unit directions).
    s_near, s_far : (N,) array_like
        Where each ray enters the medium and where it stops, mm.
    segments : list of BeamSegment
        The beam (and reflected beams).
    medium : Medium
        The medium.

    Returns
    -------
    (N,) ndarray
        Radiance, W/(mm^2 sr).
    """
    o = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.ascontiguousarray(dirs, dtype=np.float64).reshape(-1, 3)
    return _trail_many(o, d, np.ascontiguousarray(s_near, dtype=np.float64).reshape(-1),
                       np.ascontiguousarray(s_far, dtype=np.float64).reshape(-1),
                       pack_segments(segments), medium.sigma_t, medium.sigma_s, medium.g)


def spot_irradiance(points, beam_point, beam_dir, power, width, normal):
    """Irradiance of the Gaussian beam on a surface, W/mm^2.

    Parameters
    ----------
    points : (N, 3) array_like
        Surface points.
    beam_point, beam_dir : (3,) array_like
        A point of the beam axis and its unit travel direction.
    power : float
        Beam power at the surface, W.
    width : float
        Gaussian standard deviation, mm.
    normal : (N, 3) or (3,) array_like
        Unit surface normal(s).
    """
    p = np.asarray(points, dtype=np.float64) - beam_point
    along = p @ beam_dir
    r2 = np.sum(p * p, axis=-1) - along**2
    cos_i = np.abs(np.sum(np.asarray(normal) * beam_dir, axis=-1))
    return power / (2 * np.pi * width**2) * np.exp(-0.5 * np.maximum(r2, 0) / width**2) * cos_i
