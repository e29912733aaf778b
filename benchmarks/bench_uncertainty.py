"""Calibration of the fit's 1-sigma uncertainty (``sigma_mm``): the sets it is set on.

Usage::

    python benchmarks/bench_uncertainty.py [--work DIR] [--out benchmarks/uncertainty.md]

Simulates (default noise) and reconstructs (default settings) the calibration sets:
the ``sweep`` scene's 8 x 8 raster at 512 x 384 (seed 0), ``white-plate`` at 512 x 384
(seeds 1-4) and at 1024 x 768 (seeds 1-3), its bracketed version at 1024 x 768 (seeds
1-2) and ``glossy-plate`` at 1024 x 768 (seeds 1-3); 206 points in all, none of them the
seed-0 scans of the README's accuracy table or the full ``sweep``, which check the
result. (Scans and results already in ``--work`` are reused: delete the results after
changing the code.)

For every ok point it takes the error along the beam ``e``, the reported ``sigma_mm``
and, from these, the statistical width ``w = sqrt(sigma^2 - floor^2) / k`` (``k`` =
``SIGMA_CALIBRATION``, ``floor`` = ``estimate.fit.sigma_floor_mm`` at the point: the chi-square
curvature alone) and the beam's image scale ``delta`` (mm along the beam per pixel, the
cameras combined). It prints, per set and pooled, how often ``|e| <= sigma`` (the 1σ
coverage) and the quantiles of ``|e| / sigma``, and the calibration ``(k, c)`` of
``sigma^2 = (k w)^2 + (c delta)^2`` on a grid (``k`` in steps of 0.05, ``c`` in px in steps
of 0.005) that brings the pooled coverage nearest 68.3 % with every set nearest it
(the least ``|pooled - 68.3 %| + max over sets |set - 68.3 %|``).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from scatterscan.estimate.fit import SIGMA_CALIBRATION, SIGMA_FLOOR_PX, sigma_floor_mm
from scatterscan.io.report import read_report
from scatterscan.io.scan import load_scan
from scatterscan.run.batch import reconstruct_scan
from scatterscan.simulator.scene import scene_from_dict
from scatterscan.simulator.scenes import BUILTIN_SCENES
from scatterscan.simulator.writer import simulate_scan, truth_path_for

#: (label, scene, width, height, seeds, bracket, keyword arguments of the scene)
SETS = [
    ("sweep 8 x 8, 512 x 384", "sweep", 512, 384, [0], False, {"n": 8}),
    ("white-plate, 512 x 384", "white-plate", 512, 384, [1, 2, 3, 4], False, {}),
    ("white-plate, 1024 x 768", "white-plate", 1024, 768, [1, 2, 3], False, {}),
    ("white-plate bracketed, 1024 x 768", "white-plate", 1024, 768, [1, 2], True, {}),
    ("glossy-plate, 1024 x 768", "glossy-plate", 1024, 768, [1, 2, 3], False, {}),
]
TARGET = 0.683


def _points(scan_dir: Path, out: Path) -> np.ndarray:
    """Per ok point with a sigma: ``|e|`` along the beam, ``sigma``, ``w`` and ``delta``."""
    cams = load_scan(scan_dir).cameras()
    pts = {r["shot"]: r for r in csv.DictReader(open(out / "points.csv"))}
    tru = {r["shot"]: r for r in csv.DictReader(open(truth_path_for(scan_dir)))}
    rep = {s.shot: s for s in read_report(out / "report.json").shots}
    rows = []
    for sid, r in pts.items():
        if r["status"] != "ok" or not r.get("sigma_mm"):
            continue
        X = np.array([float(r[c]) for c in "xyz"])
        e = X - np.array([float(tru[sid][c]) for c in "xyz"])
        d = np.asarray(rep[sid].beam(1).line.direction, float)
        d /= np.linalg.norm(d)
        sigma = float(r["sigma_mm"])
        floor = sigma_floor_mm(cams, X, d)
        w = np.sqrt(max(sigma**2 - floor**2, 0.0)) / SIGMA_CALIBRATION
        rows.append((abs(float(e @ d)), sigma, w, floor / SIGMA_FLOOR_PX))
    return np.array(rows, float).reshape(-1, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-uncertainty"))
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("uncertainty.md"))
    args = ap.parse_args()
    data = []
    for label, scene, w, h, seeds, bracket, kw in SETS:
        parts = []
        for seed in seeds:
            name = f"{scene}{'-bracket' if bracket else ''}-{w}x{h}-s{seed}"
            scan, out = args.work / name, args.work / f"out-{name}"
            if not scan.exists():
                simulate_scan(scene_from_dict(BUILTIN_SCENES[scene](w, h, **kw), scene), scan,
                              seed=seed, bracket=bracket)
            if not (out / "points.csv").exists():
                reconstruct_scan(scan, out)
            parts.append(_points(scan, out))
        data.append((label, np.concatenate(parts)))
        print(label, data[-1][1].shape[0], flush=True)
    pooled = np.concatenate([a for _, a in data])
    lines = ["| set | points | 1σ coverage | median of abs(e) / sigma | its 68th percentile "
             "| median sigma (mm) | median w (mm) | median delta (mm/px) |",
             "|---|---|---|---|---|---|---|---|"]
    for label, a in data + [("pooled", pooled)]:
        z = a[:, 0] / a[:, 1]
        lines.append(f"| {label} | {a.shape[0]} | {np.mean(z <= 1) * 100:.0f} % | "
                     f"{np.median(z):.2f} | {np.percentile(z, 68):.2f} | {np.median(a[:, 1]):.4f} | "
                     f"{np.median(a[:, 2]):.4f} | {np.median(a[:, 3]):.3f} |")
    best = None
    for k in np.arange(0.80, 2.001, 0.05):
        for c in np.arange(0.0, 0.1001, 0.005):
            cov = [float(np.mean(a[:, 0] <= np.hypot(k * a[:, 2], c * a[:, 3]))) for _, a in data]
            pool = float(np.mean(pooled[:, 0] <= np.hypot(k * pooled[:, 2], c * pooled[:, 3])))
            score = abs(pool - TARGET) + max(abs(x - TARGET) for x in cov)
            if best is None or score < best[0] - 1e-12:
                best = (score, k, c, pool, cov)
    _, k, c, pool, cov = best
    text = (f"Code: SIGMA_CALIBRATION = {SIGMA_CALIBRATION}, SIGMA_FLOOR_PX = {SIGMA_FLOOR_PX}.\n\n"
            + "\n".join(lines)
            + f"\n\nBest calibration on the grid: k = {k:.2f}, c = {c:.3f} px: pooled coverage "
              f"{pool * 100:.1f} %, per set "
            + ", ".join(f"{x * 100:.0f} %" for x in cov) + ".\n")
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
