"""Many shots: in this process, in local worker processes, or on a Dask cluster.

A scan's shots are independent, so :func:`run_shots` hands them out one task per
shot and yields the results as they finish (:class:`RunSettings` says how):

* ``workers=1`` (default): one after another in this process;
* ``workers=N``: a local Dask ``LocalCluster`` of N single-threaded worker processes;
* ``scheduler="tcp://host:8786"``: an existing Dask distributed cluster.

Each task loads only its own shot's images (memory stays bounded by the number of
workers, not the number of shots); the object masks are computed once and sent to
every worker. On a cluster the workers read the scan from a shared filesystem by
default; with ``transfer=True`` the client reads each shot's files and sends them
with the task, for workers that cannot see the scan folder (see
``docs/performance.md``).

:func:`reconstruct_scan` writes the results folder: every finished shot is appended
to ``OUT/journal.jsonl`` at once (one JSON line,
flushed to disk), and ``points.csv``, ``points.ply`` and ``report.json`` are
rewritten from it at least every ``flush_s`` seconds and at the end, also when
the run is interrupted. ``resume=True`` reads the journal, keeps every shot in it
and computes only the others; the result equals an uninterrupted run. The
journal's first line records the scan manifest's hash and the settings: resuming
with another scan or other settings is refused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..detect.mask import ObjectMasks, scan_masks
from ..io.report import ScanReport, ShotReport
from ..io.results import PointRow, to_jsonable, write_results
from ..io.scan import Scan, ScanError, load_scan
from ..medium.shot import combine_medium
from ..shot.path import ShotResult, reconstruct_shot
from ..shot.settings import ReconstructSettings

__all__ = ["JOURNAL_NAME", "RunSettings", "ScanResult", "collect", "read_journal", "reconstruct_scan",
           "run_shots", "shot_payload", "shot_task", "shot_task_transfer"]

log = logging.getLogger(__name__)

#: Name of the per-shot journal in a results folder.
JOURNAL_NAME = "journal.jsonl"
JOURNAL_FORMAT = "scatterscan-journal/2"
#: ``points.csv``'s extra columns (``sigma_cal_mm`` too when the scan carries a calibration
#: covariance, and ``beam``, last, when it has shots of several beams).
EXTRA_COLUMNS = ["disagreement_mm", "sigma_mm", "sigma_stat_mm", "sigma_model_mm", "sigma_beam_mm"]
#: Shots in flight per worker thread (a new one is sent when one comes back).
SLOTS_PER_THREAD = 2.0
#: Seconds to wait for a ``--scheduler`` to answer.
CONNECT_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class RunSettings:
    """How a scan's shots are run.

    Attributes
    ----------
    workers : int
        Local worker processes (1: run in this process).
    scheduler : str, optional
        Address of a running Dask scheduler; overrides ``workers``.
    transfer : bool
        Send each shot's files with its task (workers without the scan folder).
    """

    workers: int = 1
    scheduler: str | None = None
    transfer: bool = False

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


@dataclass(frozen=True)
class ScanResult:
    """A reconstruction: ``points.csv``'s rows (one per shot and beam, in scan order), the
    report, and the cameras (``points.csv``'s ``u_``/``v_`` columns)."""

    rows: list[PointRow]
    report: ScanReport
    cameras: list[str]

    @property
    def extra_columns(self) -> list[str]:
        """``points.csv``'s extra columns."""
        cal = ["sigma_cal_mm"] if any("sigma_cal_mm" in r.extra for r in self.rows) else []
        return EXTRA_COLUMNS + cal + (["beam"] if any("beam" in r.extra for r in self.rows) else [])

    def write(self, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
        """Write ``points.csv``, ``points.ply`` and ``report.json`` into ``out_dir`` (created)."""
        return write_results(out_dir, self.rows, self.cameras, self.report, extra_columns=self.extra_columns)


def flat_rows(results: list[ShotResult]) -> list[PointRow]:
    """Shots' rows as ``points.csv`` rows: a multi-beam shot's rows in beam order; when the
    scan has multi-beam shots, every single-beam row gets ``beam = 1``."""
    multi = any(r.report.n_beams > 1 for r in results)
    out: list[PointRow] = []
    for res in results:
        for r in res.rows:
            if multi and "beam" not in r.extra:
                r = PointRow(r.shot, r.status, r.xyz, r.score, r.uv, {**r.extra, "beam": 1})
            out.append(r)
    return out


def collect(scan: Scan, settings: ReconstructSettings, masks: ObjectMasks,
            results: list[ShotResult]) -> ScanResult:
    """The scan's rows and report from its shots' results (in scan order)."""
    shots = [r.report for r in results]
    report = ScanReport(scan=str(scan.root.resolve()), settings=settings_dict(settings), masks=masks.info,
                        shots=shots,
                        medium_from_scan=combine_medium([s.medium_from_scan for s in shots
                                                         if s.medium_from_scan is not None]))
    return ScanResult(flat_rows(results), report, scan.camera_names)


def settings_dict(settings: ReconstructSettings) -> dict[str, Any]:
    """The settings as plain JSON data (``report.json``, the journal's header)."""
    return to_jsonable(asdict(settings))


# --------------------------------------------------------------- the journal
def _row_to_dict(row: PointRow) -> dict[str, Any]:
    return {"shot": row.shot, "status": row.status, "xyz": row.xyz, "score": row.score,
            "uv": {k: list(v) for k, v in row.uv.items()}, "extra": row.extra}


def _row_from_dict(d: dict[str, Any]) -> PointRow:
    xyz = None if d.get("xyz") is None else tuple(float(x) for x in d["xyz"])
    extra = {k: (float("nan") if v is None else v) for k, v in (d.get("extra") or {}).items()}
    return PointRow(str(d["shot"]), str(d["status"]), xyz,  # type: ignore[arg-type]
                    None if d.get("score") is None else float(d["score"]),
                    {k: (float(v[0]), float(v[1])) for k, v in (d.get("uv") or {}).items()},
                    extra)


def _header(scan: Scan, settings: ReconstructSettings) -> dict[str, Any]:
    digest = hashlib.sha256(scan.manifest_path.read_bytes()).hexdigest()
    return {"format": JOURNAL_FORMAT, "manifest_sha256": digest, "settings": settings_dict(settings)}


def _record(res: ShotResult) -> dict[str, Any]:
    return {"shot": res.report.shot, "rows": [_row_to_dict(r) for r in res.rows],
            "report": res.report.model_dump(mode="json")}


def read_journal(path: str | os.PathLike[str]) -> tuple[dict[str, Any] | None, dict[str, ShotResult]]:
    """Read ``journal.jsonl``: its header and the finished shots.

    A last line cut short by a crash is ignored (that shot is simply not finished).

    Returns
    -------
    header : dict or None
        The first line (None when the file is missing or empty).
    shots : dict
        ``shot id -> ShotResult`` in the order they finished.

    Raises
    ------
    ScanError
        A line other than the last is not valid JSON or not a shot's record, or the
        header is not a journal's.
    """
    p = Path(path)
    if not p.is_file():
        return None, {}
    lines = p.read_text(encoding="utf-8").split("\n")
    header: dict[str, Any] | None = None
    shots: dict[str, ShotResult] = {}
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i >= len(lines) - 2:  # the unfinished last line of an interrupted run
                log.warning("%s:%d: incomplete last line ignored", p, i + 1)
                break
            raise ScanError(f"{p}:{i + 1}: not a JSON line; remove the results folder "
                            "or run without --resume") from None
        if header is None:
            if rec.get("format") != JOURNAL_FORMAT:
                raise ScanError(f"{p}:1: not a {JOURNAL_FORMAT} journal (format {rec.get('format')!r}); "
                                "run without --resume")
            header = rec
            continue
        try:
            res = ShotResult([_row_from_dict(r) for r in rec["rows"]], ShotReport.model_validate(rec["report"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ScanError(f"{p}:{i + 1}: not a shot's record ({e}); run without --resume") from None
        shots[res.report.shot] = res
    return header, shots


def _line(rec: dict[str, Any]) -> str:
    return json.dumps(to_jsonable(rec), allow_nan=False, ensure_ascii=False) + "\n"


class Journal:
    """Append-only; opened on a fresh copy holding the header and the kept shots, so a
    line cut short by an earlier crash is gone before anything is appended."""

    def __init__(self, path: Path, header: dict[str, Any], kept: dict[str, ShotResult]):
        from ..fileutil import atomic_write_text

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, _line(header) + "".join(_line(_record(r)) for r in kept.values()))
        self._fh = open(path, "a", encoding="utf-8")  # noqa: SIM115

    def add(self, res: ShotResult) -> None:
        self._fh.write(_line(_record(res)))
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


# ------------------------------------------------------------------ the tasks
_SCAN_CACHE: dict[tuple[str, float], Scan] = {}


def _cached_scan(scan_dir: str) -> Scan:
    mp = Path(scan_dir) / "scan.toml"
    key = (str(mp), mp.stat().st_mtime if mp.exists() else 0.0)
    if key not in _SCAN_CACHE:
        _SCAN_CACHE.clear()
        _SCAN_CACHE[key] = load_scan(scan_dir)
    return _SCAN_CACHE[key]


def _error_result(scan: Scan | None, sid: str, e: BaseException) -> ShotResult:
    n = 1
    if scan is not None:
        try:
            n = scan.shot(sid).n_beams
        except Exception:  # noqa: BLE001 - the shot itself may be what failed
            n = 1
    rows = [PointRow(sid, "error")] if n == 1 else [PointRow(sid, "error", extra={"beam": k + 1})
                                                    for k in range(n)]
    return ShotResult(rows, ShotReport(shot=sid, status="error", reason=f"{type(e).__name__}: {e}", n_beams=n))


def shot_task(scan_dir: str, sid: str, masks: ObjectMasks, settings: ReconstructSettings,
              threads: int | None = None) -> ShotResult:
    """One shot on a worker: load the scan (cached per process) and reconstruct the shot.

    Never raises: any failure becomes an ``error`` row with its reason.
    """
    scan = None
    try:
        if threads:
            import numba

            numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        scan = _cached_scan(scan_dir)
        return reconstruct_shot(scan, sid, masks, settings)
    except Exception as e:  # noqa: BLE001 - a bad shot must not stop the batch
        return _error_result(scan, sid, e)


def shot_payload(scan: Scan, sid: str) -> dict[str, bytes]:
    """The files one shot needs, ``relative path -> bytes``: the manifest, the camera
    files (mask, background, foreground) and the shot's images (missing ones left out,
    which the worker reports as ``bad_image`` like a local run)."""
    root = scan.root
    paths = {scan.manifest_path.resolve()}
    for _loc, rel, must in scan.manifest.file_keys():
        if must:
            paths.add(scan.path(rel))
    for lst in scan.shot_files(sid).values():
        paths.update(p for p, _t in lst)
    out = {}
    for p in paths:
        if p.is_file():
            out[p.relative_to(root).as_posix()] = p.read_bytes()
    return out


def shot_task_transfer(payload: dict[str, bytes], sid: str, masks: ObjectMasks,
                       settings: ReconstructSettings, threads: int | None = None) -> ShotResult:
    """One shot from its files sent with the task (workers without the scan folder)."""
    tmp = tempfile.mkdtemp(prefix="scatterscan-shot-")
    try:
        for rel, data in payload.items():
            dest = Path(tmp, *rel.split("/")).resolve()
            if not dest.is_relative_to(Path(tmp).resolve()):
                return _error_result(None, sid, ValueError(f"payload path {rel!r} leaves the scan"))
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        return shot_task(tmp, sid, masks, settings, threads)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --------------------------------------------------------------- the runners
def _run_serial(scan: Scan, ids: list[str], masks: ObjectMasks, settings: ReconstructSettings
                ) -> Iterator[ShotResult]:
    for sid in ids:
        try:
            yield reconstruct_shot(scan, sid, masks, settings)
        except Exception as e:  # noqa: BLE001
            yield _error_result(scan, sid, e)


def _run_dask(scan: Scan, ids: list[str], masks: ObjectMasks, settings: ReconstructSettings,
              run: RunSettings) -> Iterator[ShotResult]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as e:  # pragma: no cover - a core dependency
        raise ScanError(f"--workers/--scheduler need dask distributed: {e}") from None
    cluster = None
    if run.scheduler:
        try:
            client = Client(run.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as e:
            raise ScanError(f"--scheduler {run.scheduler}: cannot connect: {e}") from None
        threads = None
    else:
        cluster = LocalCluster(n_workers=run.workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
        threads = max(1, (os.cpu_count() or 1) // run.workers)
    try:
        [masks_f] = client.scatter([masks], broadcast=True)
        n_slots = max(1, int(SLOTS_PER_THREAD * sum(client.nthreads().values())))
        pending = iter(ids)
        futures: dict[Any, str] = {}

        def submit(sid: str):
            key = f"shot-{sid}-{os.getpid()}"
            if run.transfer:
                f = client.submit(shot_task_transfer, shot_payload(scan, sid), sid, masks_f, settings, threads,
                                  key=key, retries=1, pure=False)
            else:
                f = client.submit(shot_task, str(scan.root), sid, masks_f, settings, threads,
                                  key=key, retries=1, pure=False)
            futures[f] = sid
            return f

        first = [submit(sid) for sid in itertools.islice(pending, n_slots)]
        ac = as_completed(first)
        for f in ac:  # bounded in flight: a new shot goes out when one comes back
            sid = futures.pop(f)
            try:
                res = f.result()
            except Exception as e:  # noqa: BLE001 - a lost worker, a serialisation error
                res = _error_result(scan, sid, e)
            nxt = next(pending, None)
            if nxt is not None:
                ac.add(submit(nxt))
            yield res
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_shots(scan: Scan, ids: list[str], masks: ObjectMasks, settings: ReconstructSettings,
              run: RunSettings = RunSettings()) -> Iterator[ShotResult]:
    """Reconstruct the shots ``ids`` of ``scan``, yielding each result as it finishes
    (serially in this process, or on Dask workers; see the module docstring)."""
    if run.workers > 1 or run.scheduler:
        return _run_dask(scan, ids, masks, settings, run)
    return _run_serial(scan, ids, masks, settings)


def _resumed(jpath: Path, header: dict[str, Any]) -> dict[str, ShotResult]:
    old_header, done = read_journal(jpath)
    if old_header is not None:
        for key in ("manifest_sha256", "settings"):
            if old_header.get(key) != header[key]:
                what = "another scan" if key == "manifest_sha256" else "other settings"
                raise ScanError(f"{jpath}: made from {what}; cannot resume (use a new "
                                "-o folder, or run without --resume to start over)")
    return done


def reconstruct_scan(scan_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                     settings: ReconstructSettings = ReconstructSettings(), run: RunSettings = RunSettings(), *,
                     resume: bool = False, flush_s: float = 2.0,
                     progress: Callable[[int, int], None] | None = None) -> ScanResult:
    """Reconstruct every shot of a scan into ``out_dir``: ``points.csv``, ``points.ply``,
    ``report.json`` and the journal (see the module docstring).

    Parameters
    ----------
    scan_dir, out_dir : path-like
        The scan folder and the results folder (created).
    settings : ReconstructSettings
    run : RunSettings
        Serially, on local workers or on a cluster.
    resume : bool
        Keep the shots finished in ``OUT/journal.jsonl`` and compute only the rest.
    flush_s : float
        The result files are rewritten at most this often (and always at the end).
    progress : callable, optional
        ``progress(done, total)`` after every shot.

    Returns
    -------
    ScanResult

    Raises
    ------
    ScanError
        Invalid scan, or ``resume`` with a journal of another scan or other settings.
    """
    scan = load_scan(scan_dir)
    out = Path(out_dir)
    jpath = out / JOURNAL_NAME
    header = _header(scan, settings)
    done = _resumed(jpath, header) if resume else {}
    masks = scan_masks(scan)
    ids = scan.shot_ids
    done = {sid: done[sid] for sid in ids if sid in done}
    todo = [sid for sid in ids if sid not in done]
    journal = Journal(jpath, header, done)

    def result() -> ScanResult:
        return collect(scan, settings, masks, [done[s] for s in ids if s in done])

    if resume and done:
        log.info("resuming: %d of %d shots already done", len(done), len(ids))
    if progress:
        progress(len(done), len(ids))
    it = run_shots(scan, todo, masks, settings, run)
    last = time.monotonic()
    try:
        for res in it:
            journal.add(res)
            done[res.report.shot] = res
            if time.monotonic() - last >= flush_s:
                result().write(out)
                last = time.monotonic()
            if progress:
                progress(len(done), len(ids))
    finally:
        journal.close()
        final = result()
        final.write(out)
        if hasattr(it, "close"):
            it.close()
    return final
