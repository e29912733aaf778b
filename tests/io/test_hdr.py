"""Tests of scatterscan.io.hdr: exposure brackets to radiance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scatterscan.io.hdr import HDRError, default_low, merge_bracket, merge_files
from scatterscan.io.imageio import ImageError, write_float_tiff, write_png, write_uint_tiff

TIMES = [1 / 64, 1 / 16, 1 / 4, 1.0, 4.0]
GAIN = 2000.0  # counts per (radiance unit * s)


def _radiance(shape=(60, 80), seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.exp(rng.uniform(np.log(0.02), np.log(1000.0), shape))


def _linear16(L: np.ndarray, times=TIMES) -> list[np.ndarray]:
    return [np.clip(np.rint(L * t * GAIN), 0, 65535) for t in times]


def _gamma8(L: np.ndarray, times=TIMES) -> list[np.ndarray]:
    return [
        np.rint(255 * np.clip(L * t / 200.0, 0, 1) ** (1 / 2.2)).astype(np.uint8) for t in times
    ]


# ------------------------------------------------------------- linear path
def test_linear_recovers_radiance() -> None:
    L = _radiance()
    hdr = merge_bracket(_linear16(L), TIMES, True, 65535)
    assert hdr.radiance.dtype == np.float32 and hdr.radiance.shape == L.shape
    assert hdr.valid.all() and not hdr.saturated.any()
    rel = np.abs(hdr.radiance / (L * GAIN) - 1)
    assert rel.max() < 0.01


def test_linear_order_of_exposures_irrelevant() -> None:
    L = _radiance()
    imgs = _linear16(L)
    a = merge_bracket(imgs, TIMES, True, 65535)
    b = merge_bracket(imgs[::-1], TIMES[::-1], True, 65535)
    np.testing.assert_allclose(a.radiance, b.radiance, rtol=1e-6)


def test_saturated_samples_excluded() -> None:
    # pixel 0: 1000 counts at 1 s, clipped at 100 s; its clipped value must not be used
    short = np.array([[1000.0, 30000.0]])
    long = np.array([[65535.0, 65535.0]])
    hdr = merge_bracket([short, long], [1.0, 100.0], True, 65535)
    np.testing.assert_array_equal(hdr.radiance, [[1000.0, 30000.0]])
    assert hdr.valid.all() and not hdr.saturated.any()
    # just below 98 % of full scale counts as saturated too
    almost = np.array([[0.981 * 65535, 500.0]])
    hdr = merge_bracket([np.array([[600.0, 5.0]]), almost], [1.0, 100.0], True, 65535)
    assert hdr.radiance[0, 0] == pytest.approx(600.0)


def test_underexposed_samples_excluded() -> None:
    # 1 count at 1 s is under-exposed (<= a few counts); 2000 counts at 100 s gives 20/s
    short = np.array([[1.0]])
    long = np.array([[2000.0]])
    hdr = merge_bracket([short, long], [1.0, 100.0], True, 65535)
    assert hdr.radiance[0, 0] == pytest.approx(20.0)
    assert hdr.valid.all()
    assert default_low(65535) == pytest.approx(65535 / 4096)
    assert default_low(255) == 2.0


def test_saturated_everywhere_flagged() -> None:
    L = _radiance()
    L[0, :5] = 1e7  # saturated even in the shortest exposure
    L[1, :5] = 1e-6  # dark in every exposure
    hdr = merge_bracket(_linear16(L), TIMES, True, 65535)
    assert hdr.saturated[0, :5].all() and not hdr.valid[0, :5].any()
    np.testing.assert_allclose(hdr.radiance[0, :5], 65535 / TIMES[0])  # shortest, scaled
    assert not hdr.valid[1, :5].any() and not hdr.saturated[1, :5].any()
    assert np.all(hdr.radiance[1, :5] >= 0) and np.all(hdr.radiance[1, :5] < 1.0)
    ok = hdr.valid
    assert ok.sum() == L.size - 10 and not hdr.saturated[ok].any()
    assert np.abs(hdr.radiance[ok] / (L[ok] * GAIN) - 1).max() < 0.01


def test_float_input_without_saturation() -> None:
    a = np.array([[1.0, 2.0]])
    b = np.array([[3.0, 6.0]])
    hdr = merge_bracket([a, b], [1.0, 3.0], True, None)
    np.testing.assert_allclose(hdr.radiance, [[1.0, 2.0]])
    assert hdr.valid.all() and not hdr.saturated.any()
    single = merge_bracket([np.array([[4.0, -1.0]])], [2.0], True, None)
    np.testing.assert_array_equal(single.radiance, [[2.0, -0.5]])


@pytest.mark.parametrize(
    ("images", "times", "message"),
    [
        ([], [], "no images"),
        ([np.zeros((2, 2))], [1.0, 2.0], "1 images but 2 exposure times"),
        ([np.zeros((2, 2)), np.zeros((2, 2))], [1.0, 0.0], "must be positive"),
        ([np.zeros((2, 2)), np.zeros((2, 3))], [1.0, 2.0], "one size"),
        ([np.zeros(4)], [1.0], "one size"),
    ],
)
def test_bad_brackets(images, times, message: str) -> None:
    with pytest.raises(HDRError, match=message):
        merge_bracket(images, times, True, 65535)


# ------------------------------------------ non-linear: the response recovered from the bracket
def test_nonlinear_monotone() -> None:
    L = _radiance((60, 80), seed=3)
    hdr = merge_bracket(_gamma8(L), TIMES, False, 255)
    assert hdr.radiance.dtype == np.float32 and np.all(np.isfinite(hdr.radiance))
    v = hdr.valid
    assert v.mean() > 0.95
    # rank correlation ~ 1 (monotone), and log-log slope ~ 1 (linear up to a scale)
    order = np.argsort(L[v])
    ranks_true = np.empty_like(order)
    ranks_true[order] = np.arange(order.size)
    r2 = np.argsort(np.argsort(hdr.radiance[v]))
    assert np.corrcoef(ranks_true, r2)[0, 1] > 0.999
    slope = np.polyfit(np.log(L[v]), np.log(hdr.radiance[v]), 1)[0]
    assert 0.9 < slope < 1.1


def test_nonlinear_saturated_flagged() -> None:
    L = _radiance((40, 50), seed=4)
    L[0, :3] = 1e9
    hdr = merge_bracket(_gamma8(L), TIMES, False, 255)
    assert hdr.saturated[0, :3].all() and not hdr.valid[0, :3].any()
    assert np.all(np.isfinite(hdr.radiance))
    # a lower bound that is still at the bright end
    assert np.all(hdr.radiance[0, :3] >= np.percentile(hdr.radiance[hdr.valid], 99))


def test_nonlinear_needs_bracket_and_levels() -> None:
    with pytest.raises(HDRError, match="exposure bracket"):
        merge_bracket([np.zeros((4, 4), np.uint8)], [1.0], False, 255)
    with pytest.raises(HDRError, match="max_value"):
        merge_bracket([np.zeros((4, 4))] * 2, [1.0, 2.0], False, None)


# ------------------------------------------------------------- from files
def test_merge_files_linear16(tmp_path: Path) -> None:
    L = _radiance((30, 40), seed=5)
    files = []
    for t, img in zip(TIMES, _linear16(L), strict=True):
        p = write_uint_tiff(tmp_path / f"e{t}.tif", img, 16)
        files.append((p, t))
    hdr = merge_files(files, shape=(30, 40))
    assert hdr.valid.all()
    assert np.abs(hdr.radiance / (L * GAIN) - 1).max() < 0.01


def test_merge_files_16bit_declared_nonlinear(tmp_path: Path) -> None:
    L = _radiance((30, 40), seed=6)
    files = []
    for t, img in zip(TIMES, _gamma8(L), strict=True):
        p = write_uint_tiff(tmp_path / f"e{t}.tif", img.astype(np.uint16) * 257, 16)
        files.append((p, t))
    hdr = merge_files(files, response="nonlinear")
    slope = np.polyfit(np.log(L[hdr.valid]), np.log(hdr.radiance[hdr.valid]), 1)[0]
    assert 0.9 < slope < 1.1
    linear = merge_files(files)  # default: 16-bit is linear, so the gamma shows
    slope_lin = np.polyfit(np.log(L[linear.valid]), np.log(linear.radiance[linear.valid]), 1)[0]
    assert slope_lin < 0.8


def test_merge_files_single_float(tmp_path: Path) -> None:
    a = np.array([[0.5, 2.0]], dtype=np.float32)
    p = write_float_tiff(tmp_path / "f.tif", a)
    hdr = merge_files([(p, None)])
    np.testing.assert_array_equal(hdr.radiance, a)
    assert hdr.valid.all()


def test_merge_files_errors(tmp_path: Path) -> None:
    p8 = write_png(tmp_path / "a.png", np.full((3, 3), 100))
    with pytest.raises(HDRError, match="8-bit camera output needs an exposure bracket"):
        merge_files([(p8, None)])
    p16 = write_uint_tiff(tmp_path / "b.tif", np.full((3, 3), 100), 16)
    with pytest.raises(HDRError, match="needs an exposure time"):
        merge_files([(p16, 1.0), (p16, None)])
    with pytest.raises(HDRError, match="mixes file kinds"):
        merge_files([(p16, 1.0), (p8, 2.0)])
    with pytest.raises(HDRError, match="no image files"):
        merge_files([])
    with pytest.raises(ImageError, match="file not found"):
        merge_files([(tmp_path / "missing.tif", None)])


def test_single_float_image_shortcut_equals_the_general_sum() -> None:
    z = np.random.default_rng(0).gamma(1.0, 3.0, (40, 30)).astype(np.float32)
    for t in (1.0, 0.37):
        hdr = merge_bracket([z], [t], linear=True, max_value=None)
        want = ((np.zeros(z.shape) + z) / t).astype(np.float32)  # the general float path
        np.testing.assert_array_equal(hdr.radiance, want)
        assert hdr.radiance.dtype == np.float32 and hdr.valid.all() and not hdr.saturated.any()
    hdr = merge_bracket([z], [1.0], linear=True, max_value=None)
    hdr.radiance[0, 0] = -1.0  # a copy, not the input
    assert z[0, 0] != -1.0


@pytest.mark.parametrize("bad", [None, np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("shift", [0.0, 20.0, -20.0])
def test_clip_radiance_equals_numpy(bad, shift) -> None:
    from scatterscan.io.hdr import clip_radiance

    rad = (np.random.default_rng(1).normal(1.0, 2.0, (23, 31)) + shift).astype(np.float32)
    rad[3, 4] = -0.0
    if bad is not None:
        rad[5, 6] = bad
    img = rad.astype(np.float64)  # before: the clip is in place
    out, n_bad, lo, hi, n_neg = clip_radiance(rad)
    assert out is rad and out.dtype == np.float32  # no new full-size array
    assert n_bad == int((~np.isfinite(img)).sum())
    if bad is None:
        np.testing.assert_array_equal(out, np.maximum(img, 0.0))
        assert not np.signbit(out[3, 4])  # +0 for -0, as np.maximum(x, 0.0)
        assert (lo, hi) == (min(float(img.min()), 0.0), max(float(img.max()), 0.0))
        assert n_neg == int((img < 0).sum())


def test_clip_radiance_copies_a_read_only_or_strided_radiance() -> None:
    from scatterscan.io.hdr import clip_radiance

    base = np.random.default_rng(2).normal(0.0, 1.0, (12, 20)).astype(np.float32)
    ro = base.copy()
    ro.flags.writeable = False
    for rad in (ro, base[:, ::2]):
        before = rad.copy()
        out, _, lo, _, n_neg = clip_radiance(rad)
        assert out is not rad and out.flags.c_contiguous
        np.testing.assert_array_equal(rad, before)  # the input is left as it was
        np.testing.assert_array_equal(out, np.maximum(before, 0))
        assert lo == float(min(before.min(), 0)) and n_neg == int((before < 0).sum())


def test_clip_radiance_takes_the_hdr_float32_only() -> None:
    from scatterscan.io.hdr import clip_radiance

    with pytest.raises(TypeError, match="float32"):
        clip_radiance(np.ones((3, 4)))
