"""Calibrating a rig through the tank wall, end to end (issue 25): board images in, points out.

Usage::

    python benchmarks/bench_calibration.py [--work bench-calibration] [--resolution 1024x768]
        [--shots 12] [--renderers ours,mitsuba] [--spp 32] [--supersample 1] [--repeats 8]

For each rig of the issue -- ``white-plate-oblique`` (orthographic 4 m away, 20 deg off
the walls; every board at a known pose, a positions file) and ``white-plate-perspective``
(pinhole 1 m away, lens distortion; the world board's pose known, 45 deg to both
cameras, given by ``--board-rotvec``; the other boards' not) -- it

1. simulates the scan (``scatterscan simulate``, seed 0);
2. places the boards (``calibrate.synthetic.plan_boards``: the world board, 8 tilted
   boards per camera, and for the pinholes 4 boards both cameras see; an 11 x 8 board of
   22 mm squares) and renders them with each renderer: ``ours`` (our board renderer, its
   rays refracted by our wall model, noise 0.01 of the white) and ``mitsuba`` (Mitsuba 3
   behind a real dielectric tank wall in water, its refraction, ``--spp`` samples, the
   same noise added);
3. calibrates: ``scatterscan calibrate cameras ... --scan COPY`` through the scan's wall
   (the default; the pinholes with ``--fit-wall none --fix-k3``), and the wall ignored
   (``--no-wall -o``; today's method, written into a copy by the Python API because the
   command refuses it);
4. reconstructs and evaluates every copy with the ``scatterscan`` command line: the true
   cameras, calibrated through the wall, the wall ignored (reconstructed with the scan's
   ``[tank]``, as a user would, and with ``--no-refraction``);
5. measures the cameras themselves: their projection of 2000 medium points against the
   true cameras' (px), and the points triangulated from the true projections (mm).

``--repeats N`` (at 512 x 384, our renderer): the calibration's covariance against the
scatter of N calibrations from re-noised board images. The pinhole rig's default
``--fit-wall`` (the wall's offset fitted) is run once to record its refusal.
Writes ``benchmarks/calibration.md``; intermediate results are kept in ``--work``
(``results.json``), so a run can be resumed or extended.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "calibrate"))

import rig_workflow as wf  # noqa: E402

from scatterscan.calibrate.manifest_edit import update_cameras  # noqa: E402
from scatterscan.calibrate.synthetic import BoardPlan  # noqa: E402
from scatterscan.calibrate.wall import TankWalls  # noqa: E402
from scatterscan.geometry.camera_params import rotation_vector  # noqa: E402
from scatterscan.io.calibration import scan_calibration  # noqa: E402
from scatterscan.io.scan import CameraSpec, load_scan  # noqa: E402

RIGS = {
    "white-plate-oblique": "orthographic, 4 m, 20° off the walls",
    "white-plate-perspective": "pinhole, 1 m, distortion, refracted",
}


def _plan(scene: str) -> BoardPlan:
    return BoardPlan(own=8, shared=0 if "oblique" in scene else 4, spread_mm=60, tries=3000)


def _options(scene: str, boards, positions: Path) -> list[str]:
    if "oblique" in scene:
        return ["--orthographic", str(positions)]
    return [*wf.world_options(boards[0]), "--fit-wall", "none", "--fix-k3"]


def _mitsuba_renderer(rig: wf.SimulatedRig, spp: int, supersample: int, noise: float = 0.01):
    from scatterscan.simulator.mitsuba import load_mitsuba
    from scatterscan.simulator.mitsuba.boards import BoardRender, MitsubaTank, render_board_mitsuba

    mi = load_mitsuba()
    t = rig.tank
    tank = MitsubaTank(tuple(t.min), tuple(t.max), t.thickness, t.n_wall, t.n_medium)
    rng = np.random.default_rng(11)
    count = [0]

    def render(cam, R, tt):
        count[0] += 1
        img = render_board_mitsuba(mi, cam, R, tt, wf.SPEC, tank, BoardRender(spp=spp, supersample=supersample,
                                                                                  seed=count[0]))
        return img + rng.normal(0.0, noise * float(img.max()), img.shape)

    return render


def _geometry(true_cams, cal_cams) -> dict:
    """Projection of medium points against the true cameras (px), and triangulation (mm)."""
    X = wf.CENTER + np.random.default_rng(0).uniform(-1, 1, (6000, 3)) * [160, 120, 160]
    X = X[np.all([c.sees(X) for c in true_cams], axis=0)][:2000]
    proj = {}
    for a, b in zip(true_cams, cal_cams, strict=True):
        d = np.linalg.norm(a.project(X) - b.project(X), axis=1)
        proj[a.name] = [float(np.median(d)), float(np.max(d))]
    A = np.zeros((len(X), 3, 3))
    rhs = np.zeros((len(X), 3))
    for a, b in zip(true_cams, cal_cams, strict=True):
        o, d = b.rays(a.project(X))
        P = np.eye(3) - d[..., :, None] * d[..., None, :]
        A += P
        rhs += np.einsum("nij,nj->ni", P, o)
    Y = np.linalg.solve(A, rhs[..., None])[..., 0]
    e = np.linalg.norm(Y - X, axis=1)
    return {"projection_px": proj, "triangulation_mm": [float(np.median(e)), float(np.max(e))]}


def _summary(ev: dict) -> dict:
    s = ev["summary"]
    return {"ok": f"{s['n_ok']}/{s['n']}", "median": s["median_3d_mm"], "max": s["max_3d_mm"]}


def _run_rig(scene: str, args, results: dict) -> None:
    res = results.setdefault(scene, {})
    root = args.work / scene
    root.mkdir(parents=True, exist_ok=True)
    w, h = args.resolution
    if not (root / scene / "scan.toml").exists():
        t0 = time.perf_counter()
        wf.simulate(scene, w, h, args.shots, root)
        res["simulate_s"] = time.perf_counter() - t0
    s = load_scan(root / scene)
    rig = wf.SimulatedRig(root / scene, root / f"{scene}.truth.csv", s.cameras(), TankWalls.from_mapping(s.tank))
    if "true" not in res:
        res["true"] = _summary(wf.reconstruct(rig.scan, root / "out-true"))
        _save(args, results)
    boards = wf.board_plan(rig, _plan(scene))
    positions = wf.write_positions(boards, root / "positions.csv")
    opts = _options(scene, boards, positions)
    res["boards"] = {c.name: sum(c.name in b.cameras for b in boards) for c in rig.cameras}
    for renderer in args.renderers:
        key = f"wall-{renderer}"
        if key in res:
            continue
        folder = root / f"boards-{renderer}"
        if not folder.exists():
            t0 = time.perf_counter()
            render = wf.ours() if renderer == "ours" else _mitsuba_renderer(rig, args.spp, args.supersample)
            wf.write_boards(rig, boards, folder, render)
            res[f"render_{renderer}_s"] = time.perf_counter() - t0
        folders = {c.name: folder / c.name for c in rig.cameras}
        res[key] = _calibrate_and_reconstruct(rig, root, renderer, folders, opts)
        res[f"nowall-{renderer}"] = _without_wall(rig, root, renderer, folders, opts)
        _save(args, results)
    if "perspective" in scene and "default_fit_wall" not in res:
        folders = {c.name: root / f"boards-{args.renderers[0]}" / c.name for c in rig.cameras}
        r = wf.calibrate(folders, *[o for o in opts if o not in ("--fit-wall", "none")], "--tank", str(rig.scan))
        res["default_fit_wall"] = (r.returncode, r.stderr.strip().removeprefix("error: "))
        _save(args, results)


def _calibrate_and_reconstruct(rig, root: Path, renderer: str, folders, opts) -> dict:
    cal = wf.copy_scan(rig, root / f"cal-{renderer}")
    t0 = time.perf_counter()
    r = wf.calibrate(folders, *opts, "--scan", str(cal), "--json")
    seconds = time.perf_counter() - t0
    if r.returncode != 0:
        return {"error": r.stderr.strip()}
    rep = json.loads(r.stdout)
    out = {"calibrate_s": seconds, "rms_px": rep["rms_px"], **_geometry(rig.cameras, load_scan(cal).cameras())}
    rec = scan_calibration(load_scan(cal))
    out["sigma"] = {n: rec.sigma(n) for n in rec.parameters if n.split(".")[1] in ("fx", "rx", "tx")}
    out["reconstruct"] = _summary(wf.reconstruct(cal, root / f"out-{renderer}"))
    return out


def _without_wall(rig, root: Path, renderer: str, folders, opts) -> dict:
    """Today's method: fitted with straight rays, then reconstructed with and without the
    scan's refraction."""
    cams_file = root / f"no-wall-{renderer}.toml"
    r = wf.calibrate(folders, *opts, "--no-wall", "-o", str(cams_file), "--json")
    if r.returncode != 0:
        return {"error": r.stderr.strip()}
    cams = [CameraSpec(**c).to_camera() for c in tomllib.loads(cams_file.read_text())["cameras"]]
    copy = wf.copy_scan(rig, root / f"nowall-{renderer}")
    update_cameras(copy, cams)  # the API does not check the walls: this is the inconsistent pair
    walled = load_scan(copy).cameras()
    out = {"rms_px": json.loads(r.stdout)["rms_px"], **_geometry(rig.cameras, walled),
           "reconstruct": _summary(wf.reconstruct(copy, root / f"out-nowall-{renderer}"))}
    out["straight_geometry"] = _geometry(rig.cameras, cams)  # used as fitted, with straight rays
    out["reconstruct_no_refraction"] = _summary(
        wf.reconstruct(copy, root / f"out-nowall-{renderer}-norefr", "--no-refraction"))
    return out


