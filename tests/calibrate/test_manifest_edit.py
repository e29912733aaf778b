"""Cameras and medium written into scan.toml in place: every other byte stays identical."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.manifest_edit import (
    set_camera_key_text,
    set_camera_table,
    set_camera_table_text,
    set_medium,
    update_cameras,
    update_cameras_text,
)
from scatterscan.geometry.camera import Camera
from scatterscan.io.scan import load_scan

MANIFEST = '''# a hand-written scan
format = "scatterscan-scan/1"
name = """two
lines [[cameras]]"""

[medium]   # milk
sigma_t = 1.23e-4
albedo = 1.0
g = 0.714

# the front camera, keep this comment
[[cameras]]
name = "front"      # stays
model = "orthographic"
width = 320
height = 240
K = [
  [0.9375, 0.0, 159.5],   # row 0
  [0.0, 0.9375, 119.5],
  [0.0, 0.0, 1.0],
]
R = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
t = [0.0, -60.0, 4000.0]  # mm
channel = "g"
mask = "front/mask.png"

[[cameras]]
name = "side"
model = "pinhole"
width = 320
height = 240
K = [[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]]
R = [[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]
t = [0.0, -60.0, 4000.0]
dist = [0.1, 0.0, 0.0, 0.0]
mask = "side/mask.png"

# shots follow
[[shots]]
id = "p01"
images = { front = "front/p01.tif", side = "side/p01.tif" }
'''

NEW_FRONT = Camera("front", "pinhole", 320, 240, [[310.0, 0.0, 161.0], [0.0, 309.0, 118.0], [0, 0, 1]],
                   np.eye(3), [1.0, 2.0, 3.0], [-0.1, 0.02, 0.0, 0.0, 0.0])
NEW_SIDE = Camera("side", "orthographic", 320, 240, [[0.94, 0.0, 159.5], [0.0, 0.94, 119.5], [0, 0, 1]],
                  np.eye(3), [0.0, 0.0, 4000.0])


def _outside_cameras(text):
    """The text without the key/value lines of the [[cameras]] tables (comments and all else kept)."""
    out, in_cam, depth = [], False, 0
    for line in text.splitlines(keepends=True):
        code = line.split("#", 1)[0].strip()
        if depth > 0:  # inside a multi-line value
            depth += code.count("[") - code.count("]")
            continue
        if code.startswith("["):
            in_cam = code.startswith("[[cameras]]")
        elif in_cam and "=" in code:
            depth = code.count("[") - code.count("]")
            continue
        out.append(line)
    return "".join(out)


def test_update_in_place_keeps_other_bytes():
    out = update_cameras_text(MANIFEST, [NEW_FRONT, NEW_SIDE])
    assert _outside_cameras(out) == _outside_cameras(MANIFEST)
    assert "# the front camera, keep this comment\n[[cameras]]\nname = \"front\"      # stays\n" in out
    # the value changed (an inline array on its line), its comment stayed
    assert 't = [1.0, 2.0, 3.0]  # mm\n' in out
    data = tomllib.loads(out)
    front, side = data["cameras"]
    assert front["channel"] == "g" and front["mask"] == "front/mask.png"
    assert {k: front[k] for k in ("model", "K", "R", "t", "dist")} == {
        k: v for k, v in NEW_FRONT.to_dict().items() if k in ("model", "K", "R", "t", "dist")}
    assert side["model"] == "orthographic" and "dist" not in side  # removed: orthographic now
    assert data["name"] == "two\nlines [[cameras]]"
    assert data["medium"] == tomllib.loads(MANIFEST)["medium"]


def test_unchanged_cameras_keep_the_file_identical():
    cams = [Camera(**{**c, "K": np.asarray(c["K"]), "R": np.asarray(c["R"]), "t": np.asarray(c["t"]),
                      "dist": np.asarray(c.get("dist", np.zeros(5)))})
            for c in [{k: v for k, v in cam.items() if k in ("name", "model", "width", "height", "K", "R", "t", "dist")}
                      for cam in tomllib.loads(MANIFEST)["cameras"]]]
    cams[1] = NEW_SIDE
    once = update_cameras_text(MANIFEST, cams)
    assert update_cameras_text(once, cams) == once


def test_new_camera_appended_after_the_last_camera(tmp_path):
    extra = Camera("top", "orthographic", 320, 240, [[1.0, 0, 160], [0, 1.0, 120], [0, 0, 1]], np.eye(3), [0, 0, 1])
    out = update_cameras_text(MANIFEST, [extra])
    assert out.startswith(MANIFEST.split("# shots follow")[0].rstrip("\n"))
    assert out.endswith("# shots follow\n" + MANIFEST.split("# shots follow\n")[1])
    assert [c["name"] for c in tomllib.loads(out)["cameras"]] == ["front", "side", "top"]


def test_update_file_and_validate(tmp_path):
    scan = tmp_path / "scan"
    (scan / "front").mkdir(parents=True)
    (scan / "side").mkdir()
    for f in ("front/mask.png", "side/mask.png"):
        (scan / f).write_bytes(b"")
    p = scan / "scan.toml"
    p.write_bytes(MANIFEST.replace("\n", "\r\n").encode())
    update_cameras(scan, [NEW_FRONT])
    raw = p.read_bytes().decode()
    assert "\r\n" in raw and "\n" not in raw.replace("\r\n", "")  # line endings kept
    assert load_scan(scan).camera_spec("front").model == "pinhole"
    set_medium(scan, {"sigma_t": 2.5e-4})
    assert tomllib.loads(p.read_text())["medium"] == {"sigma_t": 2.5e-4, "albedo": 1.0, "g": 0.714}
    assert "[medium]   # milk" in p.read_text()


def test_new_manifest_when_missing(tmp_path):
    p = update_cameras(tmp_path / "new", [NEW_FRONT])
    data = tomllib.loads(p.read_text())
    assert data["format"] == "scatterscan-scan/1" and data["cameras"][0]["name"] == "front"


def test_errors_name_the_file(tmp_path):
    p = tmp_path / "scan.toml"
    p.write_text('format = "scatterscan-scan/1"\ncameras = [{ name = "a" }]\n')
    with pytest.raises(CalibrationError, match=r"scan.toml: cameras: written as an inline array"):
        update_cameras(p, [NEW_FRONT])
    p.write_text("format = \n")
    with pytest.raises(CalibrationError, match=r"scan.toml: invalid TOML"):
        update_cameras(p, [NEW_FRONT])


PSF_VALUES = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}


def test_camera_table_added_after_the_cameras_last_key():
    out = set_camera_table_text(MANIFEST, "side", "psf", PSF_VALUES)
    assert out == MANIFEST.replace(
        'mask = "side/mask.png"\n',
        'mask = "side/mask.png"\npsf = { core_px = 0.7, tail_fraction = 0.005, tail_px = 15.0, tail_power = 1.5 }\n')
    data = tomllib.loads(out)
    assert data["cameras"][1]["psf"] == PSF_VALUES and "psf" not in data["cameras"][0]


def test_camera_table_set_in_place_keeps_comments_and_other_keys():
    text = MANIFEST.replace('channel = "g"\n', 'channel = "g"\npsf = { tail_px = 3.0, note = "old" }  # lens\n')
    out = set_camera_table_text(text, "front", "psf", PSF_VALUES)
    assert out == text.replace(
        'psf = { tail_px = 3.0, note = "old" }  # lens',
        'psf = { tail_px = 15.0, note = "old", core_px = 0.7, tail_fraction = 0.005, tail_power = 1.5 }  # lens')
    assert set_camera_table_text(out, "front", "psf", PSF_VALUES) == out  # the same values: the same text


def test_camera_sub_table_set_where_its_values_stand():
    text = MANIFEST.replace("\n# shots follow", "\n[cameras.psf]  # measured\ncore_px = 1.0  # px\n"
                            "tail_px = 9.0\n\n# shots follow")
    out = set_camera_table_text(text, "side", "psf", PSF_VALUES)
    assert "[cameras.psf]  # measured\ncore_px = 0.7  # px\ntail_px = 15.0\n" \
           "tail_fraction = 0.005\ntail_power = 1.5\n\n# shots follow" in out
    assert tomllib.loads(out)["cameras"][1]["psf"] == PSF_VALUES


@pytest.mark.parametrize(("text", "camera", "message"), [
    (MANIFEST, "top", r"scan.toml: no camera 'top' in \[\[cameras\]\]"),
    (MANIFEST.replace('channel = "g"\n', 'channel = "g"\npsf.core_px = 1.0\n'), "front",
     r"scan.toml: cameras\[0\].psf: written as dotted keys"),
    ('format = "scatterscan-scan/1"\ncameras = [{ name = "a" }]\n', "a", "cameras: written as an inline array"),
])
def test_camera_table_errors(text, camera, message):
    with pytest.raises(CalibrationError, match=message):
        set_camera_table_text(text, camera, "psf", PSF_VALUES)


def test_set_camera_table_file_validates_the_keys(tmp_path):
    scan = tmp_path / "scan"
    (scan / "front").mkdir(parents=True)
    (scan / "side").mkdir()
    for f in ("front/mask.png", "side/mask.png", "front/p01.tif", "side/p01.tif"):
        (scan / f).write_bytes(b"")
    (scan / "scan.toml").write_text(MANIFEST)
    set_camera_table(scan, "front", "psf", PSF_VALUES)
    assert load_scan(scan).camera_spec("front").psf.tail_px == 15.0
    before = (scan / "scan.toml").read_text()
    with pytest.raises(CalibrationError, match=r"cameras\[0\]\.psf\.tail_fraction: input should be less than 0.5"):
        set_camera_table(scan, "front", "psf", {**PSF_VALUES, "tail_fraction": 0.6})
    assert (scan / "scan.toml").read_text() == before  # not written
    with pytest.raises(CalibrationError, match="not found"):
        set_camera_table(tmp_path / "none", "front", "psf", PSF_VALUES)
def test_set_camera_key_adds_then_replaces_in_place():
    added = set_camera_key_text(MANIFEST, "side", "response", "curve:side.csv")
    assert added == MANIFEST.replace('mask = "side/mask.png"\n',
                                     'mask = "side/mask.png"\nresponse = "curve:side.csv"\n')
    crlf = set_camera_key_text(MANIFEST.replace("\n", "\r\n"), "front", "channel", "r")
    assert crlf == MANIFEST.replace('channel = "g"', 'channel = "r"').replace("\n", "\r\n")


def test_set_camera_key_unknown_camera():
    with pytest.raises(CalibrationError, match="scan.toml: no camera 'back' \\(cameras: front, side\\)"):
        set_camera_key_text(MANIFEST, "back", "response", "linear")
