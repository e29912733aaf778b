"""Command-line interface: ``scatterscan simulate | reconstruct | evaluate | report | view | demo``.

Thin: every command parses its options and calls the Python API. Errors in the
input are one line on stderr and exit code 2; a reconstruction where some shot
failed exits 1. ``--log-level`` (before the command) sets the level of the
``scatterscan`` logger, whose records go to stderr through Rich.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

if TYPE_CHECKING:  # pragma: no cover
    from ..report.html import ReportFiles

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="3D points on occluded surfaces from scattered laser light.")
err = Console(stderr=True)
out = Console()


_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
_log_handler: logging.Handler | None = None


@app.callback()
def _main(
    log_level: Annotated[str, typer.Option(
        "--log-level", help="Level of the `scatterscan` logger on stderr: "
        "DEBUG, INFO, WARNING, ERROR or CRITICAL.")] = "WARNING",
) -> None:
    global _log_handler
    level = log_level.strip().upper()
    if level not in _LOG_LEVELS:
        _fail(f"--log-level: must be one of {', '.join(_LOG_LEVELS)}, got {log_level!r}")
    from rich.logging import RichHandler

    logger = logging.getLogger("scatterscan")
    if _log_handler is not None:
        logger.removeHandler(_log_handler)
    _log_handler = RichHandler(console=err, show_path=False, markup=False, rich_tracebacks=False)
    logger.addHandler(_log_handler)
    logger.setLevel(level)


def _fail(msg: str, code: int = 2) -> None:
    err.print("error: " + msg, style="bold red", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _progress(quiet: bool) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err, disable=quiet, transient=False)


def _parse_resolution(res: str | None) -> tuple[int, int] | None:
    if res is None:
        return None
    m = re.fullmatch(r"(\d+)[xX](\d+)", res.strip())
    if not m:
        _fail(f"--resolution: expected WxH, e.g. 1024x768, got {res!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        _fail(f"--resolution: width and height must be positive, got {res!r}")
    return w, h


def _load_scene(scene: str, resolution, shots):
    from ..simulator.scene import SceneError, load_scene
    from ..simulator.scenes import BUILTIN_SCENES, builtin_scene

    w, h = resolution or (None, None)
    if scene in BUILTIN_SCENES:
        kw = {}
        if w:
            kw = dict(width=w, height=h)
        return builtin_scene(scene, shots=shots, **kw)
    p = Path(scene)
    if not p.exists():
        raise SceneError(f"{scene}: not a built-in scene ({', '.join(BUILTIN_SCENES)}) "
                         "and no such scene file")
    sc = load_scene(p)
    if w or shots:
        data = sc.model_dump()
        if w:
            for c in data["cameras"]:
                sx, sy = w / c["width"], h / c["height"]
                K = c["K"]
                K[0][0] *= sx
                K[0][1] *= sx
                K[0][2] = (K[0][2] + 0.5) * sx - 0.5
                K[1][1] *= sy
                K[1][2] = (K[1][2] + 0.5) * sy - 0.5
                c["width"], c["height"] = w, h
        if shots:
            data["shots"] = data["shots"][:shots]
        from ..simulator.scene import scene_from_dict

        sc = scene_from_dict(data, str(p))
    return sc


@app.command()
def simulate(
    scene: Annotated[str, typer.Argument(help="Built-in scene name or a scene TOML file.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Scan folder to write.")],
    resolution: Annotated[str | None, typer.Option(help="WxH, e.g. 4948x3280 (same field).")] = None,
    shots: Annotated[int | None, typer.Option(min=1, help="Only the first N shots.")] = None,
    noise: Annotated[bool, typer.Option("--noise/--no-noise", help="Photon + read noise.")] = True,
    bracket: Annotated[bool, typer.Option(help="Write 7-exposure brackets (16-bit).")] = False,
    seed: Annotated[int, typer.Option(help="Noise seed.")] = 0,
    known_beam: Annotated[bool, typer.Option(help="Write each shot's beam as `laser` "
                                             "(several beams: `lasers`).")] = False,
    double_scattering: Annotated[bool | None, typer.Option(
        "--double-scattering/--no-double-scattering", help="Also render light scattered twice in "
        "the medium (every 8th pixel, interpolated; slower), or leave it out; default: where it is "
        "at least 3 % of the halo on the pixels the fit would use, as the fit decides.")] = None,
    force: Annotated[bool, typer.Option(help="Replace an existing output folder.")] = False,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
    renderer: Annotated[str, typer.Option(help="'own' (our simulator) or 'mitsuba' (Mitsuba 3's "
                                          "light transport, extra [validation]; "
                                          "docs/mitsuba-renderer.md).")] = "own",
    spp: Annotated[int, typer.Option(min=1, help="--renderer mitsuba: camera paths per pixel.")] = 64,
    max_depth: Annotated[int, typer.Option(min=2, help="--renderer mitsuba: most interactions of "
                                           "the laser light.")] = 8,
) -> None:
    """Render a scene into a scan folder OUTPUT/ and its truth OUTPUT.truth.csv."""
    from ..simulator.mitsuba import MitsubaSettings, MitsubaUnavailable, TransportSettings
    from ..simulator.render import RenderSettings
    from ..simulator.scene import SceneError
    from ..simulator.writer import RENDERERS, simulate_scan

    if renderer not in RENDERERS:
        _fail(f"--renderer: must be one of {', '.join(RENDERERS)}, got {renderer!r}")
    res = _parse_resolution(resolution)
    try:
        sc = _load_scene(scene, res, shots)
        mitsuba = MitsubaSettings(TransportSettings(spp=spp, max_depth=max_depth, seed=seed))
        with _progress(quiet) as prog:
            task = prog.add_task(f"simulate {sc.name}", total=len(sc.shots) * len(sc.cameras))
            r = simulate_scan(sc, output, noise=noise, bracket=bracket, seed=seed, force=force,
                              known_beam=known_beam,
                              settings=RenderSettings(double_scattering="auto" if double_scattering is None
                                                      else double_scattering),
                              progress=lambda stage, d, t: prog.update(task, completed=d),
                              renderer=renderer, mitsuba=mitsuba)
    except MitsubaUnavailable as e:
        _fail(f"--renderer mitsuba: {e}")
    except SceneError as e:
        _fail(str(e))
    except ValueError as e:
        _fail(f"{scene}: {e}")
    if not quiet:
        out.print(f"wrote {r.scan_dir} and {r.truth_csv}")


@app.command()
def reconstruct(
    scan: Annotated[Path, typer.Argument(help="Scan folder (with scan.toml).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Results folder.")],
    model: Annotated[str, typer.Option(help="Estimator: 'fit' (default) or 'paper'.")] = "fit",
    falloff: Annotated[str, typer.Option(help="Fall-off law of --model paper: '1/k' (the paper's, "
                                         "default) or 'exact' (the single-scattering halo of each "
                                         "view ray between the tank walls).")] = "1/k",
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    html_report: Annotated[bool, typer.Option("--report", help="Also write OUTPUT/report.html "
                                              "(as `scatterscan report OUTPUT`).")] = False,
    workers: Annotated[int, typer.Option(min=1, help="Shots in parallel in N local worker "
                                         "processes (a Dask LocalCluster).")] = 1,
    scheduler: Annotated[str | None, typer.Option(help="Run the shots on the Dask cluster at "
                                                  "this address, e.g. tcp://head:8786.")] = None,
    transfer: Annotated[bool, typer.Option(help="Send each shot's files with its task (cluster "
                                           "workers that cannot see the scan folder).")] = False,
    resume: Annotated[bool, typer.Option(help="Keep the shots already finished in "
                                         "OUTPUT/journal.jsonl; compute the rest.")] = False,
    refraction: Annotated[bool, typer.Option(help="Refract view rays through the tank walls "
                                             "(Snell's law, the manifest's [tank]); "
                                             "--no-refraction assumes straight rays.")] = True,
    double_scattering: Annotated[bool | None, typer.Option(
        "--double-scattering/--no-double-scattering", help="--model fit: add light scattered twice in "
        "the medium to the forward model, or leave it out; default: where it is at least the noise "
        "model's relative floor (3 %) of the halo, measured on each shot.")] = None,
    mirror: Annotated[bool, typer.Option(help="--model fit: where the incident and a reflected "
                                         "beam's trails cross in the object mask (mirror-like "
                                         "targets), take their crossing as the point; "
                                         "--no-mirror always fits the halo.")] = True,
    screen_depth: Annotated[bool, typer.Option(help="--model fit: where the masks' visual hull "
                                               "stands in for what hides the spot, fit each "
                                               "planar face's depth to its shadow on the halo; "
                                               "--no-screen-depth keeps the hull's faces.")] = True,
) -> None:
    """Find the occluded reflecting point of every shot: OUTPUT/points.csv, .ply, report.json."""
    from ..estimate.fit.types import FitSettings
    from ..estimate.paper.ratio import FALLOFFS, RatioSettings
    from ..io.scan import ScanError
    from ..run.batch import RunSettings, reconstruct_scan
    from ..shot.settings import MODELS, ReconstructSettings

    if model not in MODELS:
        _fail(f"--model: must be one of {', '.join(MODELS)}, got {model!r}")
    if falloff not in FALLOFFS:
        _fail(f"--falloff: must be one of {', '.join(FALLOFFS)}, got {falloff!r}")
    settings = ReconstructSettings(model=model, refraction=refraction, mirror=mirror,  # type: ignore[arg-type]
                                   screen_depth=screen_depth,
                                   ratio=RatioSettings(falloff=falloff),  # type: ignore[arg-type]
                                   fit=FitSettings(double_scattering="auto" if double_scattering is None
                                                   else double_scattering))
    try:
        with _progress(quiet) as prog:
            task = prog.add_task("reconstruct", total=None)
            res = reconstruct_scan(scan, output, settings, RunSettings(workers, scheduler, transfer), resume=resume,
                                   progress=lambda d, t: prog.update(task, completed=d, total=t))
    except ScanError as e:
        _fail(str(e))
    n_ok = sum(r.status == "ok" for r in res.rows)
    report_path = _write_report(output, None, None, quiet or json_out).html if html_report else None
    if json_out:
        summary = {"shots": len(res.rows), "ok": n_ok,
                   "failed": {r.key: r.status for r in res.rows if r.status != "ok"}}
        if report_path is not None:
            summary["report"] = str(report_path)
        out.print_json(json.dumps(summary))
    elif not quiet:
        out.print(f"{n_ok}/{len(res.rows)} shots ok -> {output}"
                  + (f" (report: {report_path})" if report_path is not None else ""))
        for r in res.rows:
            if r.status != "ok":
                err.print(f"  {r.key}: {r.status}", highlight=False, markup=False)
    raise typer.Exit(0 if n_ok == len(res.rows) else 1)


@app.command()
def evaluate(
    points: Annotated[Path, typer.Argument(help="OUT/points.csv")],
    truth: Annotated[Path, typer.Argument(help="NAME.truth.csv")],
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    surface: Annotated[Path | None, typer.Option(help="Mesh (PLY/OBJ) of the true surface; "
                                                 "default NAME.surface.ply beside the truth.")] = None,
) -> None:
    """Per-shot and summary errors (3D mm, 2D px per camera, distance to the surface)."""
    from ..evaluation import evaluate as _evaluate
    from ..evaluation import format_table
    from ..io.results import ResultsError

    try:
        res = _evaluate(points, truth, surface=surface)
    except (ResultsError, OSError, ValueError) as e:
        _fail(str(e))
    if json_out:
        out.print_json(res.model_dump_json())
    else:
        out.print(format_table(res))


def _write_report(results: Path, truth: Path | None, png: Path | None, quiet: bool) -> ReportFiles:
    """``write_report`` with a progress bar over the shots; input errors exit 2."""
    from ..report.html import write_report

    try:
        with _progress(quiet) as prog:
            task = prog.add_task("report", total=None)
            return write_report(results, truth, png_dir=png,
                                progress=lambda d, t: prog.update(task, completed=d, total=t))
    except (OSError, ValueError) as e:
        _fail(str(e))


@app.command()
def report(
    results: Annotated[Path, typer.Argument(help="Results folder of `reconstruct`.")],
    truth: Annotated[Path | None, typer.Option(help="NAME.truth.csv for the error table.")] = None,
    png: Annotated[Path | None, typer.Option("--png", help="Also write every figure as a PNG "
                                             "file into this folder.")] = None,
    quiet: Annotated[bool, typer.Option(help="No progress bar, no message.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the written files as JSON.")] = False,
) -> None:
    """Write RESULTS/report.html (self-contained, offline) with the figures of every shot."""
    files = _write_report(results, truth, png, quiet or json_out)
    if json_out:
        out.print_json(json.dumps({"report": str(files.html), "bytes": files.html.stat().st_size,
                                   "png": [str(p) for p in files.pngs]}))
    elif not quiet:
        out.print(f"wrote {files.html}" + (f" and {len(files.pngs)} PNG files in {png}" if png else ""),
                  markup=False, highlight=False)


def _display_available() -> bool:
    """Whether a browser window can be shown: always on macOS and Windows, else X11 / Wayland."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@app.command()
