"""``scatterscan simulate``: the scan folder, its truth, seeds, and one-line input errors."""

from __future__ import annotations

import copy
import csv
import os
import stat
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tifffile
from typer.testing import CliRunner

from scatterscan.cli import app
from scatterscan.io.imageio import read_image
from scatterscan.io.scan import dumps_toml, load_scan
from scatterscan.simulator.render import check_scene, render_camera, trace_shot
from scatterscan.simulator.scenes import BUILTIN_SCENES, builtin_scene

RES = ["--resolution", "160x120"]
W, H = 160, 120
TRUTH_HEADER = "shot,x,y,z,u_front,v_front,u_side,v_side"
BRACKET = [1.0, 2.0, 4.0, 8.0, 15.0, 20.0, 30.0]


def _simulate(*args):
    return CliRunner().invoke(app, ["simulate", *map(str, args), "--quiet"])


def _image(path: Path) -> np.ndarray:
    return tifffile.imread(path)


@pytest.fixture(scope="module")
def white_plate(tmp_path_factory):
    """``scatterscan simulate white-plate -o DIR --resolution 160x120 --shots 2``."""
    out = tmp_path_factory.mktemp("wp") / "scan"
    r = _simulate("white-plate", "-o", out, *RES, "--shots", "2")
    assert r.exit_code == 0, r.output
    return out


def test_writes_a_loadable_scan_with_float32_images(white_plate):
    scan = load_scan(white_plate)
    assert scan.name == "white-plate"
    assert scan.camera_names == ["front", "side"]
    assert scan.shot_ids == ["p01", "p02"]
    for cam in scan.cameras():
        assert (cam.width, cam.height) == (W, H)
    for sid in scan.shot_ids:
        files = scan.shot_files(sid)
        assert list(files) == ["front", "side"]
        for (path, time), in files.values():
            assert time is None
            img = _image(path)
            assert img.shape == (H, W) and img.dtype == np.float32
            assert np.all(np.isfinite(img)) and img.max() > 0
    for name in scan.camera_names:
        for kind in ("mask", "background", "foreground"):
            p = scan.camera_file(name, kind)
            assert p is not None and p.is_file()
            assert read_image(p).data.shape == (H, W)
    assert scan.medium.sigma_t == pytest.approx(1.23e-4)
    assert scan.tank.wall_thickness == 9.0


def test_truth_csv_beside_the_folder(white_plate):
    truth = white_plate.parent / "scan.truth.csv"
    text = truth.read_text()
    assert text.splitlines()[0] == TRUTH_HEADER
    rows = list(csv.DictReader(text.splitlines()))
    assert [r["shot"] for r in rows] == ["p01", "p02"]
    sc = builtin_scene("white-plate", W, H, shots=2)
    surfaces, prim_body, medium, cams = check_scene(sc)
    for row, shot in zip(rows, sc.shots, strict=True):
        spot = trace_shot(sc, shot, surfaces, prim_body, medium).spot
        np.testing.assert_allclose([float(row[k]) for k in "xyz"], spot, atol=1e-6)
        for cam in cams:
            u, v = float(row[f"u_{cam.name}"]), float(row[f"v_{cam.name}"])
            np.testing.assert_allclose([u, v], cam.project(spot), atol=1e-6)
            assert 0 <= u <= W - 1 and 0 <= v <= H - 1
    # the plate is visible (white-plate uses a mask): the spot lies inside each mask
    scan = load_scan(white_plate)
    for row in rows:
        for name in scan.camera_names:
            mask = read_image(scan.camera_file(name, "mask")).data
            u, v = round(float(row[f"u_{name}"])), round(float(row[f"v_{name}"]))
            assert mask[v, u] > 0
    # nothing else was left beside the scan (no partial folders)
    assert sorted(p.name for p in white_plate.parent.iterdir()) == ["scan", "scan.surface.ply", "scan.truth.csv"]


def test_scan_folder_gets_ordinary_permissions(white_plate):
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(white_plate.stat().st_mode) == 0o777 & ~umask


def test_seed_reproduces_the_noise(white_plate, tmp_path):
    r = _simulate("white-plate", "-o", tmp_path / "a", *RES, "--shots", "1", "--seed", "0")
    assert r.exit_code == 0, r.output
    r = _simulate("white-plate", "-o", tmp_path / "b", *RES, "--shots", "1", "--seed", "1")
    assert r.exit_code == 0, r.output
    for cam in ("front", "side"):
        ref = _image(white_plate / cam / "p01.tif")
        same = _image(tmp_path / "a" / cam / "p01.tif")
        other = _image(tmp_path / "b" / cam / "p01.tif")
        np.testing.assert_array_equal(same, ref)  # seed 0 is the default
        assert np.mean(other != ref) > 0.5
        np.testing.assert_allclose(other.mean(), ref.mean(), rtol=0.05)
    assert (tmp_path / "a.truth.csv").read_text().splitlines()[1] == (
        white_plate.parent / "scan.truth.csv").read_text().splitlines()[1]


