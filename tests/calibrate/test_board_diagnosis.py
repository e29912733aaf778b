"""Why a board was not found: each reason on an image made to show it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from scatterscan.calibrate.board import BoardSpec, detect_board, why_no_board
from scatterscan.calibrate.cameras import detect_boards
from scatterscan.calibrate.synthetic import render_board, rotation_from_euler
from scatterscan.geometry.camera import Camera

SPEC = BoardSpec("checkerboard", 9, 6, 20.0)
CAM = Camera("c", "pinhole", 640, 480, [[820.0, 0, 319.5], [0, 820.0, 239.5], [0, 0, 1]], np.eye(3), np.zeros(3))


def _board(x=-80.0, spec=SPEC, noise=0.01, seed=0):
    return render_board(CAM, rotation_from_euler(10, 10, 5), [x, -50, 600], spec, noise=noise,
                        rng=np.random.default_rng(seed))


def test_uniform_and_dark_images():
    assert why_no_board(np.full((48, 64), 0.4), SPEC) == "a uniform image: nothing in view"
    dark = np.clip(np.round(_board() * 12), 0, 255).astype(np.uint8)
    assert why_no_board(dark, SPEC) == "too dark: the brightest pixels reach 4.3 % of full scale"
    dark16 = np.clip(np.round(_board() * 3000), 0, 65535).astype(np.uint16)
    assert why_no_board(dark16, SPEC).startswith("too dark: the brightest pixels reach 4.")


def test_noisy_and_blurred_images():
    noisy = _board() + np.random.default_rng(1).normal(0, 1.5, (480, 640))
    assert detect_board(noisy, SPEC) is None
    assert why_no_board(noisy, SPEC).startswith("too dark, too noisy or nothing in view: the contrast is ")
    assert why_no_board(noisy, SPEC).endswith(" x the noise (a board needs 8 x)")
    blurred = ndimage.gaussian_filter(_board(noise=0.0), 9)
    assert detect_board(blurred, SPEC) is None
    msg = why_no_board(blurred, SPEC)
    assert msg.startswith("blurred: edges spread over about ") and msg.endswith(" px (a sharp board has under 3 px)")


def test_board_partly_outside_and_wrong_size():
    out = _board(x=200.0)
    assert detect_board(out, SPEC) is None
    msg = why_no_board(out, SPEC)
    assert msg.startswith("partly outside the image: about ") and msg.endswith(" of its 40 corners seen, some at "
                                                                               "the image's edge")
    assert why_no_board(_board(), BoardSpec("checkerboard", 8, 7, 20.0)) == (
        "about 40 checker corners seen where the board has 42 (8 x 7 squares: check --cols/--rows)")
    gone = _board(x=2000.0)  # only the background in view
    assert why_no_board(gone, SPEC).startswith("too dark, too noisy or nothing in view")


def test_charuco_partly_outside():
    ch = BoardSpec("charuco", 9, 6, 20.0)
    img = _board(x=215.0, spec=ch)
    assert detect_board(img, ch) is None
    assert why_no_board(img, ch).startswith("partly outside the image or hidden: ")
    assert why_no_board(np.full((480, 640), 0.5) + np.random.default_rng(0).normal(0, 0.01, (480, 640)),
                        ch).startswith("too dark, too noisy or nothing in view")


def test_detect_boards_names_the_reason():
    found, missing, size = detect_boards([("ok.png", _board()), ("flat.png", np.zeros((480, 640)))], SPEC)
    assert list(found) == ["ok.png"] and missing == {"flat.png": "a uniform image: nothing in view"}
    assert size == (640, 480)


@pytest.mark.parametrize("kind", ["checkerboard", "charuco"])
def test_a_found_board_is_not_diagnosed(kind):
    spec = BoardSpec(kind, 9, 6, 20.0)
    assert detect_board(_board(spec=spec), spec) is not None
