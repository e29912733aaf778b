"""The self-contained HTML report (``scatterscan report``)."""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory):
    from scatterscan.pipeline import reconstruct_scan
    from scatterscan.simulate.scenes import builtin_scene
    from scatterscan.simulate.writer import simulate_scan

    root = tmp_path_factory.mktemp("report")
    sim = simulate_scan(builtin_scene("white-plate", 256, 192, shots=2), root / "wp")
    out = root / "out"
    reconstruct_scan(sim.scan_dir, out)
    return out, sim.truth_csv


def _expected_imgs(out) -> int:
    rep = json.loads((out / "report.json").read_text())
    n = 1  # the 3D scatter
    for s in rep["shots"]:
        n += len(s.get("trails", {})) if s.get("status") == "ok" else 0
        n += 1 if (s.get("estimate") or {}).get("t_grid") else 0
    return n


def test_report_html(reconstructed):
    from scatterscan.report.html import write_report_html

    out, truth = reconstructed
    rep = json.loads((out / "report.json").read_text())
    assert [s["status"] for s in rep["shots"]] == ["ok", "ok"]
    p = write_report_html(out, truth=truth)
    assert p == out / "report.html" and p.is_file()
    text = p.read_text(encoding="utf-8")
    # 3D scatter + per shot: 2 cameras + chi2 curve
    assert text.count("<img") == _expected_imgs(out) == 1 + 2 * (2 + 1)
    assert text.count('src="data:image/png;base64,') == text.count("<img")
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script" not in text
    assert "Errors against the ground truth" in text
    table = re.search(r"<table class='errors'>.*?</table>", text, re.S).group(0)
    for shot in ("p01", "p02", "median", "max"):
        assert f">{shot}<" in table
    assert "2D front (px)" in table and "2D side (px)" in table
    assert "white-plate" in text
    assert p.stat().st_size < 3_000_000


def test_report_without_truth(reconstructed):
    from scatterscan.report.html import render_report_html

    out, _ = reconstructed
    text = render_report_html(out)
    assert "Errors against the ground truth" not in text
    assert text.count("<img") == _expected_imgs(out)


def test_report_errors(tmp_path, reconstructed):
    from scatterscan.report.html import write_report_html

    with pytest.raises(OSError, match="report.json|no such results folder"):
        write_report_html(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(OSError, match="report.json"):
        write_report_html(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "report.json").write_text("{not json")
    with pytest.raises(ValueError, match="report.json"):
        write_report_html(bad)
    # a report whose scan folder is gone
    out, _ = reconstructed
    gone = tmp_path / "gone"
    gone.mkdir()
    rep = json.loads((out / "report.json").read_text())
    rep["scan"] = str(tmp_path / "no-scan")
    (gone / "report.json").write_text(json.dumps(rep))
    (gone / "points.csv").write_text((out / "points.csv").read_text())
    with pytest.raises((OSError, ValueError), match="no-scan"):
        write_report_html(gone)


def test_cli_report(reconstructed, tmp_path):
    from scatterscan.cli import app

    out, truth = reconstructed
    runner = CliRunner()
    r = runner.invoke(app, ["report", str(out), "--truth", str(truth)])
    assert r.exit_code == 0, r.output
    assert (out / "report.html").is_file()
    r = runner.invoke(app, ["report", str(tmp_path / "missing")])
    assert r.exit_code == 2
    assert "missing" in r.output