def view(
    ply: Annotated[Path, typer.Argument(help="A PLY file, e.g. OUT/points.ply.")],
    output: Annotated[Path | None, typer.Option("-o", "--output", help="HTML file to write "
                                                "(default: a temporary file).")] = None,
    open_browser: Annotated[bool, typer.Option("--open/--no-open", help="Open the page in a "
                                               "browser (only where a display is available).")] = True,
    quiet: Annotated[bool, typer.Option(help="No message.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the written file as JSON.")] = False,
) -> None:
    """Quick look: a self-contained interactive 3D view (HTML) of a PLY file's points."""
    import tempfile
    import webbrowser

    from ..report.interactive import write_ply_view

    if output is None:
        fd, name = tempfile.mkstemp(prefix=f"scatterscan-view-{ply.stem}-", suffix=".html")
        os.close(fd)
        output = Path(name)
    try:
        p = write_ply_view(ply, output)
    except (OSError, ValueError) as e:
        _fail(str(e))
    opened = bool(open_browser and _display_available()
                  and webbrowser.open(p.resolve().as_uri()))
    if json_out:
        out.print_json(json.dumps({"view": str(p), "opened": opened}))
    elif not quiet:
        out.print(f"wrote {p}" + (" (opened in the browser)" if opened else ""),
                  markup=False, highlight=False)


