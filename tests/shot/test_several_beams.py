"""Several beams per shot (issue 5, item 5): format, simulator, results, reconstruction."""

from __future__ import annotations

import copy
import csv
import shutil
import tomllib

import numpy as np
import pytest

from scatterscan.estimate.fit import FitSettings
from scatterscan.evaluation import evaluate
from scatterscan.geometry.lines import Line3D
from scatterscan.io.results import (
    PointRow,
    ResultsError,
    TruthRow,
    read_points_csv,
    read_truth_csv,
    write_points_csv,
    write_truth_csv,
)
from scatterscan.io.scan import ScanError, load_scan, write_manifest
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.render import RenderSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

from ..io.test_scan import _load_modified

LASER = {"origin": [0.0, 290.0, 0.0], "direction": [0.0, -1.0, 0.0]}


# ------------------------------------------------------------------ the format
def _set_shot(**kw):
    def modify(d):
        d["shots"][0].update(kw)
    return modify


@pytest.mark.parametrize(("kw", "message"), [
    (dict(beams=0), "shots[0].beams: input should be greater than or equal to 1 (got 0)"),
    (dict(beams=2.0), "shots[0].beams: input should be a valid integer (got 2.0)"),
    (dict(lasers=[LASER, LASER], beams=3), "shots[0].beams: is 3 but 'lasers' lists 2 beams"),
    (dict(lasers=[LASER], laser=LASER), "shots[0].lasers: give either 'laser' or 'lasers', "
     "not both"),
    (dict(beams=2, laser=LASER), "shots[0].laser: gives one beam but 'beams' is 2: use "
     "'lasers' (a list) for known beams of a multi-beam shot"),
])
def test_bad_multibeam_keys_name_the_key(tmp_path, kw, message):
    with pytest.raises(ScanError) as info:
        _load_modified(tmp_path, _set_shot(**kw))
    assert str(info.value) == f"{tmp_path / 'scan' / 'scan.toml'}: {message}"


def test_beams_and_lasers_load(tmp_path):
    scan = _load_modified(tmp_path, _set_shot(lasers=[LASER, LASER]))
    shot = scan.shot("p01")
    assert shot.n_beams == 2 and len(shot.known_beams()) == 2
    assert scan.shot("p02").n_beams == 1 and scan.shot("p02").known_beams() is None
    scan = _load_modified(tmp_path / "b", _set_shot(beams=4))
    assert scan.shot("p01").n_beams == 4 and scan.shot("p01").known_beams() is None


# ------------------------------------------------------------------ results
def test_points_csv_beam_column_round_trip(tmp_path):
    rows = [PointRow("m01", "ok", (1.0, 2.0, 3.0), 0.5, {}, {"beam": 1}),
            PointRow("m01", "poor_fit", extra={"beam": 2}),
            PointRow("p02", "ok", (4.0, 5.0, 6.0), 0.7, {}, {"beam": 1})]
    p = write_points_csv(tmp_path / "points.csv", rows, ["front"])
    assert p.read_text().splitlines()[0] == "shot,status,x,y,z,score,u_front,v_front,beam"
    back = read_points_csv(p)
    assert [r.key for r in back.rows] == ["m01:1", "m01:2", "p02:1"]
    with pytest.raises(ValueError, match="duplicate shot 'm01:1'"):
        write_points_csv(tmp_path / "x.csv", rows + [rows[0]], ["front"])
    (tmp_path / "dup.csv").write_text("shot,status,x,y,z,score,beam\nm01,ok,1,2,3,,2\n"
                                      "m01,no_trail,,,,,2\n")
    with pytest.raises(ResultsError, match=r"dup.csv:3: shot: duplicate shot 'm01' beam 2"):
        read_points_csv(tmp_path / "dup.csv")
    (tmp_path / "bad.csv").write_text("shot,status,x,y,z,score,beam\nm01,ok,1,2,3,,first\n")
    with pytest.raises(ResultsError, match=r"bad.csv:2: beam: must be a whole number >= 1"):
        read_points_csv(tmp_path / "bad.csv")


