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

from scatterscan.evaluate import evaluate
from scatterscan.pipeline import reconstruct_scan
from scatterscan.simulate.scene import scene_from_dict
from scatterscan.simulate.scenes import sweep
from scatterscan.simulate.writer import simulate_scan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--raster", type=int, default=16)
    ap.add_argument("--resolution", default="512x384")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("bench-sweep"))
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("sweep.md"))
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
    res = reconstruct_scan(scan, out, workers=args.workers)
    t_rec = time.perf_counter() - t
    ev = evaluate(out / "points.csv", scan.parent / f"{scan.name}.truth.csv")
    s = ev["summary"]
    n = len(res.rows)
    failed = {}
    for r in res.rows:
        if r.status != "ok":
            failed[r.status] = failed.get(r.status, 0) + 1
    lines = [
        f"# Sweep benchmark ({args.raster} x {args.raster} = {n} shots, {w} x {h}, "
        f"{args.workers} workers)",
        "",
        f"Command: `python benchmarks/bench_sweep.py --raster {args.raster} --resolution {w}x{h} "
        f"--workers {args.workers}`",
        "",
        "| step | value |",
        "|---|---|",
        f"| simulate (one process) | {t_sim:.0f} s ({t_sim / n:.2f} s/shot) |",
        f"| reconstruct ({args.workers} workers) | {t_rec:.0f} s ({t_rec / n:.2f} s/shot) |",
        f"| shots ok | {s['n_ok']}/{n} {failed or ''} |",
        f"| 3D error to the true point: median / p95 / max | {s['median_3d_mm']:.3f} / "
        f"{s['p95_3d_mm']:.3f} / {s['max_3d_mm']:.3f} mm |",
        f"| cloud to the true surface: mean / median / p95 / max | {s['surface_mean_mm']:.3f} / "
        f"{s['surface_median_mm']:.3f} / {s['surface_p95_mm']:.3f} / {s['surface_max_mm']:.3f} mm |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