def test_no_noise_is_the_rendered_radiance(tmp_path):
    r = _simulate("white-plate", "-o", tmp_path / "c", *RES, "--shots", "1", "--no-noise",
                  "--seed", "9")
    assert r.exit_code == 0, r.output
    sc = builtin_scene("white-plate", W, H, shots=1)
    surfaces, prim_body, medium, cams = check_scene(sc)
    geo = trace_shot(sc, sc.shots[0], surfaces, prim_body, medium)
    for cam in cams:
        rad = render_camera(sc, cam, geo, surfaces, medium)
        np.testing.assert_allclose(_image(tmp_path / "c" / cam.name / "p01.tif"), rad,
                                   rtol=1e-6, atol=0)


def test_bracket_writes_seven_exposures_per_camera(tmp_path):
    out = tmp_path / "br"
    r = _simulate("white-plate", "-o", out, *RES, "--shots", "1", "--bracket")
    assert r.exit_code == 0, r.output
    raw = tomllib.loads((out / "scan.toml").read_text())
    (shot,) = raw["shots"]
    assert "images" not in shot
    for cam in ("front", "side"):
        exps = [e for e in shot["exposures"] if e["camera"] == cam]
        assert [e["time"] for e in exps] == BRACKET
    scan = load_scan(out)
    for cam, entries in scan.shot_files("p01").items():
        assert [t for _, t in entries] == BRACKET
        imgs = [_image(p) for p, _ in entries]
        for img in imgs:
            assert img.shape == (H, W) and img.dtype == np.uint16
        # longer exposures collect more light and saturate more pixels (the gain puts
        # the 99.95th percentile outside the mask at half the well at 1 s)
        means = [float(i.mean()) for i in imgs]
        assert means == sorted(means)
        saturated = [int(np.count_nonzero(i == 65535)) for i in imgs]
        assert saturated == sorted(saturated)
        assert saturated[0] < 0.01 * H * W < saturated[-1], (cam, saturated)


def test_occluded_plate_uses_background_subtraction(tmp_path):
    out = tmp_path / "occ"
    r = _simulate("occluded-plate", "-o", out, *RES, "--shots", "1")
    assert r.exit_code == 0, r.output
    raw = tomllib.loads((out / "scan.toml").read_text())
    for cam in raw["cameras"]:
        assert "mask" not in cam
        assert {"background", "foreground"} <= set(cam)
    scan = load_scan(out)
    for name in scan.camera_names:
        assert scan.camera_file(name, "mask") is None
        bg = _image(scan.camera_file(name, "background"))
        fg = _image(scan.camera_file(name, "foreground"))
        assert bg.dtype == fg.dtype == np.float32 and bg.shape == (H, W)
        # the black sheets show up as dark pixels in the foreground only
        assert np.mean(fg < 0.2 * np.median(bg)) > 0.05
        assert np.mean(bg < 0.2 * np.median(bg)) == 0
    assert not list(out.rglob("*.png"))


# --------------------------------------------------------------------- bad input
def _base_scene() -> dict:
    return BUILTIN_SCENES["white-plate"](W, H, 1)


def _set(path, value):
    def f(d):
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
    return f


BAD_SCENES = {
    "unknown top-level key": (_set(("lens",), 3), ["lens", "unknown key"]),
    "unknown material key": (_set(("bodies", 0, "material", "colour"), "red"),
                             ["bodies[0].material.colour", "unknown key"]),
    "unknown geometry key": (_set(("bodies", 0, "geometry", "colour"), "red"),
                             ["bodies[0].geometry", "colour", "unknown key"]),
    "camera does not see the tank": (_set(("cameras", 1, "t"), [5000.0, -60.0, 4000.0]),
                                     ["cameras[1]", "side", "does not see the tank"]),
    "laser outside the tank": (_set(("shots", 0, "origin"), [190.0, 400.0, 190.0]),
                               ["shots[0]", "p01", "origin", "outside the tank"]),
    "laser misses every target": (_set(("shots", 0, "aim"), [0.0, 290.0, -290.0]),
                                  ["shots[0]", "p01", "misses every target"]),
    "sigma_t zero": (_set(("medium", "sigma_t"), 0.0), ["medium.sigma_t", "> 0"]),
    "sigma_t negative": (_set(("medium", "sigma_t"), -1e-4), ["medium.sigma_t", "> 0"]),
    "bad shape": (_set(("bodies", 0, "geometry", "shape"), "cone"),
                  ["bodies[0].geometry"]),
    "missing mesh file": (_set(("bodies", 0, "geometry"), dict(shape="mesh", file="gone.ply")),
                          ["gone.ply", "mesh file not found"]),
}