def test_truth_beam_column_and_evaluate_by_beam(tmp_path):
    truth = [TruthRow("m01", (1.0, 2.0, 3.0), beam=1), TruthRow("m01", (10.0, 2.0, 3.0), beam=2)]
    t = write_truth_csv(tmp_path / "s.truth.csv", truth)
    assert t.read_text().splitlines()[0] == "shot,x,y,z,beam"
    assert [r.key for r in read_truth_csv(t).rows] == ["m01:1", "m01:2"]
    # the two beams' points, listed in the other order: matched by beam, not by position
    rows = [PointRow("m01", "ok", (10.5, 2.0, 3.0), 1.0, {}, {"beam": 2}),
            PointRow("m01", "ok", (1.0, 2.0, 3.25), 1.0, {}, {"beam": 1})]
    p = write_points_csv(tmp_path / "points.csv", rows, [])
    ev = evaluate(p, t)
    err = {s.shot: s.error_3d_mm for s in ev.shots}
    assert err == {"m01:1": pytest.approx(0.25), "m01:2": pytest.approx(0.5)}


# ------------------------------------------------------------------ simulator
def test_simulated_beams_add_up(tmp_path):
    """A shot of two beams is the sum of the two single-beam shots (linear light)."""
    fast = RenderSettings(n_nodes=16, ss_halo=1, ss_trail=2)
    sc2 = builtin_scene("white-plate-2beams", 96, 72, shots=1)
    spec = sc2.model_dump()
    single = copy.deepcopy(spec)
    single["shots"] = [dict(id=f"s{j}", **b) for j, b in enumerate(spec["shots"][0]["beams"])]
    for b in single["shots"]:
        b.pop("direction", None)
    from scatterscan.simulator.scene import scene_from_dict

    sc1 = scene_from_dict(single, "single")
    r2 = simulate_scan(sc2, tmp_path / "two", noise=False, settings=fast)
    simulate_scan(sc1, tmp_path / "one", noise=False, settings=fast)
    import tifffile

    for cam in ("front", "side"):
        both = tifffile.imread(tmp_path / "two" / cam / "m01.tif").astype(np.float64)
        parts = sum(tifffile.imread(tmp_path / "one" / cam / f"s{j}.tif").astype(np.float64)
                    for j in range(2))
        assert np.allclose(both, parts, rtol=1e-5, atol=1e-6 * parts.max())
    m = tomllib.loads((tmp_path / "two" / "scan.toml").read_text())
    assert m["shots"][0]["beams"] == 2
    rows = list(csv.DictReader(open(r2.truth_csv)))
    assert [(r["shot"], r["beam"]) for r in rows] == [("m01", "1"), ("m01", "2")]


# ------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def two_beams(tmp_path_factory):
    d = tmp_path_factory.mktemp("twobeams")
    sim = simulate_scan(builtin_scene("white-plate-2beams", 384, 288, shots=1), d / "scan",
                        seed=0, known_beam=True)
    # the same scan with the beams unknown
    m = tomllib.loads((d / "scan" / "scan.toml").read_text())
    for s in m["shots"]:
        s.pop("lasers")
        s["beams"] = 2
    shutil.copytree(d / "scan", d / "unknown")
    write_manifest(d / "unknown" / "scan.toml", m)
    return d, sim


