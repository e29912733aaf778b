"""The galvo model is recovered from synthetic calibration shots with known (noisy) beams."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.galvo import GalvoModel, fit_galvo, sweep_lasers
from scatterscan.calibrate.synthetic import rotation_from_euler
from scatterscan.geometry.lines import Line3D

TRUE = GalvoModel(rotation_from_euler(100, 20, -35), [150.0, 380.0, 120.0], 12.0, [1.02, 0.97], [0.6, -0.8])


def _shots(rng, noise_mm=0.05, noise_dir=2e-4):
    th = np.array([[a, b] for a in (-8, 0, 8) for b in (-8, 0, 8)], float)
    o, d = TRUE.beams(th)
    beams = []
    for oi, di in zip(o, d, strict=True):
        p = oi - (oi @ di) * di + rng.normal(0, noise_mm, 3)  # measured near the tank centre
        dn = di + rng.normal(0, noise_dir, 3)
        beams.append(Line3D(p, dn / np.linalg.norm(dn)))
    return th, beams


def test_galvo_recovered_from_shots():
    rng = np.random.default_rng(3)
    th, beams = _shots(rng)
    fit = fit_galvo(th, beams)
    assert fit.rms_mm < 0.2  # observed 0.087 mm (noise 0.05 mm per axis, 0.01 deg)
    assert fit.angle_rms_deg < 0.05
    m = fit.model
    assert abs(m.mirror_distance_mm - 12.0) < 0.5
    np.testing.assert_allclose(m.scale, TRUE.scale, atol=5e-3)
    # beams of new angles (held out, inside the calibrated range): direction and position
    test = rng.uniform(-9, 9, (20, 2))
    o1, d1 = TRUE.beams(test)
    o2, d2 = m.beams(test)
    ang = np.degrees(np.arccos(np.clip(np.sum(d1 * d2, axis=1), -1, 1)))
    X = o1 - np.sum(o1 * d1, axis=1)[:, None] * d1  # true beam point nearest the tank centre
    v = X - o2
    gap = np.linalg.norm(v - np.sum(v * d2, axis=1)[:, None] * d2, axis=1)
    assert ang.max() < 0.05  # observed 0.016 deg
    assert gap.max() < 0.2  # observed 0.05 mm


def test_exact_shots_fit_exactly():
    th, beams = _shots(np.random.default_rng(0), 0.0, 0.0)
    fit = fit_galvo(th, beams)
    assert fit.rms_mm < 1e-4 and fit.angle_rms_deg < 1e-5


def test_sweep_lasers_enter_the_tank():
    th = np.array([[0.0, 0.0], [5.0, -5.0]])
    lasers = sweep_lasers(TRUE, th, box=([-300.0] * 3, [300.0] * 3))
    o, d = TRUE.beams(th)
    for las, di in zip(lasers, d, strict=True):
        assert np.max(np.abs(las["origin"])) == pytest.approx(300.0)  # on the box
        np.testing.assert_allclose(las["direction"], di)


def test_too_few_shots():
    th, beams = _shots(np.random.default_rng(0))
    with pytest.raises(CalibrationError, match="at least 4 shots"):
        fit_galvo(th[:3], beams[:3])
    with pytest.raises(CalibrationError, match="3 angle pairs but 4 beams"):
        fit_galvo(th[:3], beams[:4])


def test_model_round_trip():
    assert GalvoModel.from_dict(TRUE.to_dict()).to_dict() == TRUE.to_dict()
    with pytest.raises(CalibrationError, match="galvo.scale: missing required key"):
        GalvoModel.from_dict({k: v for k, v in TRUE.to_dict().items() if k != "scale"})


def test_sweep_lasers_covariance_matches_the_scatter_of_refits():
    """Each sweep beam's covariance (from the fit's parameter covariance) against the
    scatter of the same beam over fits to re-noised calibration shots."""
    from scatterscan.geometry.lines import line_covariance_at

    test = np.array([[4.0, -6.0], [-7.0, 2.0]])
    box = ([-300.0] * 3, [300.0] * 3)
    rng = np.random.default_rng(11)
    fits = [fit_galvo(*_shots(rng), initial=TRUE) for _ in range(60)]
    ref = sweep_lasers(TRUE, test, box)
    for k, las in enumerate(ref):
        line = Line3D(np.asarray(las["origin"]), np.asarray(las["direction"]))
        P = line.at(300.0)  # in the tank, 300 mm past where the beam enters it
        shifts = []
        for f in fits:
            o, d = f.model.beams(test[k])
            moved = Line3D(o[0], d[0])
            shifts.append(moved.at(float(moved.param(P))) - P)
        scatter = float(np.trace(np.cov(np.array(shifts).T)))
        predicted = [float(np.trace(line_covariance_at(line, np.array(sweep_lasers(f.model, test, box, f.covariance)[k]
                                                                      ["covariance"]), P))) for f in fits[:10]]
        assert np.sqrt(np.median(predicted) / scatter) == pytest.approx(1.0, abs=0.2)  # observed 0.89-1.10


def test_sweep_lasers_without_a_finite_covariance_have_none():
    th = np.array([[0.0, 0.0]])
    assert "covariance" not in sweep_lasers(TRUE, th)[0]
    assert "covariance" not in sweep_lasers(TRUE, th, covariance=np.full((11, 11), np.nan))[0]
    las = sweep_lasers(TRUE, th, covariance=np.eye(11) * 1e-6)[0]
    C = np.array(las["covariance"])
    assert C.shape == (6, 6) and np.allclose(C, C.T) and np.linalg.eigvalsh(C)[0] > -1e-15
