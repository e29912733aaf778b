"""``calibrate`` commands through Typer: outputs, and errors as one line on stderr with exit code 2."""

from __future__ import annotations

import csv
import json
import shutil
import tomllib

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from scatterscan.cli.calibrate import calibrate_app
from scatterscan.io.imageio import write_png
from scatterscan.io.scan import dumps_toml

app = typer.Typer()
app.add_typer(calibrate_app, name="calibrate")

try:
    runner = CliRunner(mix_stderr=False)
except TypeError:  # click >= 8.2 keeps stderr apart already
    runner = CliRunner()

BOARD = ["--cols", "9", "--rows", "6", "--square-mm", "20"]


def _one_error_line(r, *parts):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for p in parts:
        assert p in lines[0], lines[0]


@pytest.fixture(scope="module")
def board_dir(board_set, tmp_path_factory):
    d = tmp_path_factory.mktemp("boards")
    for name, img in board_set.images[:6]:
        write_png(d / name, np.clip(np.round(img * 65535), 0, 65535).astype(np.uint16), bits=16)
    return d


def _without_tank(text):
    head, rest = text.split("[tank]\n", 1)
    return head + rest.split("\n\n", 1)[1]


def test_cameras_writes_scan_in_place(board_dir, board_set, sim_scan, tmp_path):
    """Boards in air, a scan without [tank]: the cameras go in place, every other byte stays."""
    scan = tmp_path / "scan"
    shutil.copytree(sim_scan, scan)
    (scan / "scan.toml").write_text(_without_tank((scan / "scan.toml").read_text()))
    before = (scan / "scan.toml").read_text()
    r = runner.invoke(app, ["calibrate", "cameras", f"front={board_dir}", *BOARD, "--scan", str(scan),
                            "--board-origin", "-100,-80,-300", "--json"])
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["cameras"][0]["rms_px"] < 0.1
    after = (scan / "scan.toml").read_text()
    data = tomllib.loads(after)
    assert data["cameras"][0]["model"] == "pinhole" and data["cameras"][1] == tomllib.loads(before)["cameras"][1]
    added = '[calibration]\ncovariance = "calibration.toml"\n\n'
    assert added in after  # the covariance's reference, before the first table
    assert after.replace(added, "", 1).split("[[cameras]]")[0] == before.split("[[cameras]]")[0]
    assert after.split("[[shots]]", 1)[1] == before.split("[[shots]]", 1)[1]  # and the shots
    np.testing.assert_allclose(data["cameras"][0]["t"], board_set.camera.t, atol=3.0)
    assert data["calibration"] == {"covariance": "calibration.toml"} and "tank" not in data
    from scatterscan.io.calibration import scan_calibration
    from scatterscan.io.scan import load_scan

    rec = scan_calibration(load_scan(scan))
    assert rec is not None and rec.parameters[:4] == ["front.fx", "front.fy", "front.cx", "front.cy"]


