"""The clamp of the Lambertian halo (``max(m . omega, 0)``) is an active set re-solved
until the direction of ``m`` settles; where the cameras see the spot's surface edge-on
(the top of the `sweep` sphere) the clamp's plane is a sharp edge of the halo, and a
loosely settled clamp moves the point by most of a millimetre."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from scatterscan.detect.mask import scan_masks
from scatterscan.estimate.fit import FitProblem, FitSettings
from scatterscan.io.scan import load_scan
from scatterscan.shot import ReconstructSettings, reconstruct_shot
from scatterscan.simulator.render import RenderSettings
from scatterscan.simulator.scenes import SWEEP_CENTER, SWEEP_RADIUS, builtin_scene
from scatterscan.simulator.writer import simulate_scan

#: a `sweep` shot near the top of the sphere: both cameras see the spot 81-89 deg off
#: its normal (the 16 x 16 sweep's third-worst point before the clamp settled tightly)
SHOT = "g250"


@pytest.fixture(scope="module")
def edge_on(tmp_path_factory):
    """The shot rendered without noise, one ray per pixel centre, no interpolation: the
    images are the fit's own model at the true point (the sphere blocks nothing the
    clamp does not)."""
    scene = builtin_scene("sweep", 512, 384)
    scene = scene.model_copy(update={"shots": [s for s in scene.shots if s.id == SHOT]})
    root = tmp_path_factory.mktemp("edge-on")
    simulate_scan(scene, root / "scan", noise=False, settings=RenderSettings(ss_halo=1, halo_stride=1))
    scan = load_scan(root / "scan")
    with open(root / "scan.truth.csv") as f:
        row = next(csv.DictReader(f))
    truth = np.array([float(row[k]) for k in "xyz"])
    masks = scan_masks(scan)
    return scan, masks, truth


def _error(edge_on, fit, status="ok"):
    scan, masks, truth = edge_on
    res = reconstruct_shot(scan, SHOT, masks, ReconstructSettings(fit=fit))
    [row], rep = res.rows, res.report
    assert row.status == status
    xyz = row.xyz if status == "ok" else rep.beams[0].point_rejected
    return float(np.linalg.norm(np.asarray(xyz) - truth)), rep


def test_edge_on_spot_is_found_once_the_clamp_settles(edge_on):
    err, rep = _error(edge_on, FitSettings())
    assert err < 0.03
    # both views' own minima agree (they were 1 mm apart)
    assert rep.estimate.disagreement_mm <= 0.25
    # as it was: at most 4 passes, settled at 1 - cos < 1e-3 (2.6 deg): the point misses,
    # and the image's regions say so (status suspect, the point kept in the report)
    loose, rep = _error(edge_on, FitSettings(clamp_tol=1e-3, clamp_passes=4), status="suspect")
    assert loose > 0.3
    assert rep.beams[0].estimate.regions.tau_mm > rep.beams[0].estimate.regions.pixel_mm


def test_the_settled_clamp_reaches_the_true_normal_from_the_reversed_beam(edge_on, monkeypatch):
    """At the true point, the active set started from ``-b`` (how every evaluation of the
    search starts) settles on ``m`` along the true normal with no misfit; stopped at
    2.6 deg it stays 1.9 deg off, its loss 1e5."""
    scan, masks, truth = edge_on
    probs = []
    init = FitProblem.__init__

    def keep(self, *a, **k):
        init(self, *a, **k)
        probs.append(self)

    monkeypatch.setattr(FitProblem, "__init__", keep)
    reconstruct_shot(scan, SHOT, masks, ReconstructSettings())
    prob = probs[0]
    normal = (truth - np.asarray(SWEEP_CENTER)) / SWEEP_RADIUS
    on_beam = prob.beam.at(float((truth - prob.beam.point) @ prob.beam.direction))

    def settle(**kw):
        p = prob.with_settings(FitSettings(**kw))
        loss, m, _ = p.evaluate_point(on_beam, -prob.beam.direction)
        return loss, np.degrees(np.arccos(min(1.0, float(m @ normal) / np.linalg.norm(m))))

    loss, off = settle()
    assert loss < 1.0 and off < 0.05
    loss, off = settle(clamp_tol=1e-3, clamp_passes=4)
    assert loss > 1e4 and off > 1.0
