"""Cameras and medium written into scan.toml in place: every other byte stays identical."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.manifest_edit import (
    set_camera_key_text,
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
    # the value changed (written as tomli-w writes arrays), its comment stayed
    assert 't = [\n    1.0,\n    2.0,\n    3.0,\n]  # mm\n' in out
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


def test_set_camera_key_adds_then_replaces_in_place():
    added = set_camera_key_text(MANIFEST, "side", "response", "curve:side.csv")
    assert added == MANIFEST.replace('mask = "side/mask.png"\n',
                                     'mask = "side/mask.png"\nresponse = "curve:side.csv"\n')
    crlf = set_camera_key_text(MANIFEST.replace("\n", "\r\n"), "front", "channel", "r")
    assert crlf == MANIFEST.replace('channel = "g"', 'channel = "r"').replace("\n", "\r\n")


def test_set_camera_key_unknown_camera():
    with pytest.raises(CalibrationError, match="scan.toml: no camera 'back' \\(cameras: front, side\\)"):
        set_camera_key_text(MANIFEST, "back", "response", "linear")
