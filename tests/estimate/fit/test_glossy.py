"""The fit's glossy model (issue 5, item 7): a lobe about the beam's mirror direction for
a fitted normal and exponent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.estimate.fit.glossy import LOBE_EXPONENTS
from scatterscan.estimate.fit.problem import FitProblem, incident
from scatterscan.evaluation import evaluate
from scatterscan.io.report import read_report
from scatterscan.run.batch import reconstruct_scan
from scatterscan.simulator.scenes import GLOSSY_MATERIAL, PLATE_N, builtin_scene
from scatterscan.simulator.writer import simulate_scan


def _mirror(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    return v - 2.0 * (v @ n) * n


unit = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.asarray(v) / np.linalg.norm(v))


@settings(max_examples=100, deadline=None)
@given(n=unit, b=unit)
def test_incident_direction_of_a_reflected_beam(n, b):
    """Read as a mirror's reflected beam (its line pointing back at the spot), the beam's
    lobe lies about ``-b``: the incident direction is the one whose mirror image is ``-b``."""
    np.testing.assert_allclose(_mirror(incident(b, n, True), n), -b, atol=1e-12)
    np.testing.assert_array_equal(incident(b, n, False), b)
    assert np.isclose(np.linalg.norm(incident(b, n, True)), 1.0)


@pytest.fixture(scope="module")
def glossy_shot(tmp_path_factory):
    d = tmp_path_factory.mktemp("glossy")
    sim = simulate_scan(builtin_scene("glossy-plate", 384, 288, shots=1), d / "scan", seed=0)
    reconstruct_scan(d / "scan", d / "out")
    rep = read_report(d / "out" / "report.json").shots[0]
    return d, sim, rep


@pytest.mark.slow
def test_glossy_plate_end_to_end(glossy_shot):
    """A plate whose light goes mostly into a Blinn-Phong lobe (rho_g 0.5, e = 20): the
    Lambertian fit is poor (and lobes about *its* normal, the former model, left such a
    plate ``poor_fit``); the glossy model's point, normal and exponent are right."""
    d, sim, rep = glossy_shot
    assert rep.status == "ok", rep.reason
    est = rep.estimate
    assert est.glossy is True and est.reduced_chi2 < 1.5
    lobe = est.lobe
    assert lobe.beam == "incident" and lobe.amplitude > 0
    n_true = np.asarray(PLATE_N) / np.linalg.norm(PLATE_N)
    angle = np.degrees(np.arccos(np.clip(np.dot(lobe.normal, n_true), -1.0, 1.0)))
    assert angle < 2.0
    assert est.normal == pytest.approx(lobe.normal)
    e_true = GLOSSY_MATERIAL["exponent"]
    assert 0.6 * e_true < lobe.exponent < 1.6 * e_true
    assert LOBE_EXPONENTS[0] <= lobe.exponent <= LOBE_EXPONENTS[1]
    ev = evaluate(d / "out" / "points.csv", sim.truth_csv).summary
    assert ev.n_ok == 1 and ev.max_3d_mm < 0.3


class _Prob:
    """What :meth:`FitProblem.lobe_loss` reads of a fit problem, with a fixed diffuse basis."""

    def __init__(self, y, G):
        from scatterscan.estimate.fit import FitSettings

        self.settings = FitSettings()
        self.y, self.G = y, G
        self.gain = np.ones(y.size)
        self.y_floor, self.v0 = 0.1, 1e-12
        self.onehot = np.ones((y.size, 1))
        self.extra = None
        self.beam = type("B", (), {"direction": np.array([0.0, 0.0, -1.0])})()
        self.o = self.d = np.zeros((y.size, 3))
        self.sn = self.sf = np.zeros(y.size)
        self.medium = self.surfaces = None
        self.solve = FitProblem.solve.__get__(self)
        self.solve_numpy = FitProblem.solve_numpy.__get__(self)
        self.var = FitProblem.var.__get__(self)
        self.lobe_loss = FitProblem.lobe_loss.__get__(self)

    def basis(self, P, clamp):
        return self.G


@pytest.mark.parametrize("diffuse, lobe", [(2.0, 3.0), (2.0, -1.0), (-1.0, -1.0)])
def test_glossy_loss_drops_negative_amplitudes(monkeypatch, diffuse, lobe):
    """Light cannot be negative: an amplitude that comes out below 0 is dropped and the
    rest refitted; with none left the offsets alone remain."""
    from scatterscan.estimate.fit import problem

    rng = np.random.default_rng(3)
    n = np.array([0.0, 0.0, 1.0])
    G = np.zeros((400, 3))
    G[:, 2] = rng.uniform(1.0, 2.0, 400)  # G @ n: the diffuse column
    col = rng.uniform(0.0, 3.0, 400)  # the lobe's column
    monkeypatch.setattr(problem, "halo_radiance", lambda *a, **k: col)
    y = 5.0 + diffuse * G[:, 2] + lobe * col
    loss, m, _, amp = _Prob(y, G).lobe_loss(np.zeros(3), n, 20.0)
    if lobe > 0:
        assert amp == pytest.approx(lobe, rel=1e-6) and m[2] == pytest.approx(diffuse, rel=1e-6)
        assert loss == pytest.approx(0.0, abs=1e-6)
    elif diffuse > 0:
        assert amp == 0.0 and m[2] > 0 and loss > 1.0
    else:
        assert amp == 0.0 and np.all(m == 0.0) and loss > 1.0


