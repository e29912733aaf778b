"""8-bit brackets through a camera response vs the float scan of the same shots.

Usage::

    python benchmarks/bench_response.py [--work DIR] [--width 320] [--height 240] [--shots 6]
                                        [--resume]

Simulates the white plate (seed 0, default noise) at a small size four times: float
images; 16-bit linear brackets; 8-bit brackets through the ``film`` response (a toe
and a shoulder, ``docs/scenes.md``); 8-bit brackets through the ``gamma`` response. The
8-bit scans are reconstructed three times: with the response recovered from each shot's
own bracket (``response = "nonlinear"``, what the simulator writes); with a curve that
``calibrate_response`` (``scatterscan calibrate response``) recovered from a bracket of
a static textured target (:func:`scatterscan.simulator.sensor.write_calibration_bracket`,
the same sensor) written into the scan folder; and, for reference, with the sensor's
true response as the curve (the best the 8-bit files allow). Prints a Markdown table of
the 3D errors (``evaluate``) with each median relative to the float scan's (the issue's
target: 8-bit brackets within 25 % of it) and to the 16-bit linear bracket's (the same
exposures and the same photon noise: the simulator draws it before the response and the
quantisation). ``--resume`` keeps the scans and the shots already reconstructed in
``--work``.
"""

from __future__ import annotations

import argparse
import shutil
import tomllib
from pathlib import Path

import numpy as np

from scatterscan import evaluate
from scatterscan.calibrate.response import calibrate_response
from scatterscan.io.response import ResponseCurve, write_response_curve
from scatterscan.io.scan import load_scan, write_manifest
from scatterscan.run.batch import reconstruct_scan
from scatterscan.simulator.scene import Scene, SensorSpec
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.sensor import inverse_tone_curve, write_calibration_bracket
from scatterscan.simulator.writer import simulate_scan

#: the scans: name, sensor, whether bracketed
SCANS = (
    ("float", SensorSpec(), False),
    ("16-bit linear", SensorSpec(), True),
    ("8-bit film", SensorSpec(response="film", bits=8), True),
    ("8-bit gamma", SensorSpec(response="gamma", bits=8), True),
)


def _simulate(scene: Scene, sensor: SensorSpec, bracket: bool, scan: Path) -> None:
    if not scan.exists():
        simulate_scan(scene.model_copy(update={"sensor": sensor}), scan, bracket=bracket, seed=0)


def _calibrated(scan: Path, sensor: SensorSpec) -> Path:
    """A copy of ``scan`` whose cameras have a curve from a calibration bracket."""
    out = scan.with_name(scan.name + "-calibrated")
    if out.exists():
        return out
    shutil.copytree(scan, out)
    for cam in load_scan(out).camera_names:
        spec = load_scan(out).camera_spec(cam)
        files = write_calibration_bracket(out / "calibration" / cam, sensor, (spec.height, spec.width))
        cal = calibrate_response(out, cam, files=[f for f, _ in files], times=[t for _, t in files])
        print(f"{scan.name} {cam}: curve from codes {cal.recovery.codes}, "
              f"RMS {cal.recovery.rms_log:.4f}", flush=True)
    return out


def _true_curve(scan: Path, sensor: SensorSpec) -> Path:
    """A copy of ``scan`` whose cameras have the sensor's true response as their curve
    (code 0 at the exposure of half a code): what the 8-bit files themselves allow."""
    out = scan.with_name(scan.name + "-true-curve")
    if out.exists():
        return out
    shutil.copytree(scan, out)
    codes = np.maximum(np.arange(256), 0.5) / 255.0
    write_response_curve(out / "true_response.csv", ResponseCurve(np.log(inverse_tone_curve(codes, sensor))))
    data = tomllib.loads((out / "scan.toml").read_text())
    for cam in data["cameras"]:
        cam["response"] = "curve:true_response.csv"
    write_manifest(out / "scan.toml", data)
    return out


def _errors(scan: Path, truth: Path, resume: bool) -> tuple[str, float | None, float | None]:
    """Shots ok, and the median and the largest 3D error, mm, of ``scan`` reconstructed."""
    out = scan.with_name("out-" + scan.name)
    reconstruct_scan(scan, out, resume=resume)
    s = evaluate(out / "points.csv", truth).summary
    print(f"{scan.name}: {s.n_ok}/{s.n} ok, median {_fmt(s.median_3d_mm)} mm", flush=True)
    return f"{s.n_ok}/{s.n}", s.median_3d_mm, s.max_3d_mm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-response"))
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--shots", type=int, default=6)
    ap.add_argument("--resume", action="store_true",
                    help="keep the shots already reconstructed in --work (same settings)")
    args = ap.parse_args()
    scene = builtin_scene("white-plate", args.width, args.height, args.shots)
    runs = []
    for name, sensor, bracket in SCANS:
        scan = args.work / name.replace(" ", "-")
        _simulate(scene, sensor, bracket, scan)
        truth = scan.parent / f"{scan.name}.truth.csv"
        if sensor.bits == 8:
            runs.append((name, "recovered from each shot", scan, truth))
            runs.append((name, "calibrated curve", _calibrated(scan, sensor), truth))
            runs.append((name, "the sensor's true curve", _true_curve(scan, sensor), truth))
        else:
            runs.append((name, "linear", scan, truth))
    results = [(name, response, *_errors(scan, truth, args.resume)) for name, response, scan, truth in runs]
    refs = [r[3] for r in results[:2]]  # the float scan's and the 16-bit linear bracket's medians
    rows = [f"| {name} | {response} | {ok} | {_fmt(med)} | {_fmt(worst)} | "
            + " | ".join(_rel(med, ref) for ref in refs) + " |"
            for name, response, ok, med, worst in results]
    head = ("| scan | response | ok | median 3D (mm) | max 3D (mm) | median vs float | "
            "median vs 16-bit linear |\n|---|---|---|---|---|---|---|")
    print(head + "\n" + "\n".join(rows))


def _rel(med: float | None, ref: float | None) -> str:
    return "–" if med is None or not ref else f"{(med / ref - 1) * 100:+.0f} %"


def _fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


if __name__ == "__main__":
    main()
