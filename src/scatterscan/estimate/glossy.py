"""The model fit's glossy model: a Blinn-Phong lobe whose direction follows from the beam
and a fitted normal.

A glossy spot sends most of its light into a lobe about the mirror direction of the
beam, ``r = b - 2 (b.n) n``, with ``b`` the beam's direction and ``n`` the surface
normal; the halo is then brightest along ``r``, not along ``n``. A Lambertian fit puts its
``m`` (whose direction is the normal it reports) between the two, so a lobe placed about
*that* normal points the wrong way (on a plate with ``rho_g = 0.5``, ``exponent = 20`` it
was 21 deg off, and the fit stayed at a reduced chi-square of 29). Here the normal and the
lobe's exponent are fitted with the point:

    y = a (G(P; n) n) + s L(P; n, b, e) + c_cam

where ``G(P; n) n`` is the Lambertian halo of the unit intensity vector ``n`` (clamped
to ``n . omega > 0``), ``L`` the halo of a unit normalised Blinn-Phong lobe
``(e+2)/(2 pi) (n.h)^e (n.omega)`` (:func:`scatterscan.physics.halo.halo_radiance`, the
simulator's own), ``a, s >= 0`` and the per-camera offsets linear, the normal ``n`` (two
angles) and ``log e`` non-linear. The same normal drives both terms, as it does on the
surface.

The search, from the Lambertian fit's point:

1. ``(n, log e)`` at that point by Nelder-Mead, from the Lambertian fit's normal and
   from ``-b`` (facing the beam), each from the best of ``FitSettings.gloss_exponents``,
   and for both readings of the beam: the incident one (the lobe about the mirror image
   of ``b``) or a mirror's reflected one (its line points back at the spot, the lobe is
   about ``-b``; the brighter pair of trails can be the reflected beam's, and which it is
   cannot be told from the images); the lowest loss goes on;
2. the point along the beam with ``(n, e)`` fixed, by the Lambertian fit's own coarse and
   fine scan (:func:`scatterscan.estimate.modelfit._search`);
3. point, normal and exponent together (Nelder-Mead from there: they trade off, a lobe
   tilted the other way moves the halo's brightest part along the beam); where this
   moves the point beyond the fine scan's half-width, the scan of step 2 was made with
   a wrong lobe (the Lambertian point, where step 1 fits it, can be tens of mm off):
   steps 2-3 again with the new lobe, at most ``_ROUNDS`` times;
4. the fine scan about that point with the lobe fixed, which gives the chi-square curve
   and the per-camera minima as for the Lambertian fit, and the 1-sigma width along the
   beam with the lobe held fixed, widened by :func:`lobe_inflation` to the width with
   the normal and the exponent free.

Measured on 512 x 384 plates (``docs/estimator-fit.md``, "Glossy surfaces"): where lobes
about the Lambertian fit's normal left a ``rho_g = 0.5, e = 20`` plate ``poor_fit`` (and
an ``e = 200`` one 1.2 mm off), this fit gives 0.04-0.05 mm.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from ..geometry.lines import Line3D
from ..physics.halo import Lobe, halo_radiance
from .curvature import central_expansion, marginal_widening

__all__ = ["LOBE_EXPONENTS", "glossy_loss", "glossy_search", "incident", "lobe_inflation",
           "refine_lobe"]

#: The range of the fitted exponent.
LOBE_EXPONENTS = (2.0, 5000.0)
#: Nelder-Mead evaluations per refinement of the normal and the exponent.
_NM_EVALS = 60
#: Nelder-Mead evaluations of the joint refinement of the point, normal and exponent.
_JOINT_EVALS = 120
#: At most this many rounds of steps 2-3 (module doc): a further round while step 3
#: moves the point beyond the fine scan's half-width.
_ROUNDS = 3


def incident(b: NDArray, n: NDArray, reflected: bool) -> NDArray:
    """The lobe's incident direction: the beam's direction ``b``, or, when the beam is a
    mirror's reflected beam (``reflected``; its line points back at the spot), the
    direction whose mirror image is ``-b``: ``-b + 2 (b.n) n``."""
    b = np.asarray(b, float)
    return -b + 2.0 * float(b @ n) * n if reflected else b


def glossy_loss(prob, P: NDArray, n: NDArray, exponent: float,
                reflected: bool = False) -> tuple[float, NDArray, NDArray, float]:
    """The glossy model's loss at the point ``P`` with the normal ``n`` and the exponent.

    Parameters
    ----------
    prob : scatterscan.estimate.modelfit._Problem
        The fit's pixels and noise model.
    P : (3,) ndarray
        The point, mm.
    n : (3,) ndarray
        Unit normal.
    exponent : float
        The lobe's Blinn-Phong exponent.
    reflected : bool
        Whether the beam is a mirror's reflected beam (:func:`incident`): the lobe is
        then about ``-b`` (where that beam goes), not about the mirror image of ``b``.

    Returns
    -------
    loss : float
        ``sum 2 rho(r)`` (the Huber loss of the fit, as :meth:`_Problem.solve`).
    m : (3,) ndarray
        ``a n``: the diffuse part's intensity vector (its direction is the normal).
    r2 : ndarray
        Per-pixel loss terms.
    lobe : float
        ``s``, the lobe's amplitude.

    Amplitudes that come out negative are dropped and the rest refitted (a lobe or a
    diffuse part cannot emit negative light).
    """
    G = prob.basis(P, n)
    wi = incident(prob.beam.direction, n, reflected)
    cols = [G @ n, halo_radiance(prob.o, prob.d, prob.sn, prob.sf, P, n, wi, 1.0,
                                 Lobe(0.0, 1.0, float(exponent)), prob.medium, prob.surfaces,
                                 prob.settings.n_nodes)]
    keep = [0, 1]
    while True:
        # no column left: the offsets alone (a zero column keeps the solve's shape)
        A = np.stack([cols[k] for k in keep], 1) if keep else np.zeros((prob.y.size, 1))
        if prob.extra is not None:
            A = np.concatenate([A, prob.extra], axis=1)
        x, r2 = prob.solve(A)
        amps = x[: len(keep)]
        if np.all(amps >= 0):
            break
        keep = [k for k, a in zip(keep, amps, strict=True) if a >= 0]
    amp = dict(zip(keep, amps, strict=True))
    return float(r2.sum()), amp.get(0, 0.0) * np.asarray(n, float), r2, float(amp.get(1, 0.0))


def _frame(n0: NDArray) -> tuple[NDArray, NDArray]:
    a = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n0, a)


def _normal(n0: NDArray, e1: NDArray, e2: NDArray, u: NDArray) -> NDArray:
    n = n0 + u[0] * e1 + u[1] * e2
    return n / np.linalg.norm(n)


def _exponent(v: float) -> float:
    return float(np.exp(np.clip(v, *np.log(LOBE_EXPONENTS))))


def refine_lobe(prob, beam: Line3D, t: float, n0: NDArray, e0: float, reflected: bool = False,
                t_range: tuple[float, float] | None = None) -> tuple[float, NDArray, float, float]:
    """``(t, n, e)`` minimising :func:`glossy_loss` at ``beam.at(t)``, and the loss.

    Nelder-Mead from ``(t, n0, e0)``: the normal in the tangent plane of ``n0`` (it must
    face the beam), the exponent in log, and with ``t_range`` the point too (kept in that
    range; None: the point stays at ``t``)."""
    n0 = np.asarray(n0, float) / np.linalg.norm(n0)
    e1, e2 = _frame(n0)
    b = beam.direction
    moving = t_range is not None
    lo, hi = t_range if moving else (t, t)

    def split(v):  # (t,) u1, u2, log e
        w = v[1:] if moving else v
        return (v[0] if moving else t), _normal(n0, e1, e2, w[:2]), _exponent(w[2])

    def f(v):
        tv, n, e = split(v)
        if n @ b >= 0 or not lo <= tv <= hi:
            return 1e300
        return glossy_loss(prob, beam.at(tv), n, e, reflected)[0]

    v0 = np.array(([t] if moving else []) + [0.0, 0.0, np.log(e0)])
    # steps: wide for the lobe alone, narrower when the point moves with it (from a fit)
    steps = [1.0, 0.05, 0.05, 0.3] if moving else [0.15, 0.15, 1.0]
    simplex = np.vstack([v0] + [v0 + s * np.eye(v0.size)[k] for k, s in enumerate(steps)])
    res = minimize(f, v0, method="Nelder-Mead",
                   options=dict(initial_simplex=simplex, maxfev=_JOINT_EVALS if moving else _NM_EVALS,
                                xatol=1e-3, fatol=1e-6))
    tv, n, e = split(res.x)
    return float(tv), n, e, float(res.fun)


def glossy_search(prob, beam: Line3D, t0: float, t1: float, settings, start):
    """The point, normal and lobe of the glossy model along ``beam`` (module doc).

    Parameters
    ----------
    prob : scatterscan.estimate.modelfit._Problem
    beam : Line3D
    t0, t1 : float
        The search range along the beam, mm.
    settings : FitSettings
    start : FitResult
        The Lambertian fit: its point and normal start the search.

    Returns
    -------
    FitResult
        As :func:`scatterscan.estimate.modelfit._search`, with ``glossy = True`` and
        ``lobe = {"normal", "exponent", "amplitude", "beam"}``; ``prob.lobe`` is left set
        to the fitted ``(n, e, reflected)`` (so that later evaluations use the glossy model).
    """
    from .modelfit import _search

    n = np.asarray(start.normal, float)
    if not np.linalg.norm(n) > 0:
        n = -beam.direction
    P = beam.at(start.t)
    exps = tuple(settings.gloss_exponents) or (50.0,)
    # 1. the lobe at the Lambertian point, the normal from the Lambertian fit's and from
    # facing the beam, for the beam as the incident one and as a mirror's reflected one
    # (the brighter trails may be the reflected beam's: which it is cannot be told from
    # the images); the lowest loss goes on
    fits = []
    for n_start in (n, -beam.direction):
        for reflected in (False, True):
            e = min(exps, key=lambda x: glossy_loss(prob, P, n_start, x, reflected)[0])
            fits.append((*refine_lobe(prob, beam, start.t, n_start, e, reflected), reflected))
    _, n, e, _, reflected = min(fits, key=lambda f: f[3])
    h = settings.fine_halfwidth_mm
    for _ in range(_ROUNDS):
        # 2. the point with that lobe
        prob.lobe = (n, e, reflected)
        res = _search(prob, beam, t0, t1, settings)
        # 3. point, normal and exponent together (they trade off: a lobe tilted the other
        # way moves the halo's brightest part along the beam)
        t, n, e, _ = refine_lobe(prob, beam, res.t, n, e, reflected, (t0, t1))
        # the scan was made with a lobe far from the one found (the point moved out of
        # the fine scan's reach): scan again with the new lobe
        if abs(t - res.t) <= h:
            break
    # 4. the chi-square curve (and the 1-sigma width) about that point, the lobe fixed
    prob.lobe = (n, e, reflected)
    res = _search(prob, beam, max(t0, t - h), min(t1, t + h), settings)
    loss0, _, _, amp = glossy_loss(prob, res.point, n, e, reflected)
    inflation = lobe_inflation(prob, beam, res.t, n, e, reflected, res.t_sigma, loss0)
    lobe = {"normal": [float(x) for x in n], "exponent": float(e), "amplitude": amp,
            "beam": "reflected" if reflected else "incident",
            "sigma_inflation": inflation}
    return replace(res, normal=n, glossy=True, lobe=lobe,
                   t_sigma=res.t_sigma * inflation if np.isfinite(inflation) else res.t_sigma)


#: Finite-difference steps of :func:`lobe_inflation` for the normal (radians in its
#: tangent plane) and for the exponent's logarithm.
_HESSIAN_STEPS = (0.003, 0.02)


def lobe_inflation(prob, beam: Line3D, t: float, n: NDArray, e: float, reflected: bool,
                   t_sigma: float, loss: float | None = None) -> float:
    """How much wider the point's uncertainty along the beam is when the lobe is free.

    The fine scan's ``t_sigma`` is the width of the loss along the beam with the normal
    and the exponent held at their fitted values: the *conditional* uncertainty. They
    trade off against ``t`` (a lobe tilted the other way moves the halo's brightest part
    along the beam), so the *marginal* one is wider by
    ``sqrt(H_tt (H^-1)_tt) >= 1``, with ``H`` the Hessian of the loss in
    ``(t, u1, u2, log e)`` (the normal in its tangent plane) at the fit, by central
    differences: 21 evaluations of :func:`glossy_loss`, with steps ``t_sigma`` along the
    beam (at least 0.02 mm) and :data:`_HESSIAN_STEPS`; ``loss``, when given, is the loss
    at the fit itself (20 evaluations then).

    Returns
    -------
    float
        The factor, or nan where the Hessian is not positive definite or ``t_sigma`` is
        not finite (the conditional width is then kept).
    """
    if not np.isfinite(t_sigma) or t_sigma <= 0:
        return float("nan")
    n = np.asarray(n, float) / np.linalg.norm(n)
    e1, e2 = _frame(n)
    h = np.array([max(float(t_sigma), 0.02), _HESSIAN_STEPS[0], _HESSIAN_STEPS[0],
                  _HESSIAN_STEPS[1]])
    at_fit = {} if loss is None else {(0,) * h.size: float(loss)}

    def f(k: tuple[int, ...]) -> float:  # loss at the offsets k (in steps) from the fit
        if k in at_fit:
            return at_fit[k]
        v = np.asarray(k, float) * h
        return glossy_loss(prob, beam.at(t + v[0]), _normal(n, e1, e2, v[1:3]),
                           float(e * np.exp(v[3])), reflected)[0]

    widening = marginal_widening(central_expansion(f, h)[2])
    return float("nan") if widening is None else float(widening[0])
