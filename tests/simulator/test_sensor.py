"""The camera sensor: photon and read noise statistics, brackets, response."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.simulator.scene import SensorSpec
from scatterscan.simulator.sensor import (
    auto_gain,
    calibration_bracket,
    expose_bracket,
    expose_float,
    inverse_tone_curve,
    tone_curve,
)

N = 400_000


def _z(stat, expected, se):
    return abs(stat - expected) / se


@pytest.mark.parametrize("electrons", [3.0, 40.0, 2500.0])
def test_float_output_mean_and_variance_photon_noise(electrons):
    """No read noise: e ~ Poisson(G L t), output e / (G t): mean L, variance L / (G t)."""
    spec = SensorSpec(exposure=10.0, gain=1e6, read_noise=0.0)
    L = electrons / (spec.gain * spec.exposure)
    x = expose_float(np.full(N, L), spec, np.random.default_rng(1)).astype(np.float64)
    m = x.mean()
    var = x.var(ddof=1)
    var_true = L / (spec.gain * spec.exposure)
    se_mean = np.sqrt(var_true / N)
    se_var = np.std((x - m) ** 2) / np.sqrt(N)
    assert _z(m, L, se_mean) < 5
    assert _z(var, var_true, se_var) < 5
    # float32 output
    assert expose_float(np.full(3, L), spec, np.random.default_rng(1)).dtype == np.float32


def test_read_noise_adds_its_variance():
    spec = SensorSpec(exposure=2.0, gain=5e5, read_noise=3.0)
    L = 50.0 / (spec.gain * spec.exposure)
    x = expose_float(np.full(N, L), spec, np.random.default_rng(2)).astype(np.float64)
    Gt = spec.gain * spec.exposure
    var_true = L / Gt + (spec.read_noise / Gt) ** 2
    se_var = np.std((x - x.mean()) ** 2) / np.sqrt(N)
    assert _z(x.mean(), L, np.sqrt(var_true / N)) < 5
    assert _z(x.var(ddof=1), var_true, se_var) < 5


def test_noise_off_is_the_radiance_and_seeds_reproduce():
    spec = SensorSpec()
    rad = np.random.default_rng(0).uniform(0, 1e-8, size=(30, 40))
    clean = expose_float(rad, spec, np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(clean, rad.astype(np.float32), rtol=1e-7)
    a = expose_float(rad, spec, np.random.default_rng(5))
    b = expose_float(rad, spec, np.random.default_rng(5))
    c = expose_float(rad, spec, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    # negative radiance (numerical noise) is clipped to zero before the photon noise
    assert np.all(expose_float(np.full(10, -1.0), spec, np.random.default_rng(0), False) == 0)


def test_bracket_saturates_and_quantises_linear_16_bit():
    spec = SensorSpec(full_well=1000.0, read_noise=0.0, bits=16, response="linear")
    gain = 10.0
    rad = np.array([0.0, 0.001, 0.013, 0.5, 1.0, 3.3, 100.0])
    out = expose_bracket(rad, spec, np.random.default_rng(0), gain, noise=False)
    assert [t for t, _ in out] == [1.0, 2.0, 4.0, 8.0, 15.0, 20.0, 30.0]
    for t, q in out:
        assert q.dtype == np.uint16
        e = rad * gain * t
        expect = np.round(np.clip(e / spec.full_well, 0, 1) * 65535).astype(np.uint16)
        np.testing.assert_array_equal(q, expect)
        assert q[-1] == 65535  # saturated
        assert np.all(q[e >= spec.full_well] == 65535)
    # longer exposures are never darker
    stack = np.stack([q for _, q in out]).astype(int)
    assert np.all(np.diff(stack, axis=0) >= 0)


def test_bracket_with_noise_stays_in_range_and_integer():
    spec = SensorSpec(full_well=2000.0, read_noise=5.0, bits=8, response="gamma")
    rad = np.random.default_rng(1).uniform(0, 50, size=(64, 64))
    for _, q in expose_bracket(rad, spec, np.random.default_rng(3), 2.0):
        assert q.dtype == np.uint8
        assert q.min() >= 0 and q.max() <= 255
    # the brightest pixels saturate in the long exposures
    assert expose_bracket(rad, spec, np.random.default_rng(3), 2.0)[-1][1].max() == 255


@pytest.mark.parametrize("bits, top, dtype", [(8, 255, np.uint8), (16, 65535, np.uint16)])
def test_gamma_response(bits, top, dtype):
    spec = SensorSpec(full_well=1e4, read_noise=0.0, bits=bits, response="gamma",
                      bracket=[1.0, 3.0])
    x = np.linspace(0.0, 1.2, 101)  # fraction of the well at t = 1
    out = expose_bracket(x * spec.full_well, spec, np.random.default_rng(0), 1.0, noise=False)
    for t, q in out:
        assert q.dtype == dtype
        expect = np.round(np.clip(x * t, 0, 1) ** (1 / 2.2) * top).astype(dtype)
        np.testing.assert_array_equal(q, expect)
    # a quarter of the well reads 0.25^(1/2.2) of full scale, not a quarter
    q = expose_bracket(np.array([0.25 * spec.full_well]), spec, np.random.default_rng(0), 1.0,
                       noise=False)[0][1]
    assert q[0] == round(0.25 ** (1 / 2.2) * top)


def test_auto_gain_puts_the_peak_at_half_the_well_in_the_shortest_exposure():
    spec = SensorSpec(bracket=[30.0, 0.5, 4.0])
    g = auto_gain(2e-7, spec)
    assert 2e-7 * g * 0.5 == pytest.approx(spec.full_well / 2, rel=1e-14)
    assert np.isfinite(auto_gain(0.0, spec))


@pytest.mark.parametrize("response", ["linear", "gamma", "film"])
def test_tone_curve_inverse_and_ends(response):
    spec = SensorSpec(response=response)
    x = np.linspace(0.0, 1.0, 101)
    y = tone_curve(x, spec)
    assert y[0] == 0.0 and y[-1] == pytest.approx(1.0) and np.all(np.diff(y) > 0)
    np.testing.assert_allclose(inverse_tone_curve(y, spec), x, atol=1e-12)


def test_film_toe_and_shoulder():
    spec = SensorSpec(response="film", film_contrast=1.3, film_shoulder=0.3)
    lo = tone_curve(np.array([1e-4, 2e-4]), spec)
    assert lo[1] / lo[0] == pytest.approx(2**1.3, rel=1e-3)  # x^p in the shadows
    slope = np.diff(tone_curve(np.array([0.5, 0.51, 0.99, 1.0]), spec))[[0, 2]]
    assert slope[1] < 0.6 * slope[0]  # it bends over before the well is full


def test_calibration_bracket_spans_the_codes():
    spec = SensorSpec(response="film", bits=8, bracket=[1.0, 4.0])
    (t1, q1), (t4, q4) = calibration_bracket(spec, (64, 64), np.random.default_rng(0))
    assert (t1, t4) == (1.0, 4.0) and q1.dtype == np.uint8
    assert q1.max() == 255 and q1.min() == 0 and np.unique(q1).size > 200
