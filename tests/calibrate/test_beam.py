"""The beam from two views of a simulated scan (scatterscan.calibrate.beam)."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.beam import beam_from_scan
from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.galvo import beam_angle_deg, line_gap_mm
from scatterscan.geometry.lines import Line3D
from scatterscan.io.scan import load_scan


def _true_beam(scan):
    las = scan.shot("p01").laser
    return Line3D(np.asarray(las.origin, float), np.asarray(las.direction, float))


def test_beam_from_two_views(sim_scan):
    scan = load_scan(sim_scan)
    m = beam_from_scan(sim_scan, "p01")
    true = _true_beam(scan)
    assert m.line.direction @ true.direction > 0  # oriented along the travel
    assert beam_angle_deg(m.line, true) < 0.1  # observed 0.007 deg at 320 x 240
    assert line_gap_mm(m.line, true) < 0.5
    assert true.distance(m.line.point) < 0.5  # observed 0.005 mm
    assert set(m.trails) == {"front", "side"}
    assert min(b - a for a, b in m.spans_mm.values()) > 50


def test_beam_errors(sim_scan):
    with pytest.raises(CalibrationError, match="no shot 'nope'"):
        beam_from_scan(sim_scan, "nope")


@pytest.fixture(scope="module")
def noise_free_scan(tmp_path_factory):
    """The ``sim_scan`` shot without noise, and the scene's sensor to re-noise it."""
    from scatterscan.simulator.scene import scene_from_dict
    from scatterscan.simulator.scenes import BUILTIN_SCENES
    from scatterscan.simulator.writer import simulate_scan

    from ..conftest import SIM_SIGMA_T

    data = BUILTIN_SCENES["white-plate"](320, 240, 1)
    data["medium"]["sigma_t"] = SIM_SIGMA_T
    scene = scene_from_dict(data, "white-plate")
    root = tmp_path_factory.mktemp("noise-free") / "wp"
    simulate_scan(scene, root, seed=0, known_beam=True, noise=False)
    return root, scene.sensor


def test_beam_covariance_against_re_noised_shots(noise_free_scan):
    """The beam's covariance (its trails' fits) against the scatter of the beams measured
    from 30 re-noised copies of one shot: never below it, and at most a few times it (the
    trails' residuals hold structure that the noise does not move and the line averages)."""
    from scatterscan.calibrate.beam import beam_from_views, shot_radiance
    from scatterscan.geometry.lines import line_covariance_at
    from scatterscan.simulator.sensor import expose_float

    root, sensor = noise_free_scan
    scan = load_scan(root)
    cams = {c.name: c for c in scan.cameras()}
    radiance, masks = shot_radiance(scan, "p01")
    clean = beam_from_views(radiance, cams, masks or None)
    P = clean.line.point
    rng = np.random.default_rng(5)
    shifts, turns, lateral, angle = [], [], [], []
    for _ in range(30):
        m = beam_from_views({n: expose_float(im, sensor, rng) for n, im in radiance.items()}, cams, masks or None)
        shifts.append(m.line.at(float(m.line.param(P))) - P)
        turns.append(m.line.direction - clean.line.direction)
        C = m.covariance
        assert C.shape == (6, 6) and np.allclose(C, C.T) and np.linalg.eigvalsh(C)[0] > -1e-15
        lateral.append(np.trace(line_covariance_at(m.line, C, P)))
        angle.append(np.trace(C[3:, 3:]))
        assert m.sigma_lateral_mm == pytest.approx(np.sqrt(np.trace(line_covariance_at(m.line, C, m.line.point))))
    ratio_lateral = np.sqrt(np.mean(lateral) / np.trace(np.cov(np.array(shifts).T)))
    ratio_angle = np.sqrt(np.mean(angle) / np.trace(np.cov(np.array(turns).T)))
    assert 1.0 < ratio_lateral < 6.0  # observed 3.6 (0.028 mm against 0.0078 mm)
    assert 1.0 < ratio_angle < 4.0  # observed 2.5 (1.10 mrad against 0.44 mrad)
    # the noise-free shot's own beam is that close to the truth
    true = _true_beam(scan)
    assert true.distance(P) < 3 * clean.sigma_lateral_mm