@pytest.mark.slow
def test_two_unknown_beams_joint_fit(two_beams, monkeypatch):
    from scatterscan.estimate.fit import multi

    d, sim = two_beams
    settings = ReconstructSettings(fit=FitSettings(n_pixels=1500))
    alone = []  # the searches of a line alone (no other beam's halo in the model)
    real_search = multi.search

    def spy(prob, beam, lo, hi, s):
        if prob.extra is None and prob.hint is None:
            alone.append((tuple(beam.point), tuple(beam.direction)))
        return real_search(prob, beam, lo, hi, s)

    monkeypatch.setattr(multi, "search", spy)  # the joint fit's and the ranking's searches
    res = reconstruct_scan(d / "unknown", d / "out", settings=settings)
    # 2 x 2 trails: 4 candidate lines, each fitted alone once (the first ranking and the
    # start of both pairings' quick joint fits); the final fit starts from the winner's
    assert len(alone) == len(set(alone)) == 4
    assert [r.key for r in res.rows] == ["m01:1", "m01:2"]
    ev = evaluate(d / "out" / "points.csv", sim.truth_csv).summary
    assert ev.n_ok == ev.n == 2
    assert ev.max_3d_mm < 1.0
    rep = res.report.shots[0]
    assert rep.matching.by == "model fit" and rep.matching.assignments == 2
    # both pairings got the quick joint fit; the true one leads clearly, nothing in doubt
    from scatterscan.beam.pairing import MATCH_EVIDENCE
    assert rep.matching.fitted == [1, 2] and rep.matching.lead > MATCH_EVIDENCE
    assert rep.matching.doubted == {} and [b.status for b in rep.beams] == ["ok", "ok"]
    # the joint fit started from the matching's quick joint fit and converged
    jf = rep.joint_fit
    assert jf.start == "the matching's quick joint fit"
    assert jf.rounds < 8 and jf.moves_mm[-1] <= 0.02
    # each beam's sigma widened to the marginal width (the other beam's point free)
    assert len(jf.sigma_inflation) == 2 and min(jf.sigma_inflation) > 1.0
    assert [b.estimate.sigma_inflation for b in rep.beams] == jf.sigma_inflation
    # without the other beam's halo in the model, each beam's point is pulled far off
    # (the joint fit starts from these independent fits)
    truth = {r.key: np.array(r.xyz) for r in read_truth_csv(sim.truth_csv).rows}
    line = [rep.beams[k].line for k in range(2)]
    indep = [np.array(line[k].point) + t * np.array(line[k].direction)
             for k, t in enumerate(rep.joint_fit.independent_t_mm)]
    err_indep = max(np.linalg.norm(indep[k] - truth[f"m01:{k + 1}"]) for k in range(2))
    assert err_indep > 5 * ev.max_3d_mm


@pytest.mark.slow
def test_screen_ranks_the_assignments_end_to_end(two_beams, monkeypatch):
    """The screen (a short joint fit of every pairing on a pixel subset, used when there
    are more pairings than ``joint_top``: 4 beams) forced onto the 2-beam shot with
    ``joint_top=1``: only the pairing it ranks first gets the joint fit, so both points
    come out right only when it ranks the true pairing first."""
    from scatterscan.estimate import fit_estimator
    from scatterscan.estimate.fit import multi

    d, sim = two_beams
    screened = []
    real_screen, real_rank = multi.screen_assignments, fit_estimator.rank_assignments

    def spy(sub, lines, ranges, assignments, settings):
        out = real_screen(sub, lines, ranges, assignments, settings)
        screened.append((len(assignments), out))
        return out

    monkeypatch.setattr(multi, "screen_assignments", spy)
    monkeypatch.setattr(fit_estimator, "rank_assignments",  # the matching's ranking by the model
                        lambda *a, **k: real_rank(*a, **{**k, "joint_top": 1}))
    settings = ReconstructSettings(fit=FitSettings(n_pixels=1500))
    res = reconstruct_scan(d / "unknown", d / "out-screen", settings=settings)
    assert len(screened) == 1 and screened[0][0] == 2
    losses = screened[0][1]
    assert all(np.isfinite(losses)) and losses[0] != losses[1]
    ev = evaluate(d / "out-screen" / "points.csv", sim.truth_csv).summary
    assert ev.n_ok == ev.n == 2
    assert ev.max_3d_mm < 1.0
    assert res.report.shots[0].matching.by == "model fit"
    # only the screen's first got the joint fit: no rival to measure its lead against
    assert res.report.shots[0].matching.fitted == [1 + int(np.argmin(losses))]
    assert res.report.shots[0].matching.lead is None


