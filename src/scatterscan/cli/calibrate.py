"""``scatterscan calibrate cameras | beam | galvo | medium | response`` (Typer, thin).

Every command parses its options and calls the Python API of
:mod:`scatterscan.calibrate`. Errors in the input are one line on stderr
(``error: ...`` naming the file, image or key) and exit code 2.
"""

from __future__ import annotations

import csv
import io
import json
import tomllib
from pathlib import Path
from typing import Annotated, Any, NoReturn

import numpy as np
import typer
from rich.console import Console

from ..calibrate.errors import CalibrationError

__all__ = ["calibrate_app"]

calibrate_app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                            help="Calibrate a rig: cameras, laser beams, a galvanometer, the medium, responses.")
_err = Console(stderr=True)


def _fail(msg: str, code: int = 2) -> NoReturn:
    _err.print("error: " + " ".join(str(msg).split()), style="bold red", markup=False, highlight=False,
               soft_wrap=True)
    raise typer.Exit(code)


def _vec3(text: str, opt: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")], dtype=np.float64)
    except ValueError:
        _fail(f"{opt}: expected three numbers X,Y,Z, got {text!r}")
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        _fail(f"{opt}: expected three finite numbers X,Y,Z, got {text!r}")
    return v


_AXES = {"x": 0, "y": 1, "z": 2}


def _board_axes(text: str) -> np.ndarray:
    """``"x,-z"``: the world directions of the board's x and y axes -> R_wb."""
    parts = [p.strip().lower() for p in text.split(",")]
    if len(parts) != 2 or any(p.lstrip("+-") not in _AXES for p in parts):
        _fail(f"--board-axes: expected two signed world axes like 'x,-z', got {text!r}")
    cols = []
    for p in parts:
        v = np.zeros(3)
        v[_AXES[p.lstrip("+-")]] = -1.0 if p.startswith("-") else 1.0
        cols.append(v)
    if abs(float(cols[0] @ cols[1])) > 0.5:
        _fail(f"--board-axes: the two axes must differ, got {text!r}")
    return np.stack([cols[0], cols[1], np.cross(cols[0], cols[1])], axis=-1)


def _spec(board: str, cols: int, rows: int, square_mm: float, marker_mm: float | None, dictionary: str):
    from ..calibrate.board import BoardSpec

    if board not in ("checkerboard", "charuco"):
        _fail(f"--board: must be 'checkerboard' or 'charuco', got {board!r}")
    try:
        return BoardSpec(board, cols, rows, square_mm, marker_mm, dictionary)  # type: ignore[arg-type]
    except ValueError as e:
        _fail(f"--board: {e}")


def _camera_sources(items: list[str], name: str | None) -> dict[str, list[Path]]:
    from ..calibrate.cameras import collect_images

    out: dict[str, list[Path]] = {}
    for i, item in enumerate(items):
        if "=" in item and not Path(item).exists():
            cam, src = item.split("=", 1)
        else:
            cam, src = (name if name and len(items) == 1 else f"cam{i}"), item
        if cam in out:
            _fail(f"IMAGES: camera {cam!r} given twice")
        out[cam] = collect_images(src)
    return out


def _print_json(data: Any) -> None:
    typer.echo(json.dumps(data, indent=2, default=float))


@calibrate_app.command()
def cameras(
    images: Annotated[list[str], typer.Argument(help="Board images: FOLDER or GLOB, or NAME=FOLDER|GLOB per camera.")],
    board: Annotated[str, typer.Option(help="Board kind: checkerboard or charuco.")] = "checkerboard",
    cols: Annotated[int, typer.Option(help="Squares along the board's x.")] = 9,
    rows: Annotated[int, typer.Option(help="Squares along the board's y.")] = 6,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Square side, mm.")] = 25.0,
    marker_mm: Annotated[float | None, typer.Option("--marker-mm", help="ChArUco marker side, mm.")] = None,
    dictionary: Annotated[str, typer.Option(help="ChArUco dictionary (cv2.aruco DICT_*).")] = "DICT_4X4_50",
    name: Annotated[str | None, typer.Option(help="Camera name (one camera given without NAME=).")] = None,
    world: Annotated[str | None, typer.Option(help="Image (file name) of the board on the tank floor.")] = None,
    board_origin: Annotated[str | None, typer.Option(help="World X,Y,Z (mm) of that board's first corner.")] = None,
    board_axes: Annotated[str | None, typer.Option(help="World axes of the board's x,y, e.g. 'x,-z'.")] = None,
    orthographic: Annotated[Path | None, typer.Option(
        help="Fit an orthographic camera from board images at known positions (CSV image,x,y,z[,rx,ry,rz]).")] = None,
    distance_mm: Annotated[float, typer.Option(help="Orthographic: camera plane distance, mm.")] = 4000.0,
    skip_missing: Annotated[bool, typer.Option(help="Leave out images without a board.")] = False,
    min_images: Annotated[int, typer.Option(min=2, help="Fewest images with a board.")] = 4,
    fix_k3: Annotated[bool, typer.Option(help="Keep the distortion's k3 at 0.")] = False,
    scan: Annotated[Path | None, typer.Option(help="Write the cameras into SCAN/scan.toml (in place).")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write [[cameras]] to this TOML.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the errors as JSON.")] = False,
) -> None:
    """Calibrate cameras from board images: intrinsics, distortion, pose in the world frame."""
    from ..calibrate.cameras import calibrate_rig
    from ..calibrate.manifest_edit import update_cameras
    from ..calibrate.orthographic import calibrate_orthographic, read_board_positions

    spec = _spec(board, cols, rows, square_mm, marker_mm, dictionary)
    b2w = None
    if board_origin is not None or board_axes is not None:
        R_wb = _board_axes(board_axes) if board_axes else np.eye(3)
        t_wb = _vec3(board_origin, "--board-origin") if board_origin else np.zeros(3)
        b2w = (R_wb, t_wb)
    try:
        sources = _camera_sources(images, name)
        if orthographic is not None:
            positions = read_board_positions(orthographic)
            results = {n: calibrate_orthographic(files, spec, positions, name=n, distance_mm=distance_mm,
                                                 skip_missing=skip_missing, min_images=min(min_images, 2))
                       for n, files in sources.items()}
        else:
            results = calibrate_rig({n: files for n, files in sources.items()}, spec, world_image=world,
                                    board_to_world=b2w, skip_missing=skip_missing, min_images=min_images,
                                    fix_k3=fix_k3)
        cams = [r.camera for r in results.values()]
        written = []
        if scan is not None:
            written.append(str(update_cameras(scan, cams)))
        if output is not None:
            from ..fileutil import atomic_write_text
            from ..io.scan import dumps_toml

            atomic_write_text(output, dumps_toml({"cameras": [c.to_dict() for c in cams]}))
            written.append(str(output))
    except (CalibrationError, OSError) as e:
        _fail(str(e))
    if json_out:
        _print_json({"cameras": [r.summary() for r in results.values()], "written": written})
        return
    for r in results.values():
        typer.echo(f"{r.camera.name}: {r.camera.model}, RMS reprojection error {r.rms_px:.3f} px over "
                   f"{len(r.per_image_rms)} images" + (f" (skipped: {', '.join(r.skipped)})" if r.skipped else ""))
        for img, v in r.per_image_rms.items():
            typer.echo(f"  {img}: {v:.3f} px")
        if "stereo_rms_mm" in r.extra:
            typer.echo(f"  stereo consistency with the first camera: {r.extra['stereo_rms_mm']:.3f} mm RMS")
    if not written:
        from ..io.scan import dumps_toml

        typer.echo(dumps_toml({"cameras": [c.to_dict() for c in cams]}), nl=False)
    for w in written:
        typer.echo(f"wrote {w}")


@calibrate_app.command()
def beam(
    scan: Annotated[Path, typer.Argument(help="Scan folder with calibrated cameras.")],
    shot: Annotated[list[str] | None, typer.Option(help="Shot id (repeatable; default every shot).")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write the beams as CSV.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Measure each calibration shot's 3D beam from two views (CSV shot,px,py,pz,dx,dy,dz,seen_mm)."""
    from ..calibrate.beam import beam_from_scan
    from ..io.scan import ScanError, load_scan

    try:
        ids = list(shot) if shot else load_scan(scan).shot_ids
        rows = []
        for sid in ids:
            m = beam_from_scan(scan, sid)
            rows.append({"shot": sid, **m.row()})
    except (CalibrationError, ScanError) as e:
        _fail(str(e))
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["shot", "px", "py", "pz", "dx", "dy", "dz", "seen_mm"], lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    if output is not None:
        from ..fileutil import atomic_write_text

        try:
            atomic_write_text(output, buf.getvalue())
        except OSError as e:
            _fail(f"{output}: cannot write: {e.strerror or e}")
    if json_out:
        _print_json(rows)
    elif output is None:
        typer.echo(buf.getvalue(), nl=False)
    else:
        typer.echo(f"wrote {output} ({len(rows)} beams)")


@calibrate_app.command()
def galvo(
    shots: Annotated[Path | None, typer.Argument(
        help="Calibration shots CSV: shot,theta1,theta2,px,py,pz,dx,dy,dz.")] = None,
    model: Annotated[Path | None, typer.Option(help="Use this fitted galvo TOML instead of fitting.")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write the fitted model (TOML).")] = None,
    sweep: Annotated[Path | None, typer.Option(help="Sweep CSV shot,theta1,theta2: write its laser entries.")] = None,
    sweep_out: Annotated[Path | None, typer.Option(help="Where the sweep's [[shots]] laser entries go (TOML).")] = None,
    scan: Annotated[Path | None, typer.Option(help="Move sweep origins to where beams enter this scan's tank.")] = None,
    span_mm: Annotated[float, typer.Option(help="Residual points this far apart on each beam, mm.")] = 300.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Fit the galvanometer model to shots with measured beams; make a sweep's `laser` entries."""
    from ..calibrate.galvo import GalvoModel, fit_galvo, read_angles, read_galvo_shots, sweep_lasers
    from ..fileutil import atomic_write_text
    from ..io.scan import ScanError, dumps_toml, load_scan

    if (shots is None) == (model is None):
        _fail("give either a calibration shots CSV to fit, or --model with a fitted galvo")
    report: dict[str, Any] = {}
    try:
        if shots is not None:
            _, th, lines = read_galvo_shots(shots)
            fit = fit_galvo(th, lines, span_mm=span_mm)
            gm = fit.model
            report = {"rms_mm": fit.rms_mm, "angle_rms_deg": fit.angle_rms_deg,
                      "per_shot_mm": fit.per_shot_mm.tolist(), "galvo": gm.to_dict()}
            if output is not None:
                atomic_write_text(output, dumps_toml({"galvo": gm.to_dict()}))
        else:
            assert model is not None
            try:
                data = tomllib.loads(model.read_text())
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise CalibrationError(f"{model}: cannot read: {e}") from None
            if "galvo" not in data:
                raise CalibrationError(f"{model}: galvo: missing required table")
            gm = GalvoModel.from_dict(data["galvo"], f"{model}: galvo")
        if sweep is not None:
            ids, th_s = read_angles(sweep)
            box = None
            if scan is not None:
                s = load_scan(scan)
                if s.tank is not None:
                    box = (s.tank.min, s.tank.max)
            lasers = sweep_lasers(gm, th_s, box)
            text = dumps_toml({"shots": [{"id": i, "laser": las} for i, las in zip(ids, lasers, strict=True)]})
            if sweep_out is not None:
                atomic_write_text(sweep_out, text)
            else:
                typer.echo(text, nl=False)
            report["sweep"] = [{"id": i, **las} for i, las in zip(ids, lasers, strict=True)]
    except (CalibrationError, ScanError, OSError) as e:
        _fail(str(e))
    if json_out:
        _print_json(report)
    elif shots is not None:
        typer.echo(f"galvo fit: {report['rms_mm']:.3f} mm RMS, {report['angle_rms_deg']:.4f} deg RMS")
        if output is None:
            typer.echo(dumps_toml({"galvo": gm.to_dict()}), nl=False)
        else:
            typer.echo(f"wrote {output}")


@calibrate_app.command()
def medium(
    scan: Annotated[Path, typer.Argument(help="Scan folder (calibrated cameras).")],
    shot: Annotated[str, typer.Option(help="Shot whose trail to use.")],
    estimate_g: Annotated[str, typer.Option(help="auto, yes or no.")] = "auto",
    shared_gain: Annotated[bool, typer.Option(help="One gain for all views (same sensor and exposure).")] = False,
    write: Annotated[bool, typer.Option(help="Write sigma_t (and g) into the scan's [medium].")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Estimate the medium's sigma_t (and g where the views allow) from a shot's trail."""
    from ..beam.line import laser_line
    from ..calibrate.beam import beam_from_scan, shot_radiance
    from ..calibrate.manifest_edit import set_medium
    from ..io.scan import ScanError, load_scan
    from ..medium.trail import MediumError, MediumFitSettings, estimate_medium
    from ..physics.medium import Medium

    modes = {"auto": "auto", "yes": True, "no": False}
    if estimate_g not in modes:
        _fail(f"--estimate-g: must be auto, yes or no, got {estimate_g!r}")
    try:
        s = load_scan(scan)
        if shot not in s.shot_ids:
            raise CalibrationError(f"{s.manifest_path}: no shot {shot!r} (shots: {', '.join(s.shot_ids)})")
        las = s.shot(shot).laser
        meas = beam_from_scan(scan, shot) if las is None else None
        line = laser_line(las) if las is not None else meas.line  # type: ignore[union-attr]
        images, masks = shot_radiance(s, shot)
        trails = {n: t for n, t in meas.trails.items() if n in images} if meas is not None else {}
        prior = Medium() if s.medium is None else Medium(Medium().sigma_t, s.medium.albedo, s.medium.g)
        box = (s.tank.min, s.tank.max) if s.tank is not None else None
        est = estimate_medium(images, {c.name: c for c in s.cameras()}, line, trails=trails or None,
                              masks=masks or None, box=box, prior=prior,
                              settings=MediumFitSettings(estimate_g=modes[estimate_g],  # type: ignore[arg-type]
                                                         shared_gain=shared_gain))
        if write:
            vals = {"sigma_t": est.sigma_t, "albedo": est.albedo, "g": est.g}
            set_medium(s.manifest_path, vals)
    except (CalibrationError, MediumError, ScanError) as e:
        _fail(str(e))
    if json_out:
        _print_json(est.summary())
        return
    typer.echo(f"sigma_t = {est.sigma_t:.4g} +- {est.sigma_t_std:.2g} /mm  (reduced chi2 {est.reduced_chi2:.2f}, "
               f"{est.n_slices} slices)")
    if est.g_estimated:
        typer.echo(f"g = {est.g:.3f} +- {est.g_std:.3f}")
    else:
        typer.echo(f"g = {est.g:.3f} (not estimated: {est.info.get('note', 'held')})")
    if write:
        typer.echo(f"wrote [medium] of {s.manifest_path}")


def _times(text: str | None) -> list[float]:
    if not text:
        return []
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        _fail(f"--times: expected exposure times in seconds like '1,2,4,8', got {text!r}")


@calibrate_app.command()
def response(
    scan: Annotated[Path, typer.Argument(help="Scan folder whose camera this is.")],
    camera: Annotated[str, typer.Option(help="The camera's name in scan.toml.")],
    bracket: Annotated[list[Path] | None, typer.Option(
        metavar="FILE", help="A file of the bracket of a static scene (repeat, in the order of --times).")] = None,
    times: Annotated[str | None, typer.Option(help="The bracket's exposure times, s: '1,2,4,8'.")] = None,
    shot: Annotated[str | None, typer.Option(help="Instead of --bracket: a calibration shot of the scan.")] = None,
    output: Annotated[str | None, typer.Option(
        "-o", "--output", help="The curve's path in the scan folder (default CAMERA_response.csv).")] = None,
    smoothness: Annotated[float, typer.Option(min=0.0, help="Weight of the curve's smoothness prior.")] = 1.0,
    write: Annotated[bool, typer.Option(help="Write the curve and set response = 'curve:FILE'.")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Recover a camera's response curve from an exposure bracket; store it in the scan."""
    from ..calibrate.response import calibrate_response
    from ..io.response import RecoverySettings

    try:
        cal = calibrate_response(scan, camera, files=list(bracket or []), times=_times(times), shot=shot,
                                 output=output, settings=RecoverySettings(smoothness=smoothness), write=write)
    except CalibrationError as e:
        _fail(str(e))
    if json_out:
        _print_json(cal.summary())
        return
    rec = cal.recovery
    typer.echo(f"{camera}: response from {rec.n_pixels} pixels, codes {rec.codes[0]}-{rec.codes[1]} well "
               f"exposed, RMS residual {rec.rms_log:.4f} (ln exposure)")
    for w in cal.warnings:
        _err.print("warning: " + w, markup=False, highlight=False, soft_wrap=True)
    for w in cal.written:
        typer.echo(f"wrote {w}")
