"""End to end: pinhole cameras 1 m away (distortion, refraction) and cameras 20 deg off the
walls' normals (refraction), simulated and reconstructed (issue 5, items 1 and 2)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from scatterscan.beam import line as beam_line
from scatterscan.beam.line import beam_from_trails
from scatterscan.detect.mask import scan_masks
from scatterscan.detect.trails import detect_trails
from scatterscan.evaluation import evaluate
from scatterscan.io.scan import load_scan
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.shot.images import load_shot_images
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

pytestmark = pytest.mark.slow

SIZE = (384, 288)
SHOTS = 2


def _scene(name, shots=SHOTS):
    return builtin_scene(name, *SIZE, shots=shots)


@pytest.fixture(scope="module")
def oblique(tmp_path_factory):
    d = tmp_path_factory.mktemp("oblique")
    sim = simulate_scan(_scene("white-plate-oblique", 1), d / "scan", seed=0)
    return d, sim


@pytest.fixture(scope="module")
def perspective(tmp_path_factory):
    d = tmp_path_factory.mktemp("perspective")
    sim = simulate_scan(_scene("white-plate-perspective"), d / "scan", seed=0)
    return d, sim


def test_oblique_cameras_need_refraction(oblique):
    d, sim = oblique
    reconstruct_scan(d / "scan", d / "out")
    straight = reconstruct_scan(d / "scan", d / "out-straight",
                                settings=ReconstructSettings(refraction=False))
    s = evaluate(d / "out" / "points.csv", sim.truth_csv).summary
    assert s.n_ok == s.n == 1
    assert s.max_3d_mm < 0.5
    # straight rays through walls met at 20 deg miss by centimetres, and the images say the
    # model is wrong: the point is suspect, kept in the report
    beam = straight.report.shots[0].beams[0]
    assert [r.status for r in straight.rows] == ["suspect"]
    with open(sim.truth_csv) as f:
        truth = next(csv.DictReader(f))
    miss = np.linalg.norm(np.subtract(beam.point_rejected, [float(truth[k]) for k in "xyz"]))
    assert miss > 10.0


def test_perspective_cameras(perspective):
    d, sim = perspective
    reconstruct_scan(d / "scan", d / "out")
    s = evaluate(d / "out" / "points.csv", sim.truth_csv).summary
    assert s.n_ok == s.n == SHOTS
    assert s.max_3d_mm < 0.5


def test_perspective_beam_meets_the_view_rays(perspective, monkeypatch):
    """Behind a flat wall a pinhole's rays through the trail are no plane: the beam is
    fitted to the rays; the plane intersection alone misses the true beam by more."""
    d, sim = perspective
    scan = load_scan(d / "scan")
    scene = _scene("white-plate-perspective")
    masks = scan_masks(scan).masks
    cams = {c.name: c for c in scan.cameras()}

    def beam_error(sid):
        images = load_shot_images(scan, sid).radiance
        trails = {n: detect_trails(img, masks[n], 2)[0] for n, img in images.items()}
        beam = beam_from_trails(cams, trails, scan.shot(sid).laser, sid, 0.5)
        shot = next(s for s in scene.shots if s.id == sid)
        o, u = np.asarray(shot.origin), shot.unit_direction()
        ts = np.linspace(150.0, 400.0, 6)  # the beam from the trail to the plate
        return float(np.max(beam.line.distance(o + ts[:, None] * u))), beam.info()

    fitted = [beam_error(s.id) for s in scene.shots]
    assert all(rep.ray_fit_rms_px is not None for _, rep in fitted)
    monkeypatch.setattr(beam_line, "planar_rays", lambda cam: True)  # the plane intersection alone
    planes = [beam_error(s.id) for s in scene.shots]
    e_fit = max(e for e, _ in fitted)
    e_planes = max(e for e, _ in planes)
    assert e_fit < 0.1
    assert e_planes > 2 * e_fit
