"""End-to-end reconstruction from simulated scans read back from disk, and bad input."""

from __future__ import annotations

import csv
import dataclasses
import json
import re

import numpy as np
import pytest
import tifffile
from typer.testing import CliRunner

from scatterscan.cli import app
from scatterscan.evaluation import evaluate
from scatterscan.run.batch import reconstruct_scan

runner = CliRunner()


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_reconstruct_small_scan_accuracy(small_scan, tmp_path):
    out = tmp_path / "out"
    res = reconstruct_scan(small_scan, out)
    assert [r.status for r in res.rows] == ["ok", "ok"]
    ev = evaluate(out / "points.csv", small_scan.parent / "wp.truth.csv")
    assert ev.summary.n_ok == 2
    assert ev.summary.max_3d_mm < 0.5
    header = open(out / "points.csv").readline().strip().split(",")
    assert header[:10] == ["shot", "status", "x", "y", "z", "score",
                           "u_front", "v_front", "u_side", "v_side"]
    assert (out / "points.ply").stat().st_size > 0
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    # the medium from the trail's decay (the scene's sigma_t is 1.23e-4 /mm)
    med = res.report.medium_from_scan
    assert med.n_shots == 2
    assert med.sigma_t == pytest.approx(1.23e-4, rel=0.10)
    for shot in res.report.shots:
        assert shot.medium_from_scan.sigma_t == pytest.approx(1.23e-4, rel=0.15)


