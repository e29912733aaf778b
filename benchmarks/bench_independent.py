"""Issue 22 item 2: a benchmark set rendered by Mitsuba, reconstructed with today's CLI.

Usage::

    python benchmarks/bench_independent.py [--work DIR] [--scenes plate-masked,cap,...]
                                           [--shots N] [--spp 64] [--resume]

For every scene of ``benchmarks/scenes`` (``benchmarks/independent_scenes.py``): render it
with the Mitsuba renderer (``simulate_scan(renderer="mitsuba")``, what ``scatterscan
simulate --renderer mitsuba`` runs) twice: the full transport, and without the light that
the trail sends to the bodies (``exclude=("beam_lit_surfaces",)``, as the shared sample
and the held-out scans of issue 22 were rendered); and, where our simulator renders its
materials, with our simulator (same geometry, seed 0, brackets for the bracket scene).
Reconstruct each with ``scatterscan reconstruct`` (the default estimator, the CLI as a user
runs it); compare ``points.csv`` with the truth: the median and max 3D error in mm and the
1-sigma coverage (the share of points whose error is at most their ``sigma_mm``). Writes
``benchmarks/independent.md``. The renders are regenerated (seeded) into ``--work``;
``--resume`` keeps the scans and results already there. These scans are test inputs,
never tuning targets.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import independent_scenes as bs  # noqa: E402

SCATTERSCAN = [sys.executable, "-m", "scatterscan.cli"]


def _run(args: list[str]) -> tuple[int, float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(SCATTERSCAN + args, capture_output=True, text=True)
    return p.returncode, time.perf_counter() - t0, (p.stdout + p.stderr).strip()


def _errors(res: Path, truth: Path) -> dict:
    """Per-shot 3D error and sigma of ``res/points.csv`` against ``truth``."""
    t = {r["shot"]: np.array([float(r[k]) for k in "xyz"]) for r in csv.DictReader(truth.open())}
    out = {"n": len(t), "ok": 0, "err": [], "sigma": [], "status": {}}
    for r in csv.DictReader((res / "points.csv").open()):
        out["status"][r["shot"]] = r["status"]
        if r["status"] != "ok" or not r["x"]:
            continue
        out["ok"] += 1
        p = np.array([float(r[k]) for k in "xyz"])
        out["err"].append(float(np.linalg.norm(p - t[r["shot"]])))
        out["sigma"].append(float(r["sigma_mm"]) if r.get("sigma_mm") else float("nan"))
    return out


def _cell(e: dict | None) -> str:
    if e is None:
        return "–"
    if not e["err"]:
        return f"{e['ok']}/{e['n']} ok"
    err, sig = np.array(e["err"]), np.array(e["sigma"])
    cover = np.mean(err <= sig) * 100
    return (f"{e['ok']}/{e['n']} ok, {np.median(err):.3f} / {err.max():.3f}, {cover:.0f} %")


#: the renders of each scene: name -> (renderer, components left out)
VARIANTS = {"mitsuba": ("mitsuba", ()),
            "mitsuba-no-trail-lit": ("mitsuba", ("beam_lit_surfaces",)),
            "own": ("own", ())}


def _render(toml: Path, scan: Path, variant: str, shots: int, spp: int, bracket: bool) -> str | None:
    """Render one variant; the error message where the renderer refuses the scene."""
    from scatterscan.simulator.mitsuba import MitsubaSettings, TransportSettings
    from scatterscan.simulator.scene import SceneError, load_scene, scene_from_dict
    from scatterscan.simulator.writer import simulate_scan

    renderer, exclude = VARIANTS[variant]
    d = load_scene(toml).model_dump()
    d["shots"] = d["shots"][:shots]
    try:
        simulate_scan(scene_from_dict(d, str(toml)), scan, seed=0, force=True, bracket=bracket,
                      renderer=renderer,
                      mitsuba=MitsubaSettings(TransportSettings(spp=spp, seed=0), exclude=exclude))
    except SceneError as e:
        return str(e)
    return None


#: each model change of issue 22, switched off: scene -> (what, the reconstruct flag that
#: switches it off); measured on the scene's Mitsuba and own renders against the default
CHANGES = {
    "plate-occluded": ("occluders' depth fitted (estimate/screen_depth.py)", "--no-screen-depth"),
    "plate-8x": ("double scattering switched on by the scan", "--no-double-scattering"),
}


def run_changes(name: str, work: Path, resume: bool) -> dict:
    """The scene's renders reconstructed with its model change switched off."""
    out = {}
    if name not in CHANGES:
        return out
    _, flag = CHANGES[name]
    for variant in ("mitsuba", "own"):
        scan, truth = work / f"{name}-{variant}", work / f"{name}-{variant}.truth.csv"
        res = work / f"{name}-{variant}-res{flag}"
        if not (scan / "scan.toml").exists():
            continue
        if not (resume and (res / "points.csv").exists()):
            rc, secs, _ = _run(["reconstruct", str(scan), "-o", str(res), "--quiet", flag])
            print(f"{name} {variant} {flag}: reconstructed in {secs:.0f} s (exit {rc})", flush=True)
        out[variant] = _errors(res, truth) if (res / "points.csv").exists() else None
    return out


