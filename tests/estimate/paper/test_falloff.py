"""The paper's score with a fall-off other than the pixel 1/k: in 3D (pinhole) and exact.

* :func:`~scatterscan.physics.halo.halo_point_source` is eqs. (3)-(4) for an isotropic point
  source (checked against an adaptive quadrature of the integrand);
* the exact denominators reduce to ``k`` (orthographic, unbounded medium, any ``g``) and fall
  faster when the walls come closer;
* the kernel equals the NumPy reference bit for bit with the new denominators too;
* on halos that follow the model, the exact fall-off finds the point where 1/k misses, and
  on a simulated white-plate scan (the simulator's Lambertian plate, not the estimator's
  isotropic source) it is an order of magnitude more accurate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from scatterscan.estimate.paper.candidates import candidate_pixels
from scatterscan.estimate.paper.falloff import FalloffGeometry, exact_denominators, ray_distances
from scatterscan.estimate.paper.ratio import RatioSettings, paper_scores
from scatterscan.geometry.camera import Camera
from scatterscan.geometry.lines import Line3D, ray_line_closest
from scatterscan.geometry.primitives import box_intervals
from scatterscan.physics.halo import halo_point_source
from scatterscan.physics.medium import Medium

from .reference_ratio import reference_scores
from .test_ratio import assert_same_as_reference

P_TRUE = np.array([3.3, -2.7, 0.0])
BEAM_DIR = np.array([0.5, -1.0, 0.4]) / np.linalg.norm([0.5, -1.0, 0.4])
HUGE = (np.full(3, -1e10), np.full(3, 1e10))


def ortho(w: int = 160, h: int = 120, f: float = 1.0, distance: float = 1000.0) -> Camera:
    """Orthographic camera looking along -z, ``f`` px/mm, image y = world -y."""
    K = [[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]]
    return Camera("o", "orthographic", w, h, K, np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, distance])


def pinhole(w: int = 160, h: int = 120, f: float = 90.0, distance: float = 400.0) -> Camera:
    """A wide-angle pinhole (83 deg across) ``distance`` mm in front of the origin, along -z."""
    K = [[f, 0.0, (w - 1) / 2 - 20.0], [0.0, f, (h - 1) / 2 + 10.0], [0.0, 0.0, 1.0]]
    return Camera("p", "pinhole", w, h, K, np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, distance])


def point_image(cam: Camera, spot: np.ndarray, medium: Medium, box) -> np.ndarray:
    """The halo of a unit isotropic source at ``spot`` in every pixel (no noise)."""
    vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    o, d = cam.rays(np.stack([uu, vv], axis=-1))
    sn, sf = box_intervals(o, d, *box)
    lum = halo_point_source(o.reshape(-1, 3), d.reshape(-1, 3), sn.ravel(), sf.ravel(), spot, medium)
    return lum.reshape(cam.height, cam.width)


def beam_case(cam: Camera, radius_px: float = 12.0):
    """The mask (a disc around the spot's pixel), candidates on the beam's image, their 3D points."""
    p0 = cam.project(P_TRUE)
    vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    mask = np.hypot(uu - p0[0], vv - p0[1]) < radius_px
    beam = Line3D(P_TRUE - 150.0 * BEAM_DIR, BEAM_DIR)
    a, b = cam.project(beam.at(np.array([0.0, 150.0])))
    line_dir = (b - a) / np.linalg.norm(b - a)
    cand = candidate_pixels(a, line_dir, p0 - (radius_px + 2.0) * line_dir, mask)
    hyp, _ = ray_line_closest(beam, cam, cand)
    return p0, mask, cand, hyp


# ------------------------------------------------------------ the point-source halo


@pytest.mark.parametrize("g", [0.714, 0.0, -0.3])
def test_point_source_halo_is_eq4_for_an_isotropic_source(g: float) -> None:
    """Against ``quad`` of ``sigma_s p(cos theta) exp(-sigma_t (d_s + s - s_n)) / d_s^2`` over ``[s_n, s_f]``."""
    medium = Medium(4e-3, 0.8, g)
    rng = np.random.default_rng(1)
    spots = rng.uniform(-20.0, 20.0, (6, 3))
    o = rng.uniform(-60.0, 60.0, (6, 3))
    d = rng.normal(size=(6, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sn = rng.uniform(0.0, 30.0, 6)
    sf = sn + rng.uniform(20.0, 200.0, 6)
    got = halo_point_source(o, d, sn, sf, spots, medium, n_nodes=256)

    def hg(c: float) -> float:
        return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * c) ** 1.5)

    for i in range(6):
        def f(s: float, i: int = i) -> float:
            x = o[i] + s * d[i]
            r = x - spots[i]
            ds = float(np.linalg.norm(r))
            cos_t = float(r @ -d[i]) / ds  # scattered from the travel direction r toward the camera
            return medium.sigma_s * hg(cos_t) * math.exp(-medium.sigma_t * (ds + s - sn[i])) / ds**2

        s0 = float((spots[i] - o[i]) @ d[i])  # the closest approach: the integrand's peak
        pts = [s0] if sn[i] < s0 < sf[i] else None
        want = quad(f, sn[i], sf[i], points=pts, limit=400, epsabs=0.0, epsrel=1e-11)[0]
        np.testing.assert_allclose(got[i], want, rtol=1e-8)
    # one spot for all rays, and a ray outside the medium (s_far <= s_near): 0
    one = halo_point_source(o, d, sn, sf, spots[0], medium)
    assert one.shape == (6,) and one[0] == pytest.approx(got[0], rel=1e-6)
    assert halo_point_source(o[:1], d[:1], [5.0], [5.0], spots[0], medium)[0] == 0.0


def test_exact_is_inverse_k_in_an_unbounded_medium() -> None:
    """Orthographic, walls 1e10 mm away, sigma -> 0: ``q / k`` is the same on every ray (to 1e-7), any ``g``.

    (With walls at ``Z`` the cut-off part of a ray at distance ``D`` is ``O(D / Z)``: 1e-5
    at ``Z = 1e7`` mm already.)
    """
    cam = ortho(distance=1e11)
    p0 = cam.project(P_TRUE)
    k = np.arange(1.0, 60.0)
    for g in (0.714, 0.0):
        medium = Medium(1e-15, 1.0, g)
        ratios = []
        for ang in (0.0, 1.0, 2.5, 4.0):
            uv = p0 + k[:, None] * [math.cos(ang), math.sin(ang)]
            q = exact_denominators(cam, P_TRUE, uv, medium, HUGE)
            ratios.append(q / k)
            # the 3D 1/k: the distance to each view ray is k / (1 px/mm)
            np.testing.assert_allclose(ray_distances(cam, P_TRUE, uv), k, rtol=1e-12)
        ratios = np.array(ratios)
        np.testing.assert_allclose(ratios / ratios[0, 0], 1.0, rtol=1e-7)


def test_exact_falls_faster_with_walls_and_more_with_closer_ones() -> None:
    """``k L(k)`` (flat for 1/k) falls with the walls at +-300 mm, more at +-150 mm, and with sigma."""
    cam = ortho()
    p0 = cam.project(P_TRUE)
    k = np.array([2.0, 8.0, 32.0, 64.0])
    uv = p0 + k[:, None] * [math.cos(0.7), math.sin(0.7)]
    drops = {}
    for half in (300.0, 150.0):
        for sigma in (1.23e-4, 1.23e-3):
            box = (np.full(3, -half), np.full(3, half))
            kl = k / exact_denominators(cam, P_TRUE, uv, Medium(sigma, 1.0, 0.714), box)
            assert np.all(np.diff(kl) < 0), (half, sigma, kl)
            drops[half, sigma] = kl[-1] / kl[0]
    print(drops)
    assert drops[150.0, 1.23e-4] < drops[300.0, 1.23e-4] < 0.9
    assert drops[300.0, 1.23e-3] < drops[300.0, 1.23e-4]


def test_scores_use_the_halo_of_each_sample_view_ray() -> None:
    """The winner's ``q`` are ``1 / halo_point_source`` of its samples' rays, computed here directly."""
    cam = ortho()
    box = (np.array([-1e4, -1e4, -100.0]), np.array([1e4, 1e4, 100.0]))
    medium = Medium(1.23e-3, 1.0, 0.714)
    img = point_image(cam, P_TRUE, medium, box)
    p0, mask, cand, hyp = beam_case(cam)
    res = paper_scores(img, cand, mask, RatioSettings(falloff="exact"), FalloffGeometry(cam, hyp, medium, box))
    assert res.best >= 0
    for ray in res.details:
        o, d = cam.rays(ray.points)
        sn, sf = box_intervals(o, d, *box)
        direct = halo_point_source(o, d, sn, sf, hyp[res.best], medium)
        np.testing.assert_allclose(ray.q, 1.0 / direct, rtol=1e-14)
        if ray.used:  # the fitted curve is the pivot's intensity scaled by the halo
            np.testing.assert_allclose(ray.fitted(), ray.intensity[ray.pivot] * direct / direct[ray.pivot], rtol=1e-12)
    with pytest.raises(ValueError, match="samples only"):
        res.details[0].fitted([1.0, 2.0])


# ------------------------------------------------------------ the score


@pytest.mark.parametrize("falloff", ["1/k", "exact"])
@pytest.mark.parametrize("camera", ["orthographic", "pinhole"])
def test_kernel_equals_reference_with_3d_denominators(falloff: str, camera: str) -> None:
    """Per-ray errors, pivots and samples bit for bit; the tank cuts off part of the image (q = inf)."""
    cam = ortho(64, 48) if camera == "orthographic" else pinhole(64, 48, f=40.0)
    box = (np.array([-20.0, -1e4, -60.0]), np.array([1e4, 1e4, 60.0]))  # the left of the image sees no medium
    medium = Medium(2e-3, 1.0, 0.5)
    img = point_image(cam, P_TRUE, medium, box)
    img *= 1.0 + 0.05 * np.random.default_rng(2).standard_normal(img.shape)
    p0, mask, cand, hyp = beam_case(cam, radius_px=5.0)
    geom = FalloffGeometry(cam, hyp, medium, box)
    for cfg in (RatioSettings(n_directions=8, falloff=falloff),
                RatioSettings(n_directions=5, max_samples=None, min_samples=4, falloff=falloff),
                RatioSettings(n_directions=7, max_samples=12, ray_length_px=20.0, falloff=falloff)):
        res = paper_scores(img, cand, mask, cfg, geom)
        assert_same_as_reference(res, reference_scores(img, cand, mask, cfg, geom))
        assert res.best >= 0
        if falloff == "exact":
            assert all(np.isfinite(r.q).all() for r in res.details)
            if camera == "orthographic":  # rays towards -u leave the medium at u < 12 px
                ray = res.details[cfg.n_directions // 2]
                assert ray.points[:, 0].min() >= cam.project([-20.0, 0.0, 0.0])[0] - 1.0


def test_orthographic_1_over_k_is_unchanged_by_a_geometry() -> None:
    """Parallel rays: pixel k (bit-identical scores); the 3D distances are proportional to k."""
    cam = ortho(f=2.5)
    medium = Medium(1.23e-4, 1.0, 0.714)
    img = point_image(cam, P_TRUE, medium, (np.full(3, -300.0), np.full(3, 300.0)))
    p0, mask, cand, hyp = beam_case(cam)
    a = paper_scores(img, cand, mask)
    b = paper_scores(img, cand, mask, RatioSettings(), FalloffGeometry(cam, hyp))
    np.testing.assert_array_equal(a.direction_errors, b.direction_errors)
    assert a.best == b.best and all(r.q is None for r in b.details)
    k = np.arange(1.0, 30.0)
    for ang in (0.3, 2.0):
        dist = ray_distances(cam, hyp[3], cand[3] + k[:, None] * [math.cos(ang), math.sin(ang)])
        np.testing.assert_allclose(dist, k / 2.5, rtol=1e-10)


def test_pinhole_1_over_k_is_measured_in_3d() -> None:
    """A 1/D halo seen by a wide-angle pinhole: with 3D distances the true candidate fits exactly
    (score ~ 0, it wins), with pixel distances it does not (perspective bends k)."""
    cam = pinhole()
    p0, mask, cand, hyp = beam_case(cam)
    vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    img = 1.0 / ray_distances(cam, P_TRUE, np.stack([uu, vv], axis=-1))
    truth = int(np.argmin(np.linalg.norm(cand - p0, axis=1)))
    assert np.linalg.norm(cand[truth] - p0) < 0.01
    pixel = paper_scores(img, cand, mask)
    in_3d = paper_scores(img, cand, mask, RatioSettings(), FalloffGeometry(cam, hyp))
    assert in_3d.best == truth
    # bilinear interpolation of a 1/D image is not exact: the residual at the truth is small,
    # not zero; with pixel k it is far larger
    assert in_3d.scores[truth] < 0.01 * pixel.scores[truth]  # measured: 3.4e-4 times
    assert pixel.best != truth  # measured: 2 px off
    assert all(r.q is not None for r in in_3d.details)


def test_exact_falloff_finds_the_point_on_a_halo_cut_by_walls() -> None:
    """Isotropic-source halo, walls at +-100 mm, 10x the paper's sigma: exact hits, 1/k misses by > 5 px."""
    cam = ortho()
    box = (np.array([-1e4, -1e4, -100.0]), np.array([1e4, 1e4, 100.0]))
    medium = Medium(1.23e-3, 1.0, 0.714)
    img = point_image(cam, P_TRUE, medium, box)
    p0, mask, cand, hyp = beam_case(cam)
    geom = FalloffGeometry(cam, hyp, medium, box)
    paper = paper_scores(img, cand, mask, RatioSettings(), geom)
    exact = paper_scores(img, cand, mask, RatioSettings(falloff="exact"), geom)
    miss_paper = float(np.linalg.norm(cand[paper.best] - p0))
    miss_exact = float(np.linalg.norm(cand[exact.best] - p0))
    print(f"1/k misses by {miss_paper:.1f} px, exact by {miss_exact:.1f} px")
    assert miss_exact <= 0.5 < 5.0 < miss_paper


def test_settings_and_geometry_are_checked() -> None:
    with pytest.raises(ValueError, match="falloff"):
        RatioSettings(falloff="1/k^2")
    cam = ortho()
    img = np.ones((cam.height, cam.width))
    excl = np.zeros(img.shape, bool)
    cand = np.array([[10.0, 10.0], [20.0, 10.0]])
    with pytest.raises(ValueError, match="exact"):
        paper_scores(img, cand, excl, RatioSettings(falloff="exact"))
    with pytest.raises(ValueError, match="exact"):
        paper_scores(img, cand, excl, RatioSettings(falloff="exact"), FalloffGeometry(cam, np.zeros((2, 3))))
    with pytest.raises(ValueError, match="3 points for 2 candidates"):
        paper_scores(img, cand, excl, RatioSettings(), FalloffGeometry(cam, np.zeros((3, 3))))
    with pytest.raises(ValueError, match="box"):
        FalloffGeometry(cam, np.zeros((2, 3)), Medium(), (np.ones(3), np.zeros(3)))


# ------------------------------------------------------------ end to end


def test_exact_falloff_on_a_simulated_white_plate(tmp_path) -> None:
    """256 x 192 white plate, 2 shots, the paper's tank and medium, both cameras: the pipeline's
    ``--model paper`` with the exact fall-off lands within a few mm, with 1/k ~ 10 cm off."""
    from scatterscan.evaluation import evaluate
    from scatterscan.run.batch import reconstruct_scan
    from scatterscan.shot import ReconstructSettings
    from scatterscan.simulator.scene import scene_from_dict
    from scatterscan.simulator.scenes import white_plate
    from scatterscan.simulator.writer import simulate_scan

    d = white_plate(256, 192)
    d["shots"] = [d["shots"][i] for i in (1, 6)]
    sim = simulate_scan(scene_from_dict(d), tmp_path / "wp", seed=0)
    err = {}
    for falloff in ("1/k", "exact"):
        out = tmp_path / f"out-{falloff.replace('/', '')}"
        settings = ReconstructSettings(model="paper", ratio=RatioSettings(falloff=falloff))
        reconstruct_scan(tmp_path / "wp", out, settings=settings)
        ev = evaluate(out / "points.csv", sim.truth_csv)
        assert ev.summary.n_ok == 2
        err[falloff] = [r.error_3d_mm for r in ev.shots]
    print(err)
    assert max(err["exact"]) < 10.0
    assert min(err["1/k"]) > 5 * max(err["exact"])
