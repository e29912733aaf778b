"""Tests of scatterscan.evaluation: errors against NAME.truth.csv."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from rich.table import Table

from scatterscan.evaluation import evaluate, format_table
from scatterscan.io.results import (
    PointRow,
    ResultsError,
    TruthRow,
    read_truth_csv,
    write_points_csv,
    write_truth_csv,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
TRUTH = SHARED / "samples" / "mitsuba-plate.truth.csv"


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    truth = [
        TruthRow("a", (0.0, 0.0, 0.0), {"front": (10.0, 10.0), "side": (20.0, 20.0)}),
        TruthRow("b", (10.0, 0.0, 0.0), {"front": (30.0, 10.0), "side": (20.0, 40.0)}),
        TruthRow("c", (0.0, 10.0, 0.0), {"front": (10.0, 30.0), "side": (40.0, 20.0)}),
        TruthRow("d", (1.0, 1.0, 1.0), {"front": (0.0, 0.0), "side": (0.0, 0.0)}),
        TruthRow("e", (2.0, 2.0, 2.0), {"front": (0.0, 0.0), "side": (0.0, 0.0)}),
    ]
    points = [
        PointRow("a", "ok", (3.0, 4.0, 0.0), 0.9, {"front": (13.0, 14.0), "side": (20.0, 21.0)}),
        PointRow("b", "ok", (10.0, 0.0, 1.0), 0.8, {"front": (30.0, 10.0)}),  # no side uv
        PointRow("c", "no_trail"),
        PointRow("e", "ok", (2.0, 2.0, 4.0), 0.7, {"front": (0.0, 2.0), "side": (0.0, 0.0)}),
        PointRow("z", "ok", (0.0, 0.0, 0.0), 0.1),  # not in the truth
    ]
    # the points file has an extra camera the truth lacks
    tp = write_truth_csv(tmp_path / "scan.truth.csv", truth, ["front", "side"])
    pp = write_points_csv(tmp_path / "points.csv", points, ["front", "side", "top"])
    return pp, tp


def test_evaluate_numbers(files: tuple[Path, Path]) -> None:
    pp, tp = files
    res = evaluate(pp, tp)
    assert res.cameras == ["front", "side"]
    assert res.points == str(pp) and res.truth == str(tp)
    shots = {s.shot: s for s in res.shots}
    assert [s.shot for s in res.shots] == ["a", "b", "c", "d", "e", "z"]
    assert shots["a"].error_3d_mm == 5.0
    assert shots["a"].delta_mm == [3.0, 4.0, 0.0]
    assert shots["a"].error_2d_px == {"front": 5.0, "side": 1.0}
    assert shots["b"].error_3d_mm == 1.0
    assert shots["b"].error_2d_px == {"front": 0.0, "side": None}
    assert shots["c"].status == "no_trail" and shots["c"].error_3d_mm is None
    assert shots["d"].status == "missing" and not shots["d"].in_points
    assert shots["e"].error_3d_mm == 2.0 and shots["e"].error_2d_px["front"] == 2.0
    assert shots["z"].in_truth is False and shots["z"].error_3d_mm is None
    assert res.missing_in_points == ["d"]
    assert res.missing_in_truth == ["z"]
    s = res.summary
    errs = np.array([5.0, 1.0, 2.0])
    assert (s.n, s.n_ok, s.n_failed, s.n_missing, s.n_extra) == (5, 3, 1, 1, 1)
    assert s.median_3d_mm == 2.0
    assert s.mean_3d_mm == pytest.approx(8 / 3)
    assert s.max_3d_mm == 5.0
    assert s.p95_3d_mm == pytest.approx(np.percentile(errs, 95))
    assert s.rms_3d_mm == pytest.approx(np.sqrt(np.mean(errs**2)))
    assert s.median_2d_px == {"front": 2.0, "side": 0.5}
    assert s.max_2d_px == {"front": 5.0, "side": 1.0}
    json.dumps(res.model_dump(mode="json"), allow_nan=False)  # JSON-able as is


def test_evaluate_nothing_ok(tmp_path: Path) -> None:
    tp = write_truth_csv(tmp_path / "t.truth.csv", [TruthRow("a", (0.0, 0.0, 0.0))])
    pp = write_points_csv(tmp_path / "p.csv", [PointRow("a", "no_candidate")], ["front"])
    res = evaluate(pp, tp)
    s = res.summary
    assert (s.n, s.n_ok, s.n_failed) == (1, 0, 1)
    assert s.median_3d_mm is None and s.p95_3d_mm is None
    assert res.cameras == [] and s.median_2d_px == {}
    assert isinstance(format_table(res), Table)


def test_evaluate_bad_files(tmp_path: Path, files: tuple[Path, Path]) -> None:
    pp, tp = files
    with pytest.raises(ResultsError, match="file not found"):
        evaluate(tmp_path / "none.csv", tp)
    with pytest.raises(ResultsError, match="header must start with shot,x,y,z"):
        evaluate(pp, pp)  # a points file is not a truth file


def test_format_table(files: tuple[Path, Path]) -> None:
    res = evaluate(*files)
    table = format_table(res)
    assert [c.header for c in table.columns] == [
        "shot",
        "status",
        "3D error (mm)",
        "2D front (px)",
        "2D side (px)",
    ]
    assert table.row_count == 6 + 4  # shots, then median / mean / max / 95th pct
    console = Console(record=True, width=120)
    console.print(table)
    text = console.export_text()
    for needle in (
        "5.000",
        "2.667",
        "missing",
        "no_trail",
        "95th pct",
        "3/5 shots ok",
        "missing from points: d",
        "not in truth: z",
    ):
        assert needle in text


@pytest.mark.skipif(not TRUTH.is_file(), reason="shared samples not present")
def test_evaluate_against_sample_truth(tmp_path: Path) -> None:
    truth = read_truth_csv(TRUTH)
    rows = [
        PointRow(
            t.shot,
            "ok",
            (t.xyz[0] + 0.6, t.xyz[1], t.xyz[2] - 0.8),
            1.0,
            {c: (u + 0.3, v - 0.4) for c, (u, v) in t.uv.items()},
        )
        for t in truth.rows
    ]
    pp = write_points_csv(tmp_path / "points.csv", rows, ["front", "side"])
    res = evaluate(pp, TRUTH)
    s = res.summary
    assert (s.n, s.n_ok) == (4, 4)
    assert s.median_3d_mm == pytest.approx(1.0) and s.max_3d_mm == pytest.approx(1.0)
    assert s.median_2d_px == pytest.approx({"front": 0.5, "side": 0.5})