@app.command()
def demo(
    directory: Annotated[Path, typer.Option("-d", "--dir", help="Where to work.")] = Path("."),
    shots: Annotated[int | None, typer.Option(min=1, help="Only the first N shots.")] = None,
    quiet: Annotated[bool, typer.Option(help="No progress bars.")] = False,
) -> None:
    """Simulate `white-plate` into ./scatterscan-demo/, reconstruct it and evaluate it."""
    from ..evaluation import evaluate as _evaluate
    from ..evaluation import format_table
    from ..run.batch import reconstruct_scan
    from ..simulator.scenes import builtin_scene
    from ..simulator.writer import simulate_scan

    scan_dir = directory / "scatterscan-demo"
    res_dir = directory / "scatterscan-demo-results"
    sc = builtin_scene("white-plate", shots=shots)
    with _progress(quiet) as prog:
        task = prog.add_task("simulate white-plate", total=len(sc.shots) * len(sc.cameras))
        sim = simulate_scan(sc, scan_dir, force=True,
                            progress=lambda s, d, t: prog.update(task, completed=d))
        task2 = prog.add_task("reconstruct", total=len(sc.shots))
        reconstruct_scan(scan_dir, res_dir, progress=lambda d, t: prog.update(task2, completed=d, total=t))
    res = _evaluate(res_dir / "points.csv", sim.truth_csv)
    out.print(format_table(res))
    s = res.summary
    out.print(f"scan: {scan_dir}  results: {res_dir}  "
              f"median 3D error {s.median_3d_mm:.3f} mm over {s.n_ok}/{s.n} shots")


from .calibrate import calibrate_app  # noqa: E402 - registered after the commands above

app.add_typer(calibrate_app, name="calibrate")


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