@pytest.mark.slow
def test_a_pairing_in_doubt_makes_its_points_suspect(two_beams, monkeypatch):
    """The same shot with the lead the choice needs raised above the lead it has: both
    beams' trails are paired differently by the rival, so both points are ``suspect``,
    with the reason, their sigma and their point in the report."""
    from scatterscan.beam import pairing

    d, sim = two_beams
    monkeypatch.setattr(pairing, "MATCH_EVIDENCE", 1e12)
    settings = ReconstructSettings(fit=FitSettings(n_pixels=1500))
    res = reconstruct_scan(d / "unknown", d / "out-doubt", settings=settings)
    rep = res.report.shots[0]
    assert sorted(rep.matching.doubted) == [0, 1]
    assert [r.status for r in res.rows] == ["suspect", "suspect"]
    for k, b in enumerate(rep.beams):
        assert b.status == "suspect" and b.reason == rep.matching.doubted[k]
        assert b.reason.startswith("the trails' pairing is in doubt: pairing ")
        assert b.reason.endswith("give the shot's `lasers`")
        assert b.point_rejected is not None and b.sigma is not None
    # the rejected points are the ones the joint fit found (the true pairing won)
    truth = {r.key: np.array(r.xyz) for r in read_truth_csv(sim.truth_csv).rows}
    assert max(np.linalg.norm(np.array(rep.beams[k].point_rejected) - truth[f"m01:{k + 1}"]) for k in range(2)) < 1.0
    rows = read_points_csv(d / "out-doubt" / "points.csv").rows
    assert [r.status for r in rows] == ["suspect", "suspect"]
    # the HTML report gives the lead and each flagged beam's reason
    from scatterscan.report.html import write_report

    page = write_report(d / "out-doubt", truth=sim.truth_csv).html.read_text(encoding="utf-8")
    assert f"its lead over the closest rival: {rep.matching.lead:.1f} noise units (it needs 1e+12)" in page
    for k in range(2):
        assert f"beam {k + 1}: the trails&#x27; pairing is in doubt: pairing " in page


def _known_setup(two_beams):
    from scatterscan.beam.line import laser_line
    from scatterscan.detect.mask import scan_masks
    from scatterscan.detect.trails import detect_trails
    from scatterscan.medium.shot import scan_box
    from scatterscan.shot.images import load_shot_images

    d, _ = two_beams
    scan = load_scan(d / "scan")
    masks = scan_masks(scan).masks
    cams = {c.name: c for c in scan.cameras()}
    images = load_shot_images(scan, "m01").radiance
    lines = [laser_line(las) for las in scan.shot("m01").known_beams()]
    found = {n: detect_trails(img, masks[n], 3) for n, img in images.items()}
    return scan, cams, masks, lines, found, scan_box(scan)[0]


def test_known_beams_pick_their_trails(two_beams):
    """With ``lasers``, each camera's trail of a beam is the one the beam projects onto."""
    from scatterscan.beam.pairing import MATCH_PX, known_match

    scan, cams, masks, lines, found, _ = _known_setup(two_beams)
    assert len(lines) == 2
    for n, trails in found.items():
        picks = []
        for line in lines:
            i, dist = known_match(line, cams[n], trails)
            assert dist < MATCH_PX
            picks.append(i)
        assert sorted(picks) == [0, 1], n  # one trail each, both found
    assert scan.shot("m01").n_beams == 2


def test_known_trails_are_one_to_one_and_projected_where_missing(two_beams):
    """Each found trail goes to one known beam; a beam whose trail was not found gets its
    projection, a band on the trail that the search missed."""
    from scatterscan.beam.pairing import known_match, known_trails

    _, cams, masks, lines, found, box = _known_setup(two_beams)
    for n, trails in found.items():
        both = known_trails(lines, cams[n], trails, masks[n], box)
        truth = [trails[known_match(line, cams[n], trails)[0]] for line in lines]
        assert [t is u for t, u in zip(both, truth, strict=True)] == [True, True], n
        # the same trail offered twice (e.g. a search that found one trail of two beams
        # lying close): the nearer beam keeps it, the other gets its projection
        first = truth[0]
        one = known_trails(lines, cams[n], [first, first], masks[n], box)
        assert one[0] is first and one[1] is not first and one[1].predicted
        pred, real = one[1], truth[1]
        assert not real.predicted and pred.n_samples == 0 and pred.hough_votes == 0
        assert pred.width_px == first.width_px
        # it lies on the trail that was not offered: its line within 1 px of the found one
        # along the found one's visible part, the same way along, and its band holds it
        assert np.max(np.abs(pred.distance(np.array([real.start, real.end])))) < 1.0, n
        assert float(pred.direction @ real.direction) > 0.999
        assert pred.trail_mask[real.trail_mask].mean() > 0.8
        # it ends where it meets the object mask
        r, c = np.rint(pred.mask_hit[::-1]).astype(int)
        assert masks[n][r, c]


