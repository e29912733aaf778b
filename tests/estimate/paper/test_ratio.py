"""Tests of scatterscan.estimate.paper.ratio: the paper's 1/k ratio estimator (eqs. 10-12)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.estimate.paper import ratio as ratio_mod
from scatterscan.estimate.paper.candidates import candidate_pixels
from scatterscan.estimate.paper.ratio import RatioResult, RatioSettings, paper_scores, sample_bilinear

from .reference_ratio import reference_best_pivot, reference_ray, reference_scores

SHARED = Path(__file__).resolve().parents[3].parent / "shared"
SAMPLE = SHARED / "samples" / "mitsuba-plate"
TRUTH = SHARED / "samples" / "mitsuba-plate.truth.csv"


# ------------------------------------------------------------------- helpers


def ideal_halo(
    shape: tuple[int, int], p0: np.ndarray, coef: tuple[float, float, float] = (1.0, 0.4, 0.2)
) -> tuple[np.ndarray, np.ndarray]:
    """``I(p) = A(psi) / |p - p0|``, ``A = a0 + a1 cos(psi) + a2 sin(2 psi)``; also ``|p - p0|``."""
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    du, dv = uu - p0[0], vv - p0[1]
    r = np.hypot(du, dv)
    psi = np.arctan2(dv, du)
    amp = coef[0] + coef[1] * np.cos(psi) + coef[2] * np.sin(2.0 * psi)
    return amp / np.maximum(r, 1e-6), r


def scene(
    shape: tuple[int, int],
    p0: np.ndarray,
    angle: float,
    radius: float,
    coef: tuple[float, float, float] = (1.0, 0.4, 0.2),
    end_gap: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ideal halo, object mask (disc around p0), excluded (mask | trail band), candidates.

    The trail's visible end is ``end_gap`` px before the mask; the candidates start 3 px
    before it, so ``p0`` is ``frac(radius + end_gap)`` px off the candidates' 1 px grid.
    """
    img, r = ideal_halo(shape, p0, coef)
    mask = r < radius
    d = np.array([math.cos(angle), math.sin(angle)])
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    rel_u, rel_v = uu - p0[0], vv - p0[1]
    along = rel_u * d[0] + rel_v * d[1]
    across = -rel_u * d[1] + rel_v * d[0]
    trail = (np.abs(across) <= 2.0) & (along <= 0.0)  # the beam comes in along +d to p0
    end = p0 - (radius + end_gap) * d  # visible end of the trail, just outside the mask
    cand = candidate_pixels(p0 - 50.0 * d, d, end, mask)
    return img, mask, mask | trail, cand


def reference_direction_errors(
    img: np.ndarray, cand: np.ndarray, excluded: np.ndarray, cfg: RatioSettings
) -> np.ndarray:
    """Eqs. (10)-(11) with plain loops over candidates, rays, samples and pivots (all samples)."""
    h, w = img.shape
    out = np.full((len(cand), cfg.n_directions), np.nan)
    for c, pc in enumerate(cand):
        for di, a in enumerate(cfg.angles_rad):
            d = np.array([math.cos(a), math.sin(a)])
            ks, vals = [], []
            s = 1
            while True:
                k = s * cfg.spacing_px
                s += 1
                if cfg.ray_length_px is not None and k > cfg.ray_length_px:
                    break
                u, v = pc[0] + k * d[0], pc[1] + k * d[1]
                if k > h + w:
                    break
                if not (0.0 <= u <= w - 1 and 0.0 <= v <= h - 1):
                    continue
                x0, y0 = min(int(math.floor(u)), w - 2), min(int(math.floor(v)), h - 2)
                fx, fy = u - x0, v - y0
                corners = [
                    (y0, x0, (1 - fx) * (1 - fy)),
                    (y0, x0 + 1, fx * (1 - fy)),
                    (y0 + 1, x0, (1 - fx) * fy),
                    (y0 + 1, x0 + 1, fx * fy),
                ]
                if any(excluded[y, x] and wt > 0 for y, x, wt in corners):
                    continue
                ks.append(k)
                vals.append(float(sample_bilinear(img, [u, v])))
            if len(ks) < cfg.min_samples:
                continue
            best = math.inf
            for i in range(len(ks)):
                terms = [abs(vals[j] - vals[i] * ks[i] / ks[j]) for j in range(len(ks)) if j != i]
                best = min(best, float(np.median(terms)))
            out[c, di] = best
    return out