def _repeats(args, results: dict) -> None:
    """Covariance against the scatter of calibrations from re-noised board images."""
    if args.repeats < 2 or "repeats" in results:
        return
    out = {}
    for scene in RIGS:
        root = args.work / "repeats" / scene
        root.mkdir(parents=True, exist_ok=True)
        if not (root / scene / "scan.toml").exists():
            wf.simulate(scene, 512, 384, 1, root)
        s = load_scan(root / scene)
        rig = wf.SimulatedRig(root / scene, root / f"{scene}.truth.csv", s.cameras(), TankWalls.from_mapping(s.tank))
        boards = wf.board_plan(rig, _plan(scene))
        opts = _options(scene, boards, wf.write_positions(boards, root / "positions.csv"))
        records = []
        for k in range(args.repeats):
            folder = root / f"boards-{k}"
            shutil.rmtree(folder, ignore_errors=True)
            folders = wf.write_boards(rig, boards, folder, wf.ours(seed=100 + k))
            cal = wf.copy_scan(rig, root / f"cal-{k}")
            r = wf.calibrate(folders, *opts, "--scan", str(cal))
            if r.returncode != 0:
                raise RuntimeError(r.stderr)
            records.append(scan_calibration(load_scan(cal)))
        out[scene] = _scatter(records)
    results["repeats"] = out
    _save(args, results)


