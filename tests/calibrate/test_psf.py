"""The lens PSF fitted to an image of a point source (scatterscan.calibrate.psf): known
parameters recovered from synthetic images, and the errors of images that cannot show a tail."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.psf import PSFFitSettings, calibrate_psf, fit_psf
from scatterscan.io.imageio import write_float_tiff
from scatterscan.physics.psf import PSF, convolve

#: The lens of the issue's benchmark: a 0.7 px core, 0.5 % of the light in a 15 px tail of power 1.5.
LENS = PSF(0.7, 0.005, 15.0, 1.5)


def point_image(psf: PSF, flux: float = 1e9, background: float = 100.0, shape=(256, 256),
                at=(120, 128), seed: int = 0) -> np.ndarray:
    """A point of ``flux`` photons at pixel ``at`` (u, v) through ``psf``, on a flat
    background, with Poisson noise."""
    img = np.zeros(shape)
    img[at[1], at[0]] = flux
    return np.random.default_rng(seed).poisson(convolve(img, psf) + background).astype(np.float64)


@pytest.fixture(scope="module")
def lens_image() -> np.ndarray:
    return point_image(LENS)


def test_fit_recovers_the_lens(lens_image: np.ndarray) -> None:
    cal = fit_psf(lens_image)
    p = cal.psf
    assert p.tail_fraction == pytest.approx(0.005, rel=0.02)
    assert p.tail_px == pytest.approx(15.0, rel=0.03)
    assert p.tail_power == pytest.approx(1.5, abs=0.02)
    assert p.core_px == pytest.approx(0.7, abs=0.05)  # a point source: the core alone
    assert cal.centre == pytest.approx((120.0, 128.0), abs=0.01)
    assert cal.flux == pytest.approx(1e9, rel=1e-3)
    assert cal.background == pytest.approx(100.0, rel=1e-3)
    assert 0.5 < cal.chi2 < 2.0
    # the stated errors cover the truth
    assert abs(p.tail_fraction - 0.005) < 4 * cal.errors["tail_fraction"]
    assert abs(p.tail_px - 15.0) < 4 * cal.errors["tail_px"]


def test_fit_with_the_power_held(lens_image: np.ndarray) -> None:
    cal = fit_psf(lens_image, settings=PSFFitSettings(tail_power=1.5))
    assert cal.psf.tail_power == 1.5 and cal.errors["tail_power"] == 0.0
    assert cal.psf.tail_fraction == pytest.approx(0.005, rel=0.01)
    assert cal.psf.tail_px == pytest.approx(15.0, rel=0.01)


def test_fit_of_a_steep_wide_tail() -> None:
    cal = fit_psf(point_image(PSF(1.2, 0.03, 8.0, 2.5), flux=1e8, seed=3))
    assert cal.psf.tail_fraction == pytest.approx(0.03, rel=0.03)
    assert cal.psf.tail_px == pytest.approx(8.0, rel=0.05)
    assert cal.psf.tail_power == pytest.approx(2.5, rel=0.05)


@pytest.mark.parametrize(("image", "message"), [
    (point_image(PSF(0.7), flux=1e6), "the image does not constrain the tail"),
    (np.random.default_rng(1).poisson(100.0, (64, 64)).astype(float), "no point source stands out"),
    (point_image(LENS, at=(3, 128)), "of the image's edge"),
    (point_image(LENS, shape=(24, 24), at=(12, 12)), "too little beyond"),
    (np.zeros(5), "not a 2-D image"),
])
def test_images_without_a_tail_to_fit(image: np.ndarray, message: str) -> None:
    with pytest.raises(CalibrationError, match=message):
        fit_psf(image, where="pt.tif")


def test_light_around_the_source_that_is_no_tail(lens_image: np.ndarray) -> None:
    v, u = np.mgrid[0:256, 0:256]
    ring = 20.0 * np.exp(-0.5 * ((np.hypot(u - 120, v - 128) - 60.0) / 8.0) ** 2)  # a glow 60 px out
    with pytest.raises(CalibrationError, match=r"pt.tif: the light 6-\d+ px from the source does not fall as a "
                       r"lens's tail \(reduced chi2 [\d.e+]+, at most 10\)"):
        fit_psf(lens_image + ring, where="pt.tif")


def test_saturated_source(lens_image: np.ndarray) -> None:
    sat = np.zeros(lens_image.shape, bool)
    sat[128, 120] = True
    with pytest.raises(CalibrationError, match=r"pt.tif: the source saturates \(1 pixels\)"):
        fit_psf(lens_image, sat, where="pt.tif")


def test_bad_tail_power_setting(lens_image: np.ndarray) -> None:
    with pytest.raises(CalibrationError, match="tail_power: must be > 1, got 1.0"):
        fit_psf(lens_image, settings=PSFFitSettings(tail_power=1.0))


MANIFEST = '''format = "scatterscan-scan/1"
shots = [{ id = "p01", images = { front = "front/p01.tif" } }]

[[cameras]]
name = "front"
model = "orthographic"
width = 256
height = 256
K = [[1.0, 0.0, 127.5], [0.0, 1.0, 127.5], [0.0, 0.0, 1.0]]
R = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
t = [0.0, 0.0, 4000.0]
'''


def point_scan(root, image: np.ndarray):
    """A one-camera scan whose shot p01 is ``image``; also written as ``root/pt.tif``."""
    (root / "front").mkdir(parents=True)
    (root / "scan.toml").write_text(MANIFEST)
    write_float_tiff(root / "front" / "p01.tif", image.astype(np.float32))
    write_float_tiff(root / "pt.tif", image.astype(np.float32))
    return root


def test_calibrate_from_a_file_or_a_shot(tmp_path, lens_image: np.ndarray) -> None:
    scan = point_scan(tmp_path / "scan", lens_image)
    by_file = calibrate_psf(scan, "front", [(scan / "pt.tif", None)])
    by_shot = calibrate_psf(scan, "front", shot="p01")
    assert by_file.psf == by_shot.psf
    assert by_file.psf.tail_px == pytest.approx(15.0, rel=0.03)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"camera": "top", "shot": "p01"}, r"scan.toml: no camera 'top' \(cameras: front\)"),
    ({"camera": "front", "shot": "p09"}, "scan.toml: no shot 'p09'"),
    ({"camera": "front"}, "as image files or as a shot of the scan, not both"),
    ({"camera": "front", "images": [("missing.tif", None)]}, "missing.tif"),
])
def test_calibrate_errors(tmp_path, lens_image: np.ndarray, kwargs: dict, message: str) -> None:
    scan = point_scan(tmp_path / "scan", lens_image)
    if "images" in kwargs:
        kwargs["images"] = [(scan / f, t) for f, t in kwargs["images"]]
    with pytest.raises(CalibrationError, match=message):
        calibrate_psf(scan, **kwargs)
