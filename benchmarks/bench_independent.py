"""Issue 22 item 2: a benchmark set rendered by Mitsuba, reconstructed with today's CLI.

Usage::

    python benchmarks/bench_independent.py [--work DIR] [--scenes plate-masked,cap,...]
                                           [--shots N] [--spp 64] [--resume]

For every scene of ``benchmarks/scenes`` (``benchmarks/independent_scenes.py``): render it
with ``scatterscan simulate SCENE --renderer mitsuba`` and, where our simulator renders its
materials, with ``--renderer own`` (same geometry, seed 0, ``--bracket`` for the bracket
scene); reconstruct each with ``scatterscan reconstruct`` (the default estimator, the CLI as
a user runs it); compare ``points.csv`` with the truth: the median and max 3D error in mm
and the 1-sigma coverage (the share of points whose error is at most their
``sigma_mm``). Writes ``benchmarks/independent.md``. The renders are regenerated (seeded)
into ``--work``; ``--resume`` keeps the scans and results already there. These scans are
test inputs, never tuning targets.
"""

from __future__ import annotations

import argparse
import csv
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


def run_scene(name: str, work: Path, shots: int, spp: int, resume: bool) -> dict:
    build, bracket = bs.SCENES[name]
    toml = bs.SCENES_DIR / f"{name}.toml"
    row = {"name": name}
    for renderer in ("mitsuba", "own"):
        scan = work / f"{name}-{renderer}"
        res = work / f"{name}-{renderer}-res"
        truth = work / f"{name}-{renderer}.truth.csv"
        if not (resume and (scan / "scan.toml").exists()):
            args = ["simulate", str(toml), "-o", str(scan), "--force", "--quiet", "--seed", "0",
                    "--shots", str(shots), "--renderer", renderer, "--spp", str(spp)]
            if bracket:
                args.append("--bracket")
            rc, secs, text = _run(args)
            row[f"{renderer}_render_s"] = secs
            if rc != 0:
                row[renderer] = None
                row[f"{renderer}_note"] = text.splitlines()[-1] if text else f"exit {rc}"
                print(f"{name} {renderer}: simulate exit {rc}: {row[f'{renderer}_note']}", flush=True)
                continue
            print(f"{name} {renderer}: rendered in {secs:.0f} s", flush=True)
        if not (resume and (res / "points.csv").exists()):
            rc, secs, text = _run(["reconstruct", str(scan), "-o", str(res), "--quiet"])
            row[f"{renderer}_reconstruct_s"] = secs
            print(f"{name} {renderer}: reconstructed in {secs:.0f} s (exit {rc})", flush=True)
        row[renderer] = _errors(res, truth) if (res / "points.csv").exists() else None
        print(f"{name} {renderer}: {_cell(row[renderer])}", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("bench-independent"))
    ap.add_argument("--scenes", default=",".join(bs.SCENES))
    ap.add_argument("--shots", type=int, default=4, help="first N shots of each scene")
    ap.add_argument("--spp", type=int, default=64, help="Mitsuba camera paths per pixel")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--out", type=Path, default=HERE / "independent.md")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    bs.write_scenes()
    rows = [run_scene(n, args.work, args.shots, args.spp, args.resume)
            for n in args.scenes.split(",")]
    lines = [
        "# Independent benchmark set (Mitsuba renders, `python benchmarks/bench_independent.py"
        f" --shots {args.shots} --spp {args.spp}`)",
        "",
        "Each scene of `benchmarks/scenes` (see `benchmarks/independent_scenes.py`) rendered by "
        "`scatterscan simulate --renderer mitsuba` (Mitsuba 3's transport: multiple scattering, "
        "interreflection, the glow, dielectric walls; our sensor model) and by our simulator on "
        "the same geometry, seed 0; reconstructed with today's default `scatterscan reconstruct`. "
        "Cells: shots ok, median / max 3D error in mm, 1σ coverage (share of points with error "
        "<= `sigma_mm`). `–`: our simulator does not render the scene's material.",
        "",
        "| scene | Mitsuba | own simulator | Mitsuba render s | note |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        note = r.get("own_note", "") if r.get("own") is None else ""
        secs = r.get("mitsuba_render_s")
        lines.append(f"| {r['name']} | {_cell(r.get('mitsuba'))} | {_cell(r.get('own'))} | "
                     f"{'–' if secs is None else f'{secs:.0f}'} | {note} |")
    lines.append("")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
