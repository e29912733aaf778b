"""Double scattering in a dense medium: the single-scattering fit vs the fit with the double term.

Usage::

    python benchmarks/bench_double.py [--work DIR] [--shots N] [--scenes white-plate,occluded-plate]
                                      [--density 8]

Each scene is the built-in one at 512 x 384 with ``sigma_t`` times ``--density`` (8: the
issue's dense case, ``9.84e-4 /mm``), its first ``--shots`` shots rendered **with** double
scattering (``RenderSettings(double_scattering=True)``, every 8th pixel, interpolated) and
default noise (seed 0), then reconstructed twice with ``--model fit``: the single-scattering
model (default) and ``FitSettings(double_scattering=True)``. Prints a Markdown table
(also written to ``benchmarks/double.md``): shots ok, median / max 3D error, median reduced
chi-square, time per shot.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.estimate.fit import FitSettings
from scatterscan.io.report import read_report
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator import scenes
from scatterscan.simulator.render import RenderSettings
from scatterscan.simulator.scene import scene_from_dict
from scatterscan.simulator.writer import simulate_scan

HERE = Path(__file__).resolve().parent
SCENES = {"white-plate": scenes.white_plate, "occluded-plate": scenes.occluded_plate}


def dense_scene(name: str, density: float, shots: int, width: int = 512, height: int = 384):
    """The built-in scene ``name`` with ``sigma_t`` times ``density``."""
    d = SCENES[name](width, height, shots=shots)
    d["medium"] = dict(d["medium"], sigma_t=d["medium"]["sigma_t"] * density)
    d["name"] = f"{d['name']}-x{density:g}"
    return scene_from_dict(d)


def _chi2(out: Path) -> float:
    rep = read_report(out / "report.json")
    vals = []
    for shot in rep.shots:
        est = shot.estimate
        if est is not None and est.model == "fit":  # the model fit's estimates have a chi2
            vals.append(est.reduced_chi2)
    return float(np.median(vals)) if vals else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-double"))
    ap.add_argument("--scenes", default="white-plate,occluded-plate")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--density", type=float, default=8.0)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.scenes.split(","):
        scene = dense_scene(name, args.density, args.shots)
        scan = args.work / scene.name
        t = time.perf_counter()
        simulate_scan(scene, scan, seed=0, force=True,
                      settings=RenderSettings(double_scattering=True))
        print(f"{scene.name}: simulated in {time.perf_counter() - t:.0f} s", flush=True)
        for label, double in (("single scattering", False), ("single + double", True)):
            out = args.work / f"{scene.name}-{'double' if double else 'single'}"
            settings = ReconstructSettings(fit=dataclasses.replace(FitSettings(),
                                                                   double_scattering=double))
            t = time.perf_counter()
            reconstruct_scan(scan, out, settings=settings)
            dt = time.perf_counter() - t
            ev = evaluate(out / "points.csv", scan.parent / f"{scan.name}.truth.csv")
            s = ev.summary

            def fmt(v):
                return "–" if v is None else f"{v:.3f}"

            row = (f"| {scene.name} | {label} | {s.n_ok}/{s.n} | {fmt(s.median_3d_mm)} "
                   f"| {fmt(s.max_3d_mm)} | {_chi2(out):.2f} | {dt / max(s.n, 1):.1f} |")
            print(row, flush=True)
            rows.append(row)
    head = (f"Rendered with double scattering, sigma_t x {args.density:g} "
            f"({1.23e-4 * args.density:.3g} /mm), 512 x 384, {args.shots} shots per scene, "
            "seed 0. `python benchmarks/bench_double.py`\n\n"
            "| scene | fit model | ok | median 3D (mm) | max 3D (mm) | median reduced chi2 "
            "| s / shot |\n|---|---|---|---|---|---|---|")
    table = head + "\n" + "\n".join(rows) + "\n"
    print(table)
    (HERE / "double.md").write_text(table)


if __name__ == "__main__":
    main()
