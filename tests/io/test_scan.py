"""Tests of scatterscan.io.scan: the scan.toml contract."""

from __future__ import annotations

import copy
import csv
import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from scatterscan.geometry.camera import Camera
from scatterscan.io.scan import (
    FORMAT,
    Manifest,
    Scan,
    ScanError,
    dumps_toml,
    load_scan,
    write_manifest,
)

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SAMPLE = SHARED / "samples" / "mitsuba-plate"


def _base() -> dict:
    s = 1 / math.sqrt(2)
    return {
        "format": FORMAT,
        "name": "test scan",
        "medium": {"sigma_t": 1.23e-4, "albedo": 0.95, "g": 0.714},
        "tank": {
            "min": [-300.0, -300.0, -300.0],
            "max": [300.0, 300.0, 300.0],
            "wall_thickness": 9.0,
            "n_wall": 1.49,
            "n_medium": 1.333,
        },
        "cameras": [
            {
                "name": "left",
                "model": "orthographic",
                "width": 64,
                "height": 48,
                "K": [[3.2, 0.0, 31.5], [0.0, 3.2, 23.5], [0.0, 0.0, 1.0]],
                "R": [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
                "t": [0.0, 0.0, 4000.0],
                "mask": "left/mask.png",
            },
            {
                "name": "right",
                "model": "pinhole",
                "width": 64,
                "height": 48,
                "K": [[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]],
                "R": [[s, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, s]],
                "t": [1.0, 2.0, 3000.0],
                "dist": [0.01, -0.002, 0.0, 0.0],
                "channel": "g",
                "background": "right/background.tif",
            },
        ],
        "shots": [
            {"id": "p01", "images": {"left": "left/p01.tif", "right": "right/p01.tif"}},
            {
                "id": "p02",
                "exposures": [
                    {"camera": "right", "file": "right/p02_4s.tif", "time": 4.0},
                    {"camera": "left", "file": "left/p02_1s.tif", "time": 1.0},
                    {"camera": "right", "file": "right/p02_1s.tif", "time": 1.0},
                ],
            },
            {
                "id": "p03",
                "images": {"left": "left/p03.tif"},
                "laser": {"origin": [0.0, 290.0, 0.0], "direction": [0.0, -3.0, -4.0]},
            },
        ],
    }


def _make_files(root: Path) -> None:
    (root / "left").mkdir(parents=True, exist_ok=True)
    (root / "right").mkdir(parents=True, exist_ok=True)
    (root / "left" / "mask.png").write_bytes(b"x")
    (root / "right" / "background.tif").write_bytes(b"x")


@pytest.fixture
def scan_dir(tmp_path: Path) -> Path:
    root = tmp_path / "scan"
    _make_files(root)
    write_manifest(root / "scan.toml", _base())
    return root


def _load_modified(tmp_path: Path, modify) -> Scan:
    root = tmp_path / "scan"
    _make_files(root)
    data = copy.deepcopy(_base())
    modify(data)
    write_manifest(root / "scan.toml", data, validate=False)
    return load_scan(root)


# ------------------------------------------------------------------ loading
def test_load_valid_scan(scan_dir: Path) -> None:
    scan = load_scan(scan_dir)
    assert scan.root == scan_dir.resolve()
    assert scan.name == "test scan"
    assert scan.camera_names == ["left", "right"]
    assert scan.shot_ids == ["p01", "p02", "p03"]
    assert scan.medium is not None and scan.medium.g == 0.714
    assert scan.tank is not None and scan.tank.n_medium == 1.333
    cams = scan.cameras()
    assert [type(c) for c in cams] == [Camera, Camera]
    left, right = cams
    assert left.model == "orthographic" and (left.width, left.height) == (64, 48)
    np.testing.assert_array_equal(left.K, [[3.2, 0, 31.5], [0, 3.2, 23.5], [0, 0, 1]])
    np.testing.assert_array_equal(left.dist, np.zeros(5))
    np.testing.assert_array_equal(right.dist, [0.01, -0.002, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(right.t, [1.0, 2.0, 3000.0])
    assert scan.camera_spec("right").channel == "g"
    assert scan.camera_spec("left").channel == "mean"
    assert scan.camera_file("left", "mask") == scan.root / "left" / "mask.png"
    assert scan.camera_file("left", "background") is None
    with pytest.raises(KeyError):
        scan.camera_spec("nope")


def test_load_by_manifest_path(scan_dir: Path) -> None:
    scan = load_scan(scan_dir / "scan.toml")
    assert scan.camera_names == ["left", "right"]


def test_shot_files(scan_dir: Path) -> None:
    scan = load_scan(scan_dir)  # the shot images do not exist: not a manifest error
    r = scan.root
    assert scan.shot_files("p01") == {
        "left": [(r / "left/p01.tif", None)],
        "right": [(r / "right/p01.tif", None)],
    }
    # cameras in manifest order, bracket sorted by time
    files = scan.shot_files("p02")
    assert list(files) == ["left", "right"]
    assert files["right"] == [(r / "right/p02_1s.tif", 1.0), (r / "right/p02_4s.tif", 4.0)]
    assert scan.shot_files("p03") == {"left": [(r / "left/p03.tif", None)]}
    with pytest.raises(KeyError):
        scan.shot_files("p99")


def test_laser_covariance_read(tmp_path: Path) -> None:
    cov = [[0.01 * (i == j) + 0.001 * (i + j == 5) for j in range(6)] for i in range(6)]
    cov[0][0] = 1  # an integer is a number too
    laser = _load_modified(tmp_path, _set(("shots", 2, "laser", "covariance"), cov)).shot("p03").laser
    assert laser is not None and laser.covariance is not None
    assert np.array_equal(np.array(laser.covariance), np.array(cov, float))


def test_laser_normalised(scan_dir: Path) -> None:
    laser = load_scan(scan_dir).shot("p03").laser
    assert laser is not None
    assert laser.origin == (0.0, 290.0, 0.0)
    assert laser.direction == pytest.approx((0.0, -0.6, -0.8), abs=1e-15)
    assert load_scan(scan_dir).shot("p01").laser is None


def test_roundtrip_exact_floats(tmp_path: Path) -> None:
    data = _base()
    data["cameras"][0]["t"] = [0.1 + 0.2, 1e-300, 1 / 3]
    data["medium"]["sigma_t"] = 1.2345678901234567e-4
    root = tmp_path / "scan"
    _make_files(root)
    write_manifest(root, data)  # a folder: writes folder/scan.toml
    scan = load_scan(root)
    assert scan.manifest == Manifest.model_validate(data)
    assert scan.manifest.cameras[0].t == (0.1 + 0.2, 1e-300, 1 / 3)
    assert scan.medium.sigma_t == 1.2345678901234567e-4
    # writing the loaded manifest again gives the same text
    text = (root / "scan.toml").read_text()
    write_manifest(tmp_path / "again.toml", scan.manifest)
    again = Manifest.model_validate(tomllib.loads((tmp_path / "again.toml").read_text()))
    assert again == scan.manifest
    assert text.startswith('format = "scatterscan-scan/1"\n')


def test_dumps_toml_subset() -> None:
    data = {
        "s": 'quote " back \\ tab \t nl \n ü \x01',
        "i": 3,
        "neg": -7,
        "f": 0.1,
        "big": 1e300,
        "tiny": 5e-324,
        "b": True,
        "nested": [[1.0, 2], [3, 4.5]],
        "empty": [],
        "np": np.array([1.5, 2.5]),
        "np_scalar": np.float32(0.5),
        "tuple": (1, 2),
        "skip": None,
        "sec": {"a": 1, "inline": {"x": [1.0], "odd key": "v"}},
        "arr": [{"id": "a", "sub": [{"k": 1}, {"k": 2}]}, {"id": "b", "tab": {"q": False}}],
    }
    parsed = tomllib.loads(dumps_toml(data))
    expected = dict(data)
    del expected["skip"]
    expected["np"] = [1.5, 2.5]
    expected["np_scalar"] = 0.5
    expected["tuple"] = [1, 2]
    assert parsed == expected
    text = dumps_toml(data)
    # tomli-w's layout: mappings are tables, lists of mappings arrays of tables (inline
    # within an array of tables), arrays one item per line
    assert "[sec]\n" in text and text.count("[[arr]]") == 2 and "[arr.tab]\n" in text
    assert 'sub = [\n    { k = 1 },\n    { k = 2 },\n]\n' in text
    assert '[sec.inline]\nx = [\n    1.0,\n]\n"odd key" = "v"\n' in text


def test_dumps_toml_layout() -> None:
    text = dumps_toml(_base())
    assert "[medium]\n" in text and "[tank]\n" in text
    assert text.count("[[cameras]]") == 2 and text.count("[[shots]]") == 3
    # tomli-w's layout: the exposures an array of inline tables, images and laser tables
    assert 'exposures = [\n    { camera = "right", file = "right/p02_4s.tif", time = 4.0 },\n' in text
    assert text.count("{ camera = ") == 3
    assert '[shots.images]\nleft = "left/p01.tif"\nright = "right/p01.tif"\n' in text
    assert ("[shots.laser]\norigin = [\n    0.0,\n    290.0,\n    0.0,\n]\n"
            "direction = [\n    0.0,\n    -3.0,\n    -4.0,\n]\n") in text


def test_dumps_rejects_unsupported_type() -> None:
    with pytest.raises(TypeError):
        dumps_toml({"x": object()})


def test_write_manifest_validates(tmp_path: Path) -> None:
    data = _base()
    data["cameras"][0]["bogus"] = 1
    with pytest.raises(ScanError, match=r"cameras\[0\]\.bogus: unknown key"):
        write_manifest(tmp_path / "scan.toml", data)
    assert not (tmp_path / "scan.toml").exists()


# -------------------------------------------------------------- bad manifests
#: A lens PSF (``[[cameras]] psf``, ``docs/lens-psf.md``).
LENS_PSF = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}


def _set(path: tuple, value):
    def modify(d: dict) -> None:
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value

    return modify


def _drop(path: tuple):
    def modify(d: dict) -> None:
        for k in path[:-1]:
            d = d[k]
        del d[path[-1]]

    return modify


BAD = [
    (
        _set(("shots", 0, "images", "bad key"), "x.tif"),
        "shots[0].images['bad key']: must match [A-Za-z0-9_-]+, got 'bad key'",
    ),
    # (modification, exact message after "<manifest path>: ")
    (_set(("colour",), "red"), "colour: unknown key"),
    (_set(("cameras", 1, "focal"), 3.0), "cameras[1].focal: unknown key"),
    (_set(("shots", 0, "time"), 1.0), "shots[0].time: unknown key"),
    (_set(("shots", 1, "exposures", 0, "gain"), 2), "shots[1].exposures[0].gain: unknown key"),
    (_set(("shots", 2, "laser", "power"), 1.0), "shots[2].laser.power: unknown key"),
    (_set(("medium", "sigma_s"), 1.0), "medium.sigma_s: unknown key"),
    (
        _set(("format",), "scatterscan-scan/2"),
        "format: must be 'scatterscan-scan/1', got 'scatterscan-scan/2'",
    ),
    (_drop(("format",)), "format: missing required key"),
    (_drop(("cameras", 0, "K")), "cameras[0].K: missing required key"),
    (
        _set(("cameras",), []),
        "cameras: list should have at least 1 item after validation, not 0 (got [])",
    ),
    (_set(("cameras", 1, "name"), "left"), "cameras[1].name: duplicate camera name 'left'"),
    (
        _set(("cameras", 1, "name"), "bad name"),
        "cameras[1].name: must match [A-Za-z0-9_-]+, got 'bad name'",
    ),
    (_set(("shots", 2, "id"), "p01"), "shots[2].id: duplicate shot id 'p01'"),
    (_set(("shots", 0, "id"), "p/1"), "shots[0].id: must match [A-Za-z0-9_-]+, got 'p/1'"),
    (
        _set(("shots", 0, "images", "middle"), "m/p01.tif"),
        "shots[0].images.middle: unknown camera 'middle'",
    ),
    (
        _set(("shots", 1, "exposures", 2, "camera"), "middle"),
        "shots[1].exposures[2].camera: unknown camera 'middle'",
    ),
    (_set(("cameras", 1, "K"), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "cameras[1].K: must be 3x3"),
    (_set(("cameras", 1, "K"), [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), "cameras[1].K: must be 3x3"),
    (
        _set(("cameras", 0, "K"), [[float("nan"), 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "cameras[0].K[0][0]: input should be a finite number (got nan)",
    ),
    (
        _set(("cameras", 0, "K"), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 1.0]]),
        "cameras[0].K: must have K[1][0] = 0 and K[2] = [0, 0, 1]",
    ),
    (
        _set(("cameras", 0, "K"), [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "cameras[0].K: focal entries K[0][0] and K[1][1] must be positive",
    ),
    (
        _set(("cameras", 0, "K"), [[1.0, 0.0, "a"], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "cameras[0].K[0][2]: input should be a valid number (got 'a')",
    ),
    (
        _set(("cameras", 0, "R"), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
        "cameras[0].R: must be a rotation matrix (orthonormal, det +1)",
    ),
    (
        _set(("cameras", 0, "R"), [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "cameras[0].R: must be a rotation matrix (orthonormal, det +1)",
    ),
    (_set(("cameras", 0, "t"), [0.0, 0.0]), "cameras[0].t: must have 3 entries, got 2"),
    (
        _set(("cameras", 0, "dist"), [0.0, 0.0, 0.0, 0.0]),
        "cameras[0].dist: only allowed for pinhole cameras (this one is orthographic)",
    ),
    (
        _set(("cameras", 1, "dist"), [0.1, 0.0, 0.0]),
        "cameras[1].dist: must have 4 or 5 entries (k1 k2 p1 p2 [k3]), got 3",
    ),
    (
        _set(("cameras", 0, "model"), "fisheye"),
        "cameras[0].model: input should be 'orthographic' or 'pinhole' (got 'fisheye')",
    ),
    (
        _set(("cameras", 0, "channel"), "red"),
        "cameras[0].channel: input should be 'mean', 'r', 'g' or 'b' (got 'red')",
    ),
    (_set(("cameras", 0, "width"), 0), "cameras[0].width: input should be greater than 0 (got 0)"),
    (
        _set(("cameras", 0, "height"), 48.0),
        "cameras[0].height: input should be a valid integer (got 48.0)",
    ),
    (
        _set(("cameras", 0, "width"), "64"),
        "cameras[0].width: input should be a valid integer (got '64')",
    ),
    (_set(("medium", "sigma_t"), 0.0), "medium.sigma_t: input should be greater than 0 (got 0.0)"),
    (
        _set(("medium", "albedo"), 1.5),
        "medium.albedo: input should be less than or equal to 1 (got 1.5)",
    ),
    (_set(("medium", "g"), 1.0), "medium.g: input should be less than 1 (got 1.0)"),
    (_set(("medium", "g"), -1.0), "medium.g: input should be greater than -1 (got -1.0)"),
    (
        _set(("tank", "max"), [300.0, -300.0, 300.0]),
        "tank.max: must exceed min in every axis, got [300.0, -300.0, 300.0]",
    ),
    (
        _set(("tank", "wall_thickness"), -1.0),
        "tank.wall_thickness: input should be greater than or equal to 0 (got -1.0)",
    ),
    (
        _set(("tank", "n_wall"), 0.9),
        "tank.n_wall: input should be greater than or equal to 1 (got 0.9)",
    ),
    (_drop(("tank", "n_medium")), "tank.n_medium: missing required key"),
    (
        _set(("shots", 0, "exposures"), [{"camera": "left", "file": "l.tif", "time": 1.0}]),
        "shots[0]: needs exactly one of 'images' or 'exposures'",
    ),
    (_drop(("shots", 0, "images")), "shots[0]: needs exactly one of 'images' or 'exposures'"),
    (
        _set(("shots", 0, "images"), {}),
        "shots[0].images: dictionary should have at least 1 item after validation, not 0 (got {})",
    ),
    (
        _set(("shots", 1, "exposures", 0, "time"), 0.0),
        "shots[1].exposures[0].time: input should be greater than 0 (got 0.0)",
    ),
    (
        _set(("shots", 2, "laser", "direction"), [0.0, 0.0, 0.0]),
        "shots[2].laser.direction: must be a non-zero vector",
    ),
    (
        _set(("shots", 2, "laser", "covariance"), [[0.0] * 6] * 5),
        "shots[2].laser.covariance: must be 6x6 (the origin's and the direction's covariance, stacked)",
    ),
    (
        _set(("shots", 2, "laser", "covariance"), [[1.0 if i == j else 0.5 * (i == 0 and j == 1)
                                                     for j in range(6)] for i in range(6)]),
        "shots[2].laser.covariance: must be symmetric",
    ),
    (
        _set(("shots", 2, "laser", "covariance"), [[(-1.0 if i == 5 else 1.0) * (i == j)
                                                     for j in range(6)] for i in range(6)]),
        "shots[2].laser.covariance: must be positive semi-definite (smallest eigenvalue -1)",
    ),
    (
        _set(("shots", 2, "laser", "covariance"), [[float("nan") if i == j == 0 else 0.0 for j in range(6)]
                                                    for i in range(6)]),
        "shots[2].laser.covariance[0][0]: input should be a finite number (got nan)",
    ),
    (
        _set(("shots", 0, "images", "left"), "../x.tif"),
        "shots[0].images.left: must stay inside the scan folder, got '../x.tif'",
    ),
    (
        _set(("shots", 0, "images", "left"), "left/../../x.tif"),
        "shots[0].images.left: must stay inside the scan folder, got 'left/../../x.tif'",
    ),
    (
        _set(("shots", 0, "images", "left"), "/etc/x.tif"),
        "shots[0].images.left: must be a path relative to the scan folder, got '/etc/x.tif'",
    ),
    (
        _set(("shots", 0, "images", "left"), "C:/x.tif"),
        "shots[0].images.left: must be a path relative to the scan folder, got 'C:/x.tif'",
    ),
    (
        _set(("shots", 1, "exposures", 1, "file"), "left\\p.tif"),
        "shots[1].exposures[1].file: use '/' to separate folders, got 'left\\\\p.tif'",
    ),
    (
        _set(("cameras", 0, "mask"), "../mask.png"),
        "cameras[0].mask: must stay inside the scan folder, got '../mask.png'",
    ),
    (_set(("cameras", 0, "mask"), ""), "cameras[0].mask: must be a non-empty relative path"),
    (_set(("name",), 3), "name: input should be a valid string (got 3)"),
    (_set(("cameras", 0, "psf"), {**LENS_PSF, "tail_fraction": 0.6}),
     "cameras[0].psf.tail_fraction: input should be less than 0.5 (got 0.6)"),
    (_set(("cameras", 1, "psf"), {**LENS_PSF, "tail_power": 1.0}),
     "cameras[1].psf.tail_power: input should be greater than 1 (got 1.0)"),
    (_set(("cameras", 0, "psf"), {k: v for k, v in LENS_PSF.items() if k != "tail_px"}),
     "cameras[0].psf.tail_px: missing required key"),
    (_set(("cameras", 0, "psf"), {**LENS_PSF, "ring_px": 3.0}), "cameras[0].psf.ring_px: unknown key"),
]


@pytest.mark.parametrize(("modify", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_manifest(tmp_path: Path, modify, message: str) -> None:
    with pytest.raises(ScanError) as info:
        _load_modified(tmp_path, modify)
    text = str(info.value)
    assert "\n" not in text
    assert text == f"{tmp_path / 'scan' / 'scan.toml'}: {message}"
    assert isinstance(info.value, ValueError)


def test_several_problems_one_line(tmp_path: Path) -> None:
    def modify(d: dict) -> None:
        d["medium"] = {"sigma_t": -1.0, "albedo": 2.0, "g": 3.0}

    with pytest.raises(ScanError) as info:
        _load_modified(tmp_path, modify)
    assert str(info.value).endswith(
        "medium.sigma_t: input should be greater than 0 (got -1.0) (and 2 more problems)"
    )


def test_optional_sections(tmp_path: Path) -> None:
    def modify(d: dict) -> None:
        del d["medium"], d["tank"], d["name"], d["shots"]

    scan = _load_modified(tmp_path, modify)
    assert scan.medium is None and scan.tank is None and scan.name is None
    assert scan.shot_ids == []


def test_response_extension(tmp_path: Path) -> None:
    scan = _load_modified(tmp_path, _set(("cameras", 0, "response"), "nonlinear"))
    assert scan.camera_spec("left").response == "nonlinear"
    assert scan.camera_spec("right").response == "auto"
    # the default is not written back (readers that only know the spec stay happy)
    assert "response" not in dumps_toml(load_scan(tmp_path / "scan").manifest.cameras[1])


def test_psf_extension(tmp_path: Path) -> None:
    scan = _load_modified(tmp_path, _set(("cameras", 0, "psf"), LENS_PSF))
    assert scan.camera_spec("left").psf.model_dump() == LENS_PSF
    assert scan.camera_spec("right").psf is None
    assert "psf" not in dumps_toml(scan.manifest.cameras[1])  # none: not written back


# ------------------------------------------------------------- folder checks
def test_missing_camera_file(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    (root / "left" / "mask.png").unlink()
    write_manifest(root / "scan.toml", _base())
    with pytest.raises(ScanError) as info:
        load_scan(root)
    expected = f"{root / 'scan.toml'}: cameras[0].mask: file not found: left/mask.png"
    assert str(info.value) == expected


def test_camera_file_is_a_folder(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    (root / "right" / "background.tif").unlink()
    (root / "right" / "background.tif").mkdir()
    write_manifest(root / "scan.toml", _base())
    with pytest.raises(ScanError, match=r"cameras\[1\]\.background: file not found"):
        load_scan(root)


@pytest.mark.skipif(os.name == "nt", reason="symlinks")
def test_symlink_escaping_folder(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"x")
    (root / "left" / "mask.png").unlink()
    (root / "left" / "mask.png").symlink_to(outside)
    write_manifest(root / "scan.toml", _base())
    with pytest.raises(ScanError) as info:
        load_scan(root)
    assert str(info.value) == (
        f"{root / 'scan.toml'}: cameras[0].mask: 'left/mask.png' leaves the scan folder "
        "(through a symbolic link)"
    )


@pytest.mark.skipif(os.name == "nt", reason="symlinks")
def test_symlinked_folder_escaping_for_shot_images(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    (tmp_path / "elsewhere").mkdir()
    (root / "ext").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    data = _base()
    data["shots"][0]["images"]["left"] = "ext/p01.tif"  # missing file, but outside: error
    write_manifest(root / "scan.toml", data)
    with pytest.raises(ScanError, match=r"shots\[0\]\.images\.left: 'ext/p01.tif' leaves"):
        load_scan(root)


@pytest.mark.skipif(os.name == "nt", reason="symlinks")
def test_symlink_inside_folder_is_fine(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    (root / "left" / "real_mask.png").write_bytes(b"x")
    (root / "left" / "mask.png").unlink()
    (root / "left" / "mask.png").symlink_to("real_mask.png")
    write_manifest(root / "scan.toml", _base())
    assert load_scan(root).camera_names == ["left", "right"]


@pytest.mark.skipif(os.name == "nt", reason="symlinks")
def test_symlinked_scan_folder(tmp_path: Path, scan_dir: Path) -> None:
    link = tmp_path / "link"
    link.symlink_to(scan_dir, target_is_directory=True)
    assert load_scan(link).root == scan_dir.resolve()


def test_dotdot_inside_folder_is_fine(tmp_path: Path) -> None:
    scan = _load_modified(tmp_path, _set(("shots", 0, "images", "left"), "right/../left/p01.tif"))
    assert scan.shot_files("p01")["left"] == [(scan.root / "left" / "p01.tif", None)]


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="scan folder not found"):
        load_scan(tmp_path / "nope")


def test_folder_without_manifest(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match=r"scan\.toml: not found"):
        load_scan(tmp_path)


def test_invalid_toml(tmp_path: Path) -> None:
    (tmp_path / "scan.toml").write_text('format = "scatterscan-scan/1"\ncameras = [\n')
    with pytest.raises(ScanError) as info:
        load_scan(tmp_path)
    assert str(info.value).startswith(f"{tmp_path / 'scan.toml'}: invalid TOML: ")
    assert "\n" not in str(info.value)


def test_non_utf8_manifest(tmp_path: Path) -> None:
    (tmp_path / "scan.toml").write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScanError, match="invalid TOML"):
        load_scan(tmp_path)


def test_toml_nan_rejected(tmp_path: Path) -> None:
    root = tmp_path / "scan"
    _make_files(root)
    data = _base()
    assert data["cameras"][0]["t"] == [0.0, 0.0, 4000.0]
    data["cameras"][0]["t"] = [0.0, math.nan, 4000.0]
    text = dumps_toml(data)
    assert math.isnan(tomllib.loads(text)["cameras"][0]["t"][1])  # the file holds the nan
    (root / "scan.toml").write_text(text)
    with pytest.raises(ScanError, match=r"cameras\[0\]\.t\[1\]: input should be a finite number"):
        load_scan(root)


# ------------------------------------------------------------- real sample
needs_sample = pytest.mark.skipif(not SAMPLE.is_dir(), reason="shared samples not present")


@needs_sample
def test_sample_scan() -> None:
    scan = load_scan(SAMPLE)
    assert scan.camera_names == ["front", "side"]
    assert scan.shot_ids == ["s01", "s02", "s03", "s04"]
    assert scan.tank is None
    assert scan.medium == scan.manifest.medium
    assert (scan.medium.sigma_t, scan.medium.albedo, scan.medium.g) == (1.23e-4, 0.95, 0.714)
    front, side = scan.cameras()
    np.testing.assert_array_equal(front.K, [[3.2, 0, 319.5], [0, 3.2, 239.5], [0, 0, 1]])
    np.testing.assert_array_equal(front.R, [[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    np.testing.assert_array_equal(side.R, [[0, 0, -1], [0, -1, 0], [-1, 0, 0]])
    for cam in scan.camera_names:
        for kind in ("mask", "background", "foreground"):
            assert scan.camera_file(cam, kind).is_file()
    for sid in scan.shot_ids:
        files = scan.shot_files(sid)
        assert list(files) == ["front", "side"]
        for entries in files.values():
            assert len(entries) == 1 and entries[0][1] is None and entries[0][0].is_file()


@needs_sample
def test_sample_cameras_project_truth() -> None:
    truth = SAMPLE.parent / "mitsuba-plate.truth.csv"
    cams = {c.name: c for c in load_scan(SAMPLE).cameras()}
    with truth.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    for row in rows:
        X = [float(row[k]) for k in "xyz"]
        for name, cam in cams.items():
            uv = cam.project(X)
            assert uv == pytest.approx([float(row[f"u_{name}"]), float(row[f"v_{name}"])], abs=1e-3)
