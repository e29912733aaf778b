"""Write calibrated cameras (and a medium) into an existing ``scan.toml`` in place.

Only the values that calibration owns change; every other byte of the file stays as
it was (comments, order, spacing, other keys such as ``mask`` or ``channel``):

* an existing ``[[cameras]]`` table with the same ``name`` gets its ``model``,
  ``width``, ``height``, ``K``, ``R``, ``t`` (and ``dist``) values replaced where they
  stand (a trailing comment on the line is kept); a missing key is added after the
  table's last key; ``dist`` is removed from a camera that becomes orthographic;
* a camera not in the file becomes a new ``[[cameras]]`` table after the last one;
* :func:`set_medium` does the same for the ``[medium]`` table's values;
* :func:`set_camera_table` sets keys of a table of one camera (``[[cameras]] psf = {...}``),
  its other keys kept: an inline table is rewritten in place (its comment kept), a
  ``[cameras.KEY]`` sub-table's values are set where they stand, and a camera without
  the table gets a new inline table after its last key;
* :func:`set_camera_key_text` sets one key of one existing camera (e.g. its
  ``response``, written by ``scatterscan calibrate response``).

The file is scanned with a small TOML lexer (table headers, keys, values including
multi-line arrays and strings, comments). The result is parsed again with
:mod:`tomllib` and checked: the edited cameras hold exactly the new values, everything
else parses to what it was, and the manifest still validates
(:func:`scatterscan.io.scan.validate_manifest`); only then is the file replaced
(atomically). A manifest that does not exist is written new by
:func:`scatterscan.io.scan.write_manifest`.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..fileutil import atomic_write_bytes
from ..geometry.camera import Camera
from ..io.calibration import CALIBRATION_NAME, CalibrationRecord, write_calibration
from ..io.scan import FORMAT, MANIFEST_NAME, ScanError, Tank, dumps_toml, validate_manifest, write_manifest
from .errors import CalibrationError
from .wall import TankWalls, wall_problems

__all__ = ["set_camera_key_text", "set_camera_table", "set_camera_table_text", "set_medium", "set_medium_text",
           "set_table_text", "update_cameras", "update_cameras_text", "update_rig"]

_CAMERA_KEYS = ("model", "width", "height", "K", "R", "t", "dist")
_BARE = re.compile(r"[A-Za-z0-9_-]+")


# ------------------------------------------------------------------ the lexer
@dataclass
class _KeyValue:
    key: tuple[str, ...]
    start: int  # first character of the line holding the key
    value_start: int
    value_end: int
    line_end: int  # index just past the line's newline (or len(text))


@dataclass
class _Table:
    name: tuple[str, ...]
    array: bool
    start: int
    header_end: int  # just past the header line
    items: list[_KeyValue] = field(default_factory=list)


class _Lexer:
    def __init__(self, text: str, where: str) -> None:
        self.s = text
        self.i = 0
        self.where = where

    def error(self, msg: str) -> CalibrationError:
        line = self.s.count("\n", 0, self.i) + 1
        return CalibrationError(f"{self.where}: line {line}: {msg}")

    def peek(self, k: int = 0) -> str:
        j = self.i + k
        return self.s[j] if j < len(self.s) else ""

    def skip_ws(self) -> None:
        while self.peek() in (" ", "\t"):
            self.i += 1

    def skip_comment(self) -> None:
        if self.peek() == "#":
            while self.peek() not in ("\n", ""):
                self.i += 1

    def end_line(self) -> None:
        self.skip_ws()
        self.skip_comment()
        if self.peek() == "\r":
            self.i += 1
        if self.peek() == "\n":
            self.i += 1
        elif self.peek() != "":
            raise self.error("expected the end of the line")

    def string(self) -> str:
        q = self.peek()
        if self.s.startswith(q * 3, self.i):
            end = self.s.find(q * 3, self.i + 3)
            while end != -1 and q == '"' and _escaped(self.s, end):
                end = self.s.find(q * 3, end + 1)
            if end == -1:
                raise self.error("unterminated multi-line string")
            j = end + 3
            while j < len(self.s) and self.s[j] == q:  # up to two quotes may close the content
                j += 1
            raw = self.s[self.i : j]
            self.i = j
            return raw
        j = self.i + 1
        while j < len(self.s):
            c = self.s[j]
            if q == '"' and c == "\\":
                j += 2
                continue
            if c == q:
                raw = self.s[self.i : j + 1]
                self.i = j + 1
                return raw
            if c == "\n":
                break
            j += 1
        raise self.error("unterminated string")

    def key(self) -> tuple[str, ...]:
        parts = []
        while True:
            self.skip_ws()
            c = self.peek()
            if c in ('"', "'"):
                raw = self.string()
                parts.append(tomllib.loads(f"k = {raw}")["k"])
            else:
                m = _BARE.match(self.s, self.i)
                if not m:
                    raise self.error("expected a key")
                parts.append(m.group(0))
                self.i = m.end()
            self.skip_ws()
            if self.peek() == ".":
                self.i += 1
                continue
            return tuple(parts)

    def value(self) -> None:
        c = self.peek()
        if c in ('"', "'"):
            self.string()
        elif c in ("[", "{"):
            self.bracketed()
        else:
            while self.peek() not in (" ", "\t", "\n", "\r", "#", ",", "]", "}", ""):
                self.i += 1

    def bracketed(self) -> None:
        close = {"[": "]", "{": "}"}
        stack = [close[self.peek()]]
        self.i += 1
        while stack:
            c = self.peek()
            if c == "":
                raise self.error("unterminated array or inline table")
            if c in ('"', "'"):
                self.string()
            elif c == "#":
                self.skip_comment()
            elif c in close:
                stack.append(close[c])
                self.i += 1
            elif c == stack[-1]:
                stack.pop()
                self.i += 1
            else:
                self.i += 1

    def parse(self) -> tuple[list[_KeyValue], list[_Table]]:
        root: list[_KeyValue] = []
        tables: list[_Table] = []
        current = root
        while self.i < len(self.s):
            start = self.i
            self.skip_ws()
            c = self.peek()
            if c in ("#", "\n", "\r", ""):
                self.end_line()
                continue
            if c == "[":
                array = self.s.startswith("[[", self.i)
                self.i += 2 if array else 1
                name = self.key()
                self.skip_ws()
                closing = "]]" if array else "]"
                if not self.s.startswith(closing, self.i):
                    raise self.error("malformed table header")
                self.i += len(closing)
                self.end_line()
                t = _Table(name, array, start, self.i)
                tables.append(t)
                current = t.items
                continue
            key = self.key()
            if self.peek() != "=":
                raise self.error("expected '=' after a key")
            self.i += 1
            self.skip_ws()
            vs = self.i
            self.value()
            ve = self.i
            self.end_line()
            current.append(_KeyValue(key, start, vs, ve, self.i))
        return root, tables


def _escaped(s: str, j: int) -> bool:
    n = 0
    while j - 1 - n >= 0 and s[j - 1 - n] == "\\":
        n += 1
    return n % 2 == 1


# ------------------------------------------------------------------- editing
def _value_text(v: Any, nl: str = "\n") -> str:
    """``v`` as one TOML value on one line: arrays inline (``[1.0, 2.0]``, as a person writes
    them; ``tomli_w`` would spread them over lines), scalars as ``tomli_w`` writes them."""
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value_text(x, nl) for x in v) + "]"
    return dumps_toml({"v": v}).split(" = ", 1)[1].rstrip("\n").replace("\n", nl)


def _camera_fields(cam: Camera) -> dict[str, Any]:
    d = cam.to_dict()
    d.pop("name")
    return d


def _newline(text: str) -> str:
    return "\r\n" if "\r\n" in text else "\n"


def _table_body_end(t: _Table) -> int:
    return t.items[-1].line_end if t.items else t.header_end


def _parse_editable(text: str, where: str, key: str, inline_problem: str):
    """The parsed manifest, and its root keys and tables as the lexer sees them; ``key``
    must not be written inline at the root (it could not be edited in place)."""
    try:
        before = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(" ".join(f"{where}: invalid TOML: {e}".split())) from None
    root, tables = _Lexer(text, where).parse()
    if any(kv.key[0] == key for kv in root):
        raise CalibrationError(f"{where}: {key}: {inline_problem}")
    return before, root, tables


def update_cameras_text(text: str, cameras: Sequence[Camera], where: str = MANIFEST_NAME) -> str:
    """The manifest text with ``cameras`` written in (see the module doc); the input is not validated.

    Raises
    ------
    CalibrationError
        Text that is not TOML, ``cameras`` given as an inline array (not editable in
        place), or a camera table without a ``name``.
    """
    before, root, tables = _parse_editable(
        text, where, "cameras", "written as an inline array; use [[cameras]] tables to edit it in place")
    cam_tables = [t for t in tables if t.array and t.name == ("cameras",)]
    by_name: dict[str, _Table] = {}
    for i, t in enumerate(cam_tables):
        names = [kv for kv in t.items if kv.key == ("name",)]
        if not names:
            raise CalibrationError(f"{where}: cameras[{i}].name: missing required key")
        by_name[str(before["cameras"][i].get("name"))] = t
    nl = _newline(text)
    edits: list[tuple[int, int, str]] = []  # (start, end, replacement), non-overlapping
    appended: list[str] = []
    for cam in cameras:
        fields = _camera_fields(cam)
        t = by_name.get(cam.name)
        if t is None:
            block = dumps_toml({"cameras": [{"name": cam.name, **fields}]}).replace("\n", nl)
            appended.append(block)
            continue
        present = {kv.key: kv for kv in t.items}
        extra = []
        for k in _CAMERA_KEYS:
            kv = present.get((k,))
            if k not in fields:
                if kv is not None and k == "dist":
                    edits.append((kv.start, kv.line_end, ""))
                continue
            if kv is None:
                extra.append(f"{k} = {_value_text(fields[k], nl)}{nl}")
            else:
                edits.append((kv.value_start, kv.value_end, _value_text(fields[k], nl)))
        if extra:
            end = _table_body_end(t)
            pre = "" if end == 0 or text[end - 1] == "\n" else nl
            edits.append((end, end, pre + "".join(extra)))
    out = _apply(text, edits)
    if appended:
        # after the last camera table's last key (re-lexed: earlier edits moved offsets)
        _, tables2 = _Lexer(out, where).parse()
        cams2 = [t for t in tables2 if t.array and t.name == ("cameras",)]
        if cams2:
            pos = _table_body_end(cams2[-1])
            pre = "" if pos == 0 or out[pos - 1] == "\n" else nl
            out = out[:pos] + pre + "".join(nl + b for b in appended) + out[pos:]
        else:
            pre = "" if not out or out.endswith("\n") else nl
            out = out + pre + "".join(nl + b for b in appended)
    _verify_cameras(before, out, cameras, where)
    return out


def _apply(text: str, edits: list[tuple[int, int, str]]) -> str:
    out = text
    for s, e, r in sorted(edits, key=lambda x: (x[0], x[1]), reverse=True):
        out = out[:s] + r + out[e:]
    return out


def _verify_cameras(before: Mapping[str, Any], out: str, cameras: Sequence[Camera], where: str) -> None:
    try:
        after = tomllib.loads(out)
    except tomllib.TOMLDecodeError as e:  # pragma: no cover - a bug here, never the user's
        raise CalibrationError(f"{where}: internal error: the edited manifest does not parse: {e}") from None
    want = {c.name: c for c in cameras}
    old_cams = {str(c.get("name")): c for c in before.get("cameras", [])}
    if {k: v for k, v in after.items() if k != "cameras"} != {k: v for k, v in before.items() if k != "cameras"}:
        raise CalibrationError(f"{where}: internal error: editing the cameras changed other tables")
    names = [str(c.get("name")) for c in after.get("cameras", [])]
    expect = list(old_cams) + [n for n in want if n not in old_cams]
    if names != expect:
        raise CalibrationError(f"{where}: internal error: camera tables out of order after editing")
    for c in after["cameras"]:
        n = str(c.get("name"))
        ref = dict(old_cams.get(n, {}))
        if n in want:
            for k in _CAMERA_KEYS:
                ref.pop(k, None)
            ref.update({"name": n, **_camera_fields(want[n])})
        if c != ref:
            raise CalibrationError(f"{where}: internal error: camera {n!r} does not read back as written")


def update_cameras(path: str | os.PathLike[str], cameras: Sequence[Camera], *, validate: bool = True) -> Path:
    """Write calibrated cameras into a scan's manifest in place (or a new manifest).

    Parameters
    ----------
    path : path-like
        The ``scan.toml``, or its folder.
    cameras : sequence of Camera
        Cameras to write (matched by name).
    validate : bool
        Check the edited manifest against the scan format before writing.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    CalibrationError
        Unreadable or invalid TOML, a manifest that is not valid after the edit
        (naming the key), or cameras as an inline array.
    """
    p = Path(path)
    if p.is_dir() or (not p.suffix and not p.exists()):
        p = p / MANIFEST_NAME
    if not p.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
        data = {"format": FORMAT, "cameras": [c.to_dict() for c in cameras]}
        try:
            return write_manifest(p, data, validate=validate)
        except ScanError as e:
            raise CalibrationError(str(e)) from None
    raw = _read(p)
    out = update_cameras_text(raw, cameras, str(p))
    return _write(p, raw, out, validate)


def _read(p: Path) -> str:
    try:
        return p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise CalibrationError(f"{p}: not UTF-8 text") from None
    except OSError as e:
        raise CalibrationError(f"{p}: cannot read: {e.strerror or e}") from None


def _write(p: Path, raw: str, out: str, validate: bool) -> Path:
    if validate:
        try:
            validate_manifest(tomllib.loads(out), p)
        except ScanError as e:
            raise CalibrationError(str(e)) from None
    if out == raw:
        return p
    return atomic_write_bytes(p, out.encode("utf-8"))


def _edit_existing(path: str | os.PathLike[str], edit: Callable[[str, str], str], validate: bool) -> Path:
    """Apply ``edit(text, where)`` to an existing manifest (a ``scan.toml`` or its folder) and
    write the result in place (:func:`_write`)."""
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_NAME
    if not p.is_file():
        raise CalibrationError(f"{p}: not found (a scan folder holds a {MANIFEST_NAME})")
    raw = _read(p)
    return _write(p, raw, edit(raw, str(p)), validate)


def set_table_text(text: str, table: str, values: Mapping[str, Any], where: str = MANIFEST_NAME) -> str:
    """The manifest text with the values of a top-level table set, other bytes kept.

    A key already in ``[table]`` gets its value replaced where it stands, a missing key
    is added after the table's last key, and a missing table is added before the first
    table (after the top-level keys).

    Raises
    ------
    CalibrationError
        Text that is not TOML, the table written inline (not editable in place), or a
        result that does not read back as written.
    """
    before, root, tables = _parse_editable(
        text, where, table, "written inline; use a [" + table + "] table to edit it in place")
    nl = _newline(text)
    vals = dict(values)
    t = next((t for t in tables if not t.array and t.name == (table,)), None)
    if t is None:
        block = dumps_toml({table: vals}).replace("\n", nl)
        pos = tables[0].start if tables else len(text)
        out = text[:pos] + block.lstrip("\r\n") + nl + text[pos:] if tables else (
            text + ("" if text.endswith("\n") or not text else nl) + nl + block)
    else:
        present = {kv.key: kv for kv in t.items}
        edits, extra = [], []
        for k, v in vals.items():
            kv = present.get((k,))
            if kv is None:
                extra.append(f"{k} = {_value_text(v, nl)}{nl}")
            else:
                edits.append((kv.value_start, kv.value_end, _value_text(v, nl)))
        if extra:
            end = _table_body_end(t)
            pre = "" if end == 0 or text[end - 1] == "\n" else nl
            edits.append((end, end, pre + "".join(extra)))
        out = _apply(text, edits)
    after = tomllib.loads(out)
    want = {**before.get(table, {}), **tomllib.loads(dumps_toml({table: vals}))[table]}
    if after.get(table) != want or {k: v for k, v in after.items() if k != table} != {
            k: v for k, v in before.items() if k != table}:
        raise CalibrationError(f"{where}: internal error: the edited [{table}] does not read back as written")
    return out


def set_medium_text(text: str, medium: Mapping[str, float], where: str = MANIFEST_NAME) -> str:
    """The manifest text with ``[medium]`` values set (``sigma_t``, ``albedo``, ``g``), other bytes kept."""
    return set_table_text(text, "medium", {k: float(v) for k, v in medium.items()}, where)


def set_medium(path: str | os.PathLike[str], medium: Mapping[str, float], *, validate: bool = True) -> Path:
    """Set ``[medium]`` values of an existing scan manifest in place (see :func:`set_medium_text`).

    Raises
    ------
    CalibrationError
        Missing or invalid manifest, or an invalid result (naming the key).
    """
    return _edit_existing(path, lambda raw, where: set_medium_text(raw, medium, where), validate)


def update_rig(path: str | os.PathLike[str], cameras: Sequence[Camera], tank: Mapping[str, Any] | None,
               record: CalibrationRecord | None = None) -> Path:
    """Write calibrated cameras, the ``[tank]`` they were fitted through and their covariance
    into a scan: ``record`` goes to ``calibration.toml`` beside the manifest, which points at
    it (``[calibration] covariance``); the manifest is edited in place.

    Parameters
    ----------
    path : path-like
        The ``scan.toml``, or its folder (a missing manifest is written new).
    cameras : sequence of Camera
        The cameras, each with the ``wall`` it was fitted through (None: straight rays).
    tank : mapping or None
        The ``[tank]`` values they were fitted through; None: fitted without a tank.
    record : CalibrationRecord, optional
        The covariance and per-image errors (:mod:`scatterscan.io.calibration`).

    Returns
    -------
    Path
        The manifest written.

    Raises
    ------
    CalibrationError
        Cameras fitted without the wall into a scan with a ``[tank]`` (its reconstruction
        would refract their rays a second time), cameras whose walls are not the ones the
        reconstruction would attach, or the errors of :func:`update_cameras`.
    """
    p = Path(path)
    if p.is_dir() or (not p.suffix and not p.exists()):
        p = p / MANIFEST_NAME
    raw = _read(p) if p.exists() else None
    try:
        existing = tomllib.loads(raw) if raw is not None else {}
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(" ".join(f"{p}: invalid TOML: {e}".split())) from None
    _refuse_mismatch(p, cameras, tank, existing)
    calibration = None
    if record is not None:
        calibration = p.parent / CALIBRATION_NAME
        p.parent.mkdir(parents=True, exist_ok=True)
        try:
            write_calibration(calibration, record)
        except (ScanError, OSError) as e:
            raise CalibrationError(str(e)) from None
    if raw is None:
        data = {"format": FORMAT, "cameras": [c.to_dict() for c in cameras]}
        if tank is not None:
            data["tank"] = dict(tank)
        if calibration is not None:
            data["calibration"] = {"covariance": CALIBRATION_NAME}
        p.parent.mkdir(parents=True, exist_ok=True)
        try:
            return write_manifest(p, data)
        except ScanError as e:
            raise CalibrationError(str(e)) from None
    out = update_cameras_text(raw, cameras, str(p))
    if tank is not None:
        out = set_table_text(out, "tank", dict(tank), str(p))
    if calibration is not None:
        out = set_table_text(out, "calibration", {"covariance": CALIBRATION_NAME}, str(p))
    return _write(p, raw, out, True)


def _refuse_mismatch(p: Path, cameras: Sequence[Camera], tank: Mapping[str, Any] | None,
                     data: Mapping[str, Any]) -> None:
    """Refuse cameras whose walls differ from those the scan's (or the new) ``[tank]`` gives."""
    target = tank if tank is not None else data.get("tank")
    try:
        walls = None if target is None else TankWalls.from_mapping(Tank.model_validate(target))
    except ValueError as e:
        raise CalibrationError(" ".join(f"{p}: tank: {e}".split())) from None
    problems = wall_problems(cameras, walls)
    if problems:
        fix = ("calibrate through the wall (leave out --no-wall)" if tank is None
               else "the cameras and [tank] must come from one calibration")
        raise CalibrationError(f"{p}: refusing to write cameras that do not match its [tank]: "
                               + "; ".join(problems) + f": {fix}")


