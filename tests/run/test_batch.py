"""Many shots: journal, --resume, local and Dask-cluster runs equal the serial run."""

from __future__ import annotations

import shutil

import pytest

import scatterscan.run.batch as batch
from scatterscan.io.report import read_report
from scatterscan.io.scan import ScanError
from scatterscan.run.batch import JOURNAL_NAME, RunSettings, read_journal, reconstruct_scan
from scatterscan.shot import ReconstructSettings


@pytest.fixture(scope="module")
def tiny_scan(tmp_path_factory):
    """A 320 x 240 white-plate scan with 2 shots: the batch machinery, not accuracy."""
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    scan = tmp_path_factory.mktemp("tiny") / "wp"
    simulate_scan(builtin_scene("white-plate", 320, 240, shots=2), scan, seed=0)
    return scan


@pytest.fixture(scope="module")
def serial(tiny_scan, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "out"
    res = reconstruct_scan(tiny_scan, out)
    assert [r.status for r in res.rows] == ["ok", "ok"]
    return out


def _copy(serial, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(serial, out)
    return out


def _points(out):
    return (out / "points.csv").read_text()


def _shots_without_timings(out):
    return [s.model_dump(exclude={"timings_s"}) for s in read_report(out / "report.json").shots]


def test_journal_holds_every_finished_shot(serial):
    header, shots = read_journal(serial / JOURNAL_NAME)
    assert header["format"] == "scatterscan-journal/2"
    assert list(shots) == ["p01", "p02"]
    assert all(row.status == "ok" for res in shots.values() for row in res.rows)


def test_resume_after_interrupt_equals_uninterrupted_run(tiny_scan, serial, tmp_path, monkeypatch):
    out = tmp_path / "out"

    def stop(done, total):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reconstruct_scan(tiny_scan, out, progress=stop)
    assert [ln.split(",")[0] for ln in _points(out).splitlines()[1:]] == ["p01"]

    calls = []
    real = batch.reconstruct_shot

    def counting(scan, sid, *a, **k):
        calls.append(sid)
        return real(scan, sid, *a, **k)

    monkeypatch.setattr(batch, "reconstruct_shot", counting)  # what the serial run calls per shot
    res = reconstruct_scan(tiny_scan, out, resume=True)
    assert calls == ["p02"]  # p01 was not recomputed
    assert [r.shot for r in res.rows] == ["p01", "p02"]
    assert _points(out) == _points(serial)
    assert _shots_without_timings(out) == _shots_without_timings(serial)

    calls.clear()
    reconstruct_scan(tiny_scan, out, resume=True)  # everything done: nothing to compute
    assert calls == []
    assert _points(out) == _points(serial)


def test_resume_ignores_a_cut_last_line(tiny_scan, serial, tmp_path):
    out = _copy(serial, tmp_path)
    j = out / JOURNAL_NAME
    lines = j.read_text().splitlines(keepends=True)
    j.write_text("".join(lines[:2]) + lines[2][: len(lines[2]) // 2])  # p02 cut mid-write
    _, shots = read_journal(j)
    assert list(shots) == ["p01"]
    reconstruct_scan(tiny_scan, out, resume=True)
    assert _points(out) == _points(serial)
    assert list(read_journal(j)[1]) == ["p01", "p02"]


def test_resume_refuses_other_settings_or_another_scan(tiny_scan, serial, tmp_path):
    out = _copy(serial, tmp_path)
    with pytest.raises(ScanError, match="made from other settings; cannot resume"):
        reconstruct_scan(tiny_scan, out, settings=ReconstructSettings(max_reduced_chi2=5.0),
                         resume=True)
    scan = tmp_path / "scan"
    shutil.copytree(tiny_scan, scan)
    with open(scan / "scan.toml", "a") as f:
        f.write("\n# edited\n")
    with pytest.raises(ScanError, match="made from another scan"):
        reconstruct_scan(scan, out, resume=True)


def test_resume_refuses_a_damaged_journal(tiny_scan, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / JOURNAL_NAME).write_text('{"format": "something-else"}\n')
    with pytest.raises(ScanError, match="not a scatterscan-journal/2 journal"):
        reconstruct_scan(tiny_scan, out, resume=True)
    (out / JOURNAL_NAME).write_text("garbage\n" + '{"x": 1}\n' * 3)
    with pytest.raises(ScanError, match=r"journal.jsonl:1: not a JSON line"):
        reconstruct_scan(tiny_scan, out, resume=True)


def test_bad_worker_count(tiny_scan, tmp_path):
    with pytest.raises(ValueError, match="workers"):
        reconstruct_scan(tiny_scan, tmp_path / "o", run=RunSettings(workers=0))


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    import logging

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=logging.ERROR) as c:
        yield c


@pytest.mark.parametrize("transfer", [False, True], ids=["shared-fs", "transfer"])
def test_dask_cluster_equals_serial(tiny_scan, serial, cluster, tmp_path, transfer):
    out = tmp_path / "out"
    res = reconstruct_scan(tiny_scan, out, run=RunSettings(scheduler=cluster.scheduler_address, transfer=transfer))
    assert [r.status for r in res.rows] == ["ok", "ok"]
    assert _points(out) == _points(serial)
    assert _shots_without_timings(out) == _shots_without_timings(serial)


def test_dask_refills_the_slots_one_by_one(tiny_scan, serial, cluster, tmp_path, monkeypatch):
    """With one shot in flight at a time every later shot goes out as one comes back."""
    monkeypatch.setattr(batch, "SLOTS_PER_THREAD", 0.1)
    out = tmp_path / "out"
    res = reconstruct_scan(tiny_scan, out, run=RunSettings(scheduler=cluster.scheduler_address))
    assert [r.shot for r in res.rows] == ["p01", "p02"]
    assert _points(out) == _points(serial)


def test_local_workers_equal_serial(tiny_scan, serial, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    reconstruct_scan(tiny_scan, out, run=RunSettings(workers=2))
    assert _points(out) == _points(serial)


def test_unreachable_scheduler_is_a_clear_error(tiny_scan, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(batch, "CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(ScanError, match="--scheduler tcp://127.0.0.1:1: cannot connect"):
        reconstruct_scan(tiny_scan, tmp_path / "o", run=RunSettings(scheduler="tcp://127.0.0.1:1"))
