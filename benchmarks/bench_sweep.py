"""A galvanometer sweep end to end: simulate, reconstruct in parallel, evaluate the cloud.

Usage::

    python benchmarks/bench_sweep.py [--raster 16] [--resolution 512x384] [--workers 2]
                                     [--work DIR] [--out benchmarks/sweep.md]

Simulates the built-in ``sweep`` scene (a raster of ``raster x raster`` mirror
angles over a white sphere; 16 gives the scene's 256 shots), reconstructs it with
``--workers`` local processes (Dask ``LocalCluster``), and prints (and writes to
``--out``) the time of every step and the point cloud's distance to the true
surface (``NAME.surface.ply``) and to the true points.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.io.report import read_report
from scatterscan.run.batch import RunSettings, reconstruct_scan
from scatterscan.simulator.scene import scene_from_dict
from scatterscan.simulator.scenes import sweep
from scatterscan.simulator.writer import simulate_scan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--raster", type=int, default=16)
    ap.add_argument("--resolution", default="512x384")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("bench-sweep"))
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("sweep.md"))
    ap.add_argument("--evaluate-only", action="store_true",
                    help="evaluate the reconstruction already in --work (no run)")
    args = ap.parse_args()
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    scene = scene_from_dict(sweep(w, h, n=args.raster), "sweep")
    scan = args.work / f"sweep-{args.raster}-{w}x{h}"
    t = time.perf_counter()
    if not scan.exists():
        simulate_scan(scene, scan, seed=0)
        t_sim = time.perf_counter() - t
    else:
        t_sim = float("nan")
    out = args.work / f"out-{args.raster}-{w}x{h}-w{args.workers}"
    t = time.perf_counter()
    if args.evaluate_only:
        statuses = [r.status for r in read_report(out / "report.json").shots]
        t_rec = float("nan")
    else:
        statuses = [r.status for r in reconstruct_scan(scan, out, run=RunSettings(workers=args.workers)).rows]
        t_rec = time.perf_counter() - t
    ev = evaluate(out / "points.csv", scan.parent / f"{scan.name}.truth.csv")
    s = ev.summary
    n = len(statuses)
    failed = {}
    for st in statuses:
        if st != "ok":
            failed[st] = failed.get(st, 0) + 1
    lines = [
        f"# Sweep benchmark ({args.raster} x {args.raster} = {n} shots, {w} x {h}, "
        f"{args.workers} workers)",
        "",
        f"Command: `python benchmarks/bench_sweep.py --raster {args.raster} --resolution {w}x{h} "
        f"--workers {args.workers}`",
        "",
        "| step | value |",
        "|---|---|",
        (f"| simulate (one process) | {t_sim:.0f} s ({t_sim / n:.2f} s/shot) |" if t_sim == t_sim
         else "| simulate (one process) | – (the scan in `--work` was reused) |"),
        (f"| reconstruct ({args.workers} workers) | {t_rec:.0f} s ({t_rec / n:.2f} s/shot) |"
         if t_rec == t_rec else "| reconstruct | – (`--evaluate-only`: the run in `--work`) |"),
        f"| shots ok | {s.n_ok}/{n} {failed or ''} |",
        f"| 3D error to the true point: median / p95 / max | {s.median_3d_mm:.3f} / "
        f"{s.p95_3d_mm:.3f} / {s.max_3d_mm:.3f} mm |",
        f"| cloud to the true surface: mean / median / p95 / max | {s.surface_mean_mm:.3f} / "
        f"{s.surface_median_mm:.3f} / {s.surface_p95_mm:.3f} / {s.surface_max_mm:.3f} mm |",
    ]
    if s.sigma_n:
        lines.append(f"| 1σ intervals (`sigma_mm`) holding the true point | "
                     f"{100 * s.sigma_coverage:.0f} % of {s.sigma_n} |")
        # the shots where one camera's spot is hidden (the fit's screens from the masks)
        rep = read_report(out / "report.json").shots
        hidden = {r.shot for r in rep
                  if r.estimate is not None and r.estimate.model == "fit" and any(r.estimate.spot_hidden.values())}
        for name, keep in (("both spots seen", lambda k: k not in hidden),
                           ("a camera's spot hidden", lambda k: k in hidden)):
            sel = [e for e in ev.shots if e.within_sigma is not None and keep(e.shot)]
            if sel:
                err = sorted(e.error_3d_mm for e in sel)
                lines.append(f"| {name}: shots, 1σ coverage, median / max 3D error | {len(sel)}, "
                             f"{100 * np.mean([e.within_sigma for e in sel]):.0f} %, "
                             f"{err[len(err) // 2]:.3f} / {err[-1]:.3f} mm |")
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