def test_cameras_errors(board_dir, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    write_png(empty / "blank.png", np.full((480, 640), 100, np.uint8))
    shutil.copy(board_dir / "img00.png", empty / "img00.png")
    r = runner.invoke(app, ["calibrate", "cameras", str(empty), *BOARD])
    _one_error_line(r, "no board found in 1 of 2 images: blank.png")
    r = runner.invoke(app, ["calibrate", "cameras", str(empty), *BOARD, "--skip-missing"])
    _one_error_line(r, "too few images with a board: 1 of 2")
    r = runner.invoke(app, ["calibrate", "cameras", str(tmp_path / "nothing*.png"), *BOARD])
    _one_error_line(r, "nothing*.png: no such folder")
    r = runner.invoke(app, ["calibrate", "cameras", str(board_dir), "--board", "dots"])
    _one_error_line(r, "--board: must be 'checkerboard' or 'charuco'")
    r = runner.invoke(app, ["calibrate", "cameras", str(board_dir), *BOARD, "--board-origin", "1,2"])
    _one_error_line(r, "--board-origin: expected three finite numbers")
    r = runner.invoke(app, ["calibrate", "cameras", str(board_dir), *BOARD, "--orthographic",
                            str(tmp_path / "missing.csv")])
    _one_error_line(r, "missing.csv: cannot read")


def test_beam_and_galvo_commands(sim_scan, tmp_path):
    out = tmp_path / "beams.csv"
    r = runner.invoke(app, ["calibrate", "beam", str(sim_scan), "-o", str(out)])
    assert r.exit_code == 0, r.stderr
    rows = list(csv.DictReader(out.open()))
    assert [row["shot"] for row in rows] == ["p01"]
    assert 0 < float(rows[0]["sigma_lateral_mm"]) < 0.1 and 0 < float(rows[0]["sigma_angle_mrad"]) < 5
    # the beams as manifest laser entries with their covariance
    from scatterscan.io.scan import Laser

    beam_lasers = tmp_path / "beam-lasers.toml"
    r = runner.invoke(app, ["calibrate", "beam", str(sim_scan), "--lasers", str(beam_lasers), "-o", str(out)])
    assert r.exit_code == 0, r.stderr
    entry = tomllib.loads(beam_lasers.read_text())["shots"][0]
    laser = Laser(**entry["laser"])
    assert entry["id"] == "p01" and np.array(laser.covariance).shape == (6, 6)
    assert float(rows[0]["px"]) == pytest.approx(laser.origin[0])
    r = runner.invoke(app, ["calibrate", "beam", str(sim_scan), "--shot", "zz"])
    _one_error_line(r, "no shot 'zz'")
    # galvo: fit from a CSV of synthetic shots, then a sweep
    from ..calibrate.test_galvo import _shots

    th, beams = _shots(np.random.default_rng(1))
    shots = tmp_path / "galvo_shots.csv"
    with shots.open("w") as f:
        f.write("shot,theta1,theta2,px,py,pz,dx,dy,dz\n")
        for i, (t, b) in enumerate(zip(th, beams, strict=True)):
            f.write(",".join(map(str, [f"c{i}", *t, *b.point, *b.direction])) + "\n")
    model = tmp_path / "galvo.toml"
    r = runner.invoke(app, ["calibrate", "galvo", str(shots), "-o", str(model)])
    assert r.exit_code == 0, r.stderr
    sweep = tmp_path / "sweep.csv"
    sweep.write_text("shot,theta1,theta2\ns1,0,0\ns2,4,-4\n")
    lasers = tmp_path / "lasers.toml"
    r = runner.invoke(app, ["calibrate", "galvo", "--model", str(model), "--sweep", str(sweep),
                            "--sweep-out", str(lasers), "--scan", str(sim_scan)])
    assert r.exit_code == 0, r.stderr
    shots_out = tomllib.loads(lasers.read_text())["shots"]
    assert [s["id"] for s in shots_out] == ["s1", "s2"] and len(shots_out[0]["laser"]["origin"]) == 3
    # the fit's covariance travels with the model to the sweep's lasers
    fitted = tomllib.loads(model.read_text())
    assert np.array(fitted["fit"]["covariance"]).shape == (11, 11) and len(fitted["fit"]["parameters"]) == 11
    assert np.array(Laser(**shots_out[1]["laser"]).covariance).shape == (6, 6)
    fitted["fit"]["covariance"] = [[0.0] * 11] * 10
    bad_model = tmp_path / "bad-galvo.toml"
    bad_model.write_text(dumps_toml(fitted))
    r = runner.invoke(app, ["calibrate", "galvo", "--model", str(bad_model), "--sweep", str(sweep)])
    _one_error_line(r, "bad-galvo.toml: fit.covariance: must be 11 x 11 finite numbers")
    sweep.write_text("shot,theta1\ns1,0\n")
    r = runner.invoke(app, ["calibrate", "galvo", "--model", str(model), "--sweep", str(sweep)])
    _one_error_line(r, "sweep.csv: missing column 'theta2'")
    r = runner.invoke(app, ["calibrate", "galvo"])
    _one_error_line(r, "give either a calibration shots CSV")
    model.write_text("[galvo]\nR = 1\n")
    r = runner.invoke(app, ["calibrate", "galvo", "--model", str(model), "--sweep", str(sweep)])
    _one_error_line(r, "galvo.T: missing required key")


def test_medium_command_writes_the_scan(sim_scan, tmp_path):
    scan = tmp_path / "scan"
    shutil.copytree(sim_scan, scan)
    before = (scan / "scan.toml").read_text()
    r = runner.invoke(app, ["calibrate", "medium", str(scan), "--shot", "p01", "--write", "--json"])
    assert r.exit_code == 0, r.stderr
    est = json.loads(r.stdout.split("wrote")[0]) if "wrote" in r.stdout else json.loads(r.stdout)
    after = (scan / "scan.toml").read_text()
    assert tomllib.loads(after)["medium"]["sigma_t"] == pytest.approx(est["sigma_t"])
    assert after.split("[medium]")[0] == before.split("[medium]")[0]
    assert after.split("[tank]")[1] == before.split("[tank]")[1]
    r = runner.invoke(app, ["calibrate", "medium", str(scan), "--shot", "p01", "--estimate-g", "maybe"])
    _one_error_line(r, "--estimate-g: must be auto, yes or no")
    r = runner.invoke(app, ["calibrate", "medium", str(tmp_path / "none"), "--shot", "p01"])
    _one_error_line(r, "scan folder not found")


def test_main_app_has_the_calibrate_commands():
    from scatterscan.cli import app as main_app

    r = CliRunner().invoke(main_app, ["calibrate", "--help"])
    assert r.exit_code == 0, r.output
    for cmd in ("cameras", "beam", "galvo", "medium", "psf"):
        assert cmd in r.output


@pytest.fixture(scope="module")
def oblique_dirs(oblique_boards, tmp_path_factory):
    """The oblique rig's board images as 16-bit PNGs per camera, and the positions CSV."""
    import cv2

    root = tmp_path_factory.mktemp("oblique")
    dirs = {}
    for cam, images in oblique_boards.images.items():
        d = root / cam
        d.mkdir()
        for name, img in images:
            write_png(d / name, np.clip(np.round(img * 65535), 0, 65535).astype(np.uint16), bits=16)
        dirs[cam] = d
    rows = ["image,x,y,z,rx,ry,rz"]
    for name, (R, t) in oblique_boards.poses.items():
        rv = np.degrees(cv2.Rodrigues(R)[0].ravel())
        rows.append(",".join([name, *(repr(float(v)) for v in (*t, *rv))]))
    (root / "positions.csv").write_text("\n".join(rows) + "\n")
    return dirs, root / "positions.csv"


def test_cameras_through_the_scans_wall(oblique_dirs, sim_scan, tmp_path):
    """The scan has a [tank]: the cameras are fitted through its walls and written with it."""
    dirs, pos = oblique_dirs
    scan = tmp_path / "scan"
    shutil.copytree(sim_scan, scan)
    args = ["calibrate", "cameras", *(f"{n}={d}" for n, d in dirs.items()), *BOARD, "--orthographic", str(pos)]
    r = runner.invoke(app, [*args, "--scan", str(scan)])
    assert r.exit_code == 0, r.stderr
    assert "front: orthographic, through the max_z wall, RMS reprojection error 0.0" in r.stdout
    assert "side: orthographic, through the max_x wall" in r.stdout and f"wrote {scan / 'scan.toml'}" in r.stdout
    data = tomllib.loads((scan / "scan.toml").read_text())
    assert data["calibration"] == {"covariance": "calibration.toml"} and (scan / "calibration.toml").is_file()
    assert data["cameras"][0]["width"] == 512
    # today's method, refused into this scan; fine to a file of its own
    r = runner.invoke(app, [*args, "--scan", str(scan), "--no-wall"])
    _one_error_line(r, "has a [tank]: cameras fitted without the wall would have their rays refracted a second time")
    out = tmp_path / "cams.toml"
    r = runner.invoke(app, [*args, "--no-wall", "-o", str(out), "--json"])
    assert r.exit_code == 0, r.stderr
    assert "tank" not in tomllib.loads(out.read_text()) and "wall" not in json.loads(r.stdout)["cameras"][0]
    # the pair goes together to a file as well
    out2 = tmp_path / "with_tank.toml"
    r = runner.invoke(app, [*args, "--tank", str(sim_scan), "-o", str(out2)])
    assert r.exit_code == 0, r.stderr
    assert tomllib.loads(out2.read_text())["tank"]["wall_thickness"] == 9.0


def test_cameras_wall_option_errors(oblique_dirs, sim_scan, tmp_path):
    dirs, pos = oblique_dirs
    args = ["calibrate", "cameras", *(f"{n}={d}" for n, d in dirs.items()), *BOARD, "--orthographic", str(pos)]
    other = tmp_path / "tank.toml"
    other.write_text("[tank]\nmin = [-300.0, -300.0, -300.0]\nmax = [300.0, 300.0, 300.0]\n"
                     "wall_thickness = 12.0\nn_wall = 1.49\nn_medium = 1.333\n")
    r = runner.invoke(app, [*args, "--scan", str(sim_scan), "--tank", str(other)])
    _one_error_line(r, f"--tank {other} differs from the [tank] of {sim_scan}")
    empty = tmp_path / "none.toml"
    empty.write_text('name = "x"\n')
    r = runner.invoke(app, [*args, "--tank", str(empty)])
    _one_error_line(r, "none.toml: --tank: no [tank] table in this file")
    r = runner.invoke(app, [*args, "--tank", str(other), "--no-wall"])
    _one_error_line(r, "--no-wall and --tank exclude each other")
    r = runner.invoke(app, [*args, "--fit-wall", "offset,colour"])
    _one_error_line(r, "--fit-wall: expected auto, none, or a list of offset, thickness, n_medium")
    r = runner.invoke(app, [*args, "--positions", str(pos)])
    _one_error_line(r, "--positions and --orthographic both give positions")
    r = runner.invoke(app, [*args, "--board-axes", "x,y", "--board-rotvec", "0,45,0"])
    _one_error_line(r, "give --board-axes or --board-rotvec, not both")
    r = runner.invoke(app, [*args, "--board-rotvec", "0,45"])
    _one_error_line(r, "--board-rotvec: expected three finite numbers")


def test_pinhole_cameras_with_air_boards_and_a_world_rotation(perspective_boards, sim_scan, tmp_path):
    """The pinhole rig from files: the world board at 45 deg by --board-rotvec, intrinsics from
    boards in air; by default the wall's offset is fitted and refused (a long lens), with
    --fit-wall none the cameras and [tank] are written."""
    import cv2

    rb, air = perspective_boards
    dirs = []
    for tag, sets in (("tank", rb.images), ("air", air)):
        for cam, images in sets.items():
            d = tmp_path / tag / cam
            d.mkdir(parents=True)
            for name, img in images:
                write_png(d / name, np.clip(np.round(img * 65535), 0, 65535).astype(np.uint16), bits=16)
            dirs.append((tag, cam, d))
    w = rb.boards[0]
    rv = np.degrees(cv2.Rodrigues(w.R_wb)[0].ravel())
    args = ["calibrate", "cameras", *(f"{c}={d}" for t, c, d in dirs if t == "tank"), *BOARD,
            *[a for t, c, d in dirs if t == "air" for a in ("--air", f"{c}={d}")], "--world", "world.png",
            "--board-origin", ",".join(repr(float(v)) for v in w.t_wb),
            "--board-rotvec", ",".join(repr(float(v)) for v in rv), "--fix-k3", "--tank", str(sim_scan)]
    r = runner.invoke(app, args)
    _one_error_line(r, "the boards cannot separate the wall from the camera poses: tank.max_z +- ",
                    "(--fit-wall none)")
    out = tmp_path / "cams.toml"
    r = runner.invoke(app, [*args, "--fit-wall", "none", "-o", str(out)])
    assert r.exit_code == 0, r.stderr
    assert "front: pinhole, through the max_z wall" in r.stdout and "side: pinhole, through the max_x wall" in r.stdout
    data = tomllib.loads(out.read_text())
    assert data["tank"]["max"] == [300.0, 300.0, 300.0] and [c["name"] for c in data["cameras"]] == ["front", "side"]
    X = np.random.default_rng(0).uniform(-100, 100, (200, 3)) + [0, -60, 0]
    from scatterscan.io.scan import CameraSpec

    for spec, true in zip(data["cameras"], rb.cameras, strict=True):
        cam = rb.tank.attach(CameraSpec(**spec).to_camera(), rb.tank.face_of(true))
        assert np.median(np.linalg.norm(cam.project(X) - true.project(X), axis=1)) < 0.05
POINT_MANIFEST = '''format = "scatterscan-scan/1"
shots = [{ id = "p01", images = { front = "front/p01.tif" } }]

[[cameras]]  # the lens to measure
name = "front"
model = "orthographic"
width = 256
height = 256
K = [[1.0, 0.0, 127.5], [0.0, 1.0, 127.5], [0.0, 0.0, 1.0]]
R = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
t = [0.0, 0.0, 4000.0]
'''


@pytest.fixture
def point_scan(tmp_path):
    """A one-camera scan whose shot p01 (also ``pt.tif`` beside it) is a point through a
    lens of a 0.7 px core and 0.5 % of its light in a 15 px tail of power 1.5."""
    from scatterscan.io.imageio import write_float_tiff
    from scatterscan.physics.psf import PSF, convolve

    img = np.zeros((256, 256))
    img[128, 120] = 1e9
    img = np.random.default_rng(0).poisson(convolve(img, PSF(0.7, 0.005, 15.0, 1.5)) + 100.0)
    scan = tmp_path / "scan"
    (scan / "front").mkdir(parents=True)
    (scan / "scan.toml").write_text(POINT_MANIFEST)
    for f in ("front/p01.tif", "pt.tif"):
        write_float_tiff(scan / f, img.astype(np.float32))
    return scan


def test_psf_writes_the_camera_psf_in_place(point_scan):
    r = runner.invoke(app, ["calibrate", "psf", str(point_scan), "--camera", "front",
                            "--image", str(point_scan / "pt.tif"), "--json"])
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["camera"] == "front" and out["written"] is True
    text = (point_scan / "scan.toml").read_text()
    assert text.startswith(POINT_MANIFEST)  # the comment and every other key kept
    psf = tomllib.loads(text)["cameras"][0]["psf"]
    assert psf == out["psf"]
    assert psf["tail_fraction"] == pytest.approx(0.005, rel=0.02)
    assert psf["tail_px"] == pytest.approx(15.0, rel=0.03)
    assert psf["tail_power"] == pytest.approx(1.5, abs=0.02)


def test_psf_from_a_shot_without_writing(point_scan):
    r = runner.invoke(app, ["calibrate", "psf", str(point_scan), "--camera", "front", "--shot", "p01",
                            "--tail-power", "1.5", "--no-write"])
    assert r.exit_code == 0, r.stderr
    assert r.stdout.startswith("front: tail_fraction = 0.00")
    assert "tail_power = 1.5 +- 0" in r.stdout and "wrote" not in r.stdout
    assert (point_scan / "scan.toml").read_text() == POINT_MANIFEST


@pytest.mark.parametrize(("args", "message"), [
    (["--camera", "top", "--shot", "p01"], "no camera 'top' (cameras: front)"),
    (["--camera", "front", "--image", "pt.tif", "--time", "1", "--time", "2"],
     "--time: give one per --image (1 images, 2 times)"),
    (["--camera", "front", "--time", "1", "--shot", "p01"], "--time: only with --image"),
    (["--camera", "front"], "as image files or as a shot of the scan, not both"),
    (["--camera", "front", "--shot", "p01", "--tail-power", "0.5"], "tail_power: must be > 1"),
    (["--camera", "front", "--shot", "p01", "--max-chi2", "0.5"], "does not fall as a lens's tail"),
])
def test_psf_errors(point_scan, args, message):
    args = [str(point_scan / a) if a.endswith(".tif") else a for a in args]
    r = runner.invoke(app, ["calibrate", "psf", str(point_scan), *args])
    _one_error_line(r, message)
    assert (point_scan / "scan.toml").read_text() == POINT_MANIFEST
