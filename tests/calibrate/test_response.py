"""Tests of scatterscan.calibrate.response and of ``calibrate response`` through Typer."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.response import calibrate_response
from scatterscan.cli.calibrate import calibrate_app
from scatterscan.io.imageio import write_float_tiff
from scatterscan.io.response import read_response_curve
from scatterscan.io.scan import ScanError, load_scan, write_manifest
from scatterscan.simulator.scene import SensorSpec
from scatterscan.simulator.sensor import inverse_tone_curve, write_calibration_bracket

FILM = SensorSpec(response="film", bits=8)
W, H = 64, 48
MANIFEST = f"""# a scan with one camera
format = "scatterscan-scan/1"

[[cameras]]
name = "front"   # the camera under test
model = "orthographic"
width = {W}
height = {H}
K = [[1.0, 0.0, 31.5], [0.0, 1.0, 23.5], [0.0, 0.0, 1.0]]
R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
t = [0.0, 0.0, 4000.0]

[[shots]]
id = "cal"
exposures = [
"""

app = typer.Typer()
app.add_typer(calibrate_app, name="calibrate")
try:
    runner = CliRunner(mix_stderr=False)
except TypeError:  # click >= 8.2 keeps stderr apart already
    runner = CliRunner()


@pytest.fixture
def scan(tmp_path: Path) -> Path:
    """A scan whose one shot ``cal`` is a 5-exposure 8-bit bracket of a static target."""
    root = tmp_path / "scan"
    files = write_calibration_bracket(root / "front", FILM.model_copy(update={"bracket": [1, 2, 4, 8, 16]}),
                                      (H, W), seed=3)
    rows = "".join(f'  {{camera = "front", file = "front/{f.name}", time = {t}}},\n' for f, t in files)
    (root / "scan.toml").write_text(MANIFEST + rows + "]\n")
    return root


def _bracket_args(scan: Path) -> list[str]:
    files = sorted((scan / "front").glob("*.tif"), key=lambda p: float(p.stem.split("_")[1][:-1]))
    out = []
    for f in files:
        out += ["--bracket", str(f)]
    return out + ["--times", ",".join(f.stem.split("_")[1][:-1] for f in files)]


def _one_error_line(r, *parts):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for p in parts:
        assert p in lines[0], lines[0]


def test_calibrate_from_shot_writes_curve_and_key(scan: Path) -> None:
    before = (scan / "scan.toml").read_text()
    cal = calibrate_response(scan, "front", shot="cal")
    after = (scan / "scan.toml").read_text()
    # one line added after the camera table's last key; comments and the rest kept
    assert after == before.replace("t = [0.0, 0.0, 4000.0]\n",
                                   't = [0.0, 0.0, 4000.0]\nresponse = "curve:front_response.csv"\n')
    assert [p.name for p in cal.written] == ["front_response.csv", "scan.toml"]
    curve = load_scan(scan).camera_response("front")
    z = np.arange(10, 246)
    truth = np.log(inverse_tone_curve(z / 255.0, FILM))
    assert np.abs(curve.log_exposure[z] - truth).max() < 0.03
    # again: the value is replaced where it stands, the file unchanged
    calibrate_response(scan, "front", shot="cal")
    assert (scan / "scan.toml").read_text() == after


def test_cli_from_bracket_files(scan: Path) -> None:
    r = runner.invoke(app, ["calibrate", "response", str(scan), "--camera", "front", *_bracket_args(scan),
                            "-o", "curves/front.csv", "--json"])
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["curve"] == "curves/front.csv" and rep["n_pixels"] > 100 and rep["rms_log"] < 0.02
    assert tomllib.loads((scan / "scan.toml").read_text())["cameras"][0]["response"] == "curve:curves/front.csv"
    assert read_response_curve(scan / "curves" / "front.csv").n_codes == 256


def test_cli_no_write(scan: Path) -> None:
    before = (scan / "scan.toml").read_text()
    r = runner.invoke(app, ["calibrate", "response", str(scan), "--camera", "front", "--shot", "cal",
                            "--no-write"])
    assert r.exit_code == 0, r.stderr
    assert "front: response from" in r.stdout and "wrote" not in r.stdout
    assert (scan / "scan.toml").read_text() == before and not (scan / "front_response.csv").exists()


@pytest.mark.parametrize("args, parts", [
    (["--camera", "back", "--shot", "cal"], ["scan.toml: no camera 'back' (cameras: front)"]),
    (["--camera", "front", "--shot", "nope"], ["no shot 'nope'"]),
    (["--camera", "front"], ["give either bracket files"]),
    (["--camera", "front", "--bracket", "front/missing.tif", "--times", "1"], ["missing.tif", "camera front"]),
    (["--camera", "front", "--bracket", "a.tif", "--bracket", "b.tif", "--times", "1,2,4"],
     ["2 bracket files but 3 exposure times"]),
    (["--camera", "front", "--shot", "cal", "--times", "1,x"], ["--times: expected exposure times"]),
    (["--camera", "front", "--shot", "cal", "-o", "../outside.csv"], ["cameras[0].response", "outside.csv"]),
])
def test_cli_errors(scan: Path, args: list[str], parts: list[str]) -> None:
    r = runner.invoke(app, ["calibrate", "response", str(scan), *args])
    _one_error_line(r, *parts)
    assert not (scan.parent / "outside.csv").exists() and not (scan / "front_response.csv").exists()


def test_float_bracket_refused(scan: Path) -> None:
    f = write_float_tiff(scan / "f.tif", np.ones((H, W), np.float32))
    with pytest.raises(CalibrationError, match="f.tif: a response is recovered from 8/16-bit camera output"):
        calibrate_response(scan, "front", files=[f, f], times=[1, 2])


@pytest.mark.parametrize("value, content, message", [
    ("curve:../x.csv", None, "cameras[0].response"),
    ("curve:gone.csv", None, "cameras[0].response: file not found: gone.csv"),
    ("curve:bad.csv", "code,exposure\n0,1\n", "bad.csv: a response curve needs 16-65536 codes"),
    ("curve:bad.csv", "code;exposure\n", "bad.csv: a response curve starts with the header"),
    ("gamma", None, "must be 'auto', 'linear', 'nonlinear' or 'curve:FILE'"),
])
def test_scan_curve_key_checked(scan: Path, value: str, content: str | None, message: str) -> None:
    data = tomllib.loads((scan / "scan.toml").read_text())
    data["cameras"][0]["response"] = value
    write_manifest(scan / "scan.toml", data, validate=False)
    if content is not None:
        (scan / "bad.csv").write_text(content)
    with pytest.raises(ScanError, match="scan.toml") as e:
        load_scan(scan)
    assert message in str(e.value)