def _camera_table(tables: list[_Table], before: Mapping[str, Any], camera: str, key: str, where: str
                  ) -> tuple[_Table, _Table | None, str]:
    """The ``[[cameras]]`` table named ``camera``, its ``[cameras.KEY]`` sub-table (the
    tables after it up to the next ``[[cameras]]`` belong to it) or None, and its key path."""
    arrays = [i for i, t in enumerate(tables) if t.array and t.name == ("cameras",)]
    for n, i in enumerate(arrays):
        if str(before["cameras"][n].get("name")) != camera:
            continue
        stop = arrays[n + 1] if n + 1 < len(arrays) else len(tables)
        sub = next((t for t in tables[i + 1:stop] if not t.array and t.name == ("cameras", key)), None)
        return tables[i], sub, f"cameras[{n}]"
    raise CalibrationError(f"{where}: no camera {camera!r} in [[cameras]]")


def set_camera_table_text(text: str, camera: str, key: str, values: Mapping[str, float],
                          where: str = MANIFEST_NAME) -> str:
    """The manifest text with the keys ``values`` of camera ``camera``'s table ``key`` set
    (its other keys kept; see the module doc); other bytes kept.

    Raises
    ------
    CalibrationError
        Text that is not TOML, cameras written inline, no such camera, or ``key`` written
        as dotted keys (``psf.core_px = ...``, not editable in place).
    """
    before, _, tables = _parse_editable(
        text, where, "cameras", "written as an inline array; use [[cameras]] tables to edit it in place")
    t, sub, loc = _camera_table(tables, before, camera, key, where)
    if any(kv.key[0] == key and len(kv.key) > 1 for kv in t.items):
        raise CalibrationError(f"{where}: {loc}.{key}: written as dotted keys; use an inline table "
                               f"({key} = {{...}}) to edit it in place")
    vals = {k: float(v) for k, v in values.items()}
    old = next(c for c in before["cameras"] if str(c.get("name")) == camera).get(key, {})
    merged = {**old, **vals}
    nl = _newline(text)
    inline = "{ " + ", ".join(f"{k} = {_value_text(v, nl)}" for k, v in merged.items()) + " }"
    kv = next((kv for kv in t.items if kv.key == (key,)), None)
    if kv is not None:
        edits = [(kv.value_start, kv.value_end, inline)]
    elif sub is not None:
        edits = _sub_table_edits(text, sub, vals)
    else:
        end = _table_body_end(t)
        edits = [(end, end, ("" if text[end - 1] == "\n" else nl) + f"{key} = {inline}{nl}")]
    out = _apply(text, edits)
    _verify_camera_table(before, out, camera, key, vals, where)
    return out


