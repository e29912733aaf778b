"""Reconstruction results on disk: ``points.csv``, ``points.ply``, ``report.json``.

Formats (``shared/spec/scan-format.md``, "Results" and "Ground truth"):

* ``points.csv``: header ``shot,status,x,y,z,score`` then ``u_<cam>,v_<cam>``
  for each camera in manifest order, then optional extra columns (e.g.
  ``sigma_mm``; their names must not start with ``u_``/``v_`` and must not
  repeat a standard column). One row per shot; ``status`` is ``ok`` or a short
  reason (``no_trail``, ``bad_image``, ...). Where the status is not ``ok``,
  ``x,y,z``, ``score`` and every ``u,v`` are empty; an ``ok`` row may leave a
  camera's ``u,v`` (and the score) empty. Numbers are written with ``repr`` so
  they read back exactly.
* ``points.ply``: the ``ok`` points, binary little-endian, one ``vertex``
  element with ``x y z score`` as float32 (score NaN where unknown).
* ``report.json``: the schema of :mod:`scatterscan.io.report`.
* ``NAME.truth.csv``: header ``shot,x,y,z`` then optional ``u_<cam>,v_<cam>``
  pairs (no other columns); a camera's ``u,v`` may be empty.

All files are written atomically (:mod:`scatterscan.fileutil`). Readers raise
:class:`ResultsError` with ``<file>:<line>: <problem>``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from ..fileutil import atomic_path, atomic_write_text
from .report import ScanReport, write_report

__all__ = [
    "COVARIANCE_KEYS",
    "POINT_COLUMNS",
    "TRUTH_COLUMNS",
    "PointRow",
    "PointsTable",
    "ResultsError",
    "TruthRow",
    "TruthTable",
    "points_csv_text",
    "read_points_csv",
    "read_truth_csv",
    "to_jsonable",
    "write_points_csv",
    "write_points_ply",
    "write_results",
    "write_truth_csv",
]

POINT_COLUMNS = ("shot", "status", "x", "y", "z", "score")
TRUTH_COLUMNS = ("shot", "x", "y", "z")
_TOKEN = re.compile(r"[A-Za-z0-9_-]+")


class ResultsError(ValueError):
    """A results or truth file that breaks its format."""


@dataclass
class PointRow:
    """One shot's result (a row of ``points.csv``).

    Attributes
    ----------
    shot : str
        Shot id.
    status : str
        ``"ok"`` or a short reason (``[A-Za-z0-9_-]+``).
    xyz : (float, float, float) or None
        The 3D point, mm (required when ``status == "ok"``).
    score : float or None
        Confidence/fit score of the point.
    uv : dict
        ``camera -> (u, v)`` pixel position of the point in that camera.
    extra : dict
        Extra columns (``name -> number or str``).
    """

    shot: str
    status: str
    xyz: tuple[float, float, float] | None = None
    score: float | None = None
    uv: dict[str, tuple[float, float]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the shot gave a point."""
        return self.status == "ok"

    @property
    def beam(self) -> int | None:
        """The beam's number (1-based) in a multi-beam scan (the ``beam`` column), else None."""
        return _beam_number(self.extra.get("beam"))

    @property
    def key(self) -> str:
        """``shot``, or ``shot:beam`` for a row of a multi-beam scan (unique per file)."""
        return row_key(self.shot, self.beam)


@dataclass
class PointsTable:
    """A parsed ``points.csv``: camera columns, rows (file order), extra columns."""

    cameras: list[str]
    rows: list[PointRow]
    extra_columns: list[str] = field(default_factory=list)


def _beam_number(v: Any) -> int | None:
    if v is None or (isinstance(v, str) and not v.strip()):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return int(f) if math.isfinite(f) and f == int(f) and f >= 1 else None


def row_key(shot: str, beam: int | None) -> str:
    """The key of a result or truth row: ``shot``, or ``shot:beam`` for a multi-beam scan."""
    return shot if beam is None else f"{shot}:{beam}"


@dataclass
class TruthRow:
    """One row of ``NAME.truth.csv``: the true point (mm) and its projections (px).

    ``beam`` (1-based) is the beam of a multi-beam shot (the file's optional last
    column ``beam``), None otherwise.
    """

    shot: str
    xyz: tuple[float, float, float]
    uv: dict[str, tuple[float, float]] = field(default_factory=dict)
    beam: int | None = None

    @property
    def key(self) -> str:
        """``shot``, or ``shot:beam`` (see :func:`row_key`)."""
        return row_key(self.shot, self.beam)


@dataclass
class TruthTable:
    """A parsed truth file: camera columns and rows (file order)."""

    cameras: list[str]
    rows: list[TruthRow]


