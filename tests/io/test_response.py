"""Tests of scatterscan.io.response: the curve file, and the recovery from a bracket."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.io.hdr import HDRError, merge_bracket, merge_files
from scatterscan.io.imageio import write_float_tiff, write_uint_tiff
from scatterscan.io.response import (
    ResponseCurve,
    ResponseError,
    read_response_curve,
    recover_response,
    write_response_curve,
)
from scatterscan.simulator.scene import SensorSpec
from scatterscan.simulator.sensor import calibration_bracket, inverse_tone_curve

#: gamma 2.2 with a toe (``film``: x^1.3 at the bottom) and a shoulder
FILM = SensorSpec(response="film", bits=8, film_contrast=1.3, film_shoulder=0.3)
CODES = np.arange(256)
#: codes where the recovered curve is checked (below 10 the toe's codes are few e-)
CHECKED = (CODES >= 10) & (CODES <= 245)


def _truth(spec: SensorSpec) -> np.ndarray:
    """The true ln exposure of every code, the top code at 0 (a ResponseCurve's scale)."""
    return np.log(inverse_tone_curve(np.maximum(CODES, 0.5) / 255.0, spec))


@pytest.fixture(scope="module")
def film_bracket():
    return calibration_bracket(FILM, (120, 160), np.random.default_rng(1))


@pytest.mark.parametrize("spec", [FILM, SensorSpec(response="gamma", bits=8)], ids=["film", "gamma"])
def test_recovers_known_response(spec: SensorSpec) -> None:
    bracket = calibration_bracket(spec, (120, 160), np.random.default_rng(1))
    rec = recover_response([q for _, q in bracket], [t for t, _ in bracket], 255)
    err = rec.curve.log_exposure - _truth(spec)
    # within 2 % of the true relative exposure over codes 10-245, on the curve's own scale
    assert np.abs(err[CHECKED]).max() < 0.02
    assert rec.codes[0] <= 10 and rec.codes[1] >= 245 and rec.rms_log < 0.02


def test_merge_through_curve_proportional_to_truth(film_bracket) -> None:
    rec = recover_response([q for _, q in film_bracket], [t for t, _ in film_bracket], 255)
    L = np.exp(np.random.default_rng(2).uniform(np.log(0.05), np.log(1.0), (50, 60)))
    times = [1.0, 4.0, 16.0, 64.0]
    images = [np.rint(255 * _tone(np.clip(L * t / 64.0, 0, 1))).astype(np.uint8) for t in times]
    hdr = merge_bracket(images, times, False, 255, curve=rec.curve)
    ratio = hdr.radiance[hdr.valid] / L[hdr.valid]
    assert hdr.valid.mean() > 0.99
    # radiance = c * truth: every pixel within 3 % of the common factor
    assert np.abs(ratio / np.median(ratio) - 1).max() < 0.03


def _tone(x: np.ndarray) -> np.ndarray:
    p, k = FILM.film_contrast, FILM.film_shoulder
    return (1 + k) * x**p / (x**p + k)


def test_curve_file_roundtrip(tmp_path: Path) -> None:
    curve = ResponseCurve(_truth(FILM))
    p = write_response_curve(tmp_path / "c.csv", curve, ["made by a test"])
    text = p.read_text()
    assert text.startswith("# made by a test\ncode,exposure\n0,") and text.rstrip().endswith("255,1")
    np.testing.assert_allclose(read_response_curve(p).log_exposure, curve.log_exposure, atol=1e-8)


@pytest.mark.parametrize("text, message", [
    ("", "header 'code,exposure'"),
    ("z,e\n0,1\n", "header 'code,exposure'"),
    ("code,exposure\n0,1,2\n", "line 2: expected 2 values"),
    ("code,exposure\n0,abc\n", "line 2: expected an integer code and a number"),
    ("code,exposure\n0,1\n2,2\n", "line 3: codes must run 0, 1, 2"),
    ("code,exposure\n0,-1\n", "line 2: exposure must be a positive number"),
    ("code,exposure\n" + "".join(f"{z},{1 + z}\n" for z in range(8)), "16-65536 codes"),
    ("code,exposure\n" + "".join(f"{z},{1 + z % 9}\n" for z in range(20)), "not at code 9"),
])
def test_malformed_curve_file(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ResponseError, match="bad.csv") as e:
        read_response_curve(p)
    assert message in str(e.value)


def test_missing_curve_file(tmp_path: Path) -> None:
    with pytest.raises(ResponseError, match=r"nope\.csv: response curve not found"):
        read_response_curve(tmp_path / "nope.csv")


def test_bad_brackets() -> None:
    z = np.zeros((8, 8), np.uint8)
    with pytest.raises(ResponseError, match="2 images but 3 exposure times"):
        recover_response([z, z], [1, 2, 4], 255)
    with pytest.raises(ResponseError, match="2\\+ different exposure times"):
        recover_response([z, z], [1, 1], 255)
    with pytest.raises(ResponseError, match="too few pixels are well exposed"):
        recover_response([z, z], [1, 2], 255)


def test_curve_refused_for_float_files(tmp_path: Path) -> None:
    p = write_float_tiff(tmp_path / "f.tif", np.ones((4, 5), np.float32))
    with pytest.raises(HDRError, match="f.tif: the camera's response curve applies to 8/16-bit"):
        merge_files([(p, None)], response=ResponseCurve(_truth(FILM)))


def test_single_file_through_curve(tmp_path: Path) -> None:
    x = np.linspace(0.05, 0.9, 20).reshape(4, 5)
    p = write_uint_tiff(tmp_path / "z.tif", np.rint(255 * _tone(x)).astype(np.uint8), 8)
    hdr = merge_files([(p, None)], response=ResponseCurve(_truth(FILM)))
    np.testing.assert_allclose(hdr.radiance, x, rtol=0.03)


@settings(max_examples=15, deadline=None)
@given(gamma=st.floats(1.0, 3.0), toe=st.floats(1.0, 1.6), seed=st.integers(0, 1000))
def test_recovered_curve_increasing(gamma: float, toe: float, seed: int) -> None:
    """Any bracket of a monotone camera gives a strictly increasing, finite curve."""
    rng = np.random.default_rng(seed)
    L = np.exp(rng.uniform(np.log(1e-4), 0.0, (40, 40)))
    times = [1.0, 3.0, 9.0]
    images = [np.rint(255 * np.clip(L * t, 0, 1) ** (toe / gamma)).astype(np.uint8) for t in times]
    g = recover_response(images, times, 255).curve.log_exposure
    assert np.all(np.isfinite(g)) and np.all(np.diff(g) > 0) and g[-1] == 0.0
