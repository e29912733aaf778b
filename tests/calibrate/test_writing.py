"""The calibration written into a scan: [tank], the covariance file, and the refusal of
cameras whose walls the scan's [tank] would not give them."""

from __future__ import annotations

import shutil
import tomllib

import numpy as np
import pytest

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.manifest_edit import set_table_text, update_rig
from scatterscan.calibrate.rig import RigSettings, calibrate_cameras
from scatterscan.calibrate.wall import TankWalls
from scatterscan.io.calibration import CALIBRATION_FORMAT, read_calibration, scan_calibration, write_calibration
from scatterscan.io.scan import ScanError, load_scan

from .test_rig import SPEC

BASE = '''format = "scatterscan-scan/1"   # keep

[tank]   # acrylic
min = [-300.0, -300.0, -300.0]
max = [300.0, 300.0, 300.0]
wall_thickness = 9.0
n_wall = 1.49
n_medium = 1.333

[[cameras]]
name = "front"
model = "orthographic"
width = 512
height = 384
K = [[1.5, 0.0, 255.5], [0.0, 1.5, 191.5], [0.0, 0.0, 1.0]]
R = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
t = [0.0, -60.0, 4000.0]
'''


@pytest.fixture(scope="module")
def oblique_rig(oblique_boards):
    rb = oblique_boards
    return calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=rb.tank), known_poses=rb.poses)


def test_set_table_text_keeps_other_bytes():
    out = set_table_text(BASE, "tank", {"max": [300.0, 300.0, 301.25], "wall_thickness": 9.5})
    assert "[tank]   # acrylic\n" in out and 'format = "scatterscan-scan/1"   # keep\n' in out
    assert tomllib.loads(out)["tank"]["max"] == [300.0, 300.0, 301.25]
    assert out.replace("301.25", "300.0").replace("9.5", "9.0") == BASE
    added = set_table_text(BASE, "calibration", {"covariance": "calibration.toml"})
    assert added == BASE.replace("[tank]", '[calibration]\ncovariance = "calibration.toml"\n\n[tank]', 1)
    with pytest.raises(CalibrationError, match="tank: written inline"):
        set_table_text('format = "x"\ntank = { min = 1 }\n', "tank", {"min": 2})


def test_update_rig_writes_cameras_tank_and_covariance(oblique_rig, tmp_path):
    scan = tmp_path / "scan"
    scan.mkdir()
    (scan / "scan.toml").write_text(BASE)
    cams = [c.camera for c in oblique_rig.cameras.values()]
    moved = oblique_rig.tank.to_dict()
    p = update_rig(scan, cams, moved, oblique_rig.record())
    data = tomllib.loads(p.read_text())
    assert [c["name"] for c in data["cameras"]] == ["front", "side"]
    assert data["calibration"] == {"covariance": "calibration.toml"} and data["tank"] == moved
    s = load_scan(scan)
    rec = scan_calibration(s)
    assert rec is not None and rec.format == CALIBRATION_FORMAT and len(rec.parameters) == 16
    assert rec.sigma("front.fx") > 0 and rec.residual_sigma_px < 0.05
    with pytest.raises(KeyError, match="was not fitted"):
        rec.sigma("front.k1")
    # the reconstruction's cameras are the calibrated ones, walls and all
    for cam, fitted in zip(s.cameras(), cams, strict=True):
        X = np.random.default_rng(0).uniform(-100, 100, (20, 3))
        np.testing.assert_allclose(cam.project(X), fitted.project(X), atol=1e-9)
    # a later hand edit of a camera makes the covariance stale
    text = p.read_text().replace("width = 512", "width = 513", 1)
    p.write_text(text)
    assert scan_calibration(load_scan(scan)) is None


