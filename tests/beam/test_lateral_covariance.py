"""Where the beam passes a point, and how sure of it the trails' fits are
(``beam.line.lateral_covariance``): against the scatter of lines through re-drawn trails."""

import numpy as np
import pytest

from scatterscan.beam.line import Beam, beam_from_trails, lateral_covariance, two_view_line
from scatterscan.detect.trail import Trail2D
from scatterscan.geometry.lines import Line3D, line_covariance_at
from scatterscan.io.scan import Laser, load_scan

RMS_PX, N_SAMPLES = 0.3, 150


def _trail(cam, a, b, offset=0.0, angle=0.0) -> Trail2D:
    """The image of the 3D segment ``a``-``b`` in ``cam`` as a fitted trail, its line moved
    by ``offset`` px across and turned by ``angle`` rad about its centre."""
    ua, ub = cam.project(np.stack([a, b]))
    d = (ub - ua) / np.linalg.norm(ub - ua)
    c, s = np.cos(angle), np.sin(angle)
    d = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
    n = np.array([-d[1], d[0]])
    p = 0.5 * (ua + ub) + offset * n
    half = 0.5 * float(np.linalg.norm(ub - ua))
    return Trail2D(point=p, direction=d, normal=n, start=p - half * d, end=p + half * d, mask_hit=p + half * d,
                   width_px=2.0, trail_mask=np.zeros((1, 1), bool), threshold=3.0, noise_sigma=0.01,
                   hough_votes=100, residual_rms_px=RMS_PX, n_samples=N_SAMPLES)


def test_lateral_covariance_matches_the_scatter_of_redrawn_lines(small_scan):
    cams = {c.name: c for c in load_scan(small_scan).cameras()}
    names = list(cams)[:2]
    a, b = np.array([40.0, 60.0, -30.0]), np.array([-10.0, -40.0, 20.0])
    P = 0.3 * a + 0.7 * b
    trails = {n: _trail(cams[n], a, b) for n in names}
    line, _ = two_view_line(cams, trails, names)
    beam = Beam(line, "two-view", trails, {}, {}, names)
    cov = lateral_covariance(beam, cams, P)
    d = (b - a) / np.linalg.norm(b - a)
    assert np.allclose(cov, cov.T) and abs(d @ cov @ d) < 1e-3 * np.trace(cov)  # across the beam only
    # redraw each trail's line with its fit's 1-sigma offset and slope (evenly spaced samples)
    rng = np.random.default_rng(1)
    shifts = []
    for _ in range(400):
        moved = {}
        for n in names:
            length = trails[n].length_px
            moved[n] = _trail(cams[n], a, b, rng.normal(0, RMS_PX / np.sqrt(N_SAMPLES)),
                              rng.normal(0, RMS_PX * np.sqrt(12.0 / N_SAMPLES) / length))
        ln, _ = two_view_line(cams, moved, names)
        X = ln.at(float(ln.param(P)))
        shifts.append(np.asarray(X, float).reshape(3) - P)
    scatter = np.cov(np.array(shifts).T)
    assert np.trace(cov) == pytest.approx(np.trace(scatter), rel=0.2)
    # a point off the beam (a mirror's crossing, a jointly refined point) gets the
    # covariance of where the beam passes it: its distance from the line is no error
    across = np.cross(d, [0.0, 0.0, 1.0])
    off = P + 0.01 * across / np.linalg.norm(across)
    np.testing.assert_allclose(lateral_covariance(beam, cams, off), cov, rtol=1e-6, atol=1e-15)
    # and the manifest's beam has no trail error
    known = Beam(Line3D(a, d), "manifest", trails, {}, {}, names)
    assert np.all(lateral_covariance(known, cams, P) == 0)


def test_a_lasers_covariance_whichever_way_the_manifest_points_it(small_scan):
    cams = {c.name: c for c in load_scan(small_scan).cameras()}
    names = list(cams)[:2]
    a, b = np.array([40.0, 60.0, -30.0]), np.array([-10.0, -40.0, 20.0])
    trails = {n: _trail(cams[n], a, b) for n in names}
    d = (b - a) / np.linalg.norm(b - a)
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6)) * np.r_[0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4]
    C = A @ A.T  # with cross terms between the origin and the direction
    P = 0.3 * a + 0.7 * b
    expected = line_covariance_at(Line3D(a, d), C, P)
    flip = np.diag([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    for direction, cov in ((d, C), (-d, flip @ C @ flip)):  # the same beam, pointed either way
        laser = Laser(origin=tuple(a), direction=tuple(direction), covariance=tuple(map(tuple, cov)))
        beam = beam_from_trails(cams, trails, laser, "s1", 0.1)
        assert beam.source == "manifest" and beam.line.direction @ d > 0  # oriented along the travel
        np.testing.assert_allclose(lateral_covariance(beam, cams, P), expected, rtol=1e-9, atol=1e-15)