class _Beam:
    """A straight beam along ``-z`` from the origin (what :func:`lobe_inflation` reads)."""

    direction = np.array([0.0, 0.0, -1.0])

    def at(self, t):
        return t * self.direction


def _frame(n0):
    """The frame of the tangent plane of ``n0`` in which :func:`lobe_inflation` moves the
    normal (``scatterscan.estimate.fit.glossy``'s, written out here)."""
    a = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n0, a)


class _QuadraticLoss:
    """A fit problem whose :meth:`FitProblem.lobe_loss` is ``1/2 v^T H v`` in
    ``v = (t - t0, n . a1, n . a2, log(e / e0))`` (``a1, a2``: the frame of ``n0`` that
    :func:`lobe_inflation` uses)."""

    def __init__(self, H, t0, n0, e0):
        self.H, self.t0, self.e0 = H, t0, e0
        self.a1, self.a2 = _frame(n0)

    def lobe_loss(self, P, n, e, reflected=False):
        v = np.array([-P[2] - self.t0, n @ self.a1, n @ self.a2, np.log(e / self.e0)])
        return 100.0 + 0.5 * v @ self.H @ v, None, None, 0.0


@pytest.mark.parametrize("corr", [0.0, 0.5, 0.9])
def test_lobe_inflation_is_the_marginal_over_the_conditional_width(corr):
    """For a quadratic loss the factor is ``sqrt(H_tt (H^-1)_tt)``: 1 when the lobe does
    not trade off against the point, ``1 / sqrt(1 - rho^2)`` for a correlation rho."""
    from scatterscan.estimate.fit import glossy

    s = np.array([0.05, 0.01, 0.02, 0.1])  # the parameters' widths
    C = np.diag(s ** 2)
    C[0, 1] = C[1, 0] = corr * s[0] * s[1]  # the point trades off with one tilt
    H = 2.0 * np.linalg.inv(C)  # loss = chi2: cov = 2 H^-1
    n0 = np.array([0.0, 0.6, 0.8])
    t_sigma = float(np.sqrt(2.0 / H[0, 0]))  # the conditional width
    f = glossy.lobe_inflation(_QuadraticLoss(H, 40.0, n0, 20.0), _Beam(), 40.0, n0, 20.0, False, t_sigma)
    assert f == pytest.approx(1.0 / np.sqrt(1.0 - corr ** 2), rel=2e-3)
    assert f == pytest.approx(np.sqrt(H[0, 0] * np.linalg.inv(H)[0, 0]), rel=2e-3)


def test_lobe_inflation_refuses_a_saddle_and_a_missing_width():
    from scatterscan.estimate.fit import glossy

    H = np.diag([800.0, 2e4, -5e3, 200.0])  # a saddle in one tilt
    n0 = np.array([0.0, 0.0, 1.0])
    prob = _QuadraticLoss(H, 10.0, n0, 20.0)
    assert np.isnan(glossy.lobe_inflation(prob, _Beam(), 10.0, n0, 20.0, False, 0.05))
    assert np.isnan(glossy.lobe_inflation(prob, _Beam(), 10.0, n0, 20.0, False, float("nan")))


@pytest.mark.slow
@pytest.mark.parametrize("offset_mm", [-15.0, 30.0])
def test_glossy_search_does_not_depend_on_the_lambertian_start(glossy_shot, monkeypatch, tmp_path,
                                                                 offset_mm):
    """The Lambertian fit of a glossy spot can lie far from it (32 mm on a 1024 x 768
    plate shot): the lobe fitted there is wrong, and the scan with it and the joint
    refinement end in another minimum. Further rounds of scan and refinement, while the
    refinement moves the point beyond the fine scan's reach, find the same point as from
    a good start. (With one round the point moved by 0.15 mm from 15 mm off, 0.06 mm from
    30 mm.)"""
    from dataclasses import replace

    from scatterscan.estimate.fit import glossy, point

    d, sim, rep = glossy_shot
    search = glossy.glossy_search

    def shifted(prob, beam, t0, t1, settings, start):
        return search(prob, beam, t0, t1, settings, replace(start, t=start.t + offset_mm))

    monkeypatch.setattr(point, "glossy_search", shifted)  # fit_point's glossy search
    reconstruct_scan(d / "scan", tmp_path / "out")
    moved = read_report(tmp_path / "out" / "report.json").shots[0]
    assert moved.status == "ok"
    assert abs(moved.estimate.t_mm - rep.estimate.t_mm) < 0.01
