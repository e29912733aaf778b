"""``scatterscan calibrate cameras | beam | galvo | medium | psf | response`` (Typer, thin).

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
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import numpy as np
import typer
from rich.console import Console

from ..calibrate.errors import CalibrationError

if TYPE_CHECKING:
    from ..calibrate.psf import PSFCalibration

__all__ = ["calibrate_app"]

calibrate_app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                            help="Calibrate a rig: cameras, laser beams, a galvanometer, the medium, a lens's PSF,"
                                 " camera responses.")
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


def _rotvec(text: str) -> np.ndarray:
    """``"rx,ry,rz"`` (degrees, a rotation vector) -> R_wb."""
    import cv2

    v = _vec3(text, "--board-rotvec")
    return cv2.Rodrigues(np.radians(v))[0]


def _fit_wall(text: str):
    from ..calibrate.bundle import TankFreedom

    if text == "auto":
        return None
    parts = [p.strip() for p in text.split(",") if p.strip()]
    allowed = {"none", "offset", "thickness", "n_medium"}
    if not parts or any(p not in allowed for p in parts) or ("none" in parts and len(parts) > 1):
        _fail(f"--fit-wall: expected auto, none, or a list of offset, thickness, n_medium, got {text!r}")
    return TankFreedom(offsets="offset" in parts, thickness="thickness" in parts, n_medium="n_medium" in parts)


def _tank_of(path: Path, what: str):
    """The [tank] of a TOML file (a scan.toml or a file holding only [tank]), or None."""
    from ..calibrate.wall import TankWalls
    from ..io.scan import Tank

    f = path / "scan.toml" if path.is_dir() else path
    try:
        data = tomllib.loads(f.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CalibrationError(" ".join(f"{f}: cannot read {what}: {e}".split())) from None
    if "tank" not in data:
        return None
    try:
        return TankWalls.from_mapping(Tank.model_validate(data["tank"]))
    except ValueError as e:
        raise CalibrationError(" ".join(f"{f}: tank: {e}".split())) from None


def _world(world: str | None, origin: str | None, axes: str | None, rotvec: str | None):
    from ..calibrate.rig import WorldBoard

    if axes is not None and rotvec is not None:
        _fail("give --board-axes or --board-rotvec, not both")
    if world is None and origin is None and axes is None and rotvec is None:
        return None
    R_wb = _board_axes(axes) if axes else _rotvec(rotvec) if rotvec else np.eye(3)
    t_wb = _vec3(origin, "--board-origin") if origin else np.zeros(3)
    return WorldBoard(world, R_wb, t_wb)


def _choose_tank(scan: Path | None, tank_file: Path | None, no_wall: bool):
    """The tank to calibrate through: --tank's, else the target scan's; refuses mismatches."""
    target = _tank_of(scan, "the scan") if scan is not None and (scan / "scan.toml" if scan.is_dir()
                                                               else scan).exists() else None
    given = _tank_of(tank_file, "--tank") if tank_file is not None else None
    if tank_file is not None and given is None:
        raise CalibrationError(f"{tank_file}: --tank: no [tank] table in this file")
    if no_wall:
        if given is not None:
            _fail("--no-wall and --tank exclude each other")
        if target is not None:
            raise CalibrationError(f"{scan}: has a [tank]: cameras fitted without the wall would have their rays "
                                   "refracted a second time when it is reconstructed; calibrate through the wall "
                                   "(leave out --no-wall), or write them elsewhere with -o")
        return None
    if given is not None and target is not None and not given.same_as(target):
        raise CalibrationError(f"--tank {tank_file} differs from the [tank] of {scan}: leave out --tank to "
                               "calibrate through the scan's, or make them agree")
    return given if given is not None else target


def _known(positions: Path | None, orthographic: Path | None):
    from ..calibrate.orthographic import read_board_positions

    if positions is not None and orthographic is not None:
        _fail("--positions and --orthographic both give positions: use one")
    src = orthographic or positions
    return read_board_positions(src) if src is not None else {}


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
    world: Annotated[str | None, typer.Option(help="Image (file name) of the board that sets the world frame.")] = None,
    board_origin: Annotated[str | None, typer.Option(help="World X,Y,Z (mm) of that board's first corner.")] = None,
    board_axes: Annotated[str | None, typer.Option(help="World axes of the board's x,y, e.g. 'x,-z'.")] = None,
    board_rotvec: Annotated[str | None, typer.Option(
        help="That board's rotation RX,RY,RZ (degrees, a rotation vector): X_w = R X_b + origin.")] = None,
    positions: Annotated[Path | None, typer.Option(
        help="Known world poses of boards (CSV image,x,y,z[,rx,ry,rz]).")] = None,
    orthographic: Annotated[Path | None, typer.Option(
        help="Fit orthographic cameras from board images at known positions (CSV image,x,y,z[,rx,ry,rz]).")] = None,
    distance_mm: Annotated[float, typer.Option(help="Orthographic: camera plane distance, mm.")] = 4000.0,
    tank: Annotated[Path | None, typer.Option(
        help="A TOML with the \\[tank] to calibrate through (default: the --scan's).")] = None,
    no_wall: Annotated[bool, typer.Option("--no-wall", help="Straight rays: ignore the tank wall.")] = False,
    fit_wall: Annotated[str, typer.Option(
        help="Tank values to fit: auto (pinhole: offset; orthographic: none), none, or offset,thickness,n_medium."
    )] = "auto",
    max_wall_sigma_mm: Annotated[float, typer.Option(
        help="Largest standard deviation of a fitted wall offset or thickness, mm.")] = 0.5,
    air: Annotated[list[str] | None, typer.Option(
        help="Pinhole: boards in air for the intrinsics, NAME=FOLDER|GLOB (repeatable).")] = None,
    refine_intrinsics: Annotated[bool, typer.Option(help="With --air: refit the intrinsics through the wall.")] = False,
    skip_missing: Annotated[bool, typer.Option(help="Leave out images without a board.")] = False,
    min_images: Annotated[int, typer.Option(min=2, help="Fewest images with a board.")] = 4,
    fix_k3: Annotated[bool, typer.Option(help="Keep the distortion's k3 at 0.")] = False,
    scan: Annotated[Path | None, typer.Option(
        help="Write the cameras, \\[tank] and calibration.toml into SCAN (in place).")] = None,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Write \\[\\[cameras]] (and \\[tank]) to this TOML.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the errors as JSON.")] = False,
) -> None:
    """Calibrate cameras from board images, through the tank wall: intrinsics, pose, wall."""
    from dataclasses import replace

    from ..calibrate.bundle import WallLimits
    from ..calibrate.manifest_edit import update_rig
    from ..calibrate.rig import RigSettings, calibrate_cameras

    spec = _spec(board, cols, rows, square_mm, marker_mm, dictionary)
    world_board = _world(world, board_origin, board_axes, board_rotvec)
    freedom = _fit_wall(fit_wall)
    try:
        known = _known(positions, orthographic)
        sources = _camera_sources(images, name)
        air_sources = _camera_sources(list(air), None) if air else None
        walls = _choose_tank(scan, tank, no_wall)
        limits = replace(WallLimits(), offset_mm=max_wall_sigma_mm, thickness_mm=max_wall_sigma_mm)
        settings = RigSettings(model="orthographic" if orthographic is not None else "pinhole", tank=walls,
                               tank_free=freedom, limits=limits, fix_k3=fix_k3, refine_intrinsics=refine_intrinsics,
                               skip_missing=skip_missing,
                               min_images=min(min_images, 2) if orthographic is not None else min_images,
                               distance_mm=distance_mm)
        rig = calibrate_cameras(sources, spec, settings, known_poses=known, world=world_board, air=air_sources)
        cams = [r.camera for r in rig.cameras.values()]
        tank_values = rig.tank.to_dict() if rig.tank is not None else None
        written = []
        if scan is not None:
            written.append(str(update_rig(scan, cams, tank_values, rig.record())))
        if output is not None:
            from ..fileutil import atomic_write_text

            atomic_write_text(output, _cameras_toml(cams, tank_values))
            written.append(str(output))
    except (CalibrationError, OSError) as e:
        _fail(str(e))
    if json_out:
        _print_json({**rig.summary(), "written": written})
        return
    _print_rig(rig)
    if not written:
        typer.echo(_cameras_toml(cams, tank_values), nl=False)
    for w in written:
        typer.echo(f"wrote {w}")


def _cameras_toml(cams, tank_values) -> str:
    from ..io.scan import dumps_toml

    data: dict[str, Any] = {"cameras": [c.to_dict() for c in cams]}
    if tank_values is not None:
        data = {"tank": tank_values, **data}
    return dumps_toml(data)


def _print_rig(rig) -> None:
    for r in rig.cameras.values():
        wall = f", through the {r.extra['wall']} wall" if "wall" in r.extra else ", straight rays"
        typer.echo(f"{r.camera.name}: {r.camera.model}{wall}, RMS reprojection error {r.rms_px:.3f} px over "
                   f"{len(r.per_image_rms)} images" + (f" (skipped: {', '.join(r.skipped)})" if r.skipped else ""))
        for img, v in r.per_image_rms.items():
            typer.echo(f"  {img}: {v:.3f} px")
    b = rig.bundle
    for n in b.parameters:
        if n.startswith("tank."):
            typer.echo(f"  {n} = {rig.tank.value(n.split('.', 1)[1]):.4f} +- {b.sigma(n):.3g}")


@calibrate_app.command()
def beam(
    scan: Annotated[Path, typer.Argument(help="Scan folder with calibrated cameras.")],
    shot: Annotated[list[str] | None, typer.Option(help="Shot id (repeatable; default every shot).")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write the beams as CSV.")] = None,
    lasers: Annotated[Path | None, typer.Option(
        help="Write each shot's beam as [[shots]] laser entries with their covariance (TOML).")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Measure each calibration shot's 3D beam from two views (CSV shot,px,py,pz,dx,dy,dz,seen_mm,
    sigma_lateral_mm,sigma_angle_mrad)."""
    from ..calibrate.beam import beam_from_scan
    from ..fileutil import atomic_write_text
    from ..io.scan import ScanError, dumps_toml, load_scan

    try:
        ids = list(shot) if shot else load_scan(scan).shot_ids
        beams = {sid: beam_from_scan(scan, sid) for sid in ids}
    except (CalibrationError, ScanError) as e:
        _fail(str(e))
    rows = [{"shot": sid, **m.row()} for sid, m in beams.items()]
    buf = io.StringIO()
    w = csv.DictWriter(buf, list(rows[0]) if rows else ["shot"], lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    for path, text in ((output, buf.getvalue()),
                       (lasers, dumps_toml({"shots": [{"id": sid, "laser": m.laser()} for sid, m in beams.items()]}))):
        if path is not None:
            try:
                atomic_write_text(path, text)
            except OSError as e:
                _fail(f"{path}: cannot write: {e.strerror or e}")
    if json_out:
        _print_json([{**r, "covariance": beams[r["shot"]].covariance.tolist()} for r in rows])
    elif output is None:
        typer.echo(buf.getvalue(), nl=False)
    else:
        typer.echo(f"wrote {output} ({len(rows)} beams)")
    if lasers is not None and not json_out:
        typer.echo(f"wrote {lasers} ({len(rows)} laser entries)")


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
    """Fit the galvanometer model to shots with measured beams; make a sweep's `laser` entries
    (with each beam's covariance from the fit's)."""
    from ..calibrate.galvo import (
        GalvoModel,
        fit_galvo,
        fit_table,
        read_angles,
        read_covariance,
        read_galvo_shots,
        sweep_lasers,
    )
    from ..fileutil import atomic_write_text
    from ..io.scan import ScanError, dumps_toml, load_scan

    if (shots is None) == (model is None):
        _fail("give either a calibration shots CSV to fit, or --model with a fitted galvo")
    report: dict[str, Any] = {}
    try:
        if shots is not None:
            _, th, lines = read_galvo_shots(shots)
            fit = fit_galvo(th, lines, span_mm=span_mm)
            gm, cov = fit.model, fit.covariance
            report = {"rms_mm": fit.rms_mm, "angle_rms_deg": fit.angle_rms_deg,
                      "per_shot_mm": fit.per_shot_mm.tolist(), "galvo": gm.to_dict()}
            model_toml = dumps_toml({"galvo": gm.to_dict(), "fit": fit_table(fit)})
            if output is not None:
                atomic_write_text(output, model_toml)
        else:
            assert model is not None
            try:
                data = tomllib.loads(model.read_text())
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise CalibrationError(f"{model}: cannot read: {e}") from None
            if "galvo" not in data:
                raise CalibrationError(f"{model}: galvo: missing required table")
            gm = GalvoModel.from_dict(data["galvo"], f"{model}: galvo")
            cov = read_covariance(data.get("fit", {}), f"{model}: fit")
        if sweep is not None:
            ids, th_s = read_angles(sweep)
            box = None
            if scan is not None:
                s = load_scan(scan)
                if s.tank is not None:
                    box = (s.tank.min, s.tank.max)
            lasers = sweep_lasers(gm, th_s, box, cov)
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
            typer.echo(model_toml, nl=False)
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


@calibrate_app.command()
def psf(
    scan: Annotated[Path, typer.Argument(help="Scan folder whose camera's lens PSF to measure (written in place).")],
    camera: Annotated[str, typer.Option(help="The camera whose lens it is.")],
    image: Annotated[list[Path] | None, typer.Option(
        metavar="FILE", help="Image of a point source by that camera (repeat with --time for a bracket).")] = None,
    time: Annotated[list[float] | None, typer.Option(metavar="T", help="Exposure time of each --image, s.")] = None,
    shot: Annotated[str | None, typer.Option(
        help="Instead of --image: a shot of SCAN whose lit spot is seen in clear water or air.")] = None,
    tail_power: Annotated[float | None, typer.Option(help="Hold the tail's power at this value (> 1).")] = None,
    inner_px: Annotated[float | None, typer.Option(
        help="Radius holding the source, px (default: 6 x its rms width, at least 6).")] = None,
    max_chi2: Annotated[float, typer.Option(
        help="Largest reduced chi2 of the fitted tail (more: light around the source that is no tail).")] = 10.0,
    write: Annotated[bool, typer.Option(help="Write [[cameras]] psf into SCAN/scan.toml.")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Fit a camera lens's point-spread function (core, glare tail) to an image of a point source."""
    from ..calibrate.manifest_edit import set_camera_table
    from ..calibrate.psf import PSFFitSettings, calibrate_psf

    files = None
    if image:
        times = list(time) if time else [None] * len(image)
        if len(times) != len(image):
            _fail(f"--time: give one per --image ({len(image)} images, {len(times)} times)")
        files = list(zip(image, times, strict=True))
    elif time:
        _fail("--time: only with --image")
    try:
        settings = PSFFitSettings(tail_power=tail_power, inner_px=inner_px, max_chi2=max_chi2)
        cal = calibrate_psf(scan, camera, files, shot, settings)
        if write:
            set_camera_table(scan, camera, "psf", cal.psf.as_dict())
    except CalibrationError as e:
        _fail(str(e))
    if json_out:
        _print_json({"camera": camera, **cal.summary(), "written": write})
        return
    _echo_psf(camera, cal)
    if write:
        typer.echo(f"wrote [[cameras]] psf of {camera} in {Path(scan) / 'scan.toml' if Path(scan).is_dir() else scan}")


def _echo_psf(camera: str, cal: PSFCalibration) -> None:
    p, e = cal.psf, cal.errors
    typer.echo(f"{camera}: tail_fraction = {p.tail_fraction:.4g} +- {e['tail_fraction']:.2g}, tail_px = "
               f"{p.tail_px:.4g} +- {e['tail_px']:.2g}, tail_power = {p.tail_power:.4g} +- {e['tail_power']:.2g}; "
               f"core_px = {p.core_px:.3g} (with the source's own size: an upper bound)")
    typer.echo(f"  source at ({cal.centre[0]:.1f}, {cal.centre[1]:.1f}), rings {cal.inner_px:.0f}-"
               f"{cal.outer_px:.0f} px, reduced chi2 {cal.chi2:.2f}")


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