def _scatter(records) -> dict:
    """Per parameter: the mean predicted sigma and the spread of the fitted values (changes
    from the first fit, in the parameters' own definition)."""
    first = records[0]
    values = []
    for rec in records:
        v = []
        for c0, c in zip(first.cameras, rec.cameras, strict=True):
            a, b = c0.to_camera(), c.to_camera()
            w = rotation_vector(a.R.T @ b.R)
            v += [b.K[0, 0] - a.K[0, 0], *w, *(b.t - a.t)]
        values.append(v)
    names = [f"{c.name}.{n}" for c in first.cameras for n in ("fx", "rx", "ry", "rz", "tx", "ty", "tz")]
    spread = np.std(np.asarray(values), axis=0, ddof=1)
    out = {}
    for n, sd in zip(names, spread, strict=True):
        if n in first.parameters:
            pred = float(np.mean([r.sigma(n) for r in records]))
            out[n] = [pred, float(sd)]
    return out


def _save(args, results: dict) -> None:
    (args.work / "results.json").write_text(json.dumps(results, indent=1, default=float))


def _row(label: str, r: dict, boards: str) -> str:
    if "error" in r:
        return f"| {label} | {boards} | – | – | – | – | failed: {r['error'][:120]} |"
    p = " / ".join(f"{v[0]:.3f} ({v[1]:.3f})" for v in r["projection_px"].values())
    t = r["triangulation_mm"]
    rec = r["reconstruct"]
    return (f"| {label} | {boards} | {r['rms_px']:.4f} | {p} | {t[0]:.4f} ({t[1]:.4f}) | {rec['ok']} | "
            f"{rec['median']:.4f} | {rec['max']:.4f} |")