# --------------------------------------------------------------- (a) ideal halo


def test_ideal_halo_winner_within_one_pixel() -> None:
    p0 = np.array([80.4, 60.7])
    # p0 is 0.45 px from the nearest candidate
    img, _, excl, cand = scene((120, 160), p0, math.radians(25.0), 12.0, end_gap=2.45)
    res = paper_scores(img, cand, excl)
    assert np.linalg.norm(cand - p0, axis=1).min() == pytest.approx(0.45)
    assert cand.shape[0] > 20
    assert np.isfinite(res.scores).all()
    miss = float(np.linalg.norm(cand[res.best] - p0))
    print(f"\n(a) ideal halo: winner {cand[res.best]}, truth {p0}, miss {miss:.3f} px")
    assert miss <= 1.0
    # the winner's rays follow the fitted 1/k curve (the paper's Fig. 10)
    assert len(res.details) == 16 and all(r.used for r in res.details)
    for ray in res.details:
        assert ray.k.shape == ray.intensity.shape and ray.points.shape == ray.k.shape + (2,)
        assert 0 <= ray.pivot < ray.k.size
        np.testing.assert_allclose(ray.fitted(), ray.intensity, rtol=0.05)
        assert ray.constant == pytest.approx(ray.intensity[ray.pivot] * ray.k[ray.pivot])
        np.testing.assert_allclose(sample_bilinear(img, ray.points), ray.intensity, rtol=1e-12)
    # the score rises away from the truth
    t = (cand - p0) @ np.array([math.cos(math.radians(25.0)), math.sin(math.radians(25.0))])
    far = np.abs(t) > 4.0
    assert res.scores[far].min() > 3.0 * res.scores[res.best]


def test_matches_the_loop_reference_exactly() -> None:
    p0 = np.array([25.3, 20.6])
    img, _, excl, cand = scene((40, 52), p0, math.radians(-35.0), 6.0)
    cfg = RatioSettings(n_directions=7, max_samples=None, min_samples=5)
    res = paper_scores(img, cand, excl, cfg)
    ref = reference_direction_errors(img, cand, excl, cfg)
    np.testing.assert_array_equal(res.direction_errors, ref)
    used = np.isfinite(ref)
    np.testing.assert_array_equal(res.n_directions_used, used.sum(axis=1))
    np.testing.assert_allclose(res.scores, np.where(used, ref, 0.0).sum(axis=1), rtol=1e-13)
    # no ray here has more than 128 samples: the default settings give the same numbers
    res128 = paper_scores(img, cand, excl, RatioSettings(n_directions=7, min_samples=5))
    np.testing.assert_array_equal(res128.scores, res.scores)
    # a shorter ray and a coarser spacing as well
    cfg2 = RatioSettings(n_directions=5, ray_length_px=15.0, spacing_px=1.5, max_samples=None)
    res2 = paper_scores(img, cand, excl, cfg2)
    np.testing.assert_array_equal(
        res2.direction_errors, reference_direction_errors(img, cand, excl, cfg2)
    )
    assert all(ray.k.max() <= 15.0 for ray in res2.details if ray.k.size)


def test_subsampling_keeps_evenly_spread_samples() -> None:
    p0 = np.array([90.2, 70.9])
    img, _, excl, cand = scene((150, 200), p0, math.radians(60.0), 10.0)
    full = paper_scores(img, cand, excl, RatioSettings(max_samples=None))
    thin = paper_scores(img, cand, excl, RatioSettings(max_samples=24))
    assert full.best >= 0 and thin.best >= 0
    assert np.linalg.norm(cand[thin.best] - p0) <= 1.0
    assert np.linalg.norm(cand[full.best] - p0) <= 1.0
    thin_rays = paper_scores(img, cand[full.best : full.best + 1], excl, thin.settings).details
    for f, s in zip(full.details, thin_rays, strict=True):
        assert s.k.size == min(24, f.k.size)
        assert s.k[0] == f.k[0] and s.k[-1] == f.k[-1]  # both ends kept
        assert np.isin(s.k, f.k).all() and (np.diff(s.k) > 0).all()


