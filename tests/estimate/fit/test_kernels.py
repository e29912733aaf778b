"""The fit's pixel selection and noise gain, computed near the beam only, equal the
straightforward whole-image versions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.estimate.fit import FitProblem, FitSettings, FitView
from scatterscan.estimate.fit.noise import noise_gain, noise_gain_at
from scatterscan.estimate.fit.pixels import select_pixels
from scatterscan.estimate.fit.search import fine_walk


class _Cam:
    """Stands in for a Camera: the identity projection of (u, v, *) points, 1 px per mm."""

    def project(self, X):
        return np.asarray(X, float)[..., :2]

    def image_length(self, X, mm):
        return mm


def _reference_select(view, seg, radius_mm, n, rng):
    """The former implementation (every pixel of the bounding box, NumPy)."""
    cam = view.camera
    uv = cam.project(seg)
    r_px = float(cam.image_length(seg.mean(axis=0), radius_mm))
    H, W = view.image.shape
    a, b = uv
    u0, v0 = np.maximum(np.floor(np.minimum(a, b) - r_px - 1), 0).astype(int)
    u1 = int(min(np.ceil(max(a[0], b[0]) + r_px + 1), W - 1))
    v1 = int(min(np.ceil(max(a[1], b[1]) + r_px + 1), H - 1))
    if u1 < u0 or v1 < v0:
        return np.zeros((0, 2))
    vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
    pu, pv = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    ab = b - a
    L2 = max(float(ab @ ab), 1e-12)
    tt = np.clip(((pu - a[0]) * ab[0] + (pv - a[1]) * ab[1]) / L2, 0, 1)
    dist = np.hypot(pu - (a[0] + tt * ab[0]), pv - (a[1] + tt * ab[1]))
    sub = (slice(v0, v1 + 1), slice(u0, u1 + 1))
    ok = (dist <= r_px) & ~view.excluded[sub].ravel() & np.isfinite(view.image[sub]).ravel()
    full = (vv.ravel() * W + uu.ravel())[ok]
    if full.size > n:
        full = np.sort(rng.choice(full, size=n, replace=False))
    return np.stack([full % W, full // W], -1).astype(np.float64)


def _image(seed, shape=(301, 437)):
    rng = np.random.default_rng(seed)
    H, W = shape
    vv, uu = np.mgrid[0:H, 0:W]
    lam = 50.0 + 400.0 * np.exp(-((uu - 0.6 * W) ** 2 + (vv - 0.4 * H) ** 2) / (0.1 * W * W))
    gain = np.where(uu < W // 2, 0.5, 2.0)  # two gains, as an HDR merge has
    img = rng.poisson(lam / gain) * gain
    excluded = (np.abs((uu - 0.3 * W) * 0.8 - (vv - 0.5 * H) * 0.6) < 9)  # a band
    excluded |= (uu - 0.8 * W) ** 2 + (vv - 0.7 * H) ** 2 < 40**2  # a disc
    excluded |= rng.random(shape) < 0.02
    return img, excluded


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("seg", [((100.0, 80.0), (160.5, 200.2)), ((3.0, 2.5), (3.0, 2.5)),
                                 ((430.0, 10.0), (300.0, 290.0)),
                                 ((100.0, 80.0), (100.0, 80.0)),  # pixels at exactly 70 px
                                 ((100.0, 150.0), (300.0, 150.0)), ((200.0, 20.0), (200.0, 280.0)),
                                 ((-50.0, -40.0), (-10.0, 500.0))])  # level, upright, outside
def test_select_pixels_equals_the_whole_box_version(seed, seg):
    img, excluded = _image(seed)
    img[5, 7] = np.nan
    seg = np.array([[*seg[0], 0.0], [*seg[1], 0.0]])
    view = FitView(_Cam(), img, excluded)
    for n in (200, 10**7):
        got = select_pixels(view, seg, 70.0, n, np.random.default_rng(seed))
        want = _reference_select(view, seg, 70.0, n, np.random.default_rng(seed))
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_gain_at_pixels_equals_the_whole_map(seed):
    img, excluded = _image(seed)
    full = noise_gain(img, ~excluded)
    rng = np.random.default_rng(seed)
    # pixels everywhere (edges, tiles cut by the band and the disc: the image's median)
    rows = rng.integers(0, img.shape[0], 500)
    cols = rng.integers(0, img.shape[1], 500)
    got = noise_gain_at(img, excluded, rows, cols)
    np.testing.assert_allclose(got, full[rows, cols], rtol=1e-12, atol=0)
    # a few pixels in one corner (only its tiles computed)
    rows, cols = rng.integers(250, 301, 40), rng.integers(0, 60, 40)
    np.testing.assert_allclose(noise_gain_at(img, excluded, rows, cols), full[rows, cols],
                               rtol=1e-12, atol=0)
    # a pixel in a tile with too few valid pixels: the tiles around it
    ex = excluded.copy()
    ex[64:96, 64:96] = True
    ex[70, 70] = False
    full = noise_gain(img, ~ex)
    got = noise_gain_at(img, ex, np.array([70]), np.array([70]))
    np.testing.assert_allclose(got, full[[70], [70]], rtol=1e-12, atol=0)
    # ... and when the tiles around have too few as well: the whole image's median
    ex[0:200, 0:200] = True
    ex[70, 70] = False
    full = noise_gain(img, ~ex)
    got = noise_gain_at(img, ex, np.array([70]), np.array([70]))
    np.testing.assert_allclose(got, full[[70], [70]], rtol=1e-12, atol=0)


def test_noise_gain_of_a_cut_tile_is_the_median_of_the_tiles_around():
    """The rule itself: a tile with fewer than 64 measured pixels takes the median of the
    5 x 5 tiles around it; with those too cut, the image's median."""
    from scatterscan.estimate.fit.noise import noise_ratio

    img, excluded = _image(1)
    ex = excluded.copy()
    ex[64:96, 64:96] = True  # tile (2, 2)
    ex[70, 70] = False
    ratio, _ = noise_ratio(img, ~ex)
    gain = noise_gain(img, ~ex)
    assert gain[70, 70] == pytest.approx(np.nanmedian(ratio[0:160, 0:160]) / 0.455, rel=1e-12)
    assert gain[40, 40] == pytest.approx(np.nanmedian(ratio[32:64, 32:64]) / 0.455, rel=1e-12)
    ex[0:200, 0:200] = True
    ex[70, 70] = False
    ratio, _ = noise_ratio(img, ~ex)
    assert noise_gain(img, ~ex)[70, 70] == pytest.approx(np.nanmedian(ratio) / 0.455, rel=1e-12)


