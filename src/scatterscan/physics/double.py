"""Light reflected at the lit spot and scattered **twice** in the medium into each pixel.

The single-scattered halo (:mod:`scatterscan.physics.halo`) is the first term of the
scattering series; at the paper's density (``sigma_t = 1.23e-4 /mm``) the second is a
few per cent of it, at 8x that density 10-14 % (measured against Mitsuba 3,
``tests/validation/test_mitsuba_double.py``). For a view ray ``x(s) = o + s d``
(``s_n <= s <= s_f``) the double-scattered radiance is

.. math::

    L_2 = \\int_{s_n}^{s_f} \\sigma_s\\, e^{-\\sigma_t (s - s_n)}
          \\int_{S^2} p(u \\cdot d)\\, L_1(x(s), u)\\, du\\, ds,

where ``L_1(x, u)`` is the single-scattered radiance arriving at ``x`` from direction
``u`` (light travelling along ``-u``): exactly the halo integral of eq. (4) along the
ray ``x + r u``, ``0 <= r <= r_max``, with ``r_max`` where that ray leaves the tank box
or (``cut_second_leg``) meets a surface. The same source model as the halo: a point
source at the spot with the radiant intensity of its lobe (or, for the basis, the
Lambertian ``max(m . omega, 0)``), attenuation on every leg (spot to first scattering,
first to second, second to the tank wall), Henyey-Greenstein phase both times, the
first leg's polygon and curved shadows exactly as in the halo (the inner integral *is*
:func:`scatterscan.physics.halo.halo_ray`).

Quadrature (deterministic):

* along the view ray, Gauss-Legendre in ``phi`` with ``s = s0 + D tan(phi)`` about the
  ray's closest approach to the spot (the scattered field falls as ``1/r`` from it);
* over directions ``u``, two direction sets combined by the balance heuristic
  (node weights ``N_k w_k / (N_1 pdf_1(u) + N_2 pdf_2(u))``): ``N_1`` directions
  distributed as the HG phase about ``d`` (a Fibonacci set, ``pdf_1 = p(u . d)``, the
  peaked forward lobe) and ``N_2`` about the direction to the spot, Gauss-Legendre in
  the angle ``alpha`` times equally spaced azimuths (``pdf_2 = 1 / (2 pi^2 sin(alpha))``,
  uniform in ``alpha``, which absorbs the ``1/alpha`` peak of ``L_1`` toward the spot);
* along each direction, the halo's own ``phi``-substituted Gauss-Legendre
  (``n_leg`` nodes).

The work is about ``n_view * (n_hg + n_alpha n_azimuth) * n_leg`` integrand evaluations per
ray (12 x (32 + 72) x 12 by default, about 1 ms on one core): callers evaluate it on a subset of pixels
and interpolate, it is smooth.

Not modelled: the tank walls' reflection, the second leg's curved blockers only
through ``cut_second_leg`` (all surfaces: polygons, disks and spheres, first hit),
the view ray's own blockers are its ``s_far``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..geometry.primitives import first_hit, ray_box
from .halo import NMAX, Lobe, as_f64, gl_tables, halo_ray, poly_cones, ray_foot

__all__ = ["DoubleQuadrature", "double_radiance", "double_basis", "direction_sets"]

_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


class DoubleQuadrature:
    """Node counts of the double-scattering quadrature.

    Parameters
    ----------
    n_view : int
        Gauss-Legendre nodes (in ``phi``) along the view ray.
    n_hg : int
        Directions per intermediate point distributed as the phase function about the
        view direction (a spherical Fibonacci set).
    n_alpha, n_azimuth : int
        Directions per intermediate point about the direction to the spot: a product of
        ``n_alpha`` Gauss-Legendre angles in ``(0, pi)`` (uniform in the angle) and
        ``n_azimuth`` equally spaced azimuths.
    n_leg : int
        Gauss-Legendre nodes along each direction (the halo's ``n_nodes``).
    """

    def __init__(self, n_view: int = 12, n_hg: int = 32, n_alpha: int = 12, n_azimuth: int = 6,
                 n_leg: int = 12):
        if min(n_view, n_hg, n_alpha, n_azimuth, n_leg) < 1:
            raise ValueError("every node count must be positive")
        self.n_view = int(n_view)
        self.n_hg = int(n_hg)
        self.n_alpha = int(n_alpha)
        self.n_azimuth = int(n_azimuth)
        self.n_leg = int(min(n_leg, NMAX))

    def __repr__(self) -> str:
        return (f"DoubleQuadrature(n_view={self.n_view}, n_hg={self.n_hg}, "
                f"n_alpha={self.n_alpha}, n_azimuth={self.n_azimuth}, n_leg={self.n_leg})")


def _hg_inverse_cdf(xi: np.ndarray, g: float) -> np.ndarray:
    """``cos(theta)`` of the HG phase function at CDF values ``xi`` in (0, 1)."""
    if abs(g) < 1e-6:
        return 1.0 - 2.0 * xi
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * xi)
    return np.clip((1.0 + g * g - s * s) / (2.0 * g), -1.0, 1.0)


def direction_sets(n_hg: int, n_alpha: int, n_azimuth: int,
                   g: float) -> tuple[np.ndarray, np.ndarray]:
    """The two local direction sets as ``(cos, sin, azimuth, weight)`` rows.

    Each set's weights sum to 1 (a quadrature for its own pdf).

    Returns
    -------
    hg : (n_hg, 4) ndarray
        Angles to the axis (the view direction) distributed as the HG phase function,
        golden-angle azimuths, equal weights (a spherical Fibonacci set warped by the
        phase function's inverse CDF).
    spot : (n_alpha * n_azimuth, 4) ndarray
        Gauss-Legendre angles in ``(0, pi)`` about the direction to the spot times
        ``n_azimuth`` equally spaced azimuths (staggered from ring to ring).
    """
    from scipy.special import roots_legendre

    i = np.arange(n_hg) + 0.5
    c1 = _hg_inverse_cdf(i / n_hg, g)
    hg = np.stack([c1, np.sqrt(np.maximum(0.0, 1.0 - c1 * c1)),
                   2 * np.pi * np.mod(np.arange(n_hg) * _GOLDEN, 1.0), np.full(n_hg, 1.0 / n_hg)], -1)
    xa, wa = roots_legendre(n_alpha)
    a = 0.5 * np.pi * (xa + 1.0)
    az = 2 * np.pi * (np.arange(n_azimuth)[None, :] + 0.5 * (np.arange(n_alpha)[:, None] % 2)) \
        / n_azimuth
    A = np.broadcast_to(a[:, None], az.shape)
    W = np.broadcast_to(0.5 * wa[:, None] / n_azimuth, az.shape)
    spot = np.stack([np.cos(A), np.sin(A), az, W], -1).reshape(-1, 4)
    return np.ascontiguousarray(hg), np.ascontiguousarray(spot)


@nb.njit(cache=True, inline="always")
def _hg(g, c):
    den = 1.0 + g * g - 2.0 * g * c
    return (1.0 - g * g) / (4.0 * math.pi * den * math.sqrt(den))


@nb.njit(cache=True)
def _frame(a, e1, e2):
    """Unit ``e1, e2`` perpendicular to unit ``a`` (right-handed)."""
    if abs(a[0]) < 0.9:
        h0, h1, h2 = 1.0, 0.0, 0.0
    else:
        h0, h1, h2 = 0.0, 1.0, 0.0
    # e1 = normalise(h x a)
    x0 = h1 * a[2] - h2 * a[1]
    x1 = h2 * a[0] - h0 * a[2]
    x2 = h0 * a[1] - h1 * a[0]
    xn = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    e1[0] = x0 / xn
    e1[1] = x1 / xn
    e1[2] = x2 / xn
    e2[0] = a[1] * e1[2] - a[2] * e1[1]
    e2[1] = a[2] * e1[0] - a[0] * e1[2]
    e2[2] = a[0] * e1[1] - a[1] * e1[0]


@nb.njit(cache=True)
def _double_ray(o, d, sn, sf, p0, n, wi, E, lobe, mode, mclamp, sigma_t, sigma_s, g, box_lo,
                box_hi, polys, poly_nv, poly_group, groups, cones, disks, spheres, cut_leg,
                n_view, dir_hg, dir_spot, n_leg, glx, glw, out, tmp, lo, hi, pieces, w, xb,
                x, u, c, ed1, ed2, ec1, ec2):
    """Double-scattered radiance of one view ray (``mode`` as in ``halo_ray``) into ``out``."""
    nout = out.shape[0]
    for k in range(nout):
        out[k] = 0.0
    if sf <= sn:
        return
    s0, _, _, _, D = ray_foot(o, d, p0)
    D = max(D, 1e-3)
    pa = math.atan((sn - s0) / D)
    pb = math.atan((sf - s0) / D)
    if pb <= pa:
        return
    nv = min(n_view, glx.shape[1])
    half = 0.5 * (pb - pa)
    mid = 0.5 * (pb + pa)
    _frame(d, ed1, ed2)
    n1 = dir_hg.shape[0]
    n2 = dir_spot.shape[0]
    for j in range(nv):
        phi = mid + half * glx[nv, j]
        cph = math.cos(phi)
        s = s0 + D * math.tan(phi)
        wv = glw[nv, j] * half * D / (cph * cph) * sigma_s * math.exp(-sigma_t * (s - sn))
        x[0] = o[0] + s * d[0]
        x[1] = o[1] + s * d[1]
        x[2] = o[2] + s * d[2]
        c[0] = p0[0] - x[0]
        c[1] = p0[1] - x[1]
        c[2] = p0[2] - x[2]
        cn = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        if cn < 1e-9:
            continue
        c[0] /= cn
        c[1] /= cn
        c[2] /= cn
        _frame(c, ec1, ec2)
        for k in range(n1 + n2):
            if k < n1:
                ct = dir_hg[k, 0]
                st = dir_hg[k, 1]
                az = dir_hg[k, 2]
                wk = n1 * dir_hg[k, 3]
                ca = math.cos(az)
                sa = math.sin(az)
                for q in range(3):
                    u[q] = ct * d[q] + st * (ca * ed1[q] + sa * ed2[q])
            else:
                ct = dir_spot[k - n1, 0]
                st = dir_spot[k - n1, 1]
                az = dir_spot[k - n1, 2]
                wk = n2 * dir_spot[k - n1, 3]
                ca = math.cos(az)
                sa = math.sin(az)
                for q in range(3):
                    u[q] = ct * c[q] + st * (ca * ec1[q] + sa * ec2[q])
            cd = u[0] * d[0] + u[1] * d[1] + u[2] * d[2]
            cc = u[0] * c[0] + u[1] * c[1] + u[2] * c[2]
            pd = _hg(g, cd)
            sal = math.sqrt(max(0.0, 1.0 - cc * cc))
            den = n1 * pd
            if sal > 1e-12:
                den += n2 / (2.0 * math.pi * math.pi * sal)
            else:
                den += 1e300
            wt = wk * wv * pd / den
            t0, rmax = ray_box(x, u, box_lo, box_hi)
            if cut_leg:
                th, _ = first_hit(x, u, polys, poly_nv, poly_group, groups, disks, spheres, 1e-9,
                                  rmax)
                if th < rmax:
                    rmax = th
            if rmax <= 0.0:
                continue
            halo_ray(x, u, 0.0, rmax, p0, n, wi, E, lobe, mode, mclamp, sigma_t, sigma_s, g,
                      polys, poly_nv, cones, disks, spheres, n_leg, glx, glw, tmp, lo, hi,
                      pieces, w, xb)
            for q in range(nout):
                out[q] += wt * tmp[q]


@nb.njit(cache=True, parallel=True)
def _double_many(origins, dirs, s_near, s_far, p0, n, wi, E, lobe, mode, mclamp, sigma_t,
                 sigma_s, g, box_lo, box_hi, polys, poly_nv, poly_group, groups, disks, spheres,
                 cut_leg, n_view, dir_hg, dir_spot, n_leg, glx, glw, nout):
    N = origins.shape[0]
    res = np.zeros((N, nout))
    P = polys.shape[0]
    cones = poly_cones(p0, polys, poly_nv)
    chunk = 8
    nchunks = (N + chunk - 1) // chunk
    for ch in nb.prange(nchunks):
        tmp = np.empty(nout)
        lo = np.empty(P + 1)
        hi = np.empty(P + 1)
        pieces = np.empty((P + 1, 2))
        w = np.empty(3)
        xb = np.empty(3)
        x = np.empty(3)
        u = np.empty(3)
        c = np.empty(3)
        ed1 = np.empty(3)
        ed2 = np.empty(3)
        ec1 = np.empty(3)
        ec2 = np.empty(3)
        for i in range(ch * chunk, min(N, (ch + 1) * chunk)):
            _double_ray(origins[i], dirs[i], s_near[i], s_far[i], p0, n, wi, E, lobe, mode,
                        mclamp, sigma_t, sigma_s, g, box_lo, box_hi, polys, poly_nv, poly_group,
                        groups, cones, disks, spheres, cut_leg, n_view, dir_hg, dir_spot, n_leg,
                        glx, glw, res[i], tmp, lo, hi, pieces, w, xb, x, u, c, ed1, ed2, ec1, ec2)
    return res


def _run(origins, dirs, s_near, s_far, spot, normal, incident, power, lobe_arr, mode, clamp,
         medium, surfaces, box, quadrature, cut_second_leg, nout):
    q = quadrature or DoubleQuadrature()
    o = as_f64(origins, (-1, 3))
    dir_hg, dir_spot = direction_sets(q.n_hg, q.n_alpha, q.n_azimuth, float(medium.g))
    glx, glw = gl_tables(max(q.n_view, q.n_leg))
    cut = bool(cut_second_leg) and surfaces.n_total > 0
    return _double_many(o, as_f64(dirs, (-1, 3)), as_f64(s_near, (-1,)), as_f64(s_far, (-1,)),
                        as_f64(spot), as_f64(normal), as_f64(incident), float(power), lobe_arr, mode,
                        clamp, float(medium.sigma_t), float(medium.sigma_s), float(medium.g),
                        as_f64(box[0]), as_f64(box[1]), surfaces.polys, surfaces.poly_nv,
                        surfaces.poly_group, surfaces.groups, surfaces.disks, surfaces.spheres,
                        cut, q.n_view, dir_hg, dir_spot, q.n_leg, glx, glw, nout)


def double_radiance(origins, dirs, s_near, s_far, spot, normal, incident, power, lobe: Lobe,
                    medium, surfaces, box, quadrature: DoubleQuadrature | None = None,
                    cut_second_leg: bool = True) -> np.ndarray:
    """Double-scattered radiance of many view rays, for the spot's lobe.

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        View rays (unit ``dirs``), mm.
    s_near, s_far : (N,) array_like
        Where each ray enters the medium and where it leaves it or stops at a surface, mm.
    spot, normal : (3,) array_like
        The lit point and its unit surface normal (on the lit side).
    incident : (3,) array_like
        Unit travel direction of the incident beam.
    power : float
        Power arriving at the spot, W.
    lobe : Lobe
        Reflectance of the spot.
    medium : Medium
        The medium.
    surfaces : Surfaces
        Blockers: of the first leg (exact shadows, as the halo) and, with
        ``cut_second_leg``, the first surface along the second leg ends it.
    box : (lo, hi)
        The medium box, mm: every leg ends at its walls.
    quadrature : DoubleQuadrature, optional
        Node counts (default ``DoubleQuadrature()``).
    cut_second_leg : bool
        End the second leg at the first surface (a ray hit per direction).

    Returns
    -------
    (N,) ndarray
        Radiance, W/(mm^2 sr) for ``power`` in W.
    """
    res = _run(origins, dirs, s_near, s_far, spot, normal, incident, power, lobe.as_array(), 0,
               np.zeros(3), medium, surfaces, box, quadrature, cut_second_leg, 1)
    return res[:, 0]


def double_basis(origins, dirs, s_near, s_far, spot, medium, surfaces, box, clamp=None,
                 quadrature: DoubleQuadrature | None = None,
                 cut_second_leg: bool = True) -> np.ndarray:
    """Lambertian double-scattering basis: the radiance is ``basis @ m``.

    For a spot of radiant intensity ``I(omega) = max(m . omega, 0)`` (``m = E rho/pi n``,
    W/sr), the ``max`` clamp applied with the direction of ``clamp`` as in
    :func:`scatterscan.physics.halo.halo_basis` (``None``: unclamped, linear in ``m``).
    Parameters otherwise as :func:`double_radiance`.

    Returns
    -------
    (N, 3) ndarray
    """
    mc = np.zeros(3) if clamp is None else as_f64(clamp)
    return _run(origins, dirs, s_near, s_far, spot, np.zeros(3), np.zeros(3), 0.0, np.zeros(3), 1,
                mc, medium, surfaces, box, quadrature, cut_second_leg, 3)