def _sub_table_edits(text: str, sub: _Table, vals: Mapping[str, float]) -> list[tuple[int, int, str]]:
    """Edits of a ``[cameras.KEY]`` sub-table: its values where they stand, the others
    added after its last key."""
    nl = _newline(text)
    present = {k.key: k for k in sub.items}
    edits = [(present[(k,)].value_start, present[(k,)].value_end, _value_text(v, nl))
             for k, v in vals.items() if (k,) in present]
    extra = "".join(f"{k} = {_value_text(v, nl)}{nl}" for k, v in vals.items() if (k,) not in present)
    if extra:
        end = _table_body_end(sub)
        edits.append((end, end, ("" if text[end - 1] == "\n" else nl) + extra))
    return edits


def _verify_camera_table(before: Mapping[str, Any], out: str, camera: str, key: str,
                         vals: Mapping[str, float], where: str) -> None:
    after = tomllib.loads(out)
    want = [dict(c) for c in before["cameras"]]
    for c in want:
        if str(c.get("name")) == camera:
            c[key] = {**c.get(key, {}), **vals}
    if after.get("cameras") != want or {k: v for k, v in after.items() if k != "cameras"} != {
            k: v for k, v in before.items() if k != "cameras"}:
        raise CalibrationError(f"{where}: internal error: the edited camera {camera!r} does not read back "
                               "as written")