# ---------------------------------------------------------------- formatting
def _num(x: float | None) -> str:
    if x is None:
        return ""
    v = float(x)
    return repr(v) if math.isfinite(v) else ""


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return _num(v)
    return str(v)


def _finite3(xyz: Any, what: str) -> tuple[float, float, float]:
    a = np.asarray(xyz, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: needs 3 finite coordinates, got {xyz!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _extra_names(
    rows: Sequence[PointRow], given: Sequence[str] | None, cameras: Sequence[str]
) -> list[str]:
    names = (
        list(given) if given is not None else list(dict.fromkeys(k for r in rows for k in r.extra))
    )
    reserved = set(POINT_COLUMNS) | {f"{p}_{c}" for c in cameras for p in "uv"}
    for n in names:
        if not n or n in reserved or n.startswith(("u_", "v_")):
            raise ValueError(f"extra column name {n!r} is empty, reserved or starts with u_/v_")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate extra column names: {names}")
    return names


def points_csv_text(
    rows: Sequence[PointRow], cameras: Sequence[str], extra_columns: Sequence[str] | None = None
) -> str:
    """The text of a ``points.csv`` (see :func:`write_points_csv`)."""
    for c in cameras:
        if not _TOKEN.fullmatch(c):
            raise ValueError(f"camera name {c!r} must match [A-Za-z0-9_-]+")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"duplicate camera names: {list(cameras)}")
    extras = _extra_names(rows, extra_columns, cameras)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*POINT_COLUMNS, *(f"{p}_{c}" for c in cameras for p in "uv"), *extras])
    seen: set[str] = set()
    for r in rows:
        if not _TOKEN.fullmatch(r.shot) or not _TOKEN.fullmatch(r.status):
            raise ValueError(f"shot {r.shot!r} / status {r.status!r} must match [A-Za-z0-9_-]+")
        if r.key in seen:
            raise ValueError(f"duplicate shot {r.key!r}")
        seen.add(r.key)
        unknown = set(r.uv) - set(cameras)
        if unknown:
            raise ValueError(f"shot {r.shot}: uv for unknown cameras {sorted(unknown)}")
        if r.ok:
            x, y, z = _finite3(r.xyz, f"shot {r.shot}")
            cells = [_num(x), _num(y), _num(z), _num(r.score)]
            for c in cameras:
                u, v = r.uv.get(c, (None, None))
                cells += [_num(u), _num(v)] if u is not None and v is not None else ["", ""]
        else:
            cells = [""] * (4 + 2 * len(cameras))
        w.writerow([r.shot, r.status, *cells, *(_cell(r.extra.get(n)) for n in extras)])
    return buf.getvalue()


def write_points_csv(
    path: str | os.PathLike[str],
    rows: Sequence[PointRow],
    cameras: Sequence[str],
    extra_columns: Sequence[str] | None = None,
) -> Path:
    """Write ``points.csv`` atomically.

    Parameters
    ----------
    path : path-like
        Destination.
    rows : sequence of PointRow
        One per shot, in the order to write.
    cameras : sequence of str
        Camera names in manifest order (one ``u_,v_`` pair each).
    extra_columns : sequence of str, optional
        Extra columns after the standard ones; default: the keys of the rows'
        ``extra`` dicts in first-appearance order.

    Returns
    -------
    Path
    """
    return atomic_write_text(path, points_csv_text(rows, cameras, extra_columns))


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


#: ``points.ply``'s covariance properties (mm^2), from the rows' extras of the same names
COVARIANCE_KEYS = ("cov_xx", "cov_xy", "cov_xz", "cov_yy", "cov_yz", "cov_zz")


def write_points_ply(path: str | os.PathLike[str], rows: Iterable[PointRow]) -> Path:
    """Write the ``ok`` points as a binary little-endian PLY (x y z score, float32).

    When a row has the extra ``sigma_mm`` (the point's 1-sigma uncertainty), a vertex
    property ``sigma`` (float32, NaN where unknown) follows ``score``; when it has the
    covariance's six entries (:data:`COVARIANCE_KEYS`, mm^2), they follow as properties
    of those names.
    """
    from plyfile import PlyData, PlyElement

    ok = [r for r in rows if r.ok]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("score", "<f4")]
    with_sigma = any("sigma_mm" in r.extra for r in ok)
    with_cov = any(all(k in r.extra for k in COVARIANCE_KEYS) for r in ok)
    if with_sigma:
        fields.append(("sigma", "<f4"))
    if with_cov:
        fields += [(k, "<f4") for k in COVARIANCE_KEYS]
    v = np.zeros(len(ok), dtype=fields)
    for i, r in enumerate(ok):
        x, y, z = _finite3(r.xyz, f"shot {r.shot}")
        vals = (x, y, z, np.nan if r.score is None else r.score)
        if with_sigma:
            vals += (_number(r.extra.get("sigma_mm")),)
        if with_cov:
            vals += tuple(_number(r.extra.get(k)) for k in COVARIANCE_KEYS)
        v[i] = vals
    ply = PlyData([PlyElement.describe(v, "vertex")], text=False, byte_order="<")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        ply.write(fh)
    return Path(path)


