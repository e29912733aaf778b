"""The joint fit of several beams starts each beam's clamp from the other beams' normal."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scatterscan.estimate.fit import FitProblem, FitResult, FitSettings, multi
from scatterscan.geometry.lines import Line3D


class _Stub(FitProblem):
    """A problem whose loss at any t is the angle (rad) between the clamp's start and
    ``true``: only a start near the surface's normal finds the low loss."""

    def __init__(self, true):
        self.true = np.asarray(true, float) / np.linalg.norm(true)
        self.beam = Line3D(np.zeros(3), np.array([0.0, 0.0, 1.0]))
        self.starts = []

    def evaluate_point(self, P, clamp, passes=None, stop_at=()):
        c = np.asarray(clamp, float) / np.linalg.norm(clamp)
        self.starts.append(c)
        return float(np.arccos(np.clip(c @ self.true, -1, 1))), c, np.zeros(1)


def test_evaluate_tries_the_hint_as_a_further_start():
    prob = _Stub([1.0, 0.0, 0.0])
    loss, m, _ = prob.evaluate(0.0, None)
    assert len(prob.starts) == 1 and loss == np.pi / 2  # -b only: 90 degrees off
    prob.hint = np.array([2.0, 0.0, 0.0])
    loss, m, _ = prob.evaluate(0.0, None)
    assert loss == 0.0 and np.allclose(m, [1.0, 0.0, 0.0])
    prob.starts.clear()
    loss, _, _ = prob.evaluate(0.0, np.array([0.0, 1.0, 0.0]))  # clamp, then the hint
    assert len(prob.starts) == 3 and loss == 0.0
    assert np.allclose(prob.starts[-1], [0.0, 0.0, -1.0])  # -b runs last