# ------------------------------------------------------------- (c) invariance


def test_scaling_the_image_scales_the_scores() -> None:
    p0 = np.array([60.5, 45.2])
    img, _, excl, cand = scene((90, 120), p0, math.radians(200.0), 9.0)
    base = paper_scores(img, cand, excl)
    four = paper_scores(4.0 * img, cand, excl)  # a power of two: exact
    np.testing.assert_array_equal(four.scores, 4.0 * base.scores)
    odd = paper_scores(3.7 * img, cand, excl)
    # rounding is relative to the intensities, not to the (near-zero) winning score
    np.testing.assert_allclose(
        odd.scores, 3.7 * base.scores, rtol=1e-12, atol=1e-12 * float(odd.scores.max())
    )
    assert base.best == four.best == odd.best
    np.testing.assert_array_equal(base.n_directions_used, odd.n_directions_used)


# -------------------------------------------------------- (d) property test


@settings(max_examples=25, deadline=None)
@given(
    u0=st.floats(30.0, 90.0),
    v0=st.floats(30.0, 70.0),
    angle=st.floats(0.0, 2.0 * math.pi),
    radius=st.floats(5.0, 12.0),
    a1=st.floats(-0.5, 0.5),
    a2=st.floats(-0.3, 0.3),
)
def test_ideal_halo_property(
    u0: float, v0: float, angle: float, radius: float, a1: float, a2: float
) -> None:
    p0 = np.array([u0, v0])
    img, _, excl, cand = scene((100, 120), p0, angle, radius, (1.0, a1, a2))
    assert cand.shape[0] > 0
    res = paper_scores(img, cand, excl)
    assert res.best >= 0
    assert np.linalg.norm(cand[res.best] - p0) <= 1.5


# ------------------------------------------------------------ (e) bad inputs


def test_nan_or_inf_image_raises() -> None:
    img, _, excl, cand = scene((40, 50), np.array([25.0, 20.0]), 0.3, 6.0)
    for bad in (np.nan, np.inf):
        broken = img.copy()
        broken[3, 4] = bad
        with pytest.raises(ValueError, match="NaN or infinity"):
            paper_scores(broken, cand, excl)


def test_empty_candidates_give_an_empty_result() -> None:
    img = np.ones((30, 40))
    excl = np.zeros((30, 40), bool)
    for empty in (np.zeros((0, 2)), []):
        res = paper_scores(img, empty, excl)
        assert res.scores.shape == (0,) and res.n_directions_used.shape == (0,)
        assert res.direction_errors.shape == (0, 16)
        assert res.best == -1 and res.details == ()


def test_all_rays_skipped_gives_nan() -> None:
    img = np.ones((30, 40))
    excl = np.ones((30, 40), bool)
    res = paper_scores(img, [[10.0, 10.0], [20.0, 15.0]], excl)
    assert np.isnan(res.scores).all() and (res.n_directions_used == 0).all()
    assert res.best == -1 and res.details == ()


@pytest.mark.parametrize(
    ("image", "cand", "excl"),
    [
        (np.ones((5,)), [[1.0, 1.0]], np.zeros((5,), bool)),
        (np.ones((10, 10)), [[1.0, 1.0]], np.zeros((10, 11), bool)),
        (np.ones((10, 10)), [[1.0, 1.0, 1.0]], np.zeros((10, 10), bool)),
        (np.ones((10, 10)), [[np.nan, 1.0]], np.zeros((10, 10), bool)),
    ],
)
def test_bad_shapes_raise(image: np.ndarray, cand: list, excl: np.ndarray) -> None:
    with pytest.raises(ValueError):
        paper_scores(image, cand, excl)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_directions": 0},
        {"spacing_px": 0.0},
        {"ray_length_px": 0.5},
        {"min_samples": 1},
        {"max_samples": 2},
    ],
)
def test_bad_settings_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        RatioSettings(**kwargs)


# ----------------------------------------------------------- sampling rules


