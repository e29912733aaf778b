"""The joint refinement of the point and the beam, against the point on the beam.

Usage::

    python benchmarks/bench_joint.py [--work DIR] [--size 512x384] [--scenes a,b,...]

Simulates each scene (seed 0) at ``--size``, reconstructs it with the default fit twice
(``FitSettings(joint_beam=False)``: the point on the two-view beam; ``True``: the point
refined in 3D with the trails' lines as the beam's measurement, the default), also the
Mitsuba 3 sample, and prints a Markdown table of the 3D errors (written to
``benchmarks/joint.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.estimate.fit import FitSettings
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parent.parent / "shared" / "samples" / "mitsuba-plate"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-joint"))
    ap.add_argument("--size", default="512x384")
    ap.add_argument("--scenes", default="white-plate,occluded-plate,white-plate-perspective")
    ap.add_argument("--no-sample", action="store_true")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    args.work.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name in args.scenes.split(","):
        scan = args.work / name
        if not scan.exists():
            simulate_scan(builtin_scene(name, w, h), scan, seed=0)
        jobs.append((name, scan, scan.parent / f"{scan.name}.truth.csv"))
    if not args.no_sample and SAMPLE.exists():
        jobs.append(("mitsuba-plate (sample)", SAMPLE, SAMPLE.parent / "mitsuba-plate.truth.csv"))
    rows = []
    for name, scan, truth in jobs:
        errs, extra = {}, {}
        for joint in (False, True):
            out = args.work / f"out-{scan.name}-joint{int(joint)}"
            res = reconstruct_scan(scan, out, settings=ReconstructSettings(fit=FitSettings(joint_beam=joint)))
            ev = evaluate(out / "points.csv", truth)
            errs[joint] = {r.shot: r.error_3d_mm for r in ev.shots if r.error_3d_mm is not None}
            if joint:
                # the model fit's estimates report the refinement (a mirror's crossing has none)
                j = [s.estimate.joint for s in res.report.shots
                     if s.estimate is not None and s.estimate.model == "fit"]
                extra["off"] = np.median([x.get("off_beam_mm", np.nan) for x in j if x])
                extra["evals"] = np.median([x.get("evaluations", np.nan) for x in j if x])
        common = sorted(set(errs[False]) & set(errs[True]))
        a = np.array([errs[False][k] for k in common])
        b = np.array([errs[True][k] for k in common])
        better = int(np.sum(b < a))
        rows.append(f"| {name} | {len(common)} | {np.median(a):.3f} / {np.max(a):.3f} | "
                    f"{np.median(b):.3f} / {np.max(b):.3f} | {better} of {len(common)} | "
                    f"{extra['off']:.3f} | {extra['evals']:.0f} |")
        print(rows[-1], flush=True)
    table = (f"Resolution {args.size} (the sample at its own size), seed 0.\n\n"
             "| scan | shots | on the beam: median / max 3D (mm) | joint: median / max 3D (mm) "
             "| shots closer | median distance from the beam (mm) | median evaluations |\n"
             "|---|---|---|---|---|---|---|\n" + "\n".join(rows))
    (HERE / "joint.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