def test_scan_calibration_reads_the_file_once_per_version(oblique_rig, tmp_path, monkeypatch):
    """Every shot asks for the scan's calibration: the file is parsed once, and again only
    after it changed (a rewrite of another size)."""
    from scatterscan.io import calibration

    scan = tmp_path / "scan"
    scan.mkdir()
    (scan / "scan.toml").write_text(BASE)
    update_rig(scan, [c.camera for c in oblique_rig.cameras.values()], oblique_rig.tank.to_dict(),
               oblique_rig.record())
    reads = []
    real = calibration.read_calibration
    monkeypatch.setattr(calibration, "read_calibration", lambda p: reads.append(p) or real(p))
    s = load_scan(scan)
    first = [scan_calibration(s) for _ in range(3)]
    assert len(reads) == 1 and all(r is first[0] for r in first) and first[0] is not None
    cal = scan / "calibration.toml"
    cal.write_text(cal.read_text() + "\n# a comment\n")
    again = scan_calibration(s)
    assert len(reads) == 2 and again is not first[0] and again.parameters == first[0].parameters
    cal.unlink()
    with pytest.raises(ScanError, match="calibration.toml: cannot read the calibration"):
        scan_calibration(s)


def test_update_rig_refuses_a_mismatched_pair(oblique_boards, oblique_rig, tmp_path):
    scan = tmp_path / "scan"
    scan.mkdir()
    (scan / "scan.toml").write_text(BASE)
    rb = oblique_boards
    plain = calibrate_cameras(rb.images, SPEC, RigSettings("orthographic", tank=None), known_poses=rb.poses)
    with pytest.raises(CalibrationError, match=r"refusing to write cameras that do not match its \[tank\]: front "
                                               r"was fitted with straight rays, but \[tank\] puts it behind the "
                                               r"max_z wall .*calibrate through the wall \(leave out --no-wall\)"):
        update_rig(scan, [c.camera for c in plain.cameras.values()], None)
    thick = TankWalls(rb.tank.min, rb.tank.max, 12.0, 1.49, 1.333).to_dict()
    with pytest.raises(CalibrationError, match="front was fitted through the wall max_z at 300 mm, 9 mm thick"):
        update_rig(scan, [c.camera for c in oblique_rig.cameras.values()], thick)
    assert (scan / "scan.toml").read_text() == BASE and not (scan / "calibration.toml").exists()
    # without a [tank] in the scan, straight-ray cameras are fine
    bare = tmp_path / "bare"
    update_rig(bare, [c.camera for c in plain.cameras.values()], None)
    assert "tank" not in tomllib.loads((bare / "scan.toml").read_text())


def test_calibration_file_errors(oblique_rig, tmp_path):
    rec = oblique_rig.record()
    p = write_calibration(tmp_path / "c.toml", rec)
    assert read_calibration(p) == rec
    data = tomllib.loads(p.read_text())
    bad = dict(data, covariance=[row[:-1] for row in data["covariance"]])
    with pytest.raises(ScanError, match=r"c2.toml: \(top level\): Value error, covariance must be 16 x 16"):
        write_calibration(tmp_path / "c2.toml", bad)
    bad = dict(data, format="other/1")
    with pytest.raises(ScanError, match="format must be 'scatterscan-calibration/1'"):
        write_calibration(tmp_path / "c3.toml", bad)
    asym = [list(r) for r in data["covariance"]]
    asym[0][1] += 1.0
    with pytest.raises(ScanError, match="covariance must be symmetric"):
        write_calibration(tmp_path / "c4.toml", dict(data, covariance=asym))
    with pytest.raises(ScanError, match="cannot read the calibration"):
        read_calibration(tmp_path / "missing.toml")


def test_scan_with_a_missing_covariance_file_is_an_error(tmp_path):
    scan = tmp_path / "scan"
    scan.mkdir()
    (scan / "scan.toml").write_text(BASE + '\n[calibration]\ncovariance = "calibration.toml"\n')
    with pytest.raises(ScanError, match=r"calibration.covariance: file not found: calibration.toml"):
        load_scan(scan)
    shutil.rmtree(scan)
