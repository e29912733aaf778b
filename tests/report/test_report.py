"""The self-contained HTML report (``scatterscan report``) and the PLY view (``scatterscan view``)."""

from __future__ import annotations

import base64
import json
import logging
import re
import shutil

import pytest
from typer.testing import CliRunner


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory):
    from scatterscan.run.batch import reconstruct_scan
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    root = tmp_path_factory.mktemp("report")
    sim = simulate_scan(builtin_scene("white-plate", 256, 192, shots=2), root / "wp")
    out = root / "out"
    reconstruct_scan(sim.scan_dir, out)
    return out, sim.truth_csv


@pytest.fixture(scope="module")
def report_page(reconstructed, tmp_path_factory):
    """The report with the truth, written once; a copy that later tests cannot overwrite."""
    from scatterscan.report.html import write_report

    out, truth = reconstructed
    files = write_report(out, truth=truth)
    keep = tmp_path_factory.mktemp("page") / "report.html"
    shutil.copy(files.html, keep)
    return keep, keep.read_text(encoding="utf-8")


def _expected_imgs(out) -> int:
    """Per ok shot and camera: the image, the candidates, the profiles; per shot the score
    along the beam (χ² of the fit, or the paper's scores)."""
    from scatterscan.io.report import read_report

    n = 0
    for s in read_report(out / "report.json").shots:
        n += 3 * len(s.trails) if s.status == "ok" else 0
        n += 1 if s.estimate is not None and s.estimate.model in ("fit", "paper") else 0
    return n


def _n_ok(out) -> int:
    from scatterscan.io.results import read_points_csv

    return sum(r.ok for r in read_points_csv(out / "points.csv").rows)


def _no_external_reference(text: str) -> None:
    """No tag loads anything from elsewhere (the inline scripts' own text aside; the browser
    test checks that no request leaves the page at run time)."""
    assert not re.search(r"<script[^>]*\bsrc\s*=", text, re.I), "a script loaded from elsewhere"
    markup = re.sub(r"<script[^>]*>.*?</script>", "", text, flags=re.S | re.I)
    assert "<link" not in markup and "<iframe" not in markup
    assert not re.search(r"""\b(src|href)\s*=\s*["']?(https?:)?//""", markup, re.I), "an external URL"


def test_report_html(reconstructed, report_page):
    from scatterscan.io.report import read_report
    from scatterscan.report.interactive import PLOT_DIV_ID

    out, _ = reconstructed
    rep = read_report(out / "report.json")
    assert [s.status for s in rep.shots] == ["ok", "ok"]
    assert (out / "report.html").is_file()
    path, text = report_page
    # per shot: 2 cameras x (image, candidates, profiles) + the χ² curve
    assert text.count("<img") == _expected_imgs(out) == 2 * (2 * 3 + 1)
    assert text.count('src="data:image/png;base64,') == text.count("<img")
    for sid in ("p01", "p02"):
        for cam in ("front", "side"):
            for what in ("", " candidates", " profiles"):
                assert f'alt="shot {sid} camera {cam}{what}"' in text
        assert f'alt="shot {sid} chi2 along the beam"' in text
    _no_external_reference(text)
    # one interactive 3D view, with plotly.js inline (the only <script> with code of its size)
    assert text.count(f'id="{PLOT_DIV_ID}"') == 1
    scripts = re.findall(r"<script[^>]*>(.*?)</script>", text, re.S)
    assert max(len(s) for s in scripts) > 1_000_000 and "Plotly.newPlot" in text
    assert "Errors against the ground truth" in text
    table = re.search(r"<table class='errors'>.*?</table>", text, re.S).group(0)
    for shot in ("p01", "p02", "median", "max"):
        assert f">{shot}<" in table
    assert "2D front (px)" in table and "2D side (px)" in table
    assert "white-plate" in text and "href='#shot-p01'" in text
    assert path.stat().st_size < 10_000_000


@pytest.fixture(scope="module")
def paper_results(reconstructed):
    """The fixture's scan reconstructed with `--model paper` (fast)."""
    from scatterscan.run.batch import reconstruct_scan
    from scatterscan.shot import ReconstructSettings

    out, _ = reconstructed
    paper = out.parent / "paper"
    reconstruct_scan(out.parent / "wp", paper, settings=ReconstructSettings(model="paper"))
    return paper


