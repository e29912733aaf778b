"""The whole workflow a user runs, end to end: rendered board images -> ``scatterscan
calibrate cameras`` through the tank wall -> the calibrated ``scan.toml`` -> ``calibrate
beam`` / ``medium`` -> ``scatterscan reconstruct`` -> points, against the truth.

Both rigs of the issue at 512 x 384, 2 shots: ``white-plate-oblique`` (orthographic, 20 deg
off the walls; every board at a known pose) and ``white-plate-perspective`` (pinhole 1 m
away; the world board at a known pose, 45 deg to both cameras, the others unknown). The
boards are rendered by our renderer through the wall (``benchmarks/bench_calibration.py``
does the same at full size and with Mitsuba's boards). About a minute per rig.
"""

from __future__ import annotations

import csv
import json
import tomllib

import numpy as np
import pytest

from scatterscan.calibrate.synthetic import BoardPlan
from scatterscan.io.scan import CameraSpec, load_scan
from scatterscan.simulator.scenes import LASER_ORIGIN

from . import rig_workflow as wf

pytestmark = pytest.mark.slow

RIGS = {
    "white-plate-oblique": (BoardPlan(own=8, spread_mm=60, tries=3000), lambda b, pos: ["--orthographic", str(pos)]),
    "white-plate-perspective": (BoardPlan(own=8, shared=4, spread_mm=60, tries=3000),
                                lambda b, pos: [*wf.world_options(b[0]), "--fit-wall", "none", "--fix-k3"]),
}


@pytest.fixture(scope="module", params=list(RIGS))
def workflow(request, tmp_path_factory):
    scene = request.param
    root = tmp_path_factory.mktemp(scene)
    rig = wf.simulate(scene, 512, 384, 2, root)
    plan, options = RIGS[scene]
    boards = wf.board_plan(rig, plan)
    folders = wf.write_boards(rig, boards, root / "boards", wf.ours())
    opts = options(boards, wf.write_positions(boards, root / "positions.csv"))
    cal = wf.copy_scan(rig, root / "calibrated")
    r = wf.calibrate(folders, *opts, "--scan", str(cal))
    assert r.returncode == 0, r.stderr
    return scene, root, rig, folders, opts, cal


def test_calibrated_points_are_as_good_as_the_true_cameras(workflow):
    """Target of the issue: the median 3D error with the calibrated cameras within 1.5x of
    the run with the true cameras."""
    scene, root, rig, _, _, cal = workflow
    true = wf.median_3d(wf.reconstruct(rig.scan, root / "out-true"))
    calibrated = wf.median_3d(wf.reconstruct(cal, root / "out-calibrated"))
    print(f"{scene}: median 3D error {true:.4f} mm (true cameras), {calibrated:.4f} mm (calibrated)")
    assert calibrated <= 1.5 * true, (true, calibrated)
    data = tomllib.loads((cal / "scan.toml").read_text())
    assert data["tank"] == tomllib.loads((rig.scan / "scan.toml").read_text())["tank"]
    assert data["calibration"] == {"covariance": "calibration.toml"}


def test_ignoring_the_wall_misses_by_tens_of_pixels(workflow):
    """Today's method (the wall ignored, then the scan's [tank] refracts the rays again):
    refused into the scan; written elsewhere, its cameras put medium points far off."""
    scene, root, rig, folders, opts, cal = workflow
    r = wf.calibrate(folders, *opts, "--no-wall", "--scan", str(cal))
    assert r.returncode == 2 and "cameras fitted without the wall" in r.stderr
    out = root / "no-wall.toml"
    r = wf.calibrate(folders, *opts, "--no-wall", "-o", str(out))
    assert r.returncode == 0, r.stderr
    tank = load_scan(rig.scan).tank
    X = wf.CENTER + np.random.default_rng(0).uniform(-100, 100, (200, 3))
    for spec, true in zip(tomllib.loads(out.read_text())["cameras"], rig.cameras, strict=True):
        plain = CameraSpec(**spec).to_camera()
        again = rig.tank.attach(plain, rig.tank.face_of(plain))
        assert tank is not None and np.median(np.linalg.norm(again.project(X) - true.project(X), axis=1)) > 5.0


def _beam_errors(root, scan, truth):
    """``calibrate beam`` of a scan: per shot, the angle (deg) to the true beam and the true
    point's distance (mm) from the measured beam."""
    out = root / f"beams-{scan.name}.csv"
    wf._cli("calibrate", "beam", str(scan), "-o", str(out))
    errors = {}
    for row in csv.DictReader(out.open()):
        p = np.array([float(row[k]) for k in ("px", "py", "pz")])
        d = np.array([float(row[k]) for k in ("dx", "dy", "dz")])
        true_d = truth[row["shot"]] - np.asarray(LASER_ORIGIN)
        true_d /= np.linalg.norm(true_d)
        v = truth[row["shot"]] - p
        errors[row["shot"]] = (float(np.degrees(np.arccos(min(1.0, abs(float(d @ true_d)))))),
                               float(np.linalg.norm(v - (v @ d) * d)))
    return errors


def test_beams_and_medium_through_the_calibrated_wall(workflow):
    """``calibrate beam`` / ``medium`` use the refracted calibrated cameras: the beams are as
    close to the true beams as those measured with the true cameras (within 0.02 deg and
    0.05 mm), and sigma_t agrees with the true cameras' within 2 %."""
    scene, root, rig, _, _, cal = workflow
    truth = {row["shot"]: np.array([float(row[k]) for k in "xyz"]) for row in csv.DictReader(rig.truth.open())}
    with_true = _beam_errors(root, rig.scan, truth)
    with_cal = _beam_errors(root, cal, truth)
    print(f"{scene}: beams (deg, mm) true cameras {with_true}, calibrated {with_cal}")
    for shot, (angle, offset) in with_cal.items():
        assert angle < with_true[shot][0] + 0.02 and offset < with_true[shot][1] + 0.05, (shot, angle, offset)
        assert angle < 0.1 and offset < 0.3
    est = [json.loads(wf._cli("calibrate", "medium", str(s), "--shot", "p01", "--json").stdout)["sigma_t"]
           for s in (rig.scan, cal)]
    print(f"{scene}: sigma_t {est[0]:.4g} (true cameras), {est[1]:.4g} (calibrated) /mm")
    assert est[1] == pytest.approx(est[0], rel=0.02)
