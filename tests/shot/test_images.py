"""A camera's lens glare removed from a shot's radiance (shot.images: camera_psf, correct_glare)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from scatterscan.calibrate.manifest_edit import set_camera_table
from scatterscan.io.scan import PSFSpec, load_scan
from scatterscan.physics.psf import PSF, convolve
from scatterscan.shot.images import camera_psf, correct_glare, load_shot_images

LENS = PSF(0.7, 0.005, 15.0, 1.5)


def test_camera_psf_of_the_manifest_entry(sim_scan) -> None:
    spec = load_scan(sim_scan).camera_spec("front")
    assert camera_psf(spec) is None
    with_psf = spec.model_copy(update={"psf": PSFSpec(**LENS.as_dict())})
    assert camera_psf(with_psf) == LENS


def test_correct_glare_leaves_the_core() -> None:
    img = np.zeros((96, 128), np.float32)
    img[40, 50] = 1.0
    img[70:72, 20:110] = 1e-3  # a faint trail beside a bright spot
    out = correct_glare(convolve(img, LENS), LENS)
    core = convolve(img, PSF(0.7))
    assert out.dtype == np.float32 and out.min() >= 0.0
    glare = convolve(img, LENS) - core
    assert np.abs(out - core).max() < 3e-3 * np.abs(glare).max()
    assert correct_glare(img, None) is img
    assert correct_glare(img, PSF(0.7)) is img


def test_shot_images_without_the_tail(sim_scan, tmp_path) -> None:
    scan = tmp_path / "scan"
    shutil.copytree(sim_scan, scan)
    plain = load_shot_images(load_scan(scan), "p01")
    set_camera_table(scan, "front", "psf", LENS.as_dict())
    shot = load_shot_images(load_scan(scan), "p01")
    assert np.array_equal(shot.radiance["front"], correct_glare(plain.radiance["front"], LENS))
    assert np.array_equal(shot.radiance["side"], plain.radiance["side"])  # no psf: as read
    # the tail's light goes back to where it came from: the sum is kept, the spot brightens
    a, b = plain.radiance["front"], shot.radiance["front"]
    assert b.sum(dtype=np.float64) == pytest.approx(a.sum(dtype=np.float64), rel=0.01)
    assert b.max() > a.max()
