"""The point's uncertainty in parts (estimate/uncertainty.py) and the ``suspect`` rule."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.estimate.uncertainty import (
    SUSPECT_P,
    calibration_covariance,
    combine,
    isotropic,
    suspect,
)


def test_parts_add_along_the_beam_and_the_beam_across_it():
    b = np.array([0.0, 3.0, 4.0])  # not unit: combine normalises it
    beam = np.diag([0.02**2, 0.0, 0.0])  # across the beam (x)
    u = combine(b, 0.03, 0.04, beam)
    assert u.stat_mm == 0.03 and u.model_mm == 0.04
    assert u.sigma_mm == pytest.approx(0.05)  # hypot(0.03, 0.04): the beam's part lies across
    assert u.beam_mm == pytest.approx(0.02)
    d = b / 5.0
    assert np.allclose(u.covariance, 0.05**2 * np.outer(d, d) + beam)
    assert u.rms_mm == pytest.approx(np.hypot(0.05, 0.02))
    assert d @ u.covariance @ d == pytest.approx(0.05**2)
    assert u.columns() == pytest.approx({"sigma_stat_mm": 0.03, "sigma_model_mm": 0.04, "sigma_beam_mm": 0.02})
    cov = u.covariance_columns()
    assert cov["cov_yz"] == pytest.approx(0.05**2 * 0.6 * 0.8) and cov["cov_xx"] == pytest.approx(0.02**2)


def test_without_a_model_term_or_a_beam_the_sigma_is_the_statistical_width():
    u = combine([1.0, 0.0, 0.0], 0.07)
    assert u.sigma_mm == 0.07 and u.model_mm == 0.0 and u.beam_mm == 0.0
    assert np.allclose(u.covariance, np.diag([0.0049, 0.0, 0.0]))
    # a NaN width (the minimum at the search's end) makes the uncertainty unknown
    assert np.isnan(combine([1.0, 0.0, 0.0], float("nan")).sigma_mm)
    # a mirror's crossing: the width spread evenly in 3D
    m = isotropic(0.03)
    assert m.rms_mm == pytest.approx(0.03) and np.allclose(m.covariance, np.eye(3) * 0.03**2 / 3)


@settings(max_examples=40, deadline=None)
@given(st.floats(1e-4, 1.0), st.floats(0.0, 1.0), st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_the_covariance_is_symmetric_and_positive(stat, tau, direction):
    d = np.asarray(direction)
    if np.linalg.norm(d) < 1e-3:
        d = np.array([0.0, 0.0, 1.0])
    u = combine(d, stat, tau, np.diag([1e-4, 2e-4, 0.0]))
    assert np.allclose(u.covariance, u.covariance.T)
    assert np.all(np.linalg.eigvalsh(u.covariance) > -1e-15)
    assert u.sigma_mm >= stat


@pytest.mark.parametrize(("p", "tau", "pixel", "expected"), [
    (1e-5, 0.5, 0.25, True),           # significant and beyond a pixel
    (1e-5, 0.2, 0.25, False),          # significant but within a pixel: only sigma widens
    (SUSPECT_P, 0.5, 0.25, False),     # not significant (p not below SUSPECT_P)
    (0.5, 2.0, 0.25, False),
    (None, 0.5, 0.25, False),          # not measured
    (1e-5, None, 0.25, False),
    (1e-5, 0.5, None, True),           # no pixel scale: significance alone
])
def test_suspect_needs_a_significant_spread_beyond_a_pixel(p, tau, pixel, expected):
    assert suspect(p, tau, pixel) is expected


# ---------------------------------------------------------------- the calibration's part
def _cams(small_scan):
    from scatterscan.io.scan import load_scan

    return load_scan(small_scan).cameras()


def test_a_camera_shift_moves_the_point_as_the_rays_least_squares_say(small_scan):
    cams = _cams(small_scan)
    front = next(c for c in cams if c.name == "front")
    P = np.array([5.0, -20.0, 10.0])
    s = 0.05  # mm
    got = calibration_covariance(cams, ["front.tx"], [[s**2]], P)
    # the point is A^-1 sum M_i o_i (M_i = I - d_i d_i^T); front.tx moves its origins by -R^T e_x
    A = sum(np.eye(3) - np.outer(c.axis, c.axis) for c in cams)
    Mf = np.eye(3) - np.outer(front.axis, front.axis)
    j = np.linalg.solve(A, Mf @ (-front.R.T @ np.array([1.0, 0.0, 0.0])))
    assert np.allclose(got, s**2 * np.outer(j, j), rtol=1e-6, atol=1e-12)
    # parameters of cameras that are not there, and fixed ones, add nothing
    assert np.all(calibration_covariance(cams, ["top.tx", "front.ty"], np.diag([1.0, 0.0]), P) == 0)


def test_the_first_order_covariance_matches_the_scatter_of_perturbed_rigs(small_scan):
    from scatterscan.geometry.camera_params import apply_camera_change

    cams = _cams(small_scan)
    P = np.array([5.0, -20.0, 10.0])
    names = ["front.fx", "front.rx", "front.ry", "side.rz", "side.tx", "side.ty"]
    sig = np.array([3e-4 * cams[0].K[0, 0], 5e-4, 5e-4, 5e-4, 0.05, 0.05])
    C = np.diag(sig**2)
    C[1, 4] = C[4, 1] = 0.5 * sig[1] * sig[4]
    got = calibration_covariance(cams, names, C, P)
    uv = [c.project(P) for c in cams]
    rng = np.random.default_rng(0)
    moved = []
    for dx in rng.multivariate_normal(np.zeros(len(names)), C, size=600):
        trial = []
        for c in cams:
            mine = [(n.split(".")[1], v) for n, v in zip(names, dx, strict=True) if n.startswith(c.name + ".")]
            trial.append(apply_camera_change(c, [m for m, _ in mine], [v for _, v in mine]) if mine else c)
        A = np.zeros((3, 3))
        rhs = np.zeros(3)
        for c, p in zip(trial, uv, strict=True):
            o, d = c.rays(p.reshape(1, 2))
            M = np.eye(3) - np.outer(d[0], d[0])
            A += M
            rhs += M @ o[0]
        moved.append(np.linalg.solve(A, rhs))
    scatter = np.cov(np.array(moved).T)
    assert np.trace(got) == pytest.approx(np.trace(scatter), rel=0.15)
    assert np.allclose(got, scatter, atol=0.2 * np.trace(scatter))


def test_tank_parameters_move_only_the_walls_they_name(oblique_boards):
    cams = list(oblique_boards.cameras)
    assert all(c.wall is not None for c in cams)
    P = np.array([0.0, 0.0, 0.0])
    for name in ("tank.wall_thickness", "tank.n_medium"):
        assert np.trace(calibration_covariance(cams, [name], [[1e-2]], P)) > 0
    # a face no camera looks through moves nothing; without walls no tank parameter does
    faces = {f"{'min' if c.wall.normal[int(np.argmax(np.abs(c.wall.normal)))] > 0 else 'max'}_"
             f"{'xyz'[int(np.argmax(np.abs(c.wall.normal)))]}" for c in cams}
    unused = next(f"{s}_{a}" for s in ("min", "max") for a in "xyz" if f"{s}_{a}" not in faces)
    assert np.all(calibration_covariance(cams, [f"tank.{unused}"], [[1.0]], P) == 0)
    used = sorted(faces)[0]
    assert np.trace(calibration_covariance(cams, [f"tank.{used}"], [[1.0]], P)) > 0
    dry = [c.with_wall(None) for c in cams]
    assert np.all(calibration_covariance(dry, ["tank.n_medium", f"tank.{used}"], np.eye(2), P) == 0)