def test_bilinear_reproduces_an_affine_image() -> None:
    vv, uu = np.mgrid[0:20, 0:30].astype(np.float64)
    img = 2.0 * uu + 3.0 * vv + 1.0
    rng = np.random.default_rng(1)
    pts = rng.uniform((0.0, 0.0), (29.0, 19.0), size=(200, 2))
    np.testing.assert_allclose(
        sample_bilinear(img, pts), 2 * pts[:, 0] + 3 * pts[:, 1] + 1, rtol=1e-13
    )
    assert sample_bilinear(img, [29.0, 19.0]) == pytest.approx(2 * 29 + 3 * 19 + 1)
    assert np.isnan(sample_bilinear(img, [[-0.01, 3.0], [5.0, 19.01]])).all()


def test_samples_touching_the_excluded_mask_are_dropped() -> None:
    img = np.arange(1.0, 21.0)[None, :].repeat(11, axis=0)
    excl = np.zeros(img.shape, bool)
    excl[:, 5] = True
    cfg = RatioSettings(n_directions=1, min_samples=2, max_samples=None)  # one ray along +u
    # on pixel centres: u = 4 is valid (zero weight on column 5), u = 5 is not
    on = paper_scores(img, [[2.0, 5.0]], excl, cfg).details[0]
    np.testing.assert_array_equal(on.k, [1.0, 2.0] + list(np.arange(4.0, 18.0)))
    # half-way between centres: u = 4.5 and 5.5 use column 5
    half = paper_scores(img, [[2.5, 5.0]], excl, cfg).details[0]
    np.testing.assert_array_equal(half.k, [1.0] + list(np.arange(4.0, 17.0)))


# ------------------------------------------- the Numba kernel vs the NumPy reference


def assert_same_as_reference(res: RatioResult, ref: RatioResult) -> None:
    """Per-ray errors and the winner's rays bit for bit, scores within rounding of the sum."""
    np.testing.assert_array_equal(res.direction_errors, ref.direction_errors)
    np.testing.assert_array_equal(res.n_directions_used, ref.n_directions_used)
    np.testing.assert_array_equal(np.isnan(res.scores), np.isnan(ref.scores))
    ok = np.isfinite(ref.scores)
    np.testing.assert_allclose(res.scores[ok], ref.scores[ok], rtol=1e-12, atol=0.0)
    assert res.best == ref.best
    assert len(res.details) == len(ref.details)
    for a, b in zip(res.details, ref.details, strict=True):
        assert (a.pivot, a.used, a.angle_rad) == (b.pivot, b.used, b.angle_rad)
        np.testing.assert_array_equal([a.error], [b.error])
        np.testing.assert_array_equal(a.k, b.k)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        np.testing.assert_array_equal(a.points, b.points)


