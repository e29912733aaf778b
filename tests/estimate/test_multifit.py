"""The joint fit of several beams starts each beam's clamp from the other beams' normal."""

from __future__ import annotations

import numpy as np

from scatterscan.estimate import multifit
from scatterscan.estimate.modelfit import FitResult, FitSettings, _Problem
from scatterscan.geometry.lines import Line3D


class _Stub(_Problem):
    """A problem whose loss at any t is the angle (rad) between the clamp's start and
    ``true``: only a start near the surface's normal finds the low loss."""

    def __init__(self, true):
        self.true = np.asarray(true, float) / np.linalg.norm(true)
        self.beam = Line3D(np.zeros(3), np.array([0.0, 0.0, 1.0]))
        self.starts = []

    def _evaluate(self, t, clamp, stop_at=()):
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

    monkeypatch.setattr(multifit, "_search", fake_search)
    prob = object.__new__(_Problem)
    prob.extra = None
    monkeypatch.setattr(_Problem, "basis", lambda self, P, clamp: np.zeros((1, 3)))
    beams = [Line3D(np.array([float(k), 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) for k in range(3)]
    multifit._descent(prob, beams, [(0.0, 10.0)] * 3, FitSettings(), rounds=1, tol_mm=0.0)
    assert seen[:3] == [None, None, None]  # the independent start
    # round 1: beam 0 sees beams 1, 2 (both along x); beam 1 sees 0 (z) and 2 (x)
    np.testing.assert_allclose(seen[3], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(seen[4], [0.5, 0.0, 0.5])
    np.testing.assert_allclose(seen[5], [0.5, 0.0, 0.5])
    assert prob.hint is None