def to_jsonable(obj: Any) -> Any:
    """Plain JSON data: NaN/inf -> None; numpy, paths, dataclasses, models converted."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, PurePath):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if hasattr(obj, "model_dump") and not isinstance(obj, type):
        return to_jsonable(obj.model_dump(mode="python"))
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        items = sorted(obj, key=str) if isinstance(obj, set | frozenset) else obj
        return [to_jsonable(v) for v in items]
    raise TypeError(f"cannot write {type(obj).__name__} to JSON: {obj!r}")


def write_results(
    out_dir: str | os.PathLike[str],
    rows: Sequence[PointRow],
    cameras: Sequence[str],
    report: ScanReport,
    extra_columns: Sequence[str] | None = None,
) -> dict[str, Path]:
    """Write ``points.csv``, ``points.ply`` and ``report.json`` into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return {
        "points_csv": write_points_csv(out / "points.csv", rows, cameras, extra_columns),
        "points_ply": write_points_ply(out / "points.ply", rows),
        "report_json": write_report(out / "report.json", report),
    }


def write_truth_csv(
    path: str | os.PathLike[str], rows: Sequence[TruthRow], cameras: Sequence[str] = ()
) -> Path:
    """Write a ``NAME.truth.csv`` atomically (``u,v`` pairs for ``cameras``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    beams = any(r.beam is not None for r in rows)
    w.writerow([*TRUTH_COLUMNS, *(f"{p}_{c}" for c in cameras for p in "uv"),
                *(["beam"] if beams else [])])
    for r in rows:
        x, y, z = _finite3(r.xyz, f"shot {r.shot}")
        cells = [_num(x), _num(y), _num(z)]
        for c in cameras:
            u, v = r.uv.get(c, (None, None))
            cells += [_num(u), _num(v)] if u is not None and v is not None else ["", ""]
        if beams:
            cells.append("" if r.beam is None else str(r.beam))
        w.writerow([r.shot, *cells])
    return atomic_write_text(path, buf.getvalue())


# ------------------------------------------------------------------- reading
def _read_rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise ResultsError(f"{path}: file not found") from None
    except UnicodeDecodeError as e:
        raise ResultsError(f"{path}: not UTF-8 text ({e.reason})") from None
    except OSError as e:
        raise ResultsError(f"{path}: cannot read: {e.strerror or e}") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if header is None:
            raise ResultsError(f"{path}: empty file (no header)")
        rows = []
        for row in reader:
            if row and any(c.strip() for c in row):
                rows.append((reader.line_num, row))
    except csv.Error as e:
        raise ResultsError(f"{path}:{reader.line_num}: {e}") from None
    header = [h.strip() for h in header]
    if len(set(header)) != len(header):
        raise ResultsError(f"{path}:1: duplicate column names in header")
    return header, rows


def _uv_pairs(path: Path, header: list[str], start: int) -> tuple[list[str], int]:
    """Camera names of the ``u_<cam>,v_<cam>`` pairs from ``start``; index after them."""
    cams, i = [], start
    while (
        i + 1 < len(header)
        and header[i].startswith("u_")
        and header[i + 1] == ("v_" + header[i][2:])
    ):
        cams.append(header[i][2:])
        i += 2
    if i < len(header) and header[i].startswith(("u_", "v_")):
        raise ResultsError(f"{path}:1: column {header[i]!r} is not part of a u_<cam>,v_<cam> pair")
    return cams, i


def _float(path: Path, line: int, col: str, s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise ResultsError(f"{path}:{line}: {col}: not a number: {s!r}") from None
    if not math.isfinite(v):
        raise ResultsError(f"{path}:{line}: {col}: not a finite number: {s!r}")
    return v


def _uv(
    path: Path, line: int, cams: list[str], cells: dict[str, str]
) -> dict[str, tuple[float, float]]:
    uv = {}
    for c in cams:
        u, v = cells[f"u_{c}"].strip(), cells[f"v_{c}"].strip()
        if u and v:
            uv[c] = (_float(path, line, f"u_{c}", u), _float(path, line, f"v_{c}", v))
        elif u or v:
            raise ResultsError(f"{path}:{line}: u_{c},v_{c}: give both or neither")
    return uv


def _check_shot(path: Path, line: int, shot: str, seen: set[str], beam: str | None = None
                ) -> None:
    if not _TOKEN.fullmatch(shot):
        raise ResultsError(f"{path}:{line}: shot: must match [A-Za-z0-9_-]+, got {shot!r}")
    if beam is not None and _beam_number(beam) is None:
        raise ResultsError(f"{path}:{line}: beam: must be a whole number >= 1, got {beam!r}")
    key = row_key(shot, _beam_number(beam))
    if key in seen:
        what = f"shot {shot!r}" if beam is None else f"shot {shot!r} beam {beam.strip()}"
        raise ResultsError(f"{path}:{line}: shot: duplicate {what}")
    seen.add(key)


def read_points_csv(path: str | os.PathLike[str]) -> PointsTable:
    """Read a ``points.csv`` (strictly: see the module docstring).

    Raises
    ------
    ResultsError
        ``<file>:<line>: <problem>`` for a bad header, wrong field count, bad
        number, duplicate shot, or coordinates on a row whose status is not ok.
    """
    p = Path(path)
    header, rows = _read_rows(p)
    if tuple(header[:6]) != POINT_COLUMNS:
        raise ResultsError(
            f"{p}:1: header must start with {','.join(POINT_COLUMNS)}, got {','.join(header[:6])}"
        )
    cams, end = _uv_pairs(p, header, 6)
    extras = header[end:]
    out: list[PointRow] = []
    seen: set[str] = set()
    for line, row in rows:
        if len(row) != len(header):
            raise ResultsError(f"{p}:{line}: expected {len(header)} fields, got {len(row)}")
        cells = dict(zip(header, row, strict=True))
        shot, status = cells["shot"].strip(), cells["status"].strip()
        _check_shot(p, line, shot, seen, cells.get("beam"))
        if not _TOKEN.fullmatch(status):
            raise ResultsError(f"{p}:{line}: status: must match [A-Za-z0-9_-]+, got {status!r}")
        geo_cols = ["x", "y", "z", "score", *(f"{q}_{c}" for c in cams for q in "uv")]
        if status != "ok":
            filled = [c for c in geo_cols if cells[c].strip()]
            if filled:
                raise ResultsError(
                    f"{p}:{line}: {filled[0]}: must be empty when status is {status!r}"
                )
            xyz, score, uv = None, None, {}
        else:
            vals = [cells[c].strip() for c in "xyz"]
            if not all(vals):
                raise ResultsError(f"{p}:{line}: x,y,z: required when status is 'ok'")
            fx, fy, fz = (_float(p, line, c, s) for c, s in zip("xyz", vals, strict=True))
            xyz = (fx, fy, fz)
            s = cells["score"].strip()
            score = _float(p, line, "score", s) if s else None
            uv = _uv(p, line, cams, cells)
        out.append(
            PointRow(
                shot=shot,
                status=status,
                xyz=xyz,
                score=score,
                uv=uv,
                extra={n: cells[n] for n in extras},
            )
        )
    return PointsTable(cameras=cams, rows=out, extra_columns=extras)


def read_truth_csv(path: str | os.PathLike[str]) -> TruthTable:
    """Read a ``NAME.truth.csv`` (header ``shot,x,y,z`` then ``u_<cam>,v_<cam>`` pairs).

    Raises
    ------
    ResultsError
        ``<file>:<line>: <problem>``.
    """
    p = Path(path)
    header, rows = _read_rows(p)
    if tuple(header[:4]) != TRUTH_COLUMNS:
        raise ResultsError(
            f"{p}:1: header must start with {','.join(TRUTH_COLUMNS)}, got {','.join(header[:4])}"
        )
    cams, end = _uv_pairs(p, header, 4)
    has_beam = header[end:] == ["beam"]
    if end != len(header) and not has_beam:
        raise ResultsError(
            f"{p}:1: unexpected column {header[end]!r} "
            "(truth columns are shot,x,y,z then u_<cam>,v_<cam> pairs, then optionally beam)"
        )
    out: list[TruthRow] = []
    seen: set[str] = set()
    for line, row in rows:
        if len(row) != len(header):
            raise ResultsError(f"{p}:{line}: expected {len(header)} fields, got {len(row)}")
        cells = dict(zip(header, row, strict=True))
        shot = cells["shot"].strip()
        beam = cells.get("beam")
        _check_shot(p, line, shot, seen, beam)
        fx, fy, fz = (_float(p, line, c, cells[c].strip()) for c in "xyz")
        out.append(TruthRow(shot=shot, xyz=(fx, fy, fz), uv=_uv(p, line, cams, cells),
                            beam=_beam_number(beam)))
    return TruthTable(cameras=cams, rows=out)
