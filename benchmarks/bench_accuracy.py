"""Accuracy table of the README: every built-in scene, both estimators, and the Mitsuba sample.

Usage::

    python benchmarks/bench_accuracy.py [--work DIR] [--scenes white-plate,...]
                                        [--models fit,halo,lambert,paper] [--resume]

Simulates each built-in scene at its default size with default noise (seed 0),
reconstructs it with each estimator, evaluates against the truth, and prints a
Markdown table (also written to ``benchmarks/accuracy.md``): shots ok, 3D and 2D
errors, how often the 1-sigma interval (``sigma_mm``) holds the true point, and the
error of sigma_t estimated from the trail (``medium_from_scan``), and the time per
shot (the sum of the stages in ``report.json``). The bracketed
white-plate (``--bracket``) and the Mitsuba 3 sample (``shared/samples``) are
included. Estimators: ``fit`` (the default, with the mirror crossing where a reflected
beam's trail is seen), ``halo`` (``fit`` with ``--no-mirror``: the halo fit alone),
``lambert`` (the halo fit without its glossy model, ``FitSettings(gloss_exponents=())``)
and ``paper``; ``halo`` rows are written only for the scenes with a mirror-like target,
``lambert`` rows only for those with a glossy one.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from scatterscan import evaluate
from scatterscan.estimate.fit import FitSettings
from scatterscan.io.report import ScanReport
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parent.parent / "shared" / "samples" / "mitsuba-plate"
#: scenes whose target sends a reflected beam (their ``halo`` row: the fit without it)
MIRROR_SCENES = ("spoon", "cd-r")
#: scenes whose target is glossy (their ``lambert`` row: the fit without its glossy model)
GLOSSY_SCENES = ("glossy-plate", "spoon", "cd-r")


def _medium(rep: ScanReport, truth_sigma_t: float | None) -> str:
    med = rep.medium_from_scan
    if med is None or truth_sigma_t is None:
        return "–"
    if med.sigma_t is None:
        return f"none usable of {med.n_rejected}"
    return (f"{(med.sigma_t / truth_sigma_t - 1) * 100:+.1f} % ({med.n_shots} of "
            f"{med.n_shots + med.n_rejected} shots)")


def _row(name, model, ev, seconds, medium="–"):
    s = ev.summary
    n_ok, n = s.n_ok, s.n

    def fmt(v):
        return "–" if v is None else f"{v:.3f}"

    d2 = s.median_2d_px
    d2s = " / ".join(fmt(v) for v in d2.values()) if d2 else "–"
    statuses = sorted({r.status for r in ev.shots if r.status != "ok"})
    cov = s.sigma_coverage
    covs = "–" if cov is None else f"{cov * 100:.0f} % of {s.sigma_n}"
    return (f"| {name} | {model} | {n_ok}/{n} | {fmt(s.median_3d_mm)} | {fmt(s.max_3d_mm)} "
            f"| {d2s} | {', '.join(statuses) or '–'} | {covs} | {medium} | {seconds / max(n, 1):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-accuracy"))
    ap.add_argument("--scenes",
                    default="white-plate,white-plate-bracket,glossy-plate,occluded-plate,spoon,cd-r")
    ap.add_argument("--models", default="fit,halo,lambert,paper")
    ap.add_argument("--no-sample", action="store_true")
    ap.add_argument("--resume", action="store_true",
                    help="keep the shots already reconstructed in --work (same settings)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    jobs = []
    sigma_t: dict[str, float] = {}
    for name in args.scenes.split(","):
        bracket = name.endswith("-bracket")
        scene = name.removesuffix("-bracket")
        scan = args.work / name
        sigma_t[name] = builtin_scene(scene, shots=1).medium.sigma_t
        if not scan.exists():
            t = time.perf_counter()
            simulate_scan(builtin_scene(scene), scan, bracket=bracket, seed=0)
            print(f"simulated {name} in {time.perf_counter() - t:.0f} s", flush=True)
        jobs.append((name, scan, scan.parent / f"{scan.name}.truth.csv"))
    if not args.no_sample and SAMPLE.exists():
        jobs.append(("mitsuba-plate (sample)", SAMPLE, SAMPLE.parent / "mitsuba-plate.truth.csv"))
        from scatterscan.io.scan import load_scan

        med = load_scan(SAMPLE).medium
        if med is not None:
            sigma_t["mitsuba-plate (sample)"] = med.sigma_t
    for name, scan, truth in jobs:
        for model in args.models.split(","):
            if (model == "halo" and name not in MIRROR_SCENES) or \
                    (model == "lambert" and name not in GLOSSY_SCENES):
                continue
            out = args.work / f"out-{scan.name}-{model}"
            if model == "halo":
                settings = ReconstructSettings(mirror=False)
            elif model == "lambert":
                settings = ReconstructSettings(mirror=False, fit=FitSettings(gloss_exponents=()))
            else:
                settings = ReconstructSettings(model=model)
            res = reconstruct_scan(scan, out, settings=settings, resume=args.resume)
            dt = sum(sum(s.timings_s.values()) for s in res.report.shots)
            ev = evaluate(out / "points.csv", truth)
            label = {"halo": "fit --no-mirror", "lambert": "fit --no-mirror, Lambertian only"}.get(
                model, model)
            rows.append(_row(name, label, ev, dt, _medium(res.report, sigma_t.get(name))))
            print(rows[-1], flush=True)
    head = ("| scan | estimator | ok | median 3D (mm) | max 3D (mm) | median 2D (px, per camera) "
            "| other status | 1σ coverage | σt from the trail | s/shot |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    table = head + "\n" + "\n".join(rows)
    (HERE / "accuracy.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