def set_camera_table(path: str | os.PathLike[str], camera: str, key: str, values: Mapping[str, float],
                     *, validate: bool = True) -> Path:
    """Set camera ``camera``'s table ``key`` of an existing scan manifest in place
    (:func:`set_camera_table_text`).

    Raises
    ------
    CalibrationError
        Missing or invalid manifest, no such camera, or an invalid result (naming the key).
    """
    return _edit_existing(path, lambda raw, where: set_camera_table_text(raw, camera, key, values, where),
                          validate)


def set_camera_key_text(text: str, camera: str, key: str, value: Any, where: str = MANIFEST_NAME) -> str:
    """The manifest text with camera ``camera``'s ``key`` set to ``value``: replaced where
    it stands, or added after the table's last key; other bytes kept. The input is not
    validated.

    Raises
    ------
    CalibrationError
        Text that is not TOML, ``cameras`` given as an inline array, or no camera of that name.
    """
    before, _, tables = _parse_editable(
        text, where, "cameras", "written as an inline array; use [[cameras]] tables to edit it in place")
    cams = list(before.get("cameras", []))
    names = [str(c.get("name")) for c in cams]
    if camera not in names:
        raise CalibrationError(f"{where}: no camera {camera!r} (cameras: {', '.join(names)})")
    t = [t for t in tables if t.array and t.name == ("cameras",)][names.index(camera)]
    nl = _newline(text)
    kv = next((kv for kv in t.items if kv.key == (key,)), None)
    if kv is not None:
        out = _apply(text, [(kv.value_start, kv.value_end, _value_text(value, nl))])
    else:
        end = _table_body_end(t)
        pre = "" if end == 0 or text[end - 1] == "\n" else nl
        out = _apply(text, [(end, end, f"{pre}{key} = {_value_text(value, nl)}{nl}")])
    want = {**before, "cameras": [dict(c, **{key: value}) if str(c.get("name")) == camera else c for c in cams]}
    if tomllib.loads(out) != want:
        raise CalibrationError(f"{where}: internal error: camera {camera!r} does not read back as written")
    return out
