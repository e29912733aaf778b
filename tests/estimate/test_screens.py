"""``spot_hidden``: its one-pass kernel equals the boolean-indexing version it replaced."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.estimate.screens import _band_and_mask_max, spot_hidden


def _reference(image, mask, trail_mask, ratio=100.0):
    band = trail_mask & ~mask
    if not band.any():
        return True
    trail_level = float(np.percentile(image[band], 99))
    inside = float(np.max(image[mask])) if mask.any() else 0.0
    return not inside > ratio * max(trail_level, 1e-300)


def _scene(seed, spot):
    rng = np.random.default_rng(seed)
    img = rng.gamma(2.0, 1.0, (60, 80))
    mask = np.zeros(img.shape, bool)
    mask[20:40, 50:70] = True
    trail = np.zeros(img.shape, bool)
    trail[28:32, :60] = True  # enters the mask
    img[trail] += 50.0
    img[30, 60] = spot
    return img, mask, trail


@pytest.mark.parametrize("spot", [1.0, 1e3, 1e4, 1e7])
def test_spot_hidden_equals_the_indexing_version(spot):
    img, mask, trail = _scene(int(spot), spot)
    assert spot_hidden(img, mask, trail) == _reference(img, mask, trail)
    assert spot_hidden(img, mask, trail) == (spot <= 100 * np.percentile(img[trail & ~mask], 99))


def test_spot_hidden_edge_cases():
    img, mask, trail = _scene(0, 1e7)
    assert spot_hidden(img, mask, np.zeros_like(trail))  # no trail outside the mask
    assert spot_hidden(img, np.zeros_like(mask), trail) == _reference(img, np.zeros_like(mask), trail)
    band, mx, seen = _band_and_mask_max(img, mask, trail)
    np.testing.assert_array_equal(band, img[trail & ~mask])
    assert seen and mx == img[mask].max()
    img[25, 55] = np.nan
    assert np.isnan(_band_and_mask_max(img, mask, trail)[1])  # as np.max
