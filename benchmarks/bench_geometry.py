"""Perspective cameras and refraction (issue 5, items 1-2): the README's "before / after" rows.

Usage::

    python benchmarks/bench_geometry.py [--work DIR] [--models fit,paper,paper-exact]
                                        [--resolution 1024x768] [--seeds 0,1,2,3]

Simulates (seed 0, default noise) the white plate three ways -- the paper's orthographic
cameras 4 m away looking orthogonally through the walls (``white-plate``), pinhole
cameras 1 m away with lens distortion (``white-plate-perspective``), and the
orthographic cameras turned 20 deg off the walls' normals (``white-plate-oblique``) --
and reconstructs each with refraction through the walls (the default) and with
straight view rays (``--no-refraction``). Estimators: ``fit`` (the default), ``paper``
(the paper's score, 1/k; k in 3D for pinholes) and ``paper-exact`` (the paper's score
with the exact fall-off, ``--falloff exact``). Prints a Markdown table and writes
``benchmarks/geometry.md`` (rows of estimators not run are kept from the last run).

``--seeds`` (default ``0``): the table is seed 0's; with more seeds every scene is also
simulated with the others' noise (``NAME-sSEED``; the geometry is the same) and a second
table pools each scene's 3D errors over all the seeds (refraction on), with each
scene's median, mean and max against the orthographic ``white-plate``'s: issue 5's goal
for pinholes at 1 m is the orthographic accuracy at 4 m within 20 %.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.estimate.paper.ratio import RatioSettings
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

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
    ap.add_argument("--seeds", default="0", help="noise seeds, comma-separated (the table: the first)")
    args = ap.parse_args()
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    seeds = [int(x) for x in args.seeds.split(",")]
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    errors: dict[tuple[str, str], list[float]] = {}  # (scene, model) -> 3D errors, all seeds
    for seed in seeds:
        for name, rig in SCENES.items():
            rows += _scene(args, name, rig, seed, w, h, errors, table=seed == seeds[0])
    head = ("| scene | cameras | estimator | refraction | ok | median 3D (mm) | max 3D (mm) "
            "| median 2D (px, per camera) | s/shot |\n|---|---|---|---|---|---|---|---|---|")
    # keep the rows of other estimators from an earlier run at the same resolution
    old = HERE / "geometry.md"
    same = (f"Resolution {w}x{h}, seed {seeds[0]}.",) + ((f"Resolution {w}x{h}.",) if seeds[0] == 0 else ())
    if old.exists() and old.read_text().startswith(same):
        key = lambda r: tuple(c.strip() for c in r.split("|")[1:5])  # noqa: E731
        mine = {key(r) for r in rows}
        kept = [r for r in old.read_text().split("\n\n")[1].splitlines()
                if r.startswith("| white-plate") and key(r) not in mine]
        order = {n: i for i, n in enumerate(SCENES)}
        rows = sorted(rows + kept, key=lambda r: (order.get(key(r)[0], 99), key(r)[2], key(r)[3] != "yes"))
    table = f"Resolution {w}x{h}, seed {seeds[0]}.\n\n" + head + "\n" + "\n".join(rows) + "\n"
    if len(seeds) > 1:
        table += "\n" + _pooled(errors, seeds) + "\n"
    (HERE / "geometry.md").write_text(table)
    print(table)


def _pooled(errors: dict[tuple[str, str], list[float]], seeds: list[int]) -> str:
    """The table of 3D errors pooled over ``seeds`` (refraction on), each scene against
    the orthographic ``white-plate`` of the same estimator."""
    lines = [f"Pooled over seeds {', '.join(map(str, seeds))} (refraction on; against "
             "`white-plate`, the orthographic cameras at 4 m):", "",
             "| scene | estimator | points | median 3D (mm) | mean 3D (mm) | max 3D (mm) "
             "| median / ortho | mean / ortho | max / ortho |", "|---|---|---|---|---|---|---|---|---|"]
    for (name, model), e in errors.items():
        e = np.asarray(e)
        ref = np.asarray(errors.get(("white-plate", model), []))
        stats = [float(np.median(e)), float(np.mean(e)), float(np.max(e))] if e.size else [np.nan] * 3
        base = [float(np.median(ref)), float(np.mean(ref)), float(np.max(ref))] if ref.size else [np.nan] * 3
        rel = " | ".join(f"{100 * (a / b - 1):+.0f} %" for a, b in zip(stats, base, strict=True))
        lines.append(f"| {name} | {model} | {e.size} | " + " | ".join(f"{v:.3f}" for v in stats)
                     + f" | {rel} |")
    return "\n".join(lines)


def _scene(args, name: str, rig: str, seed: int, w: int, h: int,
           errors: dict[tuple[str, str], list[float]], table: bool) -> list[str]:
    """Simulate (once) and reconstruct one scene with one seed: its table rows (when
    ``table``); every refracted fit's 3D errors go into ``errors``."""
    rows = []
    tag = name if seed == 0 else f"{name}-s{seed}"
    scan = args.work / tag
    if not scan.exists():
        t = time.perf_counter()
        simulate_scan(builtin_scene(name, w, h, shots=args.shots), scan, seed=seed)
        print(f"simulated {tag} in {time.perf_counter() - t:.0f} s", flush=True)
    truth = scan.parent / f"{scan.name}.truth.csv"
    for model in args.models.split(","):
        for refraction in (True, False):
            if name == "white-plate" and not refraction:
                continue  # orthogonal orthographic views: refraction changes nothing
            if not table and not refraction:
                continue  # the other seeds: only the pooled (refracted) errors
            out = args.work / f"out-{tag}-{model}-{'refr' if refraction else 'straight'}"
            est = "paper" if model.startswith("paper") else model
            ratio = RatioSettings(falloff="exact" if model == "paper-exact" else "1/k")
            res = reconstruct_scan(scan, out, settings=ReconstructSettings(model=est, refraction=refraction,
                                                                           ratio=ratio))
            dt = sum(sum(s.timings_s.values()) for s in res.report.shots)
            ev = evaluate(out / "points.csv", truth)
            s = ev.summary
            if refraction:
                errors.setdefault((name, model), []).extend(
                    e.error_3d_mm for e in ev.shots if e.error_3d_mm is not None)
            if not table:
                print(f"seed {seed}: {name} {model}: median {s.median_3d_mm} mm", flush=True)
                continue

            def fmt(v):
                return "–" if v is None else f"{v:.3f}"

            d2 = " / ".join(fmt(v) for v in s.median_2d_px.values()) or "–"
            rows.append(f"| {name} | {rig} | {model} | {'yes' if refraction else 'no'} "
                        f"| {s.n_ok}/{s.n} | {fmt(s.median_3d_mm)} "
                        f"| {fmt(s.max_3d_mm)} | {d2} | {dt / max(s.n, 1):.1f} |")
            print(rows[-1], flush=True)
    return rows


if __name__ == "__main__":
    main()
