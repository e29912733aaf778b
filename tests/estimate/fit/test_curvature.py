"""The central-difference expansion and the marginal widening shared by the glossy model
and the joint fit of several beams."""

from __future__ import annotations

import numpy as np

from scatterscan.estimate.fit.curvature import central_expansion, marginal_widening


def test_central_expansion_is_exact_on_a_quadratic_and_calls_each_offset_once():
    A = np.array([[3.0, 0.5, -0.4], [0.5, 2.0, 0.3], [-0.4, 0.3, 1.0]])
    b = np.array([0.7, -1.1, 0.2])
    h = np.array([0.25, 0.1, 2.0])
    calls = []

    def f(k):
        calls.append(k)
        x = np.asarray(k, float) * h
        return float(0.5 * x @ A @ x + b @ x + 4.0)

    f0, g, H = central_expansion(f, h)
    assert f0 == 4.0
    np.testing.assert_allclose(g, b, rtol=1e-12)
    np.testing.assert_allclose(H, A, rtol=1e-12)
    assert len(calls) == len(set(calls)) == 1 + 2 * 3 + 3 * 2  # 1 + 2n + n(n - 1)


def test_marginal_widening():
    rho = 0.8
    np.testing.assert_allclose(marginal_widening([[1.0, rho], [rho, 1.0]]),
                               [1 / np.sqrt(1 - rho**2)] * 2, rtol=1e-12)
    np.testing.assert_allclose(marginal_widening(np.diag([2.0, 5.0])), [1.0, 1.0])
    assert marginal_widening([[1.0, 0.0], [0.0, -1.0]]) is None  # a saddle
    assert marginal_widening([[1.0, 1.0], [1.0, 1.0]]) is None  # singular
    assert marginal_widening(np.zeros((0, 0))) is None
