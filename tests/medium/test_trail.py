"""The medium's sigma_t from a simulated scan's trail (scatterscan.medium.trail)."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.beam import beam_from_scan
from scatterscan.detect.mask import scan_masks
from scatterscan.geometry.lines import Line3D
from scatterscan.io.scan import load_scan
from scatterscan.medium.trail import MediumError, estimate_medium
from scatterscan.shot.images import camera_radiance

from ..conftest import SIM_SIGMA_T


def _true_beam(scan):
    las = scan.shot("p01").laser
    return Line3D(np.asarray(las.origin, float), np.asarray(las.direction, float))


def _shot(scan):
    masks = scan_masks(scan).masks
    cams = {c.name: c for c in scan.cameras()}
    files = scan.shot_files("p01")
    imgs = {n: np.asarray(camera_radiance(scan, files[n], cams[n]).radiance, float) for n in files}
    return imgs, cams, masks


def test_medium_sigma_t_from_simulated_trail(sim_scan):
    scan = load_scan(sim_scan)
    assert scan.medium.sigma_t == pytest.approx(SIM_SIGMA_T)  # what the simulator rendered with
    imgs, cams, masks = _shot(scan)
    est = estimate_medium(imgs, cams, _true_beam(scan), masks=masks, box=(scan.tank.min, scan.tank.max))
    assert abs(est.sigma_t / SIM_SIGMA_T - 1) < 0.10  # observed -0.1 %
    assert not est.g_estimated  # both orthographic views: one scattering angle each, separate gains
    assert est.n_slices > 30
    assert est.info["subpixel_rays"] == [4, 4]  # trails ~2 px wide: 4 x 4 rays per pixel
    # the same from the two-view beam
    est2 = estimate_medium(imgs, cams, beam_from_scan(sim_scan, "p01").line, masks=masks,
                           box=(scan.tank.min, scan.tank.max))
    assert abs(est2.sigma_t / SIM_SIGMA_T - 1) < 0.10


def test_medium_needs_a_trail(sim_scan):
    scan = load_scan(sim_scan)
    imgs, cams, masks = _shot(scan)
    dark = {n: np.random.default_rng(0).poisson(50, im.shape) * 1e-9 for n, im in imgs.items()}
    with pytest.raises(MediumError, match="no usable trail: front: "):
        estimate_medium(dark, cams, _true_beam(scan), masks=masks)


@pytest.mark.parametrize(("fwhm", "most", "want"), [(1.92, 4, 4), (0.5, 4, 4), (2.0, 4, 4),
                                                    (2.1, 4, 4), (2.7, 4, 3), (3.0, 4, 3),
                                                    (4.0, 4, 2), (7.9, 4, 2), (8.0, 4, 1),
                                                    (8.6, 4, 1), (1.0, 2, 2), (0.0, 4, 4)])
def test_subpixel_rays_are_spaced_at_most_an_eighth_of_the_trail_width(fwhm, most, want):
    from scatterscan.medium.trail import subpixel_rays

    assert subpixel_rays(fwhm, most) == want
