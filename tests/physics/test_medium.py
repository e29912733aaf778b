"""The medium: Henyey–Greenstein phase function, validation, presets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from scatterscan.physics.medium import (
    NARASIMHAN_2006,
    PRESETS,
    Medium,
    diluted_milk,
    hg_phase,
    hg_scalar,
    preset,
)

G_VALUES = [-0.9, -0.3, 0.0, 0.3, 0.714, 0.902, 0.97]


def _sphere_integral(f, g):
    """``2 pi int_{-1}^{1} f(mu) dmu`` with the forward (or backward) peak resolved."""
    pts = [1 - 10 * (1 - abs(g)) ** 2, 1 - (1 - abs(g)) ** 2] if abs(g) > 0.5 else None
    if pts is not None and g < 0:
        pts = [-p for p in pts[::-1]]
    v, _ = integrate.quad(f, -1.0, 1.0, points=pts, epsabs=1e-15, epsrel=1e-12, limit=500)
    return 2 * math.pi * v


@pytest.mark.parametrize("g", G_VALUES)
def test_hg_normalised_over_the_sphere(g):
    assert _sphere_integral(lambda mu: hg_phase(mu, g), g) == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("g", G_VALUES)
def test_hg_mean_cosine_is_g(g):
    mean_cos = _sphere_integral(lambda mu: mu * hg_phase(mu, g), g)
    assert mean_cos == pytest.approx(g, rel=1e-9, abs=1e-12)


def test_hg_isotropic_and_scalar_kernel_agree():
    mu = np.linspace(-1, 1, 41)
    np.testing.assert_allclose(hg_phase(mu, 0.0), 1 / (4 * np.pi), rtol=1e-15)
    for g in G_VALUES:
        ref = hg_phase(mu, g)
        np.testing.assert_allclose([hg_scalar(float(m), g) for m in mu], ref, rtol=1e-14)
        np.testing.assert_allclose(Medium(1e-3, 1.0, g).phase(mu), ref, rtol=1e-15)


def test_hg_peak_value():
    g = 0.714
    assert hg_phase(1.0, g) == pytest.approx((1 + g) / (4 * np.pi * (1 - g) ** 2), rel=1e-14)


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(sigma_t=0.0), "sigma_t"),
        (dict(sigma_t=-1e-4), "sigma_t"),
        (dict(sigma_t=float("nan")), "sigma_t"),
        (dict(albedo=1.5), "albedo"),
        (dict(g=1.0), "g"),
        (dict(g=-1.0), "g"),
    ],
)
def test_medium_rejects_bad_values(kw, field):
    with pytest.raises(ValueError, match=field):
        Medium(**kw)


def test_sigma_s_and_presets():
    m = Medium(2e-4, 0.75, 0.5)
    assert m.sigma_s == pytest.approx(1.5e-4, rel=1e-15)
    assert preset("paper") == Medium(1.23e-4, 1.0, 0.714)
    assert preset("paper-x4").sigma_t == pytest.approx(4 * 1.23e-4)
    with pytest.raises(ValueError, match="unknown medium preset"):
        preset("ink")
    for m in PRESETS.values():
        assert m.sigma_t > 0


def test_dilution_is_linear():
    row = NARASIMHAN_2006["regular-milk"]
    m1 = diluted_milk("regular-milk", 1.0, 180.0)
    m2 = diluted_milk("regular-milk", 2.0, 180.0)
    assert m2.sigma_t == pytest.approx(2 * m1.sigma_t, rel=1e-14)
    assert m1.sigma_t == pytest.approx(row["sigma_t"] * (1 / 180) / (15 / 23), rel=1e-14)
    assert m1.albedo == pytest.approx(row["sigma_s"] / row["sigma_t"])
    assert m1.g == row["g"]
    with pytest.raises(ValueError, match="sample volume unknown"):
        diluted_milk("lowfat-soy-milk", 1.0, 180.0)