def test_projected_trail_of_a_beam_outside_the_image_is_none(two_beams):
    from scatterscan.beam.pairing import projected_trail

    _, cams, masks, lines, found, box = _known_setup(two_beams)
    n = "front"
    away = Line3D(np.array([0.0, 5000.0, 0.0]), np.array([1.0, 0.0, 0.0]))  # outside the tank
    assert projected_trail(away, cams[n], masks[n], box, found[n][0]) is None
    # in the image but clear of the object: it never meets the mask
    clear = Line3D(np.array([-290.0, 50.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    uv = cams[n].project(clear.at(np.linspace(180.0, 440.0, 5)))
    h, w = masks[n].shape
    assert np.all((uv[:, 0] > 0) & (uv[:, 0] < w - 1) & (uv[:, 1] > 0) & (uv[:, 1] < h - 1))
    assert projected_trail(clear, cams[n], masks[n], box, found[n][0]) is None
    assert projected_trail(lines[0], cams[n], masks[n], box, found[n][0]) is not None


def test_paper_model_refuses_several_beams(two_beams, tmp_path):
    d, _ = two_beams
    res = reconstruct_scan(d / "unknown", tmp_path / "out", settings=ReconstructSettings(model="paper"))
    assert [r.status for r in res.rows] == ["unsupported", "unsupported"]
    assert "model fit" in res.report.shots[0].reason


def test_journal_keeps_every_beam_of_a_shot(tmp_path):
    """A multi-beam shot's rows go into one journal line and come back as a list."""
    from scatterscan.io.report import ShotReport
    from scatterscan.run.batch import JOURNAL_FORMAT, Journal, flat_rows, read_journal
    from scatterscan.shot import ShotResult

    header = {"format": JOURNAL_FORMAT, "manifest_sha256": "x", "settings": {}}
    rows = [PointRow("m01", "ok", (1.0, 2.0, 3.0), 0.5, {"front": (1.0, 2.0)},
                     {"beam": 1, "sigma_mm": 0.1}),
            PointRow("m01", "poor_fit", extra={"beam": 2})]
    j = Journal(tmp_path / "journal.jsonl", header, {})
    j.add(ShotResult(rows, ShotReport(shot="m01", status="partial", n_beams=2)))
    j.add(ShotResult([PointRow("p02", "ok", (4.0, 5.0, 6.0), 1.0)], ShotReport(shot="p02", status="ok")))
    j.close()
    head, shots = read_journal(tmp_path / "journal.jsonl")
    assert head["manifest_sha256"] == "x" and list(shots) == ["m01", "p02"]
    back = shots["m01"].rows
    assert isinstance(back, list) and [r.key for r in back] == ["m01:1", "m01:2"]
    assert back[0].xyz == (1.0, 2.0, 3.0) and back[1].status == "poor_fit"
    flat = flat_rows([shots["m01"], shots["p02"]])
    assert [r.key for r in flat] == ["m01:1", "m01:2", "p02:1"]  # the single-beam shot: beam 1


def test_evaluate_pairs_unknown_beams_by_distance(tmp_path):
    """Unknown beams are numbered in the order their trails were found: a shot's points
    are paired with its true points by least total distance."""
    truth = [TruthRow("m01", (0.0, 0.0, 0.0), beam=1), TruthRow("m01", (50.0, 0.0, 0.0), beam=2),
             TruthRow("m02", (0.0, 9.0, 0.0), beam=1), TruthRow("m02", (0.0, 90.0, 0.0), beam=2)]
    t = write_truth_csv(tmp_path / "s.truth.csv", truth)
    rows = [PointRow("m01", "ok", (50.1, 0.0, 0.0), 1.0, {}, {"beam": 1}),
            PointRow("m01", "ok", (0.0, 0.2, 0.0), 1.0, {}, {"beam": 2}),
            PointRow("m02", "no_trail", extra={"beam": 1}),
            PointRow("m02", "ok", (0.0, 9.3, 0.0), 1.0, {}, {"beam": 2})]
    ev = evaluate(write_points_csv(tmp_path / "points.csv", rows, []), t)
    err = {s.shot: s.error_3d_mm for s in ev.shots}
    assert err == {"m01:1": pytest.approx(0.1), "m01:2": pytest.approx(0.2),
                   "m02:2": pytest.approx(0.3), "m02:1": None}
    assert ev.summary.n_ok == 3
