"""Perspective cameras and refraction (issue 5, items 1-2): the README's "before / after" rows.

Usage::

    python benchmarks/bench_geometry.py [--work DIR] [--models fit,paper,paper-exact]
                                        [--resolution 1024x768]

Simulates (seed 0, default noise) the white plate three ways -- the paper's orthographic
cameras 4 m away looking orthogonally through the walls (``white-plate``), pinhole
cameras 1 m away with lens distortion (``white-plate-perspective``), and the
orthographic cameras turned 20 deg off the walls' normals (``white-plate-oblique``) --
and reconstructs each with refraction through the walls (the default) and with
straight view rays (``--no-refraction``). Estimators: ``fit`` (the default), ``paper``
(the paper's score, 1/k; k in 3D for pinholes) and ``paper-exact`` (the paper's score
with the exact fall-off, ``--falloff exact``). Prints a Markdown table and writes
``benchmarks/geometry.md`` (rows of estimators not run are kept from the last run).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scatterscan.estimate.ratio import RatioSettings
from scatterscan.evaluate import evaluate
from scatterscan.pipeline import ReconstructSettings, reconstruct_scan
from scatterscan.simulate.scenes import builtin_scene
from scatterscan.simulate.writer import simulate_scan

HERE = Path(__file__).resolve().parent
SCENES = {
    "white-plate": "orthographic, 4 m, orthogonal to the walls",
    "white-plate-perspective": "pinhole, 1 m, distortion k1 = -0.08",
    "white-plate-oblique": "orthographic, 4 m, 20° off the walls' normals",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-geometry"))
    ap.add_argument("--models", default="fit,paper,paper-exact")
    ap.add_argument("--resolution", default="1024x768")
    ap.add_argument("--shots", type=int, default=None)
    args = ap.parse_args()
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, rig in SCENES.items():
        scan = args.work / name
        if not scan.exists():
            t = time.perf_counter()
            simulate_scan(builtin_scene(name, w, h, shots=args.shots), scan, seed=0)
            print(f"simulated {name} in {time.perf_counter() - t:.0f} s", flush=True)
        truth = scan.parent / f"{scan.name}.truth.csv"
        for model in args.models.split(","):
            for refraction in (True, False):
                if name == "white-plate" and not refraction:
                    continue  # orthogonal orthographic views: refraction changes nothing
                out = args.work / f"out-{name}-{model}-{'refr' if refraction else 'straight'}"
                est = "paper" if model.startswith("paper") else model
                ratio = RatioSettings(falloff="exact" if model == "paper-exact" else "1/k")
                reconstruct_scan(scan, out, model=est,
                                 settings=ReconstructSettings(model=est, refraction=refraction,
                                                              ratio=ratio))
                shots = json.loads((out / "report.json").read_text())["shots"]
                dt = sum(sum(s.get("timings_s", {}).values()) for s in shots)
                s = evaluate(out / "points.csv", truth)["summary"]

                def fmt(v):
                    return "–" if v is None else f"{v:.3f}"

                d2 = " / ".join(fmt(v) for v in s["median_2d_px"].values()) or "–"
                rows.append(f"| {name} | {rig} | {model} | {'yes' if refraction else 'no'} "
                            f"| {s['n_ok']}/{s['n']} | {fmt(s['median_3d_mm'])} "
                            f"| {fmt(s['max_3d_mm'])} | {d2} | {dt / max(s['n'], 1):.1f} |")
                print(rows[-1], flush=True)
    head = ("| scene | cameras | estimator | refraction | ok | median 3D (mm) | max 3D (mm) "
            "| median 2D (px, per camera) | s/shot |\n|---|---|---|---|---|---|---|---|---|")
    # keep the rows of other estimators from an earlier run at the same resolution
    old = HERE / "geometry.md"
    if old.exists() and old.read_text().startswith(f"Resolution {w}x{h}."):
        key = lambda r: tuple(c.strip() for c in r.split("|")[1:5])  # noqa: E731
        mine = {key(r) for r in rows}
        kept = [r for r in old.read_text().splitlines() if r.startswith("| white-plate")
                and key(r) not in mine]
        order = {n: i for i, n in enumerate(SCENES)}
        rows = sorted(rows + kept, key=lambda r: (order.get(key(r)[0], 99), key(r)[2], key(r)[3] != "yes"))
    table = f"Resolution {w}x{h}.\n\n" + head + "\n" + "\n".join(rows)
    (HERE / "geometry.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