def test_descent_hints_the_mean_direction_of_the_other_beams_m(monkeypatch):
    """Each beam's search gets the mean unit ``m`` of the others (none for the first,
    independent searches) and the hint is cleared afterwards."""
    seen = []

    def fake_search(prob, beam, lo, hi, settings):
        seen.append(None if prob.hint is None else prob.hint.copy())
        m = np.array([0.0, 0.0, 3.0]) if beam.point[0] == 0 else np.array([4.0, 0.0, 0.0])
        return FitResult(0.5 * (lo + hi), beam.at(0.5 * (lo + hi)), m, m / np.linalg.norm(m),
                         1.0, 10, np.zeros(1), np.zeros(1))

    monkeypatch.setattr(multi, "search", fake_search)
    prob = object.__new__(FitProblem)
    prob.extra = None
    monkeypatch.setattr(FitProblem, "basis", lambda self, P, clamp: np.zeros((1, 3)))
    beams = [Line3D(np.array([float(k), 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) for k in range(3)]
    multi.descent(prob, beams, [(0.0, 10.0)] * 3, FitSettings(), rounds=1, tol_mm=0.0)
    assert seen[:3] == [None, None, None]  # the independent start
    # round 1: beam 0 sees beams 1, 2 (both along x); beam 1 sees 0 (z) and 2 (x)
    np.testing.assert_allclose(seen[3], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(seen[4], [0.5, 0.0, 0.5])
    np.testing.assert_allclose(seen[5], [0.5, 0.0, 0.5])
    assert prob.hint is None


class _Quadratic(FitProblem):
    """Beams along x from the origin: a beam's basis holds its ``t`` (the point's x), and
    the joint loss is ``(t - t*)^T A (t - t*) + 5`` of the lit beams' ``t``'s, with ``m``
    returned as ``(1, 0, 0)`` per beam (or ``scale`` times it)."""

    def __init__(self, A, t_star, scale=1.0):
        self.A, self.t_star, self.scale = np.asarray(A, float), np.asarray(t_star, float), scale
        self.bases = 0

    def basis(self, P, clamp):
        self.bases += 1
        return np.array([[P[0], 0.0, 0.0]])

    def solve(self, G):
        t = G[0, ::3]
        d = t - self.t_star[: t.size]
        x = np.zeros(3 * t.size + 1)
        x[::3][: t.size] = self.scale
        return x, np.array([float(d @ self.A[: t.size, : t.size] @ d) + 5.0])


def _fits(ts):
    beams = [Line3D(np.zeros(3), np.array([1.0, 0.0, 0.0])) for _ in ts]
    m = np.array([1.0, 0.0, 0.0])
    return beams, [FitResult(float(t), b.at(float(t)), m, m, 1.0, 10, np.zeros(1), np.zeros(1))
                   for b, t in zip(beams, ts, strict=True)]


def test_newton_step_lands_on_a_coupled_quadratic_minimum():
    """Three coupled beams: the central differences of a quadratic are exact, so one
    step reaches the minimum (which coordinate descent approaches only linearly), with
    the 3 B bases and the new point's B (4 B in all) computed once each."""
    A = [[2.0, 0.9, 0.3], [0.9, 1.5, 0.6], [0.3, 0.6, 1.0]]
    prob = _Quadratic(A, [10.3, 20.7, 29.6])
    beams, fits = _fits([10.0, 21.0, 30.0])
    out, step = multi.newton_step(prob, beams, [(0.0, 100.0)] * 3, fits, 0.25, 10.0)
    np.testing.assert_allclose([r.t for r in out], [10.3, 20.7, 29.6], atol=1e-9)
    np.testing.assert_allclose(out[1].point, [20.7, 0.0, 0.0], atol=1e-9)
    assert abs(step - 0.4) < 1e-9  # the largest move, beam 2's
    assert prob.bases == 4 * 3
    assert fits[0].t == 10.0  # the input is not changed


def test_newton_step_is_scaled_to_max_step_and_kept_in_the_ranges():
    A = np.eye(2)
    beams, fits = _fits([10.0, 20.0])
    out, step = multi.newton_step(_Quadratic(A, [14.0, 22.0]), beams,
                                      [(0.0, 100.0)] * 2, fits, 0.25, 1.0)
    np.testing.assert_allclose([r.t for r in out], [11.0, 20.5], atol=1e-9)  # (4, 2) scaled by 1/4
    assert abs(step - 1.0) < 1e-9
    out, step = multi.newton_step(_Quadratic(A, [14.0, 22.0]), beams,
                                      [(0.0, 12.0), (0.0, 100.0)], fits, 0.25, 10.0)
    np.testing.assert_allclose([r.t for r in out], [12.0, 22.0], atol=1e-9)  # beam 0 at its end
    assert abs(step - 2.0) < 1e-9


def test_newton_step_declines_a_saddle_and_beams_without_light():
    beams, fits = _fits([10.0, 20.0])
    saddle = _Quadratic([[1.0, 0.0], [0.0, -1.0]], [11.0, 21.0])
    out, step = multi.newton_step(saddle, beams, [(0.0, 100.0)] * 2, fits, 0.25, 10.0)
    assert step == 0.0 and [r.t for r in out] == [10.0, 20.0]
    dark = [fits[0], FitResult(20.0, beams[1].at(20.0), np.zeros(3), np.zeros(3), 1.0, 10,
                               np.zeros(1), np.zeros(1))]
    prob = _Quadratic(np.eye(2), [11.0, 21.0])
    out, step = multi.newton_step(prob, beams, [(0.0, 100.0)] * 2, dark, 0.25, 10.0)
    assert step == 0.0 and prob.bases == 0  # one lit beam: nothing joint to step


def test_descent_takes_newton_steps_only_near_the_points(monkeypatch):
    """With ``newton``, a step follows each round that searched near the points (the last
    round moved at most 2 coarse steps) and moved one by more than a quarter of the fine
    step (0.0625 mm); none after full-range rounds, none once the moves are that small."""
    steps = []

    def fake_newton(prob, beams, ranges, results, h, max_step):
        steps.append((h, max_step))
        return results, 0.0

    # the searches' moves: 0 (independent start), then per round (both beams alike)
    dts = iter([0.0, 0.0] + [d for d in (30.0, 3.0, 1.0, 0.03125, 0.015625) for _ in range(2)])
    where: dict[int, float] = {}

    def fake_search(prob, beam, lo, hi, settings):
        t = where.get(id(beam), 50.0) + next(dts)
        where[id(beam)] = t
        m = np.array([1.0, 0.0, 0.0])
        return FitResult(t, beam.at(t), m, m, 1.0, 10, np.zeros(1), np.zeros(1))

    monkeypatch.setattr(multi, "search", fake_search)
    monkeypatch.setattr(multi, "newton_step", fake_newton)
    monkeypatch.setattr(FitProblem, "basis", lambda self, P, clamp: np.zeros((1, 3)))
    prob = object.__new__(FitProblem)
    prob.extra = None
    beams = [Line3D(np.array([float(k), 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) for k in range(2)]
    _, info = multi.descent(prob, beams, [(0.0, 200.0)] * 2, FitSettings(), rounds=8,
                                tol_mm=0.02, newton=True)
    assert info["moves_mm"] == [30.0, 3.0, 1.0, 0.03125, 0.015625]
    # rounds 1 and 2 searched the whole range (after the start and after a 30 mm move);
    # round 3 searched near (3 mm <= 2 coarse steps) and moved 1 mm: a step, at most 3 mm;
    # round 4 moved 0.03 mm: none; round 5 converged
    assert steps == [(0.25, 3.0)]
    assert info["newton_mm"] == [0.0]
    steps.clear()
    dts = iter([0.0, 0.0] + [d for d in (30.0, 3.0, 1.0, 0.03125, 0.015625) for _ in range(2)])
    where.clear()
    _, info = multi.descent(prob, beams, [(0.0, 200.0)] * 2, FitSettings(), rounds=8,
                                tol_mm=0.02)
    assert steps == [] and "newton_mm" not in info


def _cycling(monkeypatch, newton_mm):
    """Searches that always put beam k at ``50 + k`` mm, and Newton steps that move every
    point ``newton_mm`` away from there (their expansion disagrees with the searches)."""
    def fake_search(prob, beam, lo, hi, settings):
        t = 50.0 + float(beam.point[0])
        m = np.array([1.0, 0.0, 0.0])
        return FitResult(t, beam.at(t), m, m, 1.0, 10, np.zeros(1), np.zeros(1))

    def fake_newton(prob, beams, ranges, results, h, max_step):
        out = [replace(r, t=r.t + newton_mm) for r in results]
        return out, newton_mm

    monkeypatch.setattr(multi, "search", fake_search)
    monkeypatch.setattr(multi, "newton_step", fake_newton)
    monkeypatch.setattr(FitProblem, "basis", lambda self, P, clamp: np.zeros((1, 3)))
    prob = object.__new__(FitProblem)
    prob.extra = None
    return prob, [Line3D(np.array([float(k), 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) for k in range(2)]


def test_descent_stops_where_the_searches_undo_the_newton_step(monkeypatch):
    """Searches that return to the last round's points after a Newton step have reached
    their own fixed point: the descent stops there (converged), with the searches' points,
    instead of alternating with the step until the rounds run out."""
    prob, beams = _cycling(monkeypatch, 0.1)
    start = [FitResult(t, b.at(t), np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 1.0, 10,
                       np.zeros(1), np.zeros(1)) for t, b in zip((52.0, 53.0), beams, strict=True)]
    res, info = multi.descent(prob, beams, [(0.0, 200.0)] * 2, FitSettings(), rounds=8, tol_mm=0.02,
                              start=start, start_move_mm=1.0, newton=True)
    # round 1 moved 2 mm (a step follows), round 2 came back 0.1 mm from the step to round
    # 1's points: stop
    assert info["moves_mm"] == pytest.approx([2.0, 0.1]) and info["newton_mm"] == [0.1]
    assert info["converged"] and [r.t for r in res] == [50.0, 51.0]


def test_no_newton_step_after_the_last_round(monkeypatch):
    """The rounds run out: the points are the last searches' (a step would have no round
    of searches after it), and the fit says it did not converge."""
    prob, beams = _cycling(monkeypatch, 0.1)
    start = [FitResult(t, b.at(t), np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 1.0, 10,
                       np.zeros(1), np.zeros(1)) for t, b in zip((52.0, 53.0), beams, strict=True)]
    res, info = multi.descent(prob, beams, [(0.0, 200.0)] * 2, FitSettings(), rounds=1, tol_mm=0.02,
                              start=start, start_move_mm=1.0, newton=True)
    assert info["moves_mm"] == [2.0] and info["newton_mm"] == [] and not info["converged"]
    assert [r.t for r in res] == [50.0, 51.0]


def test_joint_inflation_is_the_marginal_over_the_conditional_width():
    """On the quadratic loss ``d^T A d`` the Hessian is ``2 A``: each beam's factor is
    ``sqrt(A_bb (A^-1)_bb)`` (two beams: ``1 / sqrt(1 - rho^2)``), 1 for uncoupled beams."""
    A = np.array([[2.0, 0.9, 0.3], [0.9, 1.5, 0.6], [0.3, 0.6, 1.0]])
    beams, fits = _fits([10.0, 21.0, 30.0])
    got = multi.joint_inflation(_Quadratic(A, [10.3, 20.7, 29.6]), beams, fits, 0.25)
    want = np.sqrt(np.diag(A) * np.diag(np.linalg.inv(A)))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert min(got) > 1.0
    beams, fits = _fits([10.0, 20.0])
    rho = 0.6
    got = multi.joint_inflation(_Quadratic([[1.0, rho], [rho, 1.0]], [11.0, 21.0]), beams,
                                    fits, 0.25)
    np.testing.assert_allclose(got, [1 / np.sqrt(1 - rho**2)] * 2, rtol=1e-9)
    got = multi.joint_inflation(_Quadratic(np.eye(2), [11.0, 21.0]), beams, fits, 0.25)
    np.testing.assert_allclose(got, [1.0, 1.0], rtol=1e-9)
    saddle = _Quadratic([[1.0, 0.0], [0.0, -1.0]], [11.0, 21.0])
    assert multi.joint_inflation(saddle, beams, fits, 0.25) == [1.0, 1.0]
