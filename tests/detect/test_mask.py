"""Tests of scatterscan.detect.mask: the object region, given or by background subtraction."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from scatterscan.detect import object_mask_from_file, object_mask_from_subtraction

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SAMPLE = SHARED / "samples" / "mitsuba-plate"

SHAPE = (160, 200)
GAIN = 2.0**12  # photo-electrons per unit radiance: 1.6 % shot noise at radiance 1


# ------------------------------------------------------------------- helpers


def room_light(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Background and foreground room-light images and the true object silhouette.

    The background is a smooth bright gradient; the foreground adds a white plate
    (brighter) and a black matte sheet (darker), with a hole in the white plate
    that shows the background. Poisson noise of gain ``GAIN``.
    """
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    bg = 0.9 + 0.2 * uu / SHAPE[1] + 0.05 * np.sin(vv / 30.0)
    white = (np.abs(uu - 60) < 30) & (np.abs(vv - 70) < 40)
    hole = (np.abs(uu - 60) < 4) & (np.abs(vv - 70) < 4)
    white &= ~hole
    black = np.hypot(uu - 150, vv - 100) < 22
    fg = bg.copy()
    fg[white] = 1.3
    fg[black] = 0.03
    obj = white | black
    noisy = [rng.poisson(x * GAIN) / GAIN for x in (bg, fg)]
    return noisy[0], noisy[1], obj


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


# ------------------------------------------------------------ mask from file


def test_mask_from_array() -> None:
    arr = np.array([[0, 255, 0], [1, 0, 0]], dtype=np.uint8)
    mask = object_mask_from_file(arr)
    assert mask.dtype == bool
    assert mask.tolist() == [[False, True, False], [True, False, False]]


def test_mask_from_png_and_colour(tmp_path: Path) -> None:
    arr = np.zeros((20, 30), np.uint8)
    arr[5:9, 10:20] = 255
    cv2.imwrite(str(tmp_path / "m.png"), arr)
    assert np.array_equal(object_mask_from_file(tmp_path / "m.png"), arr > 0)
    assert np.array_equal(object_mask_from_file(str(tmp_path / "m.png")), arr > 0)
    colour = np.zeros((20, 30, 3), np.uint8)
    colour[2, 3, 1] = 7  # any non-zero channel
    assert np.argwhere(object_mask_from_file(colour)).tolist() == [[2, 3]]
    np.save(tmp_path / "m.npy", arr.astype(np.float32))
    assert np.array_equal(object_mask_from_file(tmp_path / "m.npy"), arr > 0)


def test_mask_from_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        object_mask_from_file(tmp_path / "missing.png")
    with pytest.raises(ValueError):
        object_mask_from_file(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        object_mask_from_file(np.array([[0.0, np.nan]]))


@pytest.mark.skipif(not SAMPLE.exists(), reason="shared sample scan not available")
def test_sample_mask_file() -> None:
    mask = object_mask_from_file(SAMPLE / "front" / "mask.png")
    assert mask.shape == (480, 640)
    assert 0.15 < mask.mean() < 0.17  # README: 16 %


# ------------------------------------------------------ background subtraction


def test_subtraction_finds_bright_and_dark_objects() -> None:
    bg, fg, obj = room_light()
    mask, info = object_mask_from_subtraction(bg, fg)
    assert mask.dtype == bool and mask.shape == SHAPE
    # never short of the object: the white plate, its hole (filled), the black sheet
    assert mask[obj].all()
    assert mask[60:80, 50:70].all()
    # generous by about the margin, not much more
    assert mask[dilate(obj, info["margin_px"] - 1)].all()
    assert not mask[~dilate(obj, info["margin_px"] + 2)].any()


def test_subtraction_threshold_comes_from_the_noise() -> None:
    bg, fg, _ = room_light(seed=1)
    _, info = object_mask_from_subtraction(bg, fg, k_sigma=6.0)
    # z = (F - B) / sqrt(F + B) has standard deviation 1 / sqrt(GAIN) for Poisson noise
    assert info["sigma"] == pytest.approx(GAIN**-0.5, rel=0.1)
    assert info["threshold"] == pytest.approx(6.0 * info["sigma"])
    assert info["method"] == "mad"
    assert 0.1 < info["fraction"] < 0.3


def test_subtraction_ignores_the_scale() -> None:
    bg, fg, _ = room_light(seed=2)
    a, _ = object_mask_from_subtraction(bg, fg)
    b, _ = object_mask_from_subtraction(bg * 1e-5, fg * 1e-5)
    assert np.array_equal(a, b)


def test_subtraction_without_object_is_empty() -> None:
    rng = np.random.default_rng(3)
    clean = np.full(SHAPE, 0.8)
    bg, fg = (rng.poisson(clean * GAIN) / GAIN for _ in range(2))
    mask, info = object_mask_from_subtraction(bg, fg)
    assert mask.sum() == 0
    assert info["raw_fraction"] < 1e-3


def test_subtraction_of_noise_free_images() -> None:
    bg = np.ones(SHAPE)
    fg = bg.copy()
    fg[40:60, 50:90] = 0.0
    mask, _ = object_mask_from_subtraction(bg, fg, margin_px=0)
    assert np.array_equal(mask, fg == 0.0)


def test_subtraction_object_covering_most_of_the_frame() -> None:
    rng = np.random.default_rng(5)
    bg = np.full(SHAPE, 1.0)
    fg = bg.copy()
    obj = np.zeros(SHAPE, bool)
    obj[10:150, 20:180] = True  # a black sheet over 70 % of the frame
    fg[obj] = 0.02
    bg, fg = (rng.poisson(x * GAIN) / GAIN for x in (bg, fg))
    mask, info = object_mask_from_subtraction(bg, fg)
    assert mask[obj].all()
    assert not mask[~dilate(obj, info["margin_px"] + 2)].any()


def test_subtraction_colour_images() -> None:
    bg, fg, obj = room_light(seed=4)
    mask, _ = object_mask_from_subtraction(np.dstack([bg] * 3), np.dstack([fg] * 3))
    assert mask[obj].all()


@pytest.mark.parametrize(
    ("bg", "fg"),
    [
        (np.ones((10, 10)), np.ones((10, 11))),
        (np.ones((10, 10)), np.full((10, 10), np.nan)),
        (np.ones(10), np.ones(10)),
    ],
)
def test_subtraction_errors(bg: np.ndarray, fg: np.ndarray) -> None:
    with pytest.raises(ValueError):
        object_mask_from_subtraction(bg, fg)


@pytest.mark.skipif(not SAMPLE.exists(), reason="shared sample scan not available")
@pytest.mark.parametrize("camera", ["front", "side"])
def test_sample_subtraction_covers_the_object(camera: str) -> None:
    import tifffile

    mask, info = object_mask_from_subtraction(
        tifffile.imread(SAMPLE / camera / "background.tif"),
        tifffile.imread(SAMPLE / camera / "foreground.tif"),
    )
    given = object_mask_from_file(SAMPLE / camera / "mask.png")
    # the given mask is the object's footprint dilated by 4 px: its core is the object
    core = ~dilate(~given, 4)
    assert mask[core].all()
    assert mask[given].mean() > 0.97
    assert (mask & ~given).mean() < 0.01
    assert info["threshold"] > 0
