"""The paper's score (``--model paper``) with the 1/k fall-off vs the exact one, as the medium
thickens and the tank shrinks.

Usage::

    python benchmarks/bench_falloff.py [--work DIR] [--size 512x384] [--shots 0,5,6,11]
                                       [--sigmas 1,3,10] [--halves 300,200,150]
                                       [--ray-lengths none,96] [--out benchmarks/falloff.md]

Each scene is the built-in ``white-plate`` (simulated with noise, seed 0, at the reduced size,
the chosen shots of its 12) with the medium's ``sigma_t`` times 1, 3, 10 (the paper's
1.23e-4 /mm up to 1.23e-3 /mm) and the tank's half-size 300 (the paper's 60 cm tank, centred
on the origin), 200 or 150 mm (centred on the plate, ``(0, -90, 0)``, which stays inside: it
spans y = -172 .. -8 mm and |x|, |z| <= 91 mm); a laser outside the smaller tank is moved
along its beam to 10 mm inside the walls (same beams). The variants are the full grid
``sigmas x halves``. Every scan is reconstructed with ``ReconstructSettings(model="paper")``
and ``RatioSettings(falloff=..., ray_length_px=...)`` for each fall-off (``1/k``, ``exact``) and
ray length (``none``: to the image border, the default); the table gives the median / max 3D
error (mm) of the shots over both cameras' fused point, and the time per shot of the estimate.
Written to ``benchmarks/falloff.md`` (Markdown) and printed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.estimate.paper.ratio import RatioSettings
from scatterscan.io.report import read_report
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scene import scene_from_dict
from scatterscan.simulator.scenes import PLATE_C, white_plate
from scatterscan.simulator.writer import simulate_scan

HERE = Path(__file__).resolve().parent
PAPER_SIGMA = 1.23e-4


def scene_dict(width: int, height: int, shots: list[int], sigma_factor: float, half: float) -> dict:
    """The white-plate scene with a scaled ``sigma_t`` and a cubic tank of half-size ``half``."""
    d = white_plate(width, height)
    d["name"] = f"white-plate-s{sigma_factor:g}-t{half:g}"
    d["shots"] = [d["shots"][i] for i in shots]
    d["medium"]["sigma_t"] = PAPER_SIGMA * sigma_factor
    centre = np.zeros(3) if half >= 300 else PLATE_C
    lo, hi = centre - half, centre + half
    d["tank"]["min"], d["tank"]["max"] = lo.tolist(), hi.tolist()
    for shot in d["shots"]:  # the laser must be in the tank: move it along its beam, 10 mm inside
        aim, origin = np.asarray(shot["aim"], float), np.asarray(shot["origin"], float)
        back = (origin - aim) / np.linalg.norm(origin - aim)
        with np.errstate(divide="ignore"):
            t_exit = np.min(np.maximum((lo - aim) / back, (hi - aim) / back))
        shot["origin"] = (aim + min(np.linalg.norm(origin - aim), t_exit - 10.0) * back).tolist()
    return d


def _estimate_seconds(out: Path) -> float:
    shots = read_report(out / "report.json").shots
    times = [s.timings_s.get("estimate", np.nan) for s in shots]
    return float(np.nanmean(times)) if times else float("nan")


def _fmt(v) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_falloff"), help="scratch folder")
    ap.add_argument("--size", default="512x384", help="image size WxH")
    ap.add_argument("--shots", default="0,5,6,11", help="indices of white-plate's 12 shots")
    ap.add_argument("--sigmas", default="1,3,10", help="sigma_t factors (x 1.23e-4 /mm)")
    ap.add_argument("--halves", default="300,200,150", help="tank half-sizes (mm)")
    ap.add_argument("--ray-lengths", default="none,96", help="ray_length_px values ('none': to the border)")
    ap.add_argument("--out", type=Path, default=HERE / "falloff.md", help="Markdown table to write")
    args = ap.parse_args()
    width, height = (int(x) for x in args.size.lower().split("x"))
    shots = [int(x) for x in args.shots.split(",")]
    sigmas = [float(x) for x in args.sigmas.split(",")]
    halves = [float(x) for x in args.halves.split(",")]
    lengths = [None if x.strip().lower() == "none" else float(x) for x in args.ray_lengths.split(",")]
    runs = [(ff, rl) for rl in lengths for ff in ("1/k", "exact")]

    def label(ff: str, rl: float | None) -> str:
        return f"{ff}, rays {'to border' if rl is None else f'{rl:g} px'}"

    head = ("| σt (×1.23e-4 /mm) | tank half-size (mm) | "
            + " | ".join(f"{label(ff, rl)}: median / max 3D (mm)" for ff, rl in runs)
            + " | s/shot (" + ", ".join(label(ff, rl) for ff, rl in runs) + ") |")
    lines = [head, "|" + "---|" * (3 + len(runs))]
    print(head, flush=True)
    t_all = time.perf_counter()
    for sf in sigmas:
        for half in halves:
            d = scene_dict(width, height, shots, sf, half)
            scan = args.work / d["name"]
            sim = simulate_scan(scene_from_dict(d, d["name"]), scan, seed=0, force=True)
            cells, secs = [], []
            for ff, rl in runs:
                out = args.work / f"out-{d['name']}-{ff.replace('/', '')}-{rl or 'border'}"
                settings = ReconstructSettings(model="paper", ratio=RatioSettings(falloff=ff, ray_length_px=rl))
                reconstruct_scan(scan, out, settings=settings)
                s = evaluate(out / "points.csv", sim.truth_csv).summary
                ok = "" if s.n_ok == s.n else f" ({s.n_ok}/{s.n} ok)"
                cells.append(f"{_fmt(s.median_3d_mm)} / {_fmt(s.max_3d_mm)}{ok}")
                secs.append(_fmt(_estimate_seconds(out)))
            row = f"| {sf:g} | {half:g} | " + " | ".join(cells) + " | " + ", ".join(secs) + " |"
            lines.append(row)
            print(row, flush=True)
    note = (f"\nwhite-plate at {width}x{height}, shots {','.join(str(i + 1) for i in shots)} of 12 "
            f"(noise on, seed 0); `--model paper`, default `RatioSettings` but `falloff` and "
            f"`ray_length_px`; both cameras' points fused as the pipeline does. "
            f"Total {time.perf_counter() - t_all:.0f} s.\n")
    text = "\n".join(lines) + "\n" + note
    print(note)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