def _markdown(args, results: dict) -> str:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    w, h = args.resolution
    lines = ["# Calibration through the tank wall, end to end (issue 25)", "",
             f"`python benchmarks/bench_calibration.py --resolution {w}x{h} --shots {args.shots} "
             f"--renderers {','.join(args.renderers)} --spp {args.spp} --supersample {args.supersample} "
             f"--repeats {args.repeats}` at {commit}. "
             "Boards: 11 x 8 squares of 22 mm; the world board and 8 tilted boards per camera (the pinholes "
             "also 4 boards both see). Projection: medium points' pixel distance from the true cameras', "
             "median (max) per camera; triangulation: points triangulated from the true projections with "
             "the calibrated cameras.", ""]
    for scene, label in RIGS.items():
        res = results.get(scene)
        if not res:
            continue
        lines += [f"## {scene} ({label})", "",
                  "| cameras | boards | RMS reprojection (px) | projection vs truth (px) | triangulation (mm) | ok "
                  "| median 3D (mm) | max 3D (mm) |", "|---|---|---|---|---|---|---|---|"]
        t = res["true"]
        lines.append(f"| true cameras | – | – | – | – | {t['ok']} | {t['median']:.4f} | {t['max']:.4f} |")
        for renderer in args.renderers:
            if f"wall-{renderer}" not in res:
                continue
            lines.append(_row("calibrated through the wall", res[f"wall-{renderer}"], renderer))
            nw = res[f"nowall-{renderer}"]
            lines.append(_row("wall ignored (today), reconstructed with [tank]", nw, renderer))
            if "reconstruct_no_refraction" in nw:
                lines.append(_row("wall ignored, reconstructed `--no-refraction`",
                                  {**nw["straight_geometry"], "rms_px": nw["rms_px"],
                                   "reconstruct": nw["reconstruct_no_refraction"]}, renderer))
        ratio = [f"{renderer}: {res[f'wall-{renderer}']['reconstruct']['median'] / t['median']:.2f}x"
                 for renderer in args.renderers if "reconstruct" in res.get(f"wall-{renderer}", {})]
        lines += ["", f"Median 3D error calibrated / true cameras: {', '.join(ratio)} (target ≤ 1.5x).", ""]
        if "default_fit_wall" in res:
            code, msg = res["default_fit_wall"]
            lines += [f"Default `--fit-wall` (the walls' offsets fitted), exit code {code}:", "", f"> {msg}", ""]
    if "repeats" in results:
        lines += ["## Covariance against repeated calibrations", "",
                  f"{args.repeats} calibrations at 512 x 384 from board images re-noised each time (our renderer): "
                  "the covariance's standard deviation (mean over the runs) against the spread of the fitted "
                  "values.", "", "| rig | parameter | predicted σ | observed spread | ratio |", "|---|---|---|---|---|"]
        for scene, par in results["repeats"].items():
            for n, (pred, sd) in par.items():
                lines.append(f"| {scene} | {n} | {pred:.3g} | {sd:.3g} | {sd / pred:.2f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-calibration"))
    ap.add_argument("--resolution", default="1024x768")
    ap.add_argument("--shots", type=int, default=12)
    ap.add_argument("--renderers", default="ours,mitsuba")
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--supersample", type=int, default=1, help="Mitsuba pinhole: finer render for the distortion")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--scenes", default=",".join(RIGS))
    args = ap.parse_args()
    args.resolution = tuple(int(v) for v in args.resolution.lower().split("x"))
    args.renderers = [r for r in args.renderers.split(",") if r]
    args.work.mkdir(parents=True, exist_ok=True)
    path = args.work / "results.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for scene in args.scenes.split(","):
        _run_rig(scene, args, results)
    _repeats(args, results)
    text = _markdown(args, results)
    (HERE / "calibration.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
