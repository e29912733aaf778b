"""Small CSV inputs of the calibration commands (known board positions, measured beams,
mirror angles): ``#`` comment lines and blank lines skipped, cells stripped, errors that
name the file, the row and the column."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from .errors import CalibrationError

__all__ = ["read_csv", "number"]


def read_csv(path: str | Path, need: Sequence[str], header: str | None = None
             ) -> tuple[Path, list[dict[str, str]]]:
    """The rows of a CSV file as ``column -> stripped text``, checking the needed columns.

    ``header`` is the expected header shown in the messages (default: ``need``).

    Raises
    ------
    CalibrationError
        The file cannot be read, a needed column is missing, or there are no rows.
    """
    p = Path(path)
    shown = header or ",".join(need)
    try:
        text = p.read_text()
    except OSError as e:
        raise CalibrationError(f"{p}: cannot read: {e.strerror or e}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    cols = [c.strip() for c in (reader.fieldnames or [])]
    for c in need:
        if c not in cols:
            raise CalibrationError(f"{p}: missing column {c!r} (header {shown})")
    rows = [{(k or "").strip(): (v or "").strip() for k, v in r.items() if k is not None}
            for r in reader]
    if not rows:
        raise CalibrationError(f"{p}: no rows (header {shown})")
    return p, rows


def number(p: Path, i: int, row: Mapping[str, str], key: str) -> float:
    """The finite number in column ``key`` of row ``i`` (1-based line number)."""
    raw = row.get(key, "")
    try:
        v = float(raw)
    except ValueError:
        raise CalibrationError(f"{p}: row {i}: {key}: not a number: {raw!r}") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{p}: row {i}: {key}: must be finite, got {raw!r}")
    return v
