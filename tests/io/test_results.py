"""Tests of scatterscan.io.results: points.csv, points.ply, report.json, truth files."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData

from scatterscan.io.report import MaskInfo, ScanReport, read_report, write_report
from scatterscan.io.results import (
    PointRow,
    ResultsError,
    TruthRow,
    read_points_csv,
    read_truth_csv,
    to_jsonable,
    write_points_csv,
    write_points_ply,
    write_results,
    write_truth_csv,
)

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
TRUTH = SHARED / "samples" / "mitsuba-plate.truth.csv"
CAMS = ["front", "side"]


def _rows() -> list[PointRow]:
    return [
        PointRow(
            "s01",
            "ok",
            (0.1 + 0.2, -15.4055, 1e-7),
            0.93,
            {"front": (294.2052, 190.2025), "side": (1 / 3, 2.0)},
            {"sigma_mm": 0.25},
        ),
        PointRow("s02", "no_trail", extra={"sigma_mm": float("nan")}),
        PointRow("s03", "ok", (1.0, 2.0, 3.0), None, {"side": (5.0, 6.0)}),
        PointRow("s04", "bad_image", xyz=(9.0, 9.0, 9.0), score=1.0, uv={"front": (1.0, 1.0)}),
    ]


# ------------------------------------------------------------- points.csv
def test_points_csv_exact_text(tmp_path: Path) -> None:
    p = write_points_csv(tmp_path / "points.csv", _rows(), CAMS)
    assert p.read_text().splitlines() == [
        "shot,status,x,y,z,score,u_front,v_front,u_side,v_side,sigma_mm",
        "s01,ok,0.30000000000000004,-15.4055,1e-07,0.93,294.2052,190.2025,"
        "0.3333333333333333,2.0,0.25",
        "s02,no_trail,,,,,,,,,",
        "s03,ok,1.0,2.0,3.0,,,,5.0,6.0,",
        "s04,bad_image,,,,,,,,,",  # coordinates of a failed shot are not written
    ]


def test_points_csv_roundtrip(tmp_path: Path) -> None:
    rows = _rows()
    table = read_points_csv(write_points_csv(tmp_path / "points.csv", rows, CAMS))
    assert table.cameras == CAMS and table.extra_columns == ["sigma_mm"]
    a, b, c, d = table.rows
    assert a == PointRow("s01", "ok", rows[0].xyz, 0.93, rows[0].uv, {"sigma_mm": "0.25"})
    assert b == PointRow("s02", "no_trail", None, None, {}, {"sigma_mm": ""})
    assert c.xyz == (1.0, 2.0, 3.0) and c.score is None and c.uv == {"side": (5.0, 6.0)}
    assert d.status == "bad_image" and d.xyz is None and not d.ok


def test_points_csv_no_cameras_no_extras(tmp_path: Path) -> None:
    rows = [PointRow("a", "ok", (1.0, 2.0, 3.0), 0.5)]
    p = write_points_csv(tmp_path / "p.csv", rows, [], extra_columns=[])
    assert p.read_text() == "shot,status,x,y,z,score\na,ok,1.0,2.0,3.0,0.5\n"
    assert read_points_csv(p).rows == rows


@pytest.mark.parametrize(
    ("rows", "kwargs", "message"),
    [
        ([PointRow("a", "ok")], {}, "needs 3 finite coordinates"),
        ([PointRow("a", "ok", (1.0, float("nan"), 0.0))], {}, "needs 3 finite coordinates"),
        ([PointRow("a", "not ok")], {}, "must match"),
        ([PointRow("a,b", "ok", (0.0, 0.0, 0.0))], {}, "must match"),
        ([PointRow("a", "x"), PointRow("a", "y")], {}, "duplicate shot"),
        ([PointRow("a", "ok", (0, 0, 0), uv={"top": (1.0, 2.0)})], {}, "unknown cameras"),
        ([PointRow("a", "x", extra={"score": 1})], {}, "reserved"),
        ([PointRow("a", "x", extra={"u_top": 1})], {}, "reserved"),
        ([PointRow("a", "x")], {"extra_columns": ["q", "q"]}, "duplicate extra"),
    ],
)
def test_points_csv_write_errors(tmp_path: Path, rows, kwargs, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        write_points_csv(tmp_path / "p.csv", rows, CAMS, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_points_csv_bad_camera_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="camera name"):
        write_points_csv(tmp_path / "p.csv", [], ["a b"])
    with pytest.raises(ValueError, match="duplicate camera"):
        write_points_csv(tmp_path / "p.csv", [], ["a", "a"])


HEADER = "shot,status,x,y,z,score,u_front,v_front\n"
BAD_POINTS = [
    ("", "empty file (no header)"),
    ("shot,status,x,y,z\n", ":1: header must start with shot,status,x,y,z,score"),
    ("shot,status,x,y,z,score,u_front\n", ":1: column 'u_front' is not part of a u_<cam>,v_<cam>"),
    ("shot,status,x,y,z,score,u_a,v_b\n", ":1: column 'u_a' is not part of"),
    ("shot,status,x,y,z,score,q,q\n", ":1: duplicate column names"),
    (HEADER + "s1,ok,1,2,3,0.5,1\n", ":2: expected 8 fields, got 7"),
    (HEADER + "s1,ok,1,abc,3,0.5,1,2\n", ":2: y: not a number: 'abc'"),
    (HEADER + "s1,ok,1,inf,3,0.5,1,2\n", ":2: y: not a finite number: 'inf'"),
    (HEADER + "s1,ok,1,2,,0.5,1,2\n", ":2: x,y,z: required when status is 'ok'"),
    (HEADER + "s1,ok,1,2,3,0.5,1,\n", ":2: u_front,v_front: give both or neither"),
    (HEADER + "s1,ok,1,2,3,0.5,1,2\n\ns1,no_trail,,,,,,\n", ":4: shot: duplicate shot 's1'"),
    (HEADER + "s1,no_trail,1,,,,,\n", ":2: x: must be empty when status is 'no_trail'"),
    (HEADER + "s1,no_trail,,,,,,3\n", ":2: v_front: must be empty when status is 'no_trail'"),
    (HEADER + ",ok,1,2,3,,,\n", ":2: shot: must match"),
    (HEADER + "s1,,,,,,,\n", ":2: status: must match"),
    (HEADER + 's1,ok,1,2,3,,"1\n', ":2: "),  # unterminated quote
]


@pytest.mark.parametrize(("text", "message"), BAD_POINTS, ids=[m for _, m in BAD_POINTS])
def test_read_points_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "points.csv"
    p.write_text(text)
    with pytest.raises(ResultsError) as info:
        read_points_csv(p)
    assert str(info.value).startswith(f"{p}{message}" if message[0] == ":" else f"{p}: {message}")


def test_read_points_tolerates_bom_crlf_and_blank_lines(tmp_path: Path) -> None:
    p = tmp_path / "points.csv"
    p.write_bytes(
        b"\xef\xbb\xbf" + HEADER.encode().replace(b"\n", b"\r\n") + b"s1,ok,1,2,3,,4,5\r\n\r\n"
    )
    (row,) = read_points_csv(p).rows
    assert row.xyz == (1.0, 2.0, 3.0) and row.uv == {"front": (4.0, 5.0)}


def test_read_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ResultsError, match="file not found"):
        read_points_csv(tmp_path / "none.csv")
    with pytest.raises(ResultsError, match="file not found"):
        read_truth_csv(tmp_path / "none.csv")


# -------------------------------------------------------------------- PLY
def test_points_ply(tmp_path: Path) -> None:
    p = write_points_ply(tmp_path / "points.ply", _rows())
    ply = PlyData.read(p)
    assert not ply.text and ply.byte_order == "<"
    assert p.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    v = ply["vertex"]
    assert [prop.name for prop in v.properties] == ["x", "y", "z", "score", "sigma"]
    assert all(prop.val_dtype in ("f4", "float32", "float") for prop in v.properties)
    assert v.count == 2  # only the ok points
    np.testing.assert_array_equal(v["x"], np.float32([0.1 + 0.2, 1.0]))
    np.testing.assert_array_equal(v["z"], np.float32([1e-7, 3.0]))
    assert v["score"][0] == np.float32(0.93) and np.isnan(v["score"][1])
    assert v["sigma"][0] == np.float32(0.25) and np.isnan(v["sigma"][1])
    # without any sigma_mm: exactly the spec's x y z score
    plain = [PointRow("a", "ok", (1.0, 2.0, 3.0), 0.5)]
    v2 = PlyData.read(write_points_ply(tmp_path / "p2.ply", plain))["vertex"]
    assert [prop.name for prop in v2.properties] == ["x", "y", "z", "score"]


def test_points_ply_empty(tmp_path: Path) -> None:
    p = write_points_ply(tmp_path / "e.ply", [PointRow("a", "no_trail")])
    assert PlyData.read(p)["vertex"].count == 0


# ------------------------------------------------------------ report.json
def test_report_json(tmp_path: Path) -> None:
    @dataclass
    class Info:
        a: float
        arr: np.ndarray

    report = {
        "nan": float("nan"),
        "inf": -math.inf,
        "np": np.float32(0.5),
        "npint": np.int64(3),
        "nparr": np.array([1.0, np.nan]),
        "path": Path("a/b.tif"),
        "tuple": (1, 2),
        "set": {"b", "a"},
        "dc": Info(1.5, np.arange(2)),
        "nested": {"x": [None, True, "é"]},
    }
    # any settings become plain JSON data (what report.json's ``settings`` holds) ...
    scan_report = ScanReport(scan="x", settings=to_jsonable(report),
                             masks={"front": MaskInfo(source="subtraction", fraction=0.5, sigma=float("nan"))})
    p = write_report(tmp_path / "report.json", scan_report)

    def no_constants(name: str):
        raise AssertionError(f"non-standard JSON constant {name}")

    data = json.loads(p.read_text(), parse_constant=no_constants)
    assert data["settings"] == {
        "nan": None,
        "inf": None,
        "np": 0.5,
        "npint": 3,
        "nparr": [1.0, None],
        "path": "a/b.tif",
        "tuple": [1, 2],
        "set": ["a", "b"],
        "dc": {"a": 1.5, "arr": [0, 1]},
        "nested": {"x": [None, True, "é"]},
    }
    # ... and a NaN of the schema's own fields is written as null, read back as None
    assert data["masks"]["front"]["sigma"] is None
    assert read_report(p).masks["front"].sigma is None
    with pytest.raises(TypeError, match="cannot write object"):
        to_jsonable({"x": object()})


def test_write_results(tmp_path: Path) -> None:
    out = tmp_path / "out" / "deeper"
    report = ScanReport(scan="x", settings={"a": 1}, masks={})
    paths = write_results(out, _rows(), CAMS, report)
    assert sorted(p.name for p in out.iterdir()) == ["points.csv", "points.ply", "report.json"]
    assert paths["points_csv"] == out / "points.csv"
    assert len(read_points_csv(paths["points_csv"]).rows) == 4
    assert json.loads(paths["report_json"].read_text())["settings"] == {"a": 1}
    assert read_report(paths["report_json"]) == report


def test_overwrite_is_atomic(tmp_path: Path) -> None:
    p = tmp_path / "points.csv"
    write_points_csv(p, _rows(), CAMS)
    with pytest.raises(ValueError):
        write_points_csv(p, [PointRow("x", "ok")], CAMS)  # fails: old file stays
    assert len(read_points_csv(p).rows) == 4
    assert sorted(q.name for q in tmp_path.iterdir()) == ["points.csv"]


# ------------------------------------------------------------------ truth
def test_truth_roundtrip(tmp_path: Path) -> None:
    rows = [
        TruthRow("s1", (1.0, 2.5, -3.0), {"front": (10.5, 20.25)}),
        TruthRow("s2", (0.1, 0.2, 0.3), {}),
    ]
    p = write_truth_csv(tmp_path / "x.truth.csv", rows, ["front"])
    assert p.read_text().splitlines()[0] == "shot,x,y,z,u_front,v_front"
    t = read_truth_csv(p)
    assert t.cameras == ["front"] and t.rows == rows


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("shot,x,y\n", ":1: header must start with shot,x,y,z"),
        ("shot,x,y,z,u_a,v_a,note\n", ":1: unexpected column 'note'"),
        ("shot,x,y,z\ns1,1,2\n", ":2: expected 4 fields, got 3"),
        ("shot,x,y,z\ns1,1,2,\n", ":2: z: not a number: ''"),
        ("shot,x,y,z\ns1,1,2,3\ns1,1,2,3\n", ":3: shot: duplicate shot 's1'"),
        ("shot,x,y,z,u_a,v_a\ns1,1,2,3,x,4\n", ":2: u_a: not a number: 'x'"),
    ],
)
def test_truth_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "t.truth.csv"
    p.write_text(text)
    with pytest.raises(ResultsError) as info:
        read_truth_csv(p)
    assert str(info.value).startswith(f"{p}{message}")


@pytest.mark.skipif(not TRUTH.is_file(), reason="shared samples not present")
def test_sample_truth() -> None:
    t = read_truth_csv(TRUTH)
    assert t.cameras == ["front", "side"]
    assert [r.shot for r in t.rows] == ["s01", "s02", "s03", "s04"]
    assert t.rows[0].xyz == (-7.9046, 15.4055, 8.1451)
    assert t.rows[3].uv == {"front": (453.8359, 322.3063), "side": (408.2478, 322.3063)}
