"""The fit's 1-sigma width along the beam (``sigma_mm``) against the scatter of its
points over independent noise realisations of one shot.

The statistical part of the width (``sigma_mm`` without its floor, over
``SIGMA_CALIBRATION``: the chi-square curvature, rescaled to a reduced chi-square of 1)
is what photon and read noise alone move the point by. The calibration factor and the
floor cover the model's own per-shot errors, which are the same in every realisation;
``benchmarks/bench_uncertainty.py`` sets them.
"""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.detect.mask import scan_masks
from scatterscan.estimate.fit import (
    SIGMA_CALIBRATION,
    SIGMA_FLOOR_PX,
    FitResult,
    sigma_floor_mm,
    with_sigma_floor,
)
from scatterscan.geometry.camera import Camera
from scatterscan.io.imageio import read_image, write_float_tiff
from scatterscan.io.scan import load_scan
from scatterscan.shot import ReconstructSettings, reconstruct_shot
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.sensor import expose_float
from scatterscan.simulator.writer import simulate_scan


def _ortho(name, f, R):
    return Camera(name, "orthographic", 200, 100, [[f, 0, 100], [0, f, 50], [0, 0, 1]], R,
                  [0.0, 0.0, 0.0])


def test_sigma_floor_is_pixels_of_the_beams_image_the_cameras_combined():
    """Two cameras see a beam along x at 3 and 4 px/mm: 5 px/mm combined, so the floor is
    SIGMA_FLOOR_PX / 5 mm; a camera that looks along the beam adds nothing."""
    front = _ortho("front", 3.0, np.eye(3))
    top = _ortho("top", 4.0, [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    along = _ortho("along", 9.0, [[0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # its axis is the beam
    P, d = np.array([5.0, -2.0, 30.0]), np.array([2.0, 0.0, 0.0])
    assert sigma_floor_mm([front, top], P, d) == pytest.approx(SIGMA_FLOOR_PX / 5.0, rel=1e-12)
    assert sigma_floor_mm([front, top, along], P, d) == pytest.approx(SIGMA_FLOOR_PX / 5.0,
                                                                     rel=1e-9)
    assert sigma_floor_mm([along], P, d) == 0.0
    res = FitResult(1.0, P, np.zeros(3), np.zeros(3), 1.0, 1, np.zeros(1), np.zeros(1),
                    t_sigma=0.003)
    got = with_sigma_floor(res, [front, top], d).t_sigma
    assert got == pytest.approx(np.hypot(0.003, SIGMA_FLOOR_PX / 5.0), rel=1e-12)
    nan = with_sigma_floor(FitResult(1.0, P, np.zeros(3), np.zeros(3), 1.0, 1, np.zeros(1),
                                     np.zeros(1)), [front], d)
    assert np.isnan(nan.t_sigma)


#: noise realisations: the sample standard deviation's relative error is ~1/sqrt(2 K)
K = 24


@pytest.mark.slow
def test_statistical_width_equals_the_scatter_over_noise(tmp_path):
    scene = builtin_scene("white-plate", 512, 384, shots=1)
    scan_dir = tmp_path / "wp"
    simulate_scan(scene, scan_dir, noise=False, seed=0)
    scan = load_scan(scan_dir)
    files = scan.shot_files(scan.shot_ids[0])
    clean = {cam: np.asarray(read_image(f[0][0]).data, np.float64) for cam, f in files.items()}
    masks = scan_masks(scan)
    settings = ReconstructSettings(estimate_medium=False, max_trails=1)  # the fit only
    rng = np.random.default_rng(7)
    points, widths, dirs = [], [], []
    for _ in range(K):
        for cam, img in clean.items():  # the simulator's own sensor noise on the same radiance
            write_float_tiff(files[cam][0][0], expose_float(img, scene.sensor, rng))
        shot = reconstruct_shot(scan, scan.shot_ids[0], masks, settings).report
        assert shot.status == "ok", shot
        est = shot.estimate
        line = shot.beam(1).line
        d = np.asarray(line.direction, float)
        dirs.append(d / np.linalg.norm(d))
        points.append(np.asarray(line.point, float) + est.t_mm * dirs[-1])
        # the statistical width: the floor taken out, then the calibration factor
        floor = sigma_floor_mm(list(scan.cameras()), points[-1], dirs[-1])
        widths.append(np.sqrt(est.sigma_mm ** 2 - floor**2) / SIGMA_CALIBRATION)
    d = np.mean(dirs, axis=0)
    d /= np.linalg.norm(d)
    along = np.asarray(points) @ d
    scatter = float(np.std(along, ddof=1))
    width = float(np.median(widths))
    # without the rescaling to a reduced chi-square of 1 (0.2-0.7 on this plate) the
    # width would be 1.2-2x as large (1.8x on this shot); 24 realisations measure the
    # scatter to ~15 %
    assert 0.7 < scatter / width < 1.4, (scatter, width, along - along.mean())
