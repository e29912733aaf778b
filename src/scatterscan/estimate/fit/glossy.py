"""The model fit's glossy model: a Blinn-Phong lobe whose direction follows from the beam
and a fitted normal.

A glossy spot sends most of its light into a lobe about the mirror direction of the
beam, ``r = b - 2 (b.n) n``, with ``b`` the beam's direction and ``n`` the surface
normal; the halo is then brightest along ``r``, not along ``n``. A Lambertian fit puts its
``m`` (whose direction is the normal it reports) between the two, so a lobe placed about
*that* normal points the wrong way (on a plate with ``rho_g = 0.5``, ``exponent = 20`` that
normal is 21 deg off, and a fit with the lobe about it stays at a reduced chi-square of 29).
Here the normal and the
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
   fine scan (:func:`~scatterscan.estimate.fit.search.search`);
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

from ...geometry.lines import Line3D
from .curvature import central_expansion, marginal_widening
from .problem import FitProblem
from .search import search
from .types import FitResult, FitSettings

__all__ = ["LOBE_EXPONENTS", "glossy_search", "lobe_inflation", "refine_lobe"]

#: The range of the fitted exponent.
LOBE_EXPONENTS = (2.0, 5000.0)
#: Nelder-Mead evaluations per refinement of the normal and the exponent.
_NM_EVALS = 60
#: Nelder-Mead evaluations of the joint refinement of the point, normal and exponent.
_JOINT_EVALS = 120
#: At most this many rounds of steps 2-3 (module doc): a further round while step 3
#: moves the point beyond the fine scan's half-width.
_ROUNDS = 3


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
        return prob.lobe_loss(beam.at(tv), n, e, reflected)[0]

    v0 = np.array(([t] if moving else []) + [0.0, 0.0, np.log(e0)])
    # steps: wide for the lobe alone, narrower when the point moves with it (from a fit)
    steps = [1.0, 0.05, 0.05, 0.3] if moving else [0.15, 0.15, 1.0]
    simplex = np.vstack([v0] + [v0 + s * np.eye(v0.size)[k] for k, s in enumerate(steps)])
    res = minimize(f, v0, method="Nelder-Mead",
                   options=dict(initial_simplex=simplex, maxfev=_JOINT_EVALS if moving else _NM_EVALS,
                                xatol=1e-3, fatol=1e-6))
    tv, n, e = split(res.x)
    return float(tv), n, e, float(res.fun)


def glossy_search(prob: FitProblem, beam: Line3D, t0: float, t1: float, settings: FitSettings,
                  start: FitResult) -> tuple[FitResult, FitProblem]:
    """The point, normal and lobe of the glossy model along ``beam`` (module doc).

    Parameters
    ----------
    prob : FitProblem
    beam : Line3D
    t0, t1 : float
        The search range along the beam, mm.
    settings : FitSettings
    start : FitResult
        The Lambertian fit: its point and normal start the search.

    Returns
    -------
    result : FitResult
        As :func:`~scatterscan.estimate.fit.search.search`, with ``glossy = True`` and
        ``lobe = {"normal", "exponent", "amplitude", "beam"}``.
    problem : FitProblem
        ``prob`` with the fitted lobe ``(n, e, reflected)`` (its evaluations are the
        glossy model's).
    """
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
            e = min(exps, key=lambda x: prob.lobe_loss(P, n_start, x, reflected)[0])
            fits.append((*refine_lobe(prob, beam, start.t, n_start, e, reflected), reflected))
    _, n, e, _, reflected = min(fits, key=lambda f: f[3])
    h = settings.fine_halfwidth_mm
    for _ in range(_ROUNDS):
        # 2. the point with that lobe
        res = search(prob.with_lobe((n, e, reflected)), beam, t0, t1, settings)
        # 3. point, normal and exponent together (they trade off: a lobe tilted the other
        # way moves the halo's brightest part along the beam)
        t, n, e, _ = refine_lobe(prob, beam, res.t, n, e, reflected, (t0, t1))
        # the scan was made with a lobe far from the one found (the point moved out of
        # the fine scan's reach): scan again with the new lobe
        if abs(t - res.t) <= h:
            break
    # 4. the chi-square curve (and the 1-sigma width) about that point, the lobe fixed
    prob = prob.with_lobe((n, e, reflected))
    res = search(prob, beam, max(t0, t - h), min(t1, t + h), settings)
    loss0, _, _, amp = prob.lobe_loss(res.point, n, e, reflected)
    inflation = lobe_inflation(prob, beam, res.t, n, e, reflected, res.t_sigma, loss0)
    lobe = {"normal": [float(x) for x in n], "exponent": float(e), "amplitude": amp,
            "beam": "reflected" if reflected else "incident",
            "sigma_inflation": inflation}
    return replace(res, normal=n, glossy=True, lobe=lobe).widened(inflation), prob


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
        return prob.lobe_loss(beam.at(t + v[0]), _normal(n, e1, e2, v[1:3]),
                           float(e * np.exp(v[3])), reflected)[0]

    widening = marginal_widening(central_expansion(f, h)[2])
    return float("nan") if widening is None else float(widening[0])