def random_case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, RatioSettings]:
    """A small random image (integer-valued for ties 1 time in 3), mask, candidates, settings."""
    rng = np.random.default_rng(seed)
    h, w = (int(x) for x in rng.integers(2, 40, 2))
    img = rng.uniform(0.0, 10.0, (h, w))
    if seed % 3 == 0:
        img = np.round(img)  # many equal terms, equal medians and equal scores
    excl = rng.random((h, w)) < rng.uniform(0.0, 0.4)
    if seed % 5 == 0:
        excl[:, : w // 2] = True  # whole directions without a valid sample
    cand = rng.uniform(-4.0, max(h, w) + 4.0, (int(rng.integers(1, 10)), 2))  # some outside the image
    if seed % 4 == 0:
        cand = np.round(cand)  # samples on pixel centres and on the border
    cfg = RatioSettings(
        n_directions=int(rng.integers(1, 10)),
        ray_length_px=[None, 7.0, 3.3][seed % 3],
        spacing_px=float(rng.choice([0.5, 1.0, 1.7])),
        min_samples=int(rng.integers(2, 7)),
        max_samples=[None, 3, 6, 16][seed % 4],
    )
    return img, excl, cand, cfg


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_numba_kernel_equals_the_numpy_reference(seed: int) -> None:
    img, excl, cand, cfg = random_case(seed)
    assert_same_as_reference(paper_scores(img, cand, excl, cfg), reference_scores(img, cand, excl, cfg))


def test_reference_on_a_realistic_halo_with_thinning() -> None:
    """Long rays (n >> max_samples), the trail and the mask excluded, 1/k halo with noise."""
    p0 = np.array([60.3, 45.8])
    img, _, excl, cand = scene((96, 128), p0, math.radians(110.0), 9.0)
    img = img * (1.0 + 0.02 * np.random.default_rng(3).standard_normal(img.shape))
    for cfg in (RatioSettings(), RatioSettings(n_directions=12, max_samples=24), RatioSettings(max_samples=None)):
        assert_same_as_reference(paper_scores(img, cand, excl, cfg), reference_scores(img, cand, excl, cfg))


def test_rays_leaving_the_image_and_excluded_directions() -> None:
    h, w = 20, 30
    img = np.random.default_rng(5).uniform(1.0, 2.0, (h, w))
    excl = np.zeros((h, w), bool)
    excl[:, 20:] = True  # every sample to the right of u = 19 is excluded
    cand = np.array(
        [
            [0.0, 0.0],  # a corner: most rays leave at once
            [29.0, 19.0],  # the other corner, inside the excluded band
            [25.0, 10.0],  # inside the band, short rays: every sample excluded
            [-3.0, 10.0],  # left of the image: only the rays towards +u enter
            [15.0, 25.0],  # below the image
            [10.0, 10.0],
            [19.0, 5.0],  # next to the band: the rays towards +u have no valid sample
        ]
    )
    cfg = RatioSettings(n_directions=8, min_samples=2, max_samples=None)
    res = paper_scores(img, cand, excl, cfg)
    assert_same_as_reference(res, reference_scores(img, cand, excl, cfg))
    assert np.isnan(res.direction_errors[1, :3]).all()  # towards +u, +v: out at once or excluded
    assert np.isfinite(res.direction_errors[1, 4])  # towards -u: out of the band after 10 px
    assert np.isnan(res.direction_errors[3, 4])  # from u = -3 towards -u: never inside
    assert np.isfinite(res.direction_errors[3, 0])  # towards +u: enters the image
    assert np.isnan(res.direction_errors[6, 0]) and np.isfinite(res.direction_errors[6, 4])
    short = RatioSettings(n_directions=8, min_samples=2, ray_length_px=4.0)
    res = paper_scores(img, cand, excl, short)
    assert_same_as_reference(res, reference_scores(img, cand, excl, short))
    assert np.isnan(res.scores[2]) and res.n_directions_used[2] == 0  # all its samples excluded
    one = paper_scores(img, cand[6:], excl, cfg)
    assert one.details[0].k.size == 0 and one.details[0].pivot == -1 and not one.details[0].used


def _scratch(n: int) -> tuple[np.ndarray, ...]:
    """The scratch buffers of ``best_pivot``: buf, low, inv_k."""
    return np.empty(n), np.empty(n), np.empty(n)


def test_ties_resolve_to_the_first_pivot_and_the_first_candidate() -> None:
    h, w = 16, 16
    zero = np.zeros((h, w))
    excl = np.zeros((h, w), bool)
    cand = np.array([[5.0, 5.0], [8.0, 7.5], [10.0, 3.0]])
    cfg = RatioSettings(n_directions=6, min_samples=3)
    res = paper_scores(zero, cand, excl, cfg)
    assert_same_as_reference(res, reference_scores(zero, cand, excl, cfg))
    assert res.best == 0 and (res.scores == 0.0).all()
    assert all(ray.pivot == 0 for ray in res.details)
    # an exact 1/k ray: every pivot predicts the others exactly (up to rounding)
    k = np.arange(1.0, 40.0)
    err, piv = ratio_mod.best_pivot(k, 3.0 / k, k.size, *_scratch(k.size))
    assert (err, piv) == reference_best_pivot(k, 3.0 / k)
    # equal samples: many equal terms in every median
    vals = np.repeat([1.0, 2.0, 1.0, 4.0], 10)
    k = np.arange(1.0, 41.0)
    got = ratio_mod.best_pivot(k, vals, k.size, *_scratch(k.size))
    assert got == reference_best_pivot(k, vals)


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(2, 140),
    seed=st.integers(0, 2**31 - 1),
    levels=st.sampled_from([0, 2, 5, 1000]),
)
def test_best_pivot_equals_brute_force(n: int, seed: int, levels: int) -> None:
    """The pruned pivot search and its selection-based median against ``np.median`` per pivot."""
    rng = np.random.default_rng(seed)
    k = np.sort(rng.uniform(0.5, 200.0, n))
    vals = rng.uniform(0.0, 1.0, n) if levels == 0 else rng.integers(0, levels, n).astype(np.float64) / k
    got = ratio_mod.best_pivot(k, vals, n, *_scratch(n))
    assert got == reference_best_pivot(k, vals)
    # the median behind it, for a threshold at or above the lower middle term, and none
    cnt = n - 1
    terms = rng.integers(0, max(levels, 2), cnt).astype(np.float64)
    lo = (cnt - 1) // 2
    for thr in (float(np.sort(terms)[lo + int(rng.integers(0, cnt - lo))]), np.inf):
        n_le = int((terms <= thr).sum())
        assert n_le > lo
        assert ratio_mod.median_below(terms.copy(), cnt, thr, n_le, np.empty(cnt)) == np.median(terms)


