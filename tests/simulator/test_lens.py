"""The scene camera's lens between the rendered radiance and the sensor (simulator.lens)."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.io.scan import PSFSpec
from scatterscan.physics.psf import PSF, convolve
from scatterscan.simulator.lens import through_lens
from scatterscan.simulator.scene import SceneError, scene_from_dict
from scatterscan.simulator.scenes import BUILTIN_SCENES

LENS = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}


def test_through_lens_is_the_psf_convolution() -> None:
    img = np.random.default_rng(0).random((30, 40)).astype(np.float32)
    out = through_lens(img, PSFSpec(**LENS))
    assert out.dtype == np.float32
    assert np.allclose(out, convolve(img.astype(np.float64), PSF(**LENS)), rtol=1e-6, atol=0)
    assert through_lens(img, None) is img


def test_scene_camera_psf() -> None:
    data = BUILTIN_SCENES["white-plate"](64, 48, 1)
    data["cameras"][0]["psf"] = LENS
    scene = scene_from_dict(data)
    assert scene.cameras[0].psf == PSFSpec(**LENS) and scene.cameras[1].psf is None
    data["cameras"][0]["psf"] = {**LENS, "tail_fraction": 0.5}
    with pytest.raises(SceneError, match=r"cameras\[0\]\.psf\.tail_fraction"):
        scene_from_dict(data)


def test_simulated_images_pass_through_the_lens(tmp_path) -> None:
    from scatterscan.io.imageio import read_image
    from scatterscan.simulator.writer import simulate_scan

    data = BUILTIN_SCENES["white-plate"](64, 48, 1)
    simulate_scan(scene_from_dict(data), tmp_path / "clean", noise=False)
    data["cameras"][0]["psf"] = LENS
    simulate_scan(scene_from_dict(data), tmp_path / "glare", noise=False)
    for f in ("front/p01.tif", "front/foreground.tif"):
        clean, glare = read_image(tmp_path / "clean" / f).data, read_image(tmp_path / "glare" / f).data
        assert np.allclose(glare, through_lens(clean, PSFSpec(**LENS)), rtol=1e-5, atol=1e-12 * clean.max())
    side = [read_image(tmp_path / s / "side/p01.tif").data for s in ("clean", "glare")]
    assert np.array_equal(*side)
    assert "psf" not in (tmp_path / "glare" / "scan.toml").read_text()  # measured by a rig, not written