def run_scene(name: str, work: Path, shots: int, spp: int, resume: bool,
              variants=tuple(VARIANTS), report_only: bool = False) -> dict:
    _, bracket = bs.SCENES[name]
    toml = bs.SCENES_DIR / f"{name}.toml"
    row = {"name": name}
    for variant in VARIANTS:
        if variant not in variants:
            continue
        scan = work / f"{name}-{variant}"
        res = work / f"{name}-{variant}-res"
        truth = work / f"{name}-{variant}.truth.csv"
        timing = work / f"{name}-{variant}.render.json"
        if timing.exists():
            saved = json.loads(timing.read_text())
            row[f"{variant}_render_s"] = saved["seconds"]
            if saved.get("refused"):
                row[variant], row[f"{variant}_note"] = None, saved["refused"]
                continue
        if report_only and not (res / "points.csv").exists():
            continue
        if not (resume and (scan / "scan.toml").exists()):
            t0 = time.perf_counter()
            refused = _render(toml, scan, variant, shots, spp, bracket)
            row[f"{variant}_render_s"] = time.perf_counter() - t0
            (work / f"{name}-{variant}.render.json").write_text(
                json.dumps({"seconds": row[f"{variant}_render_s"], "refused": refused}))
            if refused:
                row[variant] = None
                row[f"{variant}_note"] = refused
                print(f"{name} {variant}: {refused}", flush=True)
                continue
            print(f"{name} {variant}: rendered in {row[f'{variant}_render_s']:.0f} s", flush=True)
        if not (resume and (res / "points.csv").exists()):
            rc, secs, text = _run(["reconstruct", str(scan), "-o", str(res), "--quiet"])
            print(f"{name} {variant}: reconstructed in {secs:.0f} s (exit {rc})", flush=True)
        row[variant] = _errors(res, truth) if (res / "points.csv").exists() else None
        print(f"{name} {variant}: {_cell(row[variant])} {row[variant]['status'] if row[variant] else ''}",
              flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("bench-independent"))
    ap.add_argument("--scenes", default=",".join(bs.SCENES))
    ap.add_argument("--shots", type=int, default=4, help="first N shots of each scene")
    ap.add_argument("--spp", type=int, default=64, help="Mitsuba camera paths per pixel")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help="which renders: " + ", ".join(VARIANTS))
    ap.add_argument("--report-only", action="store_true",
                    help="write the table from the results in --work, rendering nothing")
    ap.add_argument("--out", type=Path, default=HERE / "independent.md")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    bs.write_scenes()
    variants = tuple(args.variants.split(","))
    rows = [run_scene(n, args.work, args.shots, args.spp, args.resume or args.report_only,
                      variants, args.report_only) for n in args.scenes.split(",")]
    lines = [
        "# Independent benchmark set (Mitsuba renders, `python benchmarks/bench_independent.py"
        f" --spp {args.spp}`; the first `--shots` shots of each scene, as counted in the cells)",
        "",
        "Each scene of `benchmarks/scenes` (see `benchmarks/independent_scenes.py`) rendered by "
        "the Mitsuba renderer (`simulate --renderer mitsuba`: Mitsuba 3's transport — multiple "
        "scattering, interreflection, the glow, light from the trail on the bodies, dielectric "
        "walls — and our sensor model), the same without the light from the trail on the bodies "
        "(as the held-out scans of issue 22 were rendered), and by our simulator on the same "
        "geometry, seed 0; reconstructed with today's default `scatterscan reconstruct`. "
        "Cells: shots ok, median / max 3D error in mm, 1σ coverage (share of points with error "
        "<= `sigma_mm`). `–`: not rendered (the variant was not asked for with `--variants`, or our "
        "simulator does not render the scene's material). Render seconds: wall time of the "
        "scene's Mitsuba render on this 2-core machine, shared with other jobs while it ran.",
        "",
        "| scene | Mitsuba (full transport) | Mitsuba without trail-lit bodies | own simulator | "
        "Mitsuba render s | note |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        note = r.get("own_note", "") if r.get("own") is None else ""
        secs = r.get("mitsuba_render_s")
        statuses = sorted({s for v in ("mitsuba", "mitsuba-no-trail-lit") if r.get(v)
                           for s in r[v]["status"].values() if s != "ok"})
        if statuses:
            note = (note + "; " if note else "") + "Mitsuba statuses: " + ", ".join(statuses)
        lines.append(f"| {r['name']} | {_cell(r.get('mitsuba'))} | {_cell(r.get('mitsuba-no-trail-lit'))} | "
                     f"{_cell(r.get('own'))} | {'–' if secs is None else f'{secs:.0f}'} | {note} |")
    lines += [
        "",
        "Each model change of issue 22 on the scenes it is for: the same renders reconstructed "
        "with the change switched off, against the default (same cells).",
        "",
        "| scene | model change | Mitsuba, without → with | own simulator, without → with |",
        "|---|---|---|---|",
    ]
    for r in rows:
        if r["name"] not in CHANGES:
            continue
        off = run_changes(r["name"], args.work, args.resume or args.report_only)
        what, flag = CHANGES[r["name"]]
        cells = [f"{_cell(off.get(v))} → {_cell(r.get(v))}" for v in ("mitsuba", "own")]
        lines.append(f"| {r['name']} | {what} (`{flag}` off) | {cells[0]} | {cells[1]} |")
    lines.append("")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
