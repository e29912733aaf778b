"""A shot's status tells whether its images are explained: a lens glare the manifest does
not know makes the point ``suspect`` (its point and uncertainty kept in the report), and the
clean scan of the same plate stays ``ok``."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from plyfile import PlyData

from scatterscan.estimate.uncertainty import SUSPECT_P
from scatterscan.io.results import COVARIANCE_KEYS
from scatterscan.run.batch import reconstruct_scan

#: the lens of issue 22's held-out scans: a 0.7 px core, 0.5 % of the light in a 15 px tail
GLARE = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}


@pytest.fixture(scope="module")
def glare_scan(tmp_path_factory):
    from scatterscan.simulator.scene import scene_from_dict
    from scatterscan.simulator.scenes import BUILTIN_SCENES
    from scatterscan.simulator.writer import simulate_scan

    data = BUILTIN_SCENES["white-plate"](512, 384, 1)
    for cam in data["cameras"]:
        cam["psf"] = dict(GLARE)
    scan = tmp_path_factory.mktemp("glare") / "wp"
    simulate_scan(scene_from_dict(data, "white-plate"), scan, seed=0)
    return scan


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_unmodelled_glare_makes_the_shot_suspect(glare_scan, tmp_path):
    res = reconstruct_scan(glare_scan, tmp_path / "out")
    assert [r.status for r in res.rows] == ["suspect"]
    beam = res.report.shots[0].beams[0]
    assert beam.status == "suspect" and "regions disagree" in beam.reason
    regions = beam.estimate.regions
    assert regions.p_value < SUSPECT_P and regions.q > regions.dof
    # the point and its uncertainty stay in the report; points.csv has no coordinates
    assert len(beam.point_rejected) == 3
    assert beam.sigma.model_mm > beam.sigma.stat_mm > 0
    assert beam.sigma.total_mm == pytest.approx(np.hypot(beam.sigma.stat_mm, beam.sigma.model_mm))
    row = _rows(tmp_path / "out" / "points.csv")[0]
    assert row["status"] == "suspect" and row["x"] == ""
    assert float(row["sigma_mm"]) == pytest.approx(beam.sigma.total_mm)
    assert float(row["sigma_model_mm"]) == pytest.approx(beam.sigma.model_mm)
    # the report page says why, and what the point's sigma is made of
    from html import escape

    from scatterscan.report.html import render_report_html

    page = render_report_html(tmp_path / "out")
    assert escape(beam.reason) in page and "regions&#x27; agreement: Q" in page
    assert "σ along the beam:" in page and "model" in page


def test_clean_scan_is_ok_with_its_uncertainty_parts(small_scan, tmp_path):
    out = tmp_path / "out"
    res = reconstruct_scan(small_scan, out)
    assert [r.status for r in res.rows] == ["ok", "ok"]
    for shot, row in zip(res.report.shots, _rows(out / "points.csv"), strict=True):
        beam = shot.beams[0]
        assert beam.estimate.regions.p_value >= SUSPECT_P
        sig = beam.sigma
        assert float(row["sigma_mm"]) == pytest.approx(np.hypot(sig.stat_mm, sig.model_mm))
        assert float(row["sigma_stat_mm"]) == pytest.approx(sig.stat_mm)
        assert float(row["sigma_beam_mm"]) == pytest.approx(sig.beam_mm) and sig.beam_mm > 0
        cov = np.array(sig.covariance)
        assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > -1e-12)
        # the beam's part lies across the beam: the trace less the along-beam total
        assert np.trace(cov) == pytest.approx(sig.total_mm**2 + sig.beam_mm**2)
    vertex = PlyData.read(str(out / "points.ply"))["vertex"]
    names = [p.name for p in vertex.properties]
    assert names[:5] == ["x", "y", "z", "score", "sigma"] and names[5:] == list(COVARIANCE_KEYS)
    assert "sigma_cal_mm" not in _rows(out / "points.csv")[0]  # the scan has no calibration covariance
    assert np.allclose(vertex["cov_xx"], [np.array(s.beams[0].sigma.covariance)[0, 0] for s in res.report.shots],
                       rtol=1e-6)


def test_a_calibration_covariance_widens_the_point_and_gets_its_column(scan_copy, tmp_path):
    from scatterscan.io.calibration import CALIBRATION_FORMAT, CalibrationRecord, write_calibration
    from scatterscan.io.scan import load_scan

    scan = load_scan(scan_copy)
    names = ["front.tx", "front.ty", "side.tx", "side.ty"]
    record = CalibrationRecord(format=CALIBRATION_FORMAT, rms_px=0.02, residual_sigma_px=0.02, dof=100,
                               parameters=names, covariance=(np.eye(4) * 0.05**2).tolist(),
                               tank=scan.tank, cameras=scan.manifest.cameras)
    write_calibration(scan_copy / "calibration.toml", record)
    with open(scan_copy / "scan.toml", "a") as f:
        f.write('\n[calibration]\ncovariance = "calibration.toml"\n')
    res = reconstruct_scan(scan_copy, tmp_path / "out")
    rows = _rows(tmp_path / "out" / "points.csv")
    assert [r["status"] for r in rows] == ["ok", "ok"]
    for shot, row in zip(res.report.shots, rows, strict=True):
        sig = shot.beams[0].sigma
        assert sig.calibration_mm > 0.01 and float(row["sigma_cal_mm"]) == pytest.approx(sig.calibration_mm)
        cov = np.array(sig.covariance)
        b = np.array(shot.beams[0].line.direction)
        b /= np.linalg.norm(b)
        assert float(row["sigma_mm"]) == pytest.approx(np.sqrt(b @ cov @ b))
        assert float(row["sigma_mm"]) >= np.hypot(sig.stat_mm, sig.model_mm) - 1e-12


def test_a_calibrated_lasers_covariance_reaches_the_point(sim_scan, tmp_path):
    """A manifest ``laser`` with a ``covariance`` (``calibrate beam --lasers`` / ``galvo``)
    gives the point its across-beam part: ``line_covariance_at`` of the laser at the point."""
    import shutil
    import tomllib

    from scatterscan.geometry.lines import Line3D, line_covariance_at
    from scatterscan.io.scan import dumps_toml

    scan = tmp_path / "scan"
    shutil.copytree(sim_scan, scan)
    data = tomllib.loads((scan / "scan.toml").read_text())
    laser = data["shots"][0]["laser"]
    C = np.zeros((6, 6))
    C[:3, :3] = 0.05**2 * np.eye(3)
    C[3:, 3:] = 2e-4**2 * np.eye(3)
    C[0, 3] = C[3, 0] = 0.5 * 0.05 * 2e-4
    laser["covariance"] = C.tolist()
    (scan / "scan.toml").write_text(dumps_toml(data))
    exact_res = reconstruct_scan(sim_scan, tmp_path / "exact")
    exact = exact_res.report.shots[0].beams[0]
    res = reconstruct_scan(scan, tmp_path / "out")
    beam = res.report.shots[0].beams[0]
    point = np.asarray(res.rows[0].xyz, float)
    assert exact.sigma.beam_mm == 0.0 and beam.status == exact.status == "ok"
    d = np.asarray(laser["direction"], float)
    line = Line3D(np.asarray(laser["origin"], float), d / np.linalg.norm(d))
    expected = line_covariance_at(line, C, point)
    assert beam.sigma.beam_mm == pytest.approx(np.sqrt(np.trace(expected)), rel=1e-9)
    assert float(_rows(tmp_path / "out" / "points.csv")[0]["sigma_beam_mm"]) == pytest.approx(beam.sigma.beam_mm)
    # across the beam only: the point and its sigma along the beam are the exact laser's
    assert np.array_equal(point, exact_res.rows[0].xyz) and beam.sigma.total_mm == pytest.approx(exact.sigma.total_mm)
    np.testing.assert_allclose(np.array(beam.sigma.covariance) - np.array(exact.sigma.covariance), expected,
                               atol=1e-12)
