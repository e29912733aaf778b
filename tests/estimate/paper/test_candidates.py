"""Tests of scatterscan.estimate.paper.candidates: points on the beam's extension inside the mask."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.estimate.paper.candidates import DEFAULT_BACK_PX, candidate_pixels


def _rect_mask(shape=(20, 50), rows=(5, 15), cols=(30, 40)) -> np.ndarray:
    mask = np.zeros(shape, dtype=bool)
    mask[rows[0] : rows[1], cols[0] : cols[1]] = True
    return mask


def test_horizontal_line_exact_positions() -> None:
    out = candidate_pixels((0.0, 10.0), (1.0, 0.0), (20.3, 10.0), _rect_mask())
    expected = np.stack([30.3 + np.arange(10), np.full(10, 10.0)], axis=-1)
    assert out.shape == (10, 2)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)


def test_direction_length_and_end_offset_do_not_matter() -> None:
    ref = candidate_pixels((0.0, 10.0), (1.0, 0.0), (20.3, 10.0), _rect_mask())
    # a non-unit direction, another point on the line, an end off the line (projected)
    out = candidate_pixels((7.0, 10.0), (2.5, 0.0), (20.3, 13.0), _rect_mask())
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)


def test_half_pixel_step() -> None:
    out = candidate_pixels((0.0, 10.0), (1.0, 0.0), (20.3, 10.0), _rect_mask(), step_px=0.5)
    # u from 17.3 by 0.5; pixel floor(u + 0.5) in 30..39  ->  u in [29.5, 39.5)
    expected_u = 29.8 + 0.5 * np.arange(20)
    np.testing.assert_allclose(out[:, 0], expected_u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[:, 1], 10.0)


def test_back_px_when_the_end_is_inside_the_mask() -> None:
    mask = _rect_mask()
    assert DEFAULT_BACK_PX == 3.0
    out = candidate_pixels((0.0, 10.0), (1.0, 0.0), (32.3, 10.0), mask)
    np.testing.assert_allclose(out[0], (30.3, 10.0), atol=1e-12)
    out0 = candidate_pixels((0.0, 10.0), (1.0, 0.0), (32.3, 10.0), mask, back_px=0.0)
    np.testing.assert_allclose(out0[0], (32.3, 10.0), atol=1e-12)
    assert out0.shape == (8, 2)


def test_diagonal_line_single_pixel() -> None:
    mask = np.zeros((20, 20), dtype=bool)
    mask[10, 10] = True
    out = candidate_pixels((0.0, 0.0), (1.0, 1.0), (5.0, 5.0), mask)
    # start 5 - 3/sqrt2 along each axis, steps 1/sqrt2: only i = 10 lands in pixel (10, 10)
    p = 5.0 + 7.0 / np.sqrt(2.0)
    np.testing.assert_allclose(out, [[p, p]], atol=1e-12)


def test_candidates_are_ordered_along_the_beam() -> None:
    mask = np.zeros((60, 80), dtype=bool)
    mask[20:45, 30:70] = True
    d = np.array([np.cos(0.4), np.sin(0.4)])
    out = candidate_pixels((10.0, 15.0), d, (25.0, 15.0 + 15.0 * np.tan(0.4)), mask, step_px=0.7)
    t = (out - np.array([10.0, 15.0])) @ d
    assert out.shape[0] > 10
    np.testing.assert_allclose(np.diff(t), 0.7, atol=1e-9)
    pix = np.floor(out + 0.5).astype(int)
    assert mask[pix[:, 1], pix[:, 0]].all()


def test_no_candidate_when_the_line_misses_the_mask() -> None:
    mask = _rect_mask()
    out = candidate_pixels((0.0, 2.0), (1.0, 0.0), (20.0, 2.0), mask)
    assert out.shape == (0, 2) and out.dtype == np.float64
    # pointing away from the mask
    assert candidate_pixels((0.0, 10.0), (-1.0, 0.0), (20.0, 10.0), mask).shape == (0, 2)
    # the whole line outside the image
    assert candidate_pixels((0.0, -5.0), (1.0, 0.0), (20.0, -5.0), mask).shape == (0, 2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"line_dir": (0.0, 0.0)},
        {"line_point": (np.nan, 1.0)},
        {"trail_end": (1.0, 2.0, 3.0)},
        {"object_mask": np.zeros((2, 3, 4), bool)},
        {"step_px": 0.0},
        {"back_px": -1.0},
    ],
)
def test_bad_inputs(kwargs: dict) -> None:
    args = {
        "line_point": (0.0, 10.0),
        "line_dir": (1.0, 0.0),
        "trail_end": (20.0, 10.0),
        "object_mask": _rect_mask(),
    }
    args.update(kwargs)
    with pytest.raises(ValueError):
        candidate_pixels(**args)