def _structured_exclusion(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A mask like a scan's: a large disc and a bar (the object, the trail), a few specks."""
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w]
    excl = (uu - 0.55 * w) ** 2 + (vv - 0.45 * h) ** 2 < (0.22 * min(h, w)) ** 2
    excl |= np.abs((vv - 0.2 * h) - 0.3 * (uu - 0.1 * w)) < 3.0
    excl |= rng.random(shape) < 0.0005
    return excl


@pytest.mark.parametrize("shape, structured, n_cand", [((25, 33), False, 20), ((190, 301), True, 60),
                                                     ((64, 48), True, 30)])
def test_ray_samples_match_the_reference_ray(shape, structured: bool, n_cand: int) -> None:
    """The kernel's samples (with its skips of whole runs far from the mask's edges, on the
    larger images) against the reference ray, which tests every sample."""
    rng = np.random.default_rng(11)
    img = rng.uniform(0.0, 5.0, shape)
    excl = _structured_exclusion(rng, shape) if structured else rng.random(shape) < 0.15
    codes, radii = ratio_mod.exclusion_maps(excl)
    e = excl.astype(np.uint8)  # bit k: corner k of the cell (y|y+1, x|x+1) is excluded
    expected = np.zeros(excl.shape, np.uint8)
    expected[:-1, :-1] = e[:-1, :-1] | (e[:-1, 1:] << 1) | (e[1:, :-1] << 2) | (e[1:, 1:] << 3)
    np.testing.assert_array_equal(codes, expected)
    if structured and min(shape) > 100:  # runs are skipped both ways
        assert (radii[..., 0] >= 1.0).any() and (radii[..., 1] >= 1.0).any()
    cfg = RatioSettings(n_directions=13, max_samples=9)
    dirs = np.stack([np.cos(cfg.angles_rad), np.sin(cfg.angles_rad)], axis=-1)
    cand = rng.uniform(-2.0, max(shape) + 2.0, (n_cand, 2))
    steps = ratio_mod.ray_steps(img.shape, cand, dirs, cfg)
    k, vals = np.empty(max(shape) * 2), np.empty(max(shape) * 2)
    for c, pc in enumerate(cand):
        for d in range(dirs.shape[0]):
            n = ratio_mod.ray_samples(img, codes, radii, pc[0], pc[1], dirs[d, 0], dirs[d, 1], steps[c, d],
                                       1.0, 9, k, vals)
            k_ref, v_ref = reference_ray(img, excl, pc, dirs[d], cfg)
            np.testing.assert_array_equal(k[:n], k_ref)
            np.testing.assert_array_equal(vals[:n], v_ref)