def test_cli_report_png_paper_without_truth(paper_results, tmp_path):
    """`report --png DIR --json` of a `--model paper` result without the truth: candidates
    scored by eq. (12) (recomputed: the stored winners), the winner's best rays with the
    fitted 1/k curve, the score along the beam; the PNG files are the page's figures (plus
    a static 3D view)."""
    from scatterscan.cli import app
    from scatterscan.io.report import read_report

    out = paper_results
    rep = read_report(out / "report.json")
    assert all(s.status == "ok" and s.estimate.model == "paper" for s in rep.shots)
    png = tmp_path / "png"
    r = CliRunner().invoke(app, ["report", str(out), "--png", str(png), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    text = (out / "report.html").read_text(encoding="utf-8")
    assert info["report"] == str(out / "report.html") and info["bytes"] == len(text.encode())
    assert "Errors against the ground truth" not in text
    assert text.count("<img") == _expected_imgs(out) == 2 * (2 * 3 + 1)
    for sid in ("p01", "p02"):
        assert f'alt="shot {sid} score along the beam"' in text
        assert f'alt="shot {sid} camera side candidates"' in text
        assert f'alt="shot {sid} camera front profiles"' in text
    assert "recomputed winner differs" not in text
    files = sorted(png.iterdir())
    assert sorted(info["png"]) == [str(p) for p in files]
    assert len(files) == text.count("<img") + 1 and (png / "points3d.png").is_file()
    embedded = {base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', text)}
    on_disk = {p.read_bytes() for p in files if p.name != "points3d.png"}
    assert on_disk == embedded
    assert all(b.startswith(b"\x89PNG\r\n\x1a\n") for b in on_disk)
    assert {"p01_front_image.png", "p01_side_candidates.png", "p02_front_profiles.png",
            "p02_score.png"} <= {p.name for p in files}


def test_report_errors(tmp_path, reconstructed):
    from scatterscan.cli import app
    from scatterscan.io.report import read_report
    from scatterscan.io.report import write_report as write_report_json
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
    rep = read_report(out / "report.json").model_copy(update={"scan": str(tmp_path / "no-scan")})
    write_report_json(gone / "report.json", rep)
    (gone / "points.csv").write_text((out / "points.csv").read_text())
    with pytest.raises((OSError, ValueError), match="no-scan"):
        write_report_html(gone)
    r = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert r.exit_code == 2
    assert "missing" in r.output


def test_reconstruct_report_flag(reconstructed, tmp_path, monkeypatch):
    """`reconstruct --report` writes the report of its output folder (stages stubbed: wiring only)."""
    import scatterscan.report.html
    import scatterscan.run.batch
    from scatterscan.cli import app
    from scatterscan.io.results import read_points_csv

    out, _ = reconstructed
    calls = []
    rows = read_points_csv(out / "points.csv").rows

    class _Res:
        def __init__(self):
            self.rows = rows

    monkeypatch.setattr(scatterscan.run.batch, "reconstruct_scan", lambda *a, **k: _Res())

    def fake_write_report(results, truth=None, *, png_dir=None, progress=None):
        calls.append((results, truth, png_dir))
        progress(1, 1)
        return scatterscan.report.html.ReportFiles(out / "report.html")

    monkeypatch.setattr(scatterscan.report.html, "write_report", fake_write_report)
    dst = tmp_path / "res"
    r = CliRunner().invoke(app, ["reconstruct", str(tmp_path / "scan"), "-o", str(dst), "--report",
                                 "--json"])
    assert r.exit_code == 0, r.output
    assert calls == [(dst, None, None)]
    assert json.loads(r.stdout)["report"] == str(out / "report.html")
    calls.clear()
    r = CliRunner().invoke(app, ["reconstruct", str(tmp_path / "scan"), "-o", str(dst), "--quiet"])
    assert r.exit_code == 0 and calls == []


@pytest.fixture
def restore_logger():
    logger = logging.getLogger("scatterscan")
    level, handlers = logger.level, list(logger.handlers)
    yield logger
    logger.setLevel(level)
    for h in list(logger.handlers):
        if h not in handlers:
            logger.removeHandler(h)


def test_view(reconstructed, tmp_path, monkeypatch, restore_logger):
    """`view PLY`: a self-contained page with every point; a browser only with a display."""
    import webbrowser

    from scatterscan.cli import app
    from scatterscan.report.interactive import ply_figure

    out, _ = reconstructed
    opened = []
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: opened.append(url) or True)
    runner = CliRunner()
    page = tmp_path / "view.html"
    r = runner.invoke(app, ["--log-level", "debug", "view", str(out / "points.ply"), "--output",
                            str(page), "--no-open", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == {"view": str(page), "opened": False} and opened == []
    assert restore_logger.level == logging.DEBUG and "as a 3D view" in r.stderr
    text = page.read_text(encoding="utf-8")
    _no_external_reference(text)
    assert "Plotly.newPlot" in text
    fig = ply_figure(out / "points.ply")
    pts = [t for t in fig.data if t.meta == "reconstructed"]
    assert len(pts) == 1 and len(pts[0].x) == _n_ok(out) == 2
    assert {t.meta for t in fig.data} >= {"tank", "camera front", "camera side"}  # from report.json
    # no display: written to a temporary file, never opened
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    r = runner.invoke(app, ["view", str(out / "points.ply")])
    assert r.exit_code == 0, r.output
    assert opened == [] and list(tmp_path.glob("scatterscan-view-points-*.html"))
    # a display: opened (webbrowser is stubbed above)
    monkeypatch.setenv("DISPLAY", ":99")
    r = runner.invoke(app, ["view", str(out / "points.ply"), "-o", str(page), "--quiet"])
    assert r.exit_code == 0 and opened == [page.resolve().as_uri()] and r.stdout == ""
    # bad input, bad level
    (tmp_path / "bad.ply").write_text("not a ply")
    r = runner.invoke(app, ["view", str(tmp_path / "bad.ply"), "--no-open"])
    assert r.exit_code == 2 and "bad.ply" in r.output
    r = runner.invoke(app, ["--log-level", "loud", "view", str(out / "points.ply"), "--no-open"])
    assert r.exit_code == 2 and "--log-level" in r.output


def _browser():
    """The system chromium and Playwright, or a skip with the reason."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no `chromium` on PATH (Debian: apt-get install chromium; .ci/run installs it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the `playwright` package is not installed (pip install -e '.[test]')")
    return exe, sync_playwright


def test_report_in_headless_chromium(reconstructed, report_page, tmp_path):
    """The page in a real browser, offline: every figure decoded, the 3D view drawn with every
    point, no console error, no request leaving the file."""
    from scatterscan.report.interactive import PLOT_DIV_ID

    exe, sync_playwright = _browser()
    out, _ = reconstructed
    path, text = report_page
    errors, requests = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True,
                                    args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            page.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))

            def route(r):
                if not r.request.url.startswith(("file:", "data:")):
                    requests.append(r.request.url)
                    return r.abort()
                return r.continue_()

            page.route("**/*", route)
            page.goto(path.as_uri(), wait_until="load")
            page.wait_for_function(
                f"() => {{ const d = document.getElementById('{PLOT_DIV_ID}');"
                " return d && d._fullLayout && d.querySelector('canvas') !== null; }", timeout=30_000)
            imgs = page.evaluate("() => Array.from(document.images).map(i => [i.complete, i.naturalWidth])")
            n_points = page.evaluate(
                f"() => document.getElementById('{PLOT_DIV_ID}').data"
                ".filter(t => t.meta === 'reconstructed').map(t => t.x.length)")
            has_plot = page.evaluate(
                f"() => document.getElementById('{PLOT_DIV_ID}').classList.contains('js-plotly-plot')")
            page.locator(f"#{PLOT_DIV_ID}").scroll_into_view_if_needed()
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot))
        finally:
            browser.close()
    assert len(imgs) == text.count("<img") == _expected_imgs(out)
    assert all(c and w > 0 for c, w in imgs), imgs
    assert has_plot and n_points == [_n_ok(out)]
    assert errors == [] and requests == []
    assert shot.stat().st_size > 10_000
