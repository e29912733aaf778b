"""Accuracy of the default estimator on the built-in scenes at their default size and noise.

These check the figures of the reconstruction issue at the default size (1024 x 768,
two cameras) on the first shots of each scene (3 to 6; the accuracy table of the README,
``benchmarks/bench_accuracy.py``, runs every shot); each takes 0.5 to 1 minute on two
cores.
"""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.evaluation import evaluate
from scatterscan.io.report import read_report
from scatterscan.run.batch import reconstruct_scan
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

pytestmark = pytest.mark.slow


def _run(tmp_path, name, **kw):
    scan = tmp_path / name
    sim = simulate_scan(builtin_scene(name, shots=kw.pop("shots", None)), scan, seed=0, **kw)
    out = tmp_path / f"out-{name}"
    reconstruct_scan(scan, out)
    return evaluate(out / "points.csv", sim.truth_csv)


@pytest.fixture(scope="module")
def white_plate(tmp_path_factory):
    """The float white-plate scan (its first 6 shots), reconstructed once for the tests below."""
    return _run(tmp_path_factory.mktemp("wp"), "white-plate", shots=6)


def test_white_plate_masked(white_plate):
    s = white_plate.summary
    assert s.n == 6 and s.n_ok == 6
    assert s.median_3d_mm <= 0.2
    assert s.max_3d_mm <= 0.6
    for cam, v in s.median_2d_px.items():
        assert v <= 0.5, cam


def test_occluded_plate_by_subtraction(tmp_path):
    """The issue's targets are median <= 0.5 mm, max <= 1.5 mm; these shots now give
    0.11 / 0.12 mm (0.42 / 1.15 before the screens' edges were refined and the fit
    averaged the pixels crossed by a shadow's edge over their footprints)."""
    ev = _run(tmp_path, "occluded-plate", shots=3)
    s = ev.summary
    assert s.n_ok == s.n == 3
    assert s.median_3d_mm <= 0.2
    assert s.max_3d_mm <= 0.4


def test_bracketed_white_plate_close_to_float(tmp_path, white_plate):
    """The first three shots as 7-exposure 16-bit brackets vs the same shots as float images
    (the same scene, seed and noise model; only the sensor's output differs)."""
    b = _run(tmp_path / "b", "white-plate", shots=3, bracket=True)
    assert b.summary.n_ok == 3
    first = sorted(white_plate.shots, key=lambda r: r.shot)[:3]
    assert [r.shot for r in first] == sorted(r.shot for r in b.shots)
    ma = float(np.median([r.error_3d_mm for r in first]))
    mb = b.summary.median_3d_mm
    assert np.isfinite(mb) and np.isfinite(ma)
    assert mb <= 1.2 * ma  # within 20 % of the float version


@pytest.mark.parametrize("name", ["spoon", "cd-r"])
def test_mirror_like_targets(tmp_path, name):
    """The first 3 shots ok, median <= 1 mm, from the crossing of the incident and reflected
    trails. The halo fit alone (``--no-mirror``) cannot explain the spoon's images (the
    bowl shadows its own halo); on the flat CD-R its glossy model does (the lobe about the
    mirror direction of a fitted normal), on the first and third shots within 1 mm."""
    from scatterscan.detect.mask import scan_masks
    from scatterscan.io.scan import load_scan
    from scatterscan.shot import ReconstructSettings, reconstruct_shot

    def shot_of(sid, settings):
        res = reconstruct_shot(scan, sid, masks, settings)
        return res.rows[0], res.report

    ev = _run(tmp_path, name, shots=3)
    s = ev.summary
    assert s.n_ok == s.n == 3
    assert s.median_3d_mm <= 1.0
    rep = read_report(tmp_path / f"out-{name}" / "report.json")
    assert all(sh.estimate.model == "mirror" for sh in rep.shots)
    # the trails' beam may be the reflected one: its decay never counts for sigma_t
    assert not any(sh.medium_from_scan is not None and sh.medium_from_scan.usable for sh in rep.shots)
    scan = load_scan(tmp_path / name)
    masks = scan_masks(scan)
    row, shot = shot_of(scan.shot_ids[0], ReconstructSettings(mirror=False))
    assert shot.estimate.model == "fit"
    if name == "spoon":
        assert row.status == "poor_fit"
        return
    from scatterscan.io.results import read_truth_csv

    assert row.status == "ok" and shot.estimate.glossy is True
    truth = {r.key: np.array(r.xyz) for r in read_truth_csv(tmp_path / f"{name}.truth.csv").rows}
    assert np.linalg.norm(np.array(row.xyz) - truth[scan.shot_ids[0]]) < 1.0
    # the third shot: both views see both trails; the side view's brighter one is the
    # reflected beam, and the pairing takes the incident ones (the pair whose visible
    # parts coincide most), which the halo fit needs
    row, shot = shot_of(scan.shot_ids[2], ReconstructSettings(mirror=False))
    assert row.status == "ok", shot.reason
    assert np.linalg.norm(np.array(row.xyz) - truth[scan.shot_ids[2]]) < 1.0
    # without the search for further trails the reflected beam's light stays in both views'
    # pixels (reduced chi2 17 on the first shot, poor_fit) until the glossy fit is repeated
    # without the band of the beam it predicts
    row, shot = shot_of(scan.shot_ids[0], ReconstructSettings(mirror=False, max_trails=1))
    assert row.status == "ok", shot.reason
    other = shot.estimate.other_beam
    assert other.kept is True and other.reduced_chi2_before > 3.0
    assert np.linalg.norm(np.array(row.xyz) - truth[scan.shot_ids[0]]) < 1.0