def _assert_one_line_error(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ")
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert r.stdout == ""


@pytest.mark.parametrize("case", list(BAD_SCENES))
def test_bad_scene_file_is_a_one_line_error_and_writes_nothing(case, tmp_path):
    mod, needles = BAD_SCENES[case]
    data = copy.deepcopy(_base_scene())
    mod(data)
    (tmp_path / "scene.toml").write_text(dumps_toml(data))
    r = _simulate(tmp_path / "scene.toml", "-o", tmp_path / "out")
    _assert_one_line_error(r, *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


def test_beam_blocked_by_an_occluder(tmp_path):
    data = _base_scene()
    data["bodies"].append(dict(name="sheet", role="occluder", geometry=dict(
        shape="rect", center=[100.0, 150.0, 100.0], normal=[0.0, 1.0, 0.0], u=[1.0, 0.0, 0.0],
        size=[200.0, 200.0])))
    (tmp_path / "scene.toml").write_text(dumps_toml(data))
    r = _simulate(tmp_path / "scene.toml", "-o", tmp_path / "out")
    _assert_one_line_error(r, "shots[0]", "occluder 'sheet' before any target")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


@pytest.mark.parametrize("res, needle", [("0x10", "--resolution"), ("160x0", "--resolution"),
                                         ("160-120", "--resolution")])
def test_bad_resolution(res, needle, tmp_path):
    r = _simulate("white-plate", "-o", tmp_path / "out", "--resolution", res)
    _assert_one_line_error(r, needle, res)
    assert list(tmp_path.iterdir()) == []


def test_unknown_scene_name_or_missing_file(tmp_path):
    r = _simulate("teapot", "-o", tmp_path / "out")
    _assert_one_line_error(r, "teapot", "white-plate")
    r = _simulate(tmp_path / "nope.toml", "-o", tmp_path / "out")
    _assert_one_line_error(r, "nope.toml")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "scan"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    r = _simulate("white-plate", "-o", out, *RES, "--shots", "1")
    _assert_one_line_error(r, str(out), "--force")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]
    assert (out / "keep.txt").read_text() == "old"
    r = _simulate("white-plate", "-o", out, *RES, "--shots", "1", "--force")
    assert r.exit_code == 0, r.output
    assert not (out / "keep.txt").exists()
    assert load_scan(out).shot_ids == ["p01"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan", "scan.surface.ply", "scan.truth.csv"]


def test_output_path_that_is_a_file(tmp_path):
    f = tmp_path / "scan"
    f.write_text("not a folder")
    for extra in ([], ["--force"]):
        r = _simulate("white-plate", "-o", f, *RES, "--shots", "1", *extra)
        _assert_one_line_error(r, str(f), "not a folder")
        assert f.read_text() == "not a folder"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]


def test_scene_file_with_resolution_override(tmp_path):
    data = _base_scene()
    (tmp_path / "scene.toml").write_text(dumps_toml(data))
    r = _simulate(tmp_path / "scene.toml", "-o", tmp_path / "half", "--resolution", "80x60",
                  "--no-noise")
    assert r.exit_code == 0, r.output
    scan = load_scan(tmp_path / "half")
    assert [(c.width, c.height) for c in scan.cameras()] == [(80, 60), (80, 60)]
    (path, _), = scan.shot_files("p01")["front"]
    assert _image(path).shape == (60, 80)
    full = builtin_scene("white-plate", W, H, shots=1)
    surfaces, prim_body, medium, cams = check_scene(full)
    spot = trace_shot(full, full.shots[0], surfaces, prim_body, medium).spot
    row = next(csv.DictReader((tmp_path / "half.truth.csv").read_text().splitlines()))
    u, v = cams[0].project(spot)
    # same field of view, half the pixels: pixel centres map as (u + 0.5) / 2 - 0.5
    assert float(row["u_front"]) == pytest.approx((u + 0.5) / 2 - 0.5, abs=1e-6)
    assert float(row["v_front"]) == pytest.approx((v + 0.5) / 2 - 0.5, abs=1e-6)