@pytest.mark.parametrize("spacing", [1.0, 0.37, 2.5])
def test_ray_valid_equals_a_test_of_every_sample(spacing: float) -> None:
    """All valid samples (no thinning), any spacing: the skipping walk against testing
    each sample with :func:`bilinear`'s exclusion rule."""
    rng = np.random.default_rng(5)
    shape = (211, 263)
    excl = _structured_exclusion(rng, shape)
    codes, radii = ratio_mod.exclusion_maps(excl)
    img = np.zeros(shape)
    angles = rng.uniform(0.0, 2 * np.pi, 40)
    cand = rng.uniform(-5.0, 270.0, (40, 2))
    k = np.empty(2000)
    for pc, a in zip(cand, angles, strict=True):
        du, dv = np.cos(a), np.sin(a)
        steps = int(600 / spacing)
        n = ratio_mod.ray_valid(codes, radii, shape[0], shape[1], pc[0], pc[1], du, dv, steps, spacing, 0, k)
        r = np.arange(1, steps + 1) * spacing
        _, ok = ratio_mod.bilinear(img, codes, pc[0] + r * du, pc[1] + r * dv)
        np.testing.assert_array_equal(k[:n], r[ok])


def test_exclusion_maps_radii_are_safe() -> None:
    """Every pixel within a block's valid-run radius (+ 2 sqrt 2) of the block's pixels is
    inside the image and not excluded; within the invalid-run radius, excluded or outside."""
    rng = np.random.default_rng(8)
    shape = (150, 181)
    excl = _structured_exclusion(rng, shape)
    _, radii = ratio_mod.exclusion_maps(excl)
    b = ratio_mod.BLOCK
    pad = np.ones((shape[0] + 2 * 200, shape[1] + 2 * 200), bool)  # outside counts as excluded
    pad[200:-200, 200:-200] = excl
    inside = np.zeros_like(pad)
    inside[200:-200, 200:-200] = True
    ys, xs = np.nonzero(pad)
    ys_ok, xs_ok = np.nonzero(inside & ~pad)
    for bi in range(radii.shape[0] - 2):
        for bj in range(radii.shape[1] - 2):
            for c, (py, px) in enumerate(((ys, xs), (ys_ok, xs_ok))):
                reach = radii[bi + 1, bj + 1, c] + 2 * np.sqrt(2)
                if reach <= 0:
                    continue
                # the block's pixel nearest to each offending pixel
                cy = np.clip(py - 200, bi * b, min(shape[0], (bi + 1) * b) - 1)
                cx = np.clip(px - 200, bj * b, min(shape[1], (bj + 1) * b) - 1)
                d = np.hypot(py - 200 - cy, px - 200 - cx)
                assert d.min() > reach, (bi, bj, c)


# ------------------------------------------------ the Mitsuba sample (no accuracy claim)


def _truth_rows() -> list[dict[str, str]]:
    with TRUTH.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.skipif(not SAMPLE.is_dir() or not TRUTH.is_file(), reason="shared sample missing")
@pytest.mark.parametrize("camera", ["front", "side"])
def test_mitsuba_sample_runs(camera: str, record_property) -> None:
    """The paper estimator on a realistic halo: scores finite, miss recorded (not asserted).

    The line is vertical through the true pixel (the beam comes from above; its exact
    direction is not used); only the object mask is excluded (no trail mask).
    """
    tifffile = pytest.importorskip("tifffile")
    mask = cv2.imread(str(SAMPLE / camera / "mask.png"), cv2.IMREAD_UNCHANGED) > 127
    misses = {}
    for row in _truth_rows():
        img = tifffile.imread(SAMPLE / camera / f"{row['shot']}.tif").astype(np.float64)
        truth = np.array([float(row[f"u_{camera}"]), float(row[f"v_{camera}"])])
        d = np.array([0.0, 1.0])
        cand = candidate_pixels(truth, d, truth - 40.0 * d, mask)
        assert cand.shape[0] > 0
        res = paper_scores(img, cand, mask)
        assert np.isfinite(res.scores).all() and res.best >= 0
        misses[row["shot"]] = float(np.linalg.norm(cand[res.best] - truth))
    text = ", ".join(f"{k} {v:.1f} px ({v / 3.2:.0f} mm)" for k, v in misses.items())
    print(f"\nmitsuba-plate {camera}: paper estimator misses {text}")
    record_property(f"miss_px_{camera}", misses)