def test_noise_gain_at_with_almost_nothing_valid_is_zero():
    img, _ = _image(0, (80, 90))
    ex = np.ones(img.shape, bool)
    ex[10:14, 10:14] = False
    assert np.all(noise_gain_at(img, ex, np.array([11]), np.array([12])) == 0)


@pytest.mark.parametrize("n", [1, 2, 7, 1000, 1001])
def test_median_kernel_equals_numpy(n):
    from scatterscan.estimate.fit.noise import median_nonneg

    rng = np.random.default_rng(n)
    for x in (rng.exponential(size=n), np.round(rng.exponential(size=n), 1),
              np.concatenate([rng.random(n) * 1e-300, [np.inf] * (n // 3)])):
        with_nan = np.concatenate([x, [np.nan] * 5])
        rng.shuffle(with_nan)
        assert median_nonneg(with_nan, x.size) == np.median(x)


@pytest.mark.parametrize("seed", [0, 3])
def test_ratio_kernel_equals_the_opencv_version(seed):
    """The fused kernel's ratios equal those of ``noise_ratio`` (OpenCV) to rounding, the
    same on a region as on the whole image, and their median is ``nanmedian``'s."""
    from scatterscan.estimate.fit.noise import gain_kernel, median_nonneg, noise_ratio, ratio_values

    img, excluded = _image(seed)
    ratio, good = noise_ratio(img, ~excluded)
    k, c = gain_kernel()
    ex = excluded.view(np.uint8)
    full, n = ratio_values(img, ex, k, c, 0, img.shape[0], 0, img.shape[1])
    assert n == good.sum()
    np.testing.assert_array_equal(np.isnan(full), ~good)
    # (r^2 of a residual near 0 carries the rounding of the local mean: absolute error)
    np.testing.assert_allclose(full[good], ratio[good], rtol=1e-12,
                               atol=1e-12 * float(np.median(ratio[good])))
    for r0, r1, c0, c1 in ((0, 32, 0, 64), (64, 301, 96, 437), (5, 17, 300, 301)):
        part, m = ratio_values(img, ex, k, c, r0, r1, c0, c1)
        np.testing.assert_array_equal(part, full[r0:r1, c0:c1])
        assert m == np.isfinite(part).sum()
    assert median_nonneg(full.reshape(-1), n) == pytest.approx(float(np.nanmedian(ratio)),
                                                                rel=1e-12)


def test_problem_subset_keeps_each_cameras_pixels_consistent():

    prob = object.__new__(FitProblem)
    n = 50
    cam = np.repeat([0, 1], [30, 20])
    prob.__dict__.update(o=np.arange(n * 3.0).reshape(n, 3), d=np.ones((n, 3)),
                         sn=np.arange(n, dtype=float), sf=np.arange(n, dtype=float) + 1,
                         y=np.arange(n, dtype=float), cam=cam, gain=np.ones(n),
                         onehot=(cam[:, None] == np.array([0, 1])[None]).astype(float),
                         settings=FitSettings())
    sub = prob.subset(10)
    assert np.sum(sub.cam == 0) == 10 and np.sum(sub.cam == 1) == 10
    # rows stay together: y indexes the original pixel
    idx = sub.y.astype(int)
    np.testing.assert_array_equal(sub.o, prob.o[idx])
    np.testing.assert_array_equal(sub.cam, prob.cam[idx])
    np.testing.assert_array_equal(sub.onehot, prob.onehot[idx])
    assert np.all(np.diff(idx[sub.cam == 0]) > 0)  # in order
    assert prob.subset(100) is prob


def _solve_problem(n, seed, ncam=2):

    rng = np.random.default_rng(seed)
    prob = object.__new__(FitProblem)
    prob.settings = FitSettings()
    G = rng.random((n, 3)) * np.array([1.0, 0.3, 2.0])
    cam = rng.integers(0, ncam, n)
    prob.onehot = (cam[:, None] == np.arange(ncam)[None, :]).astype(np.float64)
    y = G @ np.array([3.0, -1.0, 2.0]) + prob.onehot @ (0.2 + np.arange(ncam))
    prob.gain = np.full(n, 0.02)
    y = y + rng.normal(size=n) * np.sqrt(prob.gain * np.maximum(y, 0.0) + 1e-4)
    y[:5] += 50.0  # outliers (Huber weights)
    prob.y = y
    prob.y_floor = 0.1 * float(np.median(np.maximum(y, 0.0)))
    prob.v0 = (1e-6 * float(np.max(np.abs(y)))) ** 2 + 1e-300
    return prob, G


@pytest.mark.parametrize("n,seed", [(50, 0), (2000, 1), (6000, 2)])
def test_irls_kernel_equals_the_numpy_solve(n, seed):
    prob, G = _solve_problem(n, seed)
    x, r2 = prob.solve(G)
    x_ref, r2_ref = prob.solve_numpy(G)
    np.testing.assert_allclose(x, x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r2, r2_ref, rtol=1e-9, atol=1e-12)
    assert (r2 > 9.0).sum() >= 5  # the outliers are in the Huber tail
    if n >= 2000:
        np.testing.assert_allclose(x[:3], [3.0, -1.0, 2.0], atol=0.2)


def test_irls_singular_normal_matrix_falls_back_to_least_squares():
    prob, G = _solve_problem(300, 3)
    G[:, 2] = G[:, 0]  # two equal columns: the normal matrix is singular
    x, r2 = prob.solve(G)
    x_ref, r2_ref = prob.solve_numpy(G)
    np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r2, r2_ref, rtol=1e-9, atol=1e-12)


def _curves(centres, widths):
    """``at(t)`` of the fine walk: per camera ``w (t - c)^2``, the loss their sum, and
    a log of the points evaluated."""
    log = []

    def at(t):
        log.append(t)
        per = np.array([w * (t - c) ** 2 + k for k, (c, w) in enumerate(zip(centres, widths, strict=True))])
        return float(per.sum()), np.array([t, 0.0, 1.0]), per

    return at, log


def _whole(at, lattice):
    vals = [at(float(t)) for t in lattice]
    return (np.array([v[0] for v in vals]), np.array([v[1] for v in vals]),
            np.array([v[2] for v in vals]))


def _check_walk(lattice, start, centres, widths):
    at, log = _curves(centres, widths)
    t, loss, m, per = fine_walk(at, lattice, start)
    n_walk = len(log)
    full_loss, _, full_per = _whole(at, lattice)
    # the evaluated points are a contiguous run of the lattice, each evaluated once
    i0 = int(np.flatnonzero(lattice == t[0])[0])
    np.testing.assert_array_equal(t, lattice[i0:i0 + t.size])
    assert n_walk == t.size
    np.testing.assert_array_equal(m[:, 0], t)
    # the total's minimum, its parabola's 5 points and every camera's minimum are those
    # of the whole lattice
    jb = int(np.argmin(full_loss))
    assert t[int(np.argmin(loss))] == lattice[jb]
    sl = slice(max(0, jb - 2), min(lattice.size, jb + 3))
    assert set(lattice[sl]) <= set(t)
    np.testing.assert_array_equal(loss[np.isin(t, lattice[sl])], full_loss[sl])
    for k in range(len(centres)):
        assert t[int(np.argmin(per[:, k]))] == lattice[int(np.argmin(full_per[:, k]))]
    return t.size


def test_fine_walk_evaluates_only_the_points_around_the_minimum():
    """A minimum 0.5 mm from the start on the 25-point lattice of the fine scan: 7
    points (the 5 about the start, and 2 more so that the minimum has 2 neighbours on
    each side), not 25."""
    lattice = np.arange(-3.0, 3.0 + 1e-9, 0.25)
    n = _check_walk(lattice, 0.0, centres=[0.6, 0.55], widths=[10.0, 20.0])
    assert n == 7


def test_fine_walk_follows_a_camera_whose_minimum_is_at_the_lattice_end():
    """One camera's own minimum lies beyond the lattice: the walk goes to that end (its
    per-camera minimum, as in the whole lattice), the total's minimum stays."""
    lattice = np.arange(-3.0, 3.0 + 1e-9, 0.25)
    n = _check_walk(lattice, 0.0, centres=[0.1, 0.0, 7.0], widths=[50.0, 50.0, 0.1])
    assert n == 15  # from 2 points left of the start to the lattice's right end


def test_fine_walk_on_a_short_lattice():
    """Fewer lattice points than the 5 of the start (a search range shorter than the
    window): all of them."""
    lattice = np.arange(10.0, 10.6, 0.25)  # 3 points
    assert _check_walk(lattice, 10.2, centres=[10.3], widths=[1.0]) == 3


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 40), start=st.floats(-5, 5), centres=st.lists(st.floats(-8, 8), min_size=1,
       max_size=4), widths=st.lists(st.floats(0.01, 100.0), min_size=4, max_size=4))
def test_fine_walk_equals_the_whole_lattice_on_single_minimum_curves(n, start, centres, widths):
    """For any curves with one minimum each (quadratics, any centres and widths, the
    start anywhere), the walk's minima and parabola points are the whole lattice's."""
    lattice = -3.0 + 0.25 * np.arange(n)
    _check_walk(lattice, start, centres, widths[: len(centres)])


def _extended(lattice, bounds):
    """The lattice continued in its steps to ``bounds`` (the points the walk may take)."""
    step = lattice[1] - lattice[0]
    k_lo = -int(np.floor((lattice[0] - bounds[0]) / step + 1e-9))
    k_hi = lattice.size + int(np.floor((bounds[1] - lattice[-1]) / step + 1e-9))
    k = np.arange(k_lo, k_hi)
    return np.where((k >= 0) & (k < lattice.size), lattice[np.clip(k, 0, lattice.size - 1)],
                    lattice[0] + k * step)


def test_fine_walk_goes_past_the_lattice_to_a_total_minimum_beyond_it():
    """The coarse scan's minimum 4.5 mm from the fine one (the lattice's half-width is 3):
    with the search's range as bounds, the walk continues past the lattice's end in its
    steps until the minimum has 2 neighbours on each side; without, it stops at the end."""
    lattice = np.arange(9.0, 15.0 + 1e-9, 0.25)  # about a coarse minimum at 12
    at, log = _curves([7.4, 7.5], [10.0, 10.0])
    t, loss, _, _ = fine_walk(at, lattice, 12.0)
    assert t[int(np.argmin(loss))] == 9.0  # stuck at the end: no parabola
    at, log = _curves([7.4, 7.5], [10.0, 10.0])
    t, loss, m, per = fine_walk(at, lattice, 12.0, bounds=(4.0, 135.0))
    assert len(log) == t.size  # each point once
    full = _extended(lattice, (4.0, 135.0))
    jb = int(np.argmin([at(float(x))[0] for x in full]))
    assert t[int(np.argmin(loss))] == full[jb] == 7.5
    assert set(full[jb - 2:jb + 3]) <= set(t)
    assert t[0] == 7.0 and t[-1] == 12.5
    np.testing.assert_array_equal(m[:, 0], t)
    np.testing.assert_allclose(np.diff(t), 0.25, rtol=0, atol=1e-12)


def test_fine_walk_stops_at_the_bounds_and_ignores_a_camera_beyond_the_lattice():
    lattice = np.arange(9.0, 15.0 + 1e-9, 0.25)
    at, _ = _curves([2.0], [10.0])  # the total's minimum below the bounds
    t, loss, _, _ = fine_walk(at, lattice, 12.0, bounds=(8.0, 20.0))
    assert t[0] == 8.0 and t[int(np.argmin(loss))] == 8.0
    # a camera's own minimum past the lattice still extends the walk to the lattice's
    # end only, as without bounds
    at, _ = _curves([12.1, 12.0, 19.0], [50.0, 50.0, 0.1])
    t, _, _, _ = fine_walk(at, lattice, 12.0, bounds=(4.0, 135.0))
    assert t[-1] == 15.0


@settings(max_examples=200, deadline=None)
@given(n=st.integers(2, 40), start=st.floats(-5, 5), centres=st.lists(st.floats(-12, 12), min_size=1,
       max_size=4), widths=st.lists(st.floats(0.01, 100.0), min_size=4, max_size=4),
       below=st.floats(0.0, 8.0), above=st.floats(0.0, 8.0))
def test_fine_walk_with_bounds_finds_the_extended_lattices_minimum(n, start, centres, widths,
                                                                  below, above):
    """With bounds, the total's minimum and its parabola's points are those of the whole
    lattice continued to the bounds; the points are the lattice's own where they overlap."""
    lattice = -3.0 + 0.25 * np.arange(n)
    bounds = (float(lattice[0]) - below, float(lattice[-1]) + above)
    at, log = _curves(centres, widths[: len(centres)])
    t, loss, _, _ = fine_walk(at, lattice, start, bounds=bounds)
    assert len(log) == t.size  # each point once
    full = _extended(lattice, bounds)
    full_loss = np.array([at(float(x))[0] for x in full])
    jb = int(np.argmin(full_loss))
    assert t[int(np.argmin(loss))] == full[jb]
    assert set(full[max(0, jb - 2):jb + 3]) <= set(t)
    inside = t[(t >= lattice[0]) & (t <= lattice[-1])]
    assert set(inside) <= set(lattice)


class _RayCam(_Cam):
    """A `_Cam` with rays along +z (or -z: away from the tank) from z = -100."""

    def __init__(self, name, away=False):
        self.name, self.away = name, away

    def rays(self, uv):
        uv = np.asarray(uv, float)
        o = np.column_stack([uv, np.full(len(uv), -100.0)])
        d = np.tile([0.0, 0.0, -1.0 if self.away else 1.0], (len(uv), 1))
        return o, d


def test_problem_leaves_out_a_camera_whose_rays_all_miss_the_tank():
    """A camera with drawn pixels whose rays all miss the tank box is not one of the
    fit's cameras: no name, no pixels, no column (before, its name stayed without any
    pixel, and the per-camera columns no longer matched the names)."""
    from scatterscan.geometry.lines import Line3D
    from scatterscan.geometry.primitives import empty_surfaces
    from scatterscan.physics.medium import Medium

    img, excluded = _image(0)
    views = [FitView(_RayCam("front"), img, excluded),
             FitView(_RayCam("away", away=True), img, excluded),
             FitView(_RayCam("side"), img, excluded)]
    beam = Line3D(np.array([100.0, 80.0, 50.0]), np.array([0.6, 0.8, 0.0]))
    seg = beam.at(np.array([0.0, 100.0]))
    box = (np.zeros(3), np.full(3, 1000.0))
    prob = FitProblem(views, beam, seg, Medium(), box, empty_surfaces(), FitSettings(n_pixels=300))
    assert prob.names == ["front", "side"]
    assert prob.n_pixels == {"front": 300, "away": 0, "side": 300}
    assert prob.onehot.shape == (600, 2)
    np.testing.assert_array_equal(np.unique(prob.cam), [0, 2])


def test_problem_has_pixel_footprints_only_with_polygon_blockers():
    """With a few polygon blockers each pixel also has its 3 x 3 sub-pixel rays (the middle one
    its centre ray), kept aligned by ``subset`` and dropped by ``centre_rays`` (the coarse
    scan's). Without polygons, or with more than FOOTPRINT_MAX_POLYGONS, there are none."""
    from scatterscan.estimate.fit.problem import FOOTPRINT_SS
    from scatterscan.geometry.lines import Line3D
    from scatterscan.geometry.primitives import Surfaces, empty_surfaces
    from scatterscan.physics.medium import Medium

    img, excluded = _image(0)
    views = [FitView(_RayCam("front"), img, excluded), FitView(_RayCam("side"), img, excluded)]
    beam = Line3D(np.array([100.0, 80.0, 50.0]), np.array([0.6, 0.8, 0.0]))
    seg = beam.at(np.array([0.0, 100.0]))
    box = (np.zeros(3), np.full(3, 1000.0))
    e = empty_surfaces()
    sheet = Surfaces(np.array([[[0, 0, 500.0], [900, 0, 500], [900, 50, 500], [0, 50, 500]]]),
                     np.array([4]), np.array([-1]), e.groups, e.disks, e.spheres)
    plain = FitProblem(views, beam, seg, Medium(), box, e, FitSettings(n_pixels=300))
    assert plain.o_sub is None
    prob = FitProblem(views, beam, seg, Medium(), box, sheet, FitSettings(n_pixels=300))
    k = FOOTPRINT_SS**2
    assert k == 9 and prob.o_sub.shape == (600, k, 3) and prob.sf_sub.shape == (600, k)
    np.testing.assert_array_equal(prob.o_sub[:, k // 2], prob.o)
    np.testing.assert_array_equal(prob.sn_sub[:, k // 2], prob.sn)
    # the sub-rays are the pixel's footprint: +-1/3 px about the centre (1 px per mm here)
    np.testing.assert_allclose(np.ptp(prob.o_sub[:, :, :2], axis=1), 2.0 / 3.0)
    sub = prob.subset(100)
    assert sub.o_sub.shape == (200, k, 3)
    np.testing.assert_array_equal(sub.o_sub[:, k // 2], sub.o)
    centre = prob.centre_rays()  # the coarse scan's: no footprints, prob untouched
    assert centre.o_sub is None and centre.sf_sub is None and prob.o_sub is not None
    assert plain.centre_rays() is plain
    # a curved hull face's hundreds of triangles: centre rays only
    from scatterscan.estimate.fit.problem import FOOTPRINT_MAX_POLYGONS
    n = FOOTPRINT_MAX_POLYGONS + 1
    many = Surfaces(np.repeat(sheet.polys, n, axis=0), np.full(n, 4), np.full(n, -1), e.groups,
                    e.disks, e.spheres)
    assert FitProblem(views, beam, seg, Medium(), box, many, FitSettings(n_pixels=300)).o_sub is None


def test_union_keeps_each_pixels_footprint():
    """The union of two beams' problems keeps each pixel's sub-pixel rays with it (a pixel
    drawn for both kept once), so that its subsets and halo bases see one ray set; with
    one problem lacking footprints, the union has the centre rays only."""
    from scatterscan.estimate.fit.problem import FOOTPRINT_SS
    from scatterscan.geometry.lines import Line3D
    from scatterscan.geometry.primitives import Surfaces, empty_surfaces
    from scatterscan.physics.medium import Medium

    img, excluded = _image(0)
    views = [FitView(_RayCam("front"), img, excluded), FitView(_RayCam("side"), img, excluded)]
    box = (np.zeros(3), np.full(3, 1000.0))
    e = empty_surfaces()
    sheet = Surfaces(np.array([[[0, 0, 500.0], [900, 0, 500], [900, 50, 500], [0, 50, 500]]]),
                     np.array([4]), np.array([-1]), e.groups, e.disks, e.spheres)
    beams = [Line3D(np.array([100.0, 80.0, 50.0]), np.array([0.6, 0.8, 0.0])),
             Line3D(np.array([300.0, 80.0, 50.0]), np.array([0.6, 0.8, 0.0]))]
    probs = [FitProblem(views, b, b.at(np.array([0.0, 100.0])), Medium(), box, sheet, FitSettings(n_pixels=300))
             for b in beams]
    both = FitProblem.union(probs)
    k = FOOTPRINT_SS**2
    assert 600 < both.y.size <= 1200 and both.o_sub.shape == (both.y.size, k, 3)
    for name in ("o", "sn", "sf"):
        np.testing.assert_array_equal(getattr(both, f"{name}_sub")[:, k // 2], getattr(both, name))
    sub = both.subset(200)
    assert sub.o_sub.shape == (400, k, 3)
    np.testing.assert_array_equal(sub.o_sub[:, k // 2], sub.o)
    plain = FitProblem(views, beams[1], beams[1].at(np.array([0.0, 100.0])), Medium(), box, e,
                       FitSettings(n_pixels=300))
    mixed = FitProblem.union([probs[0], plain])
    assert mixed.o_sub is None and mixed.sf_sub is None
    assert mixed.subset(200).y.size == 400
