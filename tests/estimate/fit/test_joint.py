"""The joint refinement of the point and the beam (``FitSettings.joint_beam``)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from scatterscan.detect.trail import Trail2D
from scatterscan.estimate.fit import FitSettings, TrailLine
from scatterscan.geometry.camera import Camera


def _cam():
    K = np.array([[2.0, 0, 200.0], [0, 2.0, 150.0], [0, 0, 1]])
    return Camera("c", "orthographic", 400, 300, K, np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 4000.0])


def test_trail_line_residual_and_sigma_are_exact():
    cam = _cam()
    # the image line v = 150 (world y = 0) from u = 150 to 250, direction +u
    tr = Trail2D(point=np.array([200.0, 150.0]), direction=np.array([1.0, 0.0]),
                 normal=np.array([0.0, 1.0]), start=np.array([150.0, 150.0]),
                 end=np.array([250.0, 150.0]), mask_hit=np.array([250.0, 150.0]), width_px=1.2,
                 trail_mask=np.zeros((300, 400), bool), threshold=3.0, noise_sigma=0.1,
                 hough_votes=100, residual_rms_px=0.2, n_samples=100)
    tl = TrailLine(cam, tr)
    X = np.array([10.0, 0.0, 5.0])  # u = 220, v = 150: on the line
    assert tl.residual_px(X) == pytest.approx(0.0, abs=1e-12)
    Y = np.array([10.0, 1.5, 5.0])  # v = 147: 3 px off the line
    assert abs(tl.residual_px(Y)) == pytest.approx(3.0, abs=1e-12)
    # at the line's centre only the offset error counts; 20 px along, the angle's too
    assert tl.sigma_px(np.array([0.0, 0.0, 0.0])) == pytest.approx(0.2 / 10.0, rel=1e-12)
    ang = 0.2 * np.sqrt(12.0 / 100) / 100.0
    assert tl.sigma_px(X) == pytest.approx(np.hypot(0.02, 20.0 * ang), rel=1e-12)


@pytest.mark.slow
def test_joint_refinement_lowers_its_objective_and_stays_near_the_beam(small_scan, tmp_path):
    from scatterscan.run.batch import reconstruct_scan
    from scatterscan.shot import ReconstructSettings

    on = reconstruct_scan(small_scan, tmp_path / "on",
                          settings=ReconstructSettings(fit=FitSettings(joint_beam=True)))
    off = reconstruct_scan(small_scan, tmp_path / "off")
    truth = {r["shot"]: np.array([float(r["x"]), float(r["y"]), float(r["z"])])
             for r in csv.DictReader(open(small_scan.parent / "wp.truth.csv"))}
    for row_on, row_off, rep in zip(on.rows, off.rows, on.report.shots, strict=True):
        assert row_on.status == row_off.status == "ok"
        j = rep.estimate.joint
        assert j["objective_after"] <= j["objective_before"]
        assert 0 < j["evaluations"] <= FitSettings().joint_evals + 1
        # it moves the point by a fraction of a millimetre, off the beam by less
        assert j["moved_mm"] < 0.3 and j["off_beam_mm"] <= j["moved_mm"] + 1e-12
        assert np.linalg.norm(np.asarray(row_on.xyz) - truth[row_on.shot]) < 0.3
    # off by default: the point is the search's, on the beam, and no refinement is reported
    assert all(rep.estimate.joint == {} for rep in off.report.shots)


@pytest.mark.slow
def test_coarse_scan_on_a_pixel_subset_finds_the_same_point(small_scan):
    from scatterscan.detect.mask import scan_masks
    from scatterscan.io.scan import load_scan
    from scatterscan.shot import ReconstructSettings, reconstruct_shot

    scan = load_scan(small_scan)
    masks = scan_masks(scan)
    sid = scan.shot_ids[0]
    [a] = reconstruct_shot(scan, sid, masks, ReconstructSettings(fit=FitSettings(coarse_pixels=0))).rows
    res = reconstruct_shot(scan, sid, masks, ReconstructSettings())
    [b], rep = res.rows, res.report
    assert FitSettings().coarse_pixels < rep.estimate.n_pixels["front"]
    assert a.status == b.status == "ok"
    assert np.linalg.norm(np.subtract(a.xyz, b.xyz)) < 0.05
