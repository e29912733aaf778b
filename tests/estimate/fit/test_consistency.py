"""The regions' agreement about the point: region labels, their minima and the test."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from scatterscan.estimate.fit.consistency import RING_EDGES_MM, region_check, region_labels, widened


def _curves(ts, vertices, curvatures):
    return np.stack([c * (ts - v) ** 2 + 7.0 for v, c in zip(vertices, curvatures, strict=True)], axis=1)


def test_region_minima_and_widths_are_the_parabolas():
    ts = np.arange(-1.0, 1.01, 0.25)
    check = region_check(ts, _curves(ts, [0.1, -0.2, 0.05], [4.0, 1.0, 25.0]), scale=1.0,
                         names=["a", "b"], max_offset_mm=3.0)
    assert check is not None
    assert np.allclose(check.t_mm, [0.1, -0.2, 0.05])
    assert np.allclose(check.sigma_mm, [0.5, 1.0, 0.2])
    w = np.array([4.0, 1.0, 25.0])
    t = np.array([0.1, -0.2, 0.05])
    mean = w @ t / w.sum()
    assert check.q == pytest.approx(float(w @ (t - mean) ** 2))
    assert check.dof == 2
    assert check.p_value == pytest.approx(stats.chi2.sf(check.q, 2))


def test_scale_and_floor_widen_every_region():
    ts = np.arange(-1.0, 1.01, 0.25)
    c = region_check(ts, _curves(ts, [0.0, 0.0], [4.0, 4.0]), scale=4.0, names=["front"], max_offset_mm=3.0,
                     floor_mm={"front": 0.75})
    assert np.allclose(c.sigma_mm, np.hypot(1.0, 0.75))


def test_agreeing_regions_have_no_spread_and_disagreeing_ones_do():
    ts = np.arange(-1.0, 1.01, 0.25)
    agree = region_check(ts, _curves(ts, [0.01, -0.01, 0.0, 0.02], [100.0] * 4), 1.0, ["a"], 3.0)
    assert agree.tau_mm == 0.0 and agree.p_value > 0.5
    apart = region_check(ts, _curves(ts, [0.5, -0.5, 0.4, -0.4], [100.0] * 4), 1.0, ["a"], 3.0)
    assert apart.p_value < 1e-10
    # DerSimonian-Laird with equal weights w: tau^2 = (Q - dof) / (W - W/R) = var(t) - 1/w
    t = np.array([0.5, -0.5, 0.4, -0.4])
    assert apart.tau_mm == pytest.approx(np.sqrt(np.sum((t - t.mean()) ** 2) / 3 - 1 / 100.0))
    # the model term: the random-effects standard error of the pooled minimum beyond the
    # fixed-effect one, sqrt(1 / (R / (1/w + tau^2)) - 1 / (R w)) with R = 4, w = 100
    assert apart.model_mm == pytest.approx(np.sqrt((0.01 + apart.tau_mm**2) / 4 - 0.01 / 4))
    assert agree.model_mm == 0.0


def test_flat_concave_and_far_regions_are_left_out():
    ts = np.arange(-1.0, 1.01, 0.25)
    losses = np.stack([4.0 * ts**2, np.full(ts.size, 3.0), -ts**2, 4.0 * (ts - 9.0) ** 2, 4.0 * (ts - 0.3) ** 2,
                       np.zeros(ts.size)], axis=1)
    c = region_check(ts, losses, 1.0, ["a"], max_offset_mm=3.0)
    assert len(c.t_mm) == 2 and np.allclose(c.t_mm, [0.0, 0.3])
    assert region_check(ts, losses[:, :2], 1.0, ["a"], 3.0) is None
    assert region_check(ts[:2], losses[:2], 1.0, ["a"], 3.0) is None


def test_region_labels_are_camera_ring_and_side():
    # rays along -z passing the point (0, 0, 0) at x = +-d: rings by d, sides by the sign
    d = np.array([1.0, 10.0, 30.0, 60.0, -1.0, -60.0])
    o = np.stack([d, np.zeros(6), np.full(6, 100.0)], axis=1)
    dirs = np.tile([0.0, 0.0, -1.0], (6, 1))
    cam = np.array([0, 0, 0, 0, 2, 2])
    labels, n = region_labels(o, dirs, cam, np.zeros(3), np.array([0.0, 1.0, 0.0]))
    rings = len(RING_EDGES_MM) + 1
    assert n == 2 * rings * 2
    side_pos = int(labels[0] % 2)
    assert [int(x) for x in labels] == [(0 * rings + k) * 2 + side_pos for k in range(4)] + \
        [(1 * rings + 0) * 2 + 1 - side_pos, (1 * rings + 3) * 2 + 1 - side_pos]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=8), st.floats(1.0, 200.0))
def test_the_weighted_mean_of_region_minima_is_the_total_minimum(vertices, c):
    ts = np.arange(-1.0, 1.01, 0.25)
    curv = np.linspace(1.0, 3.0, len(vertices)) * c
    check = region_check(ts, _curves(ts, vertices, curv), 1.0, ["a"], 3.0)
    total = np.sum(_curves(ts, vertices, curv), axis=1)
    a, b, _ = np.polyfit(ts, total, 2)
    w = 1.0 / np.asarray(check.sigma_mm) ** 2
    assert float(w @ np.asarray(check.t_mm) / w.sum()) == pytest.approx(-b / (2 * a), abs=1e-9)


def test_widened_regions_scale_q_and_keep_their_minima():
    ts = np.arange(-1.0, 1.01, 0.25)
    check = region_check(ts, _curves(ts, [0.5, -0.5, 0.4, -0.4], [100.0] * 4), 1.0, ["a"], 3.0, pixel_mm=0.3)
    wide = widened(check, 2.0)
    assert wide.t_mm == check.t_mm and np.allclose(wide.sigma_mm, 2 * np.asarray(check.sigma_mm))
    assert wide.q == pytest.approx(check.q / 4) and wide.pixel_mm == 0.3
    assert wide.p_value > check.p_value and wide.tau_mm <= check.tau_mm
    for factor in (1.0, 0.5, float("nan")):
        assert widened(check, factor) is check
    assert widened(None, 2.0) is None