def test_cli_reconstruct_exit_codes(scan_copy, tmp_path):
    out = tmp_path / "out"
    r = runner.invoke(app, ["reconstruct", str(scan_copy), "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    # break shot p02's side image: the shot fails, p01 still reconstructs, exit 1
    (scan_copy / "side" / "p02.tif").unlink()
    r = runner.invoke(app, ["reconstruct", str(scan_copy), "-o", str(out), "--quiet"])
    assert r.exit_code == 1
    rows = {row["shot"]: row for row in _rows(out / "points.csv")}
    assert rows["p01"]["status"] == "ok"
    assert rows["p02"]["status"] == "bad_image"
    assert rows["p02"]["x"] == ""


def _replace(scan, rel, array):
    tifffile.imwrite(scan / rel, np.asarray(array, np.float32))


@pytest.mark.parametrize(
    "kind, status",
    [("nan", "bad_image"), ("negative", "bad_image"), ("size", "bad_image"),
     ("dark", "dark_image"), ("noise", "no_trail"), ("garbage", "bad_image")],
)
def test_bad_shot_images(scan_copy, tmp_path, kind, status):
    img = tifffile.imread(scan_copy / "front" / "p01.tif")
    if kind == "nan":
        img[10, 10] = np.nan
    elif kind == "negative":
        img[100:110, :] = -float(img.max())
    elif kind == "size":
        img = img[:-1]
    elif kind == "dark":
        img = np.zeros_like(img)
    elif kind == "noise":
        rng = np.random.default_rng(1)
        img = rng.poisson(100, img.shape).astype(np.float32) * 1e-9
    if kind == "garbage":
        (scan_copy / "front" / "p01.tif").write_bytes(b"not a tiff")
    else:
        _replace(scan_copy, "front/p01.tif", img)
    res = reconstruct_scan(scan_copy, tmp_path / "out")
    rep = res.report.shots[0]
    assert res.rows[0].status == status, rep.reason
    assert "p01" in rep.reason or "front" in rep.reason or "p01.tif" in rep.reason
    assert res.rows[1].status == "ok"


def test_trail_misses_mask(scan_copy, tmp_path):
    import cv2

    m = np.zeros((384, 512), np.uint8)
    m[370:380, 5:15] = 255  # a tiny mask far from the beam
    for cam in ("front", "side"):
        cv2.imwrite(str(scan_copy / cam / "mask.png"), m)
    res = reconstruct_scan(scan_copy, tmp_path / "out")
    assert {r.status for r in res.rows} <= {"trail_misses_mask", "no_candidate"}


def _edit_manifest(scan, old, new):
    p = scan / "scan.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    "old, new, pattern",
    [('mask = "front/mask.png"', 'mask = "../front/mask.png"', r"mask"),
     ('mask = "front/mask.png"', 'mask = "/etc/passwd"', r"mask"),
     ('name = "front"', 'name = "front"\nbogus = 1', r"bogus"),
     ('format = "scatterscan-scan/1"', 'format = "other/2"', r"format")],
)
def test_manifest_errors_exit_2(scan_copy, tmp_path, old, new, pattern):
    _edit_manifest(scan_copy, old, new)
    r = runner.invoke(app, ["reconstruct", str(scan_copy), "-o", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 2
    msg = r.output.strip()
    assert re.search(pattern, msg), msg
    assert len(msg.splitlines()) == 1
    assert not (tmp_path / "o" / "points.csv").exists()


def test_symlink_out_of_scan(scan_copy, tmp_path):
    outside = tmp_path / "outside.png"
    (scan_copy / "front" / "mask.png").rename(outside)
    (scan_copy / "front" / "mask.png").symlink_to(outside)
    r = runner.invoke(app, ["reconstruct", str(scan_copy), "-o", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 2
    assert "mask" in r.output


def test_single_camera_needs_laser(scan_copy, tmp_path):
    text = (scan_copy / "scan.toml").read_text()
    text = re.sub(r', side = "side/p0\d.tif"', "", text)
    (scan_copy / "scan.toml").write_text(text)
    res = reconstruct_scan(scan_copy, tmp_path / "out")
    assert [r.status for r in res.rows] == ["no_beam", "no_beam"]


def test_single_camera_with_known_beam(tmp_path):
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    scan = tmp_path / "kb"
    simulate_scan(builtin_scene("white-plate", 512, 384, shots=1), scan, known_beam=True)
    text = (scan / "scan.toml").read_text()
    text = re.sub(r', side = "side/p0\d.tif"', "", text)
    (scan / "scan.toml").write_text(text)
    res = reconstruct_scan(scan, tmp_path / "out")
    assert res.rows[0].status == "ok", res.report.shots[0].reason
    ev = evaluate(tmp_path / "out" / "points.csv", tmp_path / "kb.truth.csv")
    assert ev.summary.max_3d_mm < 1.0


def test_interrupted_run_keeps_finished_shots(scan_copy, tmp_path):
    out = tmp_path / "out"

    def stop(done, total):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reconstruct_scan(scan_copy, out, progress=stop)
    rows = _rows(out / "points.csv")
    assert [r["shot"] for r in rows] == ["p01"]
    assert rows[0]["status"] == "ok"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_known_beam_that_misses_the_trail_is_beam_mismatch(tmp_path):
    from scatterscan.io.scan import load_scan, write_manifest
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    scan = tmp_path / "kb"
    simulate_scan(builtin_scene("white-plate", 512, 384, shots=2), scan, known_beam=True)
    data = load_scan(scan).manifest.model_dump(exclude_none=True)
    d = np.asarray(data["shots"][1]["laser"]["direction"])
    data["shots"][1]["laser"]["direction"] = (d + np.array([0.2, 0.0, -0.2])).tolist()
    write_manifest(scan / "scan.toml", data)
    res = reconstruct_scan(scan, tmp_path / "out")
    assert res.rows[0].status == "ok"
    assert res.rows[1].status == "beam_mismatch", res.report.shots[1].reason
    assert "laser" in res.report.shots[1].reason


def test_two_cameras_seeing_different_beams_never_give_a_point(tmp_path):
    """The side image of another shot: any two image lines make *a* 3D line, and these
    two beams share the laser's origin, so their trails cover overlapping parts of it;
    the forward model then explains neither camera: ``poor_fit``, never ``ok``."""
    from scatterscan.io.scan import load_scan, write_manifest
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    sc = builtin_scene("white-plate", 320, 240)
    sc = sc.model_copy(update={"shots": [sc.shots[1], sc.shots[11]]})
    scan = tmp_path / "mix"
    simulate_scan(sc, scan, seed=0)
    data = load_scan(scan).manifest.model_dump(exclude_none=True)
    data["shots"][0]["images"]["side"] = data["shots"][1]["images"]["side"]
    data["shots"] = data["shots"][:1]
    write_manifest(scan / "scan.toml", data)
    res = reconstruct_scan(scan, tmp_path / "out")
    assert res.rows[0].status in ("poor_fit", "beam_mismatch")
    assert "different beams" in res.report.shots[0].reason or \
        res.rows[0].status == "beam_mismatch"


def test_combine_medium_weights_and_gates():
    from scatterscan.io.report import MediumFromTrail
    from scatterscan.medium.shot import MEDIUM_MIN_SIGNIFICANCE, combine_medium

    def shot(st, sd, chi2=1.0):
        return MediumFromTrail(sigma_t=st, sigma_t_std=sd, reduced_chi2=chi2, g=0.714, g_estimated=False,
                               usable=True)

    # a shot without an estimate (e.g. no trail) has no medium_from_scan: not in the list
    reps = [shot(1.0e-4, 1e-6), shot(1.3e-4, 2e-6, 50.0),
            shot(1e-7, 1e-6),                                          # at the lower bound
            shot(5e-4, 5e-4 / (0.9 * MEDIUM_MIN_SIGNIFICANCE)),        # not measured
            MediumFromTrail(error="no usable trail")]
    c = combine_medium(reps)
    w1, w2 = 1 / 1e-6**2, 1 / 2e-6**2
    assert c.sigma_t == pytest.approx((w1 * 1.0e-4 + w2 * 1.3e-4) / (w1 + w2), rel=1e-12)
    assert c.sigma_t_std == pytest.approx((w1 + w2) ** -0.5, rel=1e-12)
    assert (c.n_shots, c.n_rejected) == (2, 2)
    none = combine_medium([shot(1e-7, 1e-6)])
    assert none.sigma_t is None and none.n_rejected == 1 and "no shot" in none.note
    assert combine_medium([]) is None
    assert combine_medium([MediumFromTrail(error="no usable trail")]) is None


def test_further_trails_of_a_large_image_are_found_on_its_pyramid_level():
    """A full-size image (searched on a pyramid level): a second trail that ends where
    the first does (a mirror's reflected beam) is found on the reduced image with the
    first one's band filled, and refined at full resolution onto its true line."""
    from scatterscan.detect.trail import pyramid_factor
    from scatterscan.detect.trails import detect_trails

    h, w = 1000, 1700
    assert pyramid_factor((h, w)) == 3
    img, mask, spot, lines = _two_trail_image(h, w)
    found = detect_trails(img, mask, 2)
    assert len(found) == 2
    for tr, d in zip(found, lines, strict=True):  # brightest first
        cross = tr.direction[0] * d[1] - tr.direction[1] * d[0]
        assert abs(np.degrees(np.arcsin(min(1.0, abs(cross))))) < 0.1
        assert abs(tr.distance(spot)) < 0.3
        assert abs(tr.distance(spot - 400.0 * d)) < 0.5
        assert tr.trail_mask.shape == (h, w)
        assert tr.trail_mask[tr.mask_slices].sum() == tr.trail_mask.sum() > 0  # the box holds it


def _two_trail_image(h, w):
    """A noisy ``h x w`` halo with two trails ending at a masked spot (the brighter at
    25 degrees, a fainter at 160): ``(image, mask, spot, the trails' directions)``."""
    from scipy import special

    rng = np.random.default_rng(0)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    spot = np.array([900.3 * w / 1700, 620.7 * h / 1000])
    r = np.hypot(uu - spot[0], vv - spot[1])
    mask = r <= 60.0 * w / 1700
    img = 0.3 * 60.0 / np.maximum(r, 1.0) + 0.02
    sig = 4.0 / 2.3548
    lines = []
    for angle, peak in ((25.0, 1.0), (160.0, 0.4)):  # travel directions, into the spot
        a = np.radians(angle)
        d = np.array([np.cos(a), np.sin(a)])
        n = np.array([-d[1], d[0]])
        s = (uu - spot[0]) * n[0] + (vv - spot[1]) * n[1]
        t = (uu - spot[0]) * d[0] + (vv - spot[1]) * d[1]
        img = img + peak * np.exp(-0.5 * (s / sig) ** 2) * 0.5 * special.erfc(t)
        lines.append(d)
    gain = 1.0 / (0.03**2 * 0.3)
    img = (rng.poisson(img * gain) / gain).astype(np.float64)
    return img, mask, spot, lines


def _same_trails(a, b):
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        for k in ("point", "direction", "start", "end", "trail_mask"):
            np.testing.assert_array_equal(getattr(x, k), getattr(y, k), err_msg=k)
        assert (x.width_px, x.hough_votes, x.residual_rms_px, x.noise_sigma) == \
            (y.width_px, y.hough_votes, y.residual_rms_px, y.noise_sigma)


@pytest.mark.parametrize("shape", [(1000, 1700), (300, 500)])
def test_a_float32_radiance_gives_its_float64_copys_trails(shape):
    """The stages take the HDR's float32 radiance as it is (no float64 copy of a
    full-size image): trails found on the pyramid level (and refined at full resolution)
    or at full resolution, their levels and the hidden-spot test equal those of the
    image's float64 copy exactly."""
    from scatterscan.detect.trail import pyramid_factor
    from scatterscan.detect.trails import detect_trails, trail_level
    from scatterscan.estimate.screens import spot_hidden

    img, mask, _, _ = _two_trail_image(*shape)
    assert pyramid_factor(shape) == (3 if shape[1] > 800 else 1)
    f32 = img.astype(np.float32)
    f64 = f32.astype(np.float64)
    t32, t64 = detect_trails(f32, mask, 2), detect_trails(f64, mask, 2)
    _same_trails(t32, t64)
    for a, b in zip(t32, t64, strict=True):
        assert trail_level(f32, a) == trail_level(f64, b)
        for ratio in (100.0, 0.5):
            assert spot_hidden(f32, mask, a.trail_mask, ratio, a.mask_slices) == \
                spot_hidden(f64, mask, b.trail_mask, ratio, b.mask_slices)


@pytest.mark.parametrize("model", ["fit", "paper"])
def test_reconstruct_shot_with_float32_radiance_equals_its_float64_copy(small_scan, monkeypatch, model):
    """A whole shot (trails, beam, medium from the trail, either estimator) from the
    float32 radiance the pipeline now keeps gives the point, sigma and report of the
    float64 copy it used to make."""
    from scatterscan.detect.mask import scan_masks
    from scatterscan.io.scan import load_scan
    from scatterscan.shot import ReconstructSettings, images, reconstruct_shot

    scan = load_scan(small_scan)
    masks = scan_masks(scan)
    settings = ReconstructSettings(model=model)
    sid = scan.shot_ids[0]
    res32 = reconstruct_shot(scan, sid, masks, settings)
    clip = images.clip_radiance

    def as_float64(rad):
        out, *rest = clip(rad)
        return (out.astype(np.float64), *rest)

    monkeypatch.setattr(images, "clip_radiance", as_float64)  # what the shot's images are clipped by
    res64 = reconstruct_shot(scan, sid, masks, settings)
    [row32], [row64] = res32.rows, res64.rows
    assert row32.status == row64.status == "ok"
    rep32, rep64 = (r.report.model_dump(exclude={"timings_s"}) for r in (res32, res64))
    # as JSON text: every float to the last digit (and NaN equal to NaN)
    same = [json.dumps(x, sort_keys=True, default=str) for x in
            (dataclasses.asdict(row32), dataclasses.asdict(row64), rep32, rep64)]
    assert same[0] == same[1]
    assert same[2] == same[3]


@pytest.mark.parametrize("margin", [0, 2, 5])
def test_excluded_is_the_dilated_mask_with_the_trail_band(margin):
    import cv2

    from scatterscan.estimate.fit_estimator import excluded_pixels

    rng = np.random.default_rng(margin)
    mask = rng.random((120, 160)) > 0.97
    k = 2 * margin + 1
    ref = mask if margin == 0 else cv2.dilate(
        mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
    got = excluded_pixels(mask, [], margin)
    assert got.dtype == bool and not np.shares_memory(got, mask)
    np.testing.assert_array_equal(got, ref)
    got[:] = True  # a copy: the mask is unchanged
    assert mask.mean() < 0.05


def test_other_beam_band_follows_the_beam_to_the_tank_wall():
    """An orthographic camera looking down z at 2 px/mm: the band of a beam leaving
    (10, 0, 0) along +x is the pixels within the half-width of the image row of that
    beam, from the spot to the wall at x = 50 mm, and nothing else."""
    from scatterscan.estimate.fit_estimator import other_beam_band
    from scatterscan.geometry.camera import Camera

    K = [[2.0, 0.0, 100.0], [0.0, 2.0, 60.0], [0.0, 0.0, 1.0]]
    cam = Camera("top", "orthographic", 240, 120, K, np.eye(3), [0.0, 0.0, 500.0])
    box = (np.array([-50.0, -50.0, -50.0]), np.array([50.0, 50.0, 50.0]))
    band = other_beam_band(cam, np.array([10.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), box,
                            (120, 240), 3.0)
    rows, cols = np.nonzero(band)
    # u = 2 x + 100 from 120 (the spot) to 200 (the wall), v = 60, and 3 px about it
    assert rows.min() == 57 and rows.max() == 63
    assert cols.min() == 117 and cols.max() == 203
    assert band[57:64, 120:201].all()
    # the row band, and the disc beyond each end: OpenCV's 7 x 7 ellipse has columns of
    # 7, 5, 5 and 3 px from its centre out
    assert band.sum() == 7 * 81 + 2 * (5 + 5 + 3)


def test_other_beam_band_outside_the_image_is_empty():
    from scatterscan.estimate.fit_estimator import other_beam_band
    from scatterscan.geometry.camera import Camera

    K = [[2.0, 0.0, 100.0], [0.0, 2.0, 60.0], [0.0, 0.0, 1.0]]
    cam = Camera("top", "orthographic", 240, 120, K, np.eye(3), [0.0, 0.0, 500.0])
    box = (np.array([-50.0, -50.0, -50.0]), np.array([50.0, 50.0, 50.0]))
    # a beam along -y from y = -40: its image runs from v = -20 upwards, off the image
    band = other_beam_band(cam, np.array([0.0, -40.0, 0.0]), np.array([0.0, -1.0, 0.0]), box,
                            (120, 240), 3.0)
    assert not band.any()


def test_pairing_breaks_a_tie_of_contained_parts_by_how_well_they_coincide():
    """Two trails per view (a mirror's reflected beam brighter than the incident one in
    both), the reflected beam's visible parts in the two views apart along it (an
    inconsistent pair), the incident beam's side-view part within its front-view part:
    overlap 1. The front incident trail with the side's reflected one also has its part
    within the other (overlap 1, on a line no beam follows); the pair whose parts
    coincide most is the incident beam's (as on the 1024 x 768 `cd-r` shot c03, where
    the other pair gave a wrong beam and a poor fit)."""
    from scatterscan.beam.pairing import pair_trails

    from ..estimate.test_mirror import FRONT, SIDE, _ortho, _project_trails

    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    P = np.array([-10.5, -18.3, -10.6])
    d1 = np.array([0.8124422884800279, -0.4440091576576896, -0.3778801341767572])  # incident
    d2 = np.array([-0.7196305617535536, -0.2457275088914573, 0.6494227020702801])  # reflected
    front = (_project_trails(cams["front"], P, [d2], (20.0, 60.0))
             + _project_trails(cams["front"], P, [d1], (30.0, 150.0)))
    side = (_project_trails(cams["side"], P, [d2], (120.0, 200.0))
            + _project_trails(cams["side"], P, [d1], (40.0, 120.0)))
    out = pair_trails({"front": front, "side": side}, cams, known_beam=False)
    assert out["front"] is front[1] and out["side"] is side[1]
    # one trail per view: the brightest, whatever the overlap
    out = pair_trails({"front": front[:1], "side": side[:1]}, cams, known_beam=False)
    assert out["front"] is front[0] and out["side"] is side[0]
