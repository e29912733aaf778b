"""Tests of scatterscan.detect.trail: the laser trail as an oriented sub-pixel 2D line."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import special

from scatterscan.detect import Trail2D, TrailError, detect_trail, object_mask_from_file
from scatterscan.detect.trail import TrailSettings

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
SAMPLE = SHARED / "samples" / "mitsuba-plate"
TRUTH = SHARED / "samples" / "mitsuba-plate.truth.csv"

SHAPE = (240, 320)
MASK_RADIUS = 24.0
FWHM = 2.3


# ------------------------------------------------------------------- helpers


def synthetic_shot(
    angle_deg: float,
    offset: float = 0.0,
    *,
    shape: tuple[int, int] = SHAPE,
    spot: tuple[float, float] | None = None,
    fwhm: float = FWHM,
    halo_ratio: float = 0.35,
    trail_peak: float = 1.0,
    shadow_gap: float | None = None,
    noise: bool = True,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A shot with a known trail.

    The beam travels along ``angle_deg`` (image coordinates, u right, v down) and
    ends at ``spot + offset * n``; the trail is a Gaussian profile (FWHM ``fwhm``,
    peak ``trail_peak``) box-filtered over each pixel (3 x 3 supersampling), cut off
    smoothly at its end. Around the spot: a ``1/r`` halo equal to ``halo_ratio`` at the
    mask's edge, a floor, and a saturated blob of 2e4 inside a disc mask. With
    ``shadow_gap``, the halo and floor are dimmed 1e4 times beyond a line parallel to
    the trail, that far on its ``+n`` side (a shadow: photon-starved, mostly zeros).
    Noise: 18 % gamma speckle on the trail, Poisson noise that is 3 % at the halo
    level of the mask's edge.

    Returns
    -------
    image, mask, point, direction
        ``point``: where the true line ends (the lit spot); ``direction``: unit beam
        direction.
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    sp = np.array([w / 2 + 7.3, h / 2 + 4.1]) if spot is None else np.asarray(spot, float)
    a = np.radians(angle_deg)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    p_end = sp + offset * n
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    sig = fwhm / (2.0 * np.sqrt(2.0 * np.log(2.0)))
    trail = np.zeros(shape)
    for dy in (-1 / 3, 0.0, 1 / 3):
        for dx in (-1 / 3, 0.0, 1 / 3):
            ru, rv = uu + dx - p_end[0], vv + dy - p_end[1]
            s, t = ru * n[0] + rv * n[1], ru * d[0] + rv * d[1]
            trail += np.exp(-0.5 * (s / sig) ** 2) * 0.5 * special.erfc(t)
    trail *= trail_peak / 9.0
    r = np.hypot(uu - sp[0], vv - sp[1])
    halo = halo_ratio * MASK_RADIUS / np.maximum(r, 1.0) + 0.02
    if shadow_gap is not None:
        s = (uu - p_end[0]) * n[0] + (vv - p_end[1]) * n[1]
        halo = np.where(s > shadow_gap, 1e-4 * halo, halo)
    blob = np.minimum(1e5 * np.exp(-0.5 * (r / 2.0) ** 2), 2e4)
    mask = r <= MASK_RADIUS
    if noise:
        trail = trail * rng.gamma(1 / 0.18**2, 0.18**2, size=shape)
        gain = 1.0 / (0.03**2 * halo_ratio)
        image = rng.poisson((halo + trail + blob) * gain) / gain
    else:
        image = halo + trail + blob
    return image.astype(np.float32), mask, p_end, d


def angle_error_deg(trail: Trail2D, d: np.ndarray) -> float:
    """Angle (deg) between the detected line and direction ``d`` (sign ignored)."""
    cross = trail.direction[0] * d[1] - trail.direction[1] * d[0]
    return float(np.degrees(np.arcsin(min(1.0, abs(cross)))))


def check_line(trail: Trail2D, p_end: np.ndarray, d: np.ndarray, tol_deg: float, tol_px: float):
    """The detected line is the true one, oriented with the beam."""
    assert angle_error_deg(trail, d) <= tol_deg
    assert abs(trail.distance(p_end)) <= tol_px
    # a second point of the true line, at the far end of the visible trail
    assert abs(trail.distance(p_end - 80.0 * d)) <= tol_px + 80.0 * np.radians(tol_deg)
    assert trail.direction @ d > 0.99
    assert np.isclose(np.linalg.norm(trail.direction), 1.0)
    assert np.allclose(trail.normal, [-trail.direction[1], trail.direction[0]])
    # start (entry) is far from the spot, end is near it, the spot lies ahead
    assert trail.along(trail.start) < trail.along(trail.end) < trail.along(p_end)
    assert np.linalg.norm(trail.end - p_end) < MASK_RADIUS + 20.0


# ------------------------------------------------------------- synthetic lines


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0, 90.0, 137.0, 180.0, 222.5, 270.0, 315.0])
def test_synthetic_line_exact(angle: float) -> None:
    img, mask, p_end, d = synthetic_shot(angle, offset=0.3, seed=int(angle))
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)
    assert trail.width_px == pytest.approx(FWHM, rel=0.15)
    assert trail.residual_rms_px < 0.5
    assert trail.hough_votes >= 10
    assert trail.n_samples > 60
    assert 3.0 < trail.threshold < 6.0
    assert 0.0 < trail.noise_sigma < 0.2


@settings(max_examples=15, deadline=None)
@given(
    angle=st.floats(0.0, 360.0, exclude_max=True),
    offset=st.floats(-0.5, 0.5),
    du=st.floats(-20.0, 20.0),
    dv=st.floats(-15.0, 15.0),
    seed=st.integers(0, 2**16),
)
def test_synthetic_line_property(angle: float, offset: float, du: float, dv: float, seed: int):
    spot = (SHAPE[1] / 2 + du, SHAPE[0] / 2 + dv)
    img, mask, p_end, d = synthetic_shot(angle, offset, spot=spot, seed=seed)
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)


def test_trail_dimmer_than_halo_near_spot() -> None:
    # the halo is 3x the trail's peak at the mask's edge and 7x at 10 px from the spot
    img, mask, p_end, d = synthetic_shot(63.0, offset=-0.2, halo_ratio=3.0, seed=5)
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.25)


def test_trail_beside_a_photon_starved_shadow() -> None:
    img, mask, p_end, d = synthetic_shot(100.0, offset=0.2, shadow_gap=12.0, seed=6)
    assert (img == 0).mean() > 0.3
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)
    assert trail.length_px > 90.0  # the whole visible trail, from the image's edge


def test_noise_free_image() -> None:
    img, mask, p_end, d = synthetic_shot(200.0, offset=0.1, noise=False)
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.05, tol_px=0.05)


def test_wide_trail_uses_a_wider_background() -> None:
    img, mask, p_end, d = synthetic_shot(120.0, offset=0.25, fwhm=6.0, seed=3)
    trail = detect_trail(img, mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)
    assert trail.width_px == pytest.approx(6.0, rel=0.15)


def test_scale_of_the_image_does_not_matter() -> None:
    img, mask, _, _ = synthetic_shot(33.0, offset=0.1, seed=2)
    a = detect_trail(img, mask)
    b = detect_trail(img.astype(np.float64) * 3.7e-9, mask)
    assert np.allclose(a.direction, b.direction, atol=1e-6)
    assert abs(b.distance(a.point)) < 1e-4
    assert a.n_samples == b.n_samples


def test_trail_mask_covers_the_trail_up_to_the_object() -> None:
    img, mask, p_end, d = synthetic_shot(45.0, seed=1)
    trail = detect_trail(img, mask)
    band = trail.trail_mask
    assert band.shape == img.shape and band.dtype == bool
    # every pixel within 1.5 FWHM of the true line, from the visible start to the mask
    vv, uu = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    rel = np.stack([uu - p_end[0], vv - p_end[1]], axis=-1)
    s = rel @ np.array([-d[1], d[0]])
    t = rel @ d
    t_start = (trail.start - p_end) @ d
    near = (np.abs(s) <= 1.5 * FWHM) & (t >= t_start) & ~mask
    near &= t <= 0.0
    assert band[near].all()
    # and nothing far from it
    assert not band[np.abs(s) > 1.5 * trail.width_px + 2.5].any()
    assert band[mask].sum() < 0.1 * mask.sum()  # it stops where the mask begins
    assert mask[tuple(np.rint(trail.mask_hit[::-1]).astype(int))]


def test_margin_and_presmooth_are_optional() -> None:
    img, mask, p_end, d = synthetic_shot(300.0, offset=-0.4, seed=7)
    for kwargs in ({"margin_px": 0}, {"margin_px": 8}, {"presmooth_px": 0.0}):
        trail = detect_trail(img, mask, TrailSettings(**kwargs))
        check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)


# ------------------------------------------------------------------ bad inputs


def test_all_dark_image_has_no_trail() -> None:
    mask = synthetic_shot(0.0)[1]
    with pytest.raises(TrailError) as err:
        detect_trail(np.zeros(SHAPE, np.float32), mask)
    assert err.value.reason == "no_trail"
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("kind", ["poisson", "gauss", "constant", "halo"])
def test_noise_without_trail_has_no_trail(kind: str) -> None:
    rng = np.random.default_rng(11)
    img, mask, _, _ = synthetic_shot(0.0, noise=False)
    if kind == "poisson":
        img = rng.poisson(20.0, SHAPE) / 20.0
    elif kind == "gauss":
        img = rng.normal(0.0, 1.0, SHAPE)
    elif kind == "constant":
        img = np.full(SHAPE, 2.5)
    else:  # the halo and the spot, with noise, but no beam
        img = synthetic_shot(0.0, trail_peak=0.0, seed=12)[0]
    with pytest.raises(TrailError) as err:
        detect_trail(img, mask)
    assert err.value.reason == "no_trail"


def test_trail_missing_the_mask() -> None:
    img, _, p_end, d = synthetic_shot(40.0, seed=4)
    # the object lies beside the beam's extension, not on it
    vv, uu = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    far = p_end + 60.0 * np.array([-d[1], d[0]])
    mask = np.hypot(uu - far[0], vv - far[1]) < 15.0
    with pytest.raises(TrailError) as err:
        detect_trail(img, mask)
    assert err.value.reason == "trail_misses_mask"


@pytest.mark.parametrize("rows", [[20], [20, 40]])
def test_trail_beside_brighter_lines_that_miss_the_mask(rows) -> None:
    """Lines brighter and longer than the trail whose extensions miss the object mask
    (as a straight edge of the halo, e.g. an occluder's shadow seen edge-on, looks):
    the trail is the best line that meets the mask, looked for again without them when
    every Hough peak is theirs (each such line holds several: two of them held all 4)."""
    img, mask, p_end, d = synthetic_shot(60.0, seed=3)
    vv, uu = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    sig = FWHM / (2.0 * np.sqrt(2.0 * np.log(2.0)))
    img = img.astype(np.float64)
    for r in rows:  # across the image above the spot, 3x the trail's peak
        img += 3.0 * np.exp(-0.5 * ((vv - r) / sig) ** 2) * ((uu > 10) & (uu < SHAPE[1] - 10))
    trail = detect_trail(img.astype(np.float32), mask)
    check_line(trail, p_end, d, tol_deg=0.2, tol_px=0.2)


def test_nan_is_a_value_error() -> None:
    img, mask, _, _ = synthetic_shot(10.0)
    img[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN") as err:
        detect_trail(img, mask)
    assert not isinstance(err.value, TrailError)


@pytest.mark.parametrize(
    ("image", "mask"),
    [
        (np.zeros((4, 5, 3)), np.zeros((4, 5), bool)),
        (np.zeros((4, 5)), np.zeros((5, 4), bool)),
        (np.full((4, 5), np.inf), np.zeros((4, 5), bool)),
    ],
)
def test_bad_shapes_and_values(image: np.ndarray, mask: np.ndarray) -> None:
    with pytest.raises(ValueError):
        detect_trail(image, mask)


def test_everything_masked() -> None:
    img, _, _, _ = synthetic_shot(10.0)
    with pytest.raises(TrailError) as err:
        detect_trail(img, np.ones(SHAPE, bool))
    assert err.value.reason == "no_trail"


# -------------------------------------------------------- the Mitsuba sample


def _truth() -> dict[str, dict[str, float]]:
    with TRUTH.open() as f:
        rows = list(csv.DictReader(f))
    return {r["shot"]: {k: float(v) for k, v in r.items() if k != "shot"} for r in rows}


needs_sample = pytest.mark.skipif(not TRUTH.exists(), reason="shared sample scan not available")


@needs_sample
@pytest.mark.parametrize("camera", ["front", "side"])
@pytest.mark.parametrize("shot", ["s01", "s02", "s03", "s04"])
def test_mitsuba_sample_line_passes_through_the_reflecting_point(camera: str, shot: str) -> None:
    import tifffile

    img = tifffile.imread(SAMPLE / camera / f"{shot}.tif")
    mask = object_mask_from_file(SAMPLE / camera / "mask.png")
    trail = detect_trail(img, mask)
    truth = _truth()[shot]
    p = np.array([truth[f"u_{camera}"], truth[f"v_{camera}"]])
    assert abs(trail.distance(p)) <= 1.0  # measured: <= 0.05 px
    assert trail.along(p) > trail.along(trail.end)  # the beam points at it
    assert trail.start[1] < 5.0 < trail.end[1]  # the laser comes in from the top
    assert 1.5 < trail.width_px < 3.0  # README: about 2-2.5 px at half maximum
    assert trail.residual_rms_px < 0.3


@needs_sample
def test_mitsuba_sample_with_subtraction_mask() -> None:
    import tifffile

    from scatterscan.detect import object_mask_from_subtraction

    mask, _ = object_mask_from_subtraction(
        tifffile.imread(SAMPLE / "side" / "background.tif"),
        tifffile.imread(SAMPLE / "side" / "foreground.tif"),
    )
    trail = detect_trail(tifffile.imread(SAMPLE / "side" / "s03.tif"), mask)
    truth = _truth()["s03"]
    assert abs(trail.distance([truth["u_side"], truth["v_side"]])) <= 1.0


# ------------------------------------------------------------- pyramid


@pytest.mark.parametrize("angle", [20.0, 137.0, 250.0])
def test_pyramid_gives_the_full_resolution_line(angle: float) -> None:
    """A large image is searched at 1/f resolution and refined at full resolution: the
    same line as the search at full resolution (hundredths of a pixel), the same width
    and visible extent, and the trail mask at full resolution."""
    img, mask, p_end, d = synthetic_shot(angle, offset=0.2, fwhm=2.0 * FWHM,
                                         shape=(2 * SHAPE[0], 2 * SHAPE[1]), seed=3)
    direct = detect_trail(img, mask, TrailSettings(max_side_px=None))
    pyr = detect_trail(img, mask, TrailSettings(max_side_px=max(SHAPE) + 10))  # f = 2
    check_line(pyr, p_end, d, tol_deg=0.2, tol_px=0.3)
    assert angle_error_deg(pyr, direct.direction) < 0.02
    assert abs(pyr.distance(direct.point)) < 0.02
    assert pyr.width_px == pytest.approx(direct.width_px, rel=0.05)
    assert np.linalg.norm(pyr.end - direct.end) < 3.0
    assert pyr.trail_mask.shape == img.shape
    assert (pyr.trail_mask & direct.trail_mask).sum() > 0.9 * direct.trail_mask.sum()


def test_pyramid_without_a_trail_is_no_trail() -> None:
    rng = np.random.default_rng(1)
    img = rng.poisson(100.0, size=(2 * SHAPE[0], 2 * SHAPE[1])).astype(np.float32)
    mask = np.zeros(img.shape, bool)
    mask[:40, :40] = True
    with pytest.raises(TrailError) as e:
        detect_trail(img, mask, TrailSettings(max_side_px=max(SHAPE)))
    assert e.value.reason == "no_trail"
