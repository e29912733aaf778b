"""Issues 22 / 23: what the tool tells the user about each point, on scans it did not make.

Usage::

    python benchmarks/bench_status.py --work DIR [--glare-shots 3] [--out benchmarks/status.md]

Reads the results that ``benchmarks/bench_independent.py --work DIR`` left there (each
scene's ``NAME-VARIANT-res`` beside its ``NAME-VARIANT.truth.csv``: the Mitsuba renders and
our simulator's of the same geometry) and adds one pair that it makes and reconstructs
itself: in ``DIR/glare`` the ``white-plate`` at 256 x 192 (seed 0) with and without a lens
glare that the manifest does not declare (0.5 % of the light in a 15 px tail, the lens of
issue 22's held-out scans); and in ``DIR/rig`` the ``white-plate`` at 512 x 384 (seed 0)
reconstructed with ``--rigs`` sets of cameras off by a calibration error drawn from a
covariance (0.03° in each rotation, 0.05 mm in each shift, a focal scale of 3e-4: the
calibration error of issue 23's held-out row), that covariance written as the scan's
``calibration.toml``, pooled into one row.

For every point, ``ok`` or flagged (a flagged point's coordinates are the report's
``point_rejected``), it takes the error along the beam and the reported 1-sigma along the
beam: the statistical part alone (``sigma_stat_mm``, what ``sigma_mm`` was before the
model term) and the total (``sigma_mm``). It prints, per set, the statuses, the median 3D
error, the median σ, the 1σ coverage of each (the share of points whose error along the
beam is at most σ) and, among the ``ok`` points, the largest error along the beam in
units of σ and how many are more than 4σ off; and across the beam, the median error
and the median ``sigma_beam_mm``. Nothing here is fitted: ``SUSPECT_P`` is a significance and the model term a
random-effects standard error (``docs/estimator-fit.md``).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import tomli_w

SCATTERSCAN = [sys.executable, "-m", "scatterscan.cli"]
#: the held-out scans' lens (issue 22): a 0.7 px core, 0.5 % of the light in a 15 px tail
GLARE = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}


def _cli(*args: str) -> None:
    p = subprocess.run([*SCATTERSCAN, *args], capture_output=True, text=True)
    if p.returncode not in (0, 1):
        sys.exit(f"scatterscan {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()}")


def glare_pair(work: Path, shots: int) -> list[Path]:
    """The clean and the glared white plate, simulated and reconstructed (kept if there)."""
    from scatterscan.simulator.scenes import BUILTIN_SCENES

    out = []
    for name, lens in (("clean", None), ("glare", GLARE)):
        scan, res = work / f"plate-{name}-own", work / f"plate-{name}-own-res"
        if not (scan / "scan.toml").exists():
            data = BUILTIN_SCENES["white-plate"](256, 192, shots)
            for cam in data["cameras"]:
                if lens:
                    cam["psf"] = dict(lens)
            toml = work / f"plate-{name}.toml"
            work.mkdir(parents=True, exist_ok=True)
            toml.write_text(tomli_w.dumps(data))
            _cli("simulate", str(toml), "-o", str(scan), "--seed", "0", "--force")
        if not (res / "report.json").exists():
            _cli("reconstruct", str(scan), "-o", str(res), "--quiet")
        out.append(res)
    return out


#: the calibration error of the ``rig`` set: rotations (rad), shifts (mm), relative focal
RIG_SIGMA = {"r": np.deg2rad(0.03), "t": 0.05, "f": 3e-4}


def perturbed_rigs(work: Path, rigs: int, shots: int = 4) -> list[Path]:
    """``rigs`` copies of a white-plate scan whose cameras are off by a draw from
    :data:`RIG_SIGMA`'s covariance, which each carries as its ``calibration.toml``."""
    import shutil

    from scatterscan.calibrate.manifest_edit import update_rig
    from scatterscan.geometry.camera_params import apply_camera_change
    from scatterscan.io.calibration import CALIBRATION_FORMAT, CalibrationRecord
    from scatterscan.io.scan import CameraSpec, load_scan
    from scatterscan.simulator.scenes import builtin_scene
    from scatterscan.simulator.writer import simulate_scan

    base = work / "base"
    if not (base / "scan.toml").exists():
        simulate_scan(builtin_scene("white-plate", 512, 384, shots=shots), base, seed=0)
    scan = load_scan(base)
    cams = scan.cameras()
    names, sig = [], []
    for c in cams:
        for n in ("fx", "fy", "rx", "ry", "rz", "tx", "ty"):
            names.append(f"{c.name}.{n}")
            sig.append(RIG_SIGMA["f"] * c.K[0, 0] if n in ("fx", "fy") else RIG_SIGMA[n[0]])
    C = np.diag(np.square(sig))
    rng = np.random.default_rng(0)
    out = []
    for k in range(rigs):
        dx = rng.multivariate_normal(np.zeros(len(names)), C)
        res = work / f"plate-rig{k}-own-res"
        if not (res / "report.json").exists():
            target = work / f"plate-rig{k}-own"
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(base, target)
            shutil.copy(work / "base.truth.csv", work / f"plate-rig{k}-own.truth.csv")
            moved = []
            for c in cams:
                mine = [i for i, n in enumerate(names) if n.startswith(c.name + ".")]
                moved.append(apply_camera_change(c, [names[i].split(".")[1] for i in mine], dx[mine]))
            record = CalibrationRecord(format=CALIBRATION_FORMAT, rms_px=0.0, residual_sigma_px=0.0, dof=0,
                                       parameters=names, covariance=C.tolist(), tank=scan.tank,
                                       cameras=[CameraSpec.model_validate(c.to_dict()) for c in moved])
            update_rig(target, moved, None if scan.tank is None else scan.tank.model_dump(), record)
            _cli("reconstruct", str(target), "-o", str(res), "--quiet")
        out.append(res)
    return out


def points(res: Path) -> list[dict]:
    """Per point of ``res``: status, 3D error, total and statistical sigma."""
    truth = res.parent / (res.name[: -len("-res")] + ".truth.csv")
    t = {r["shot"]: np.array([float(r[k]) for k in "xyz"]) for r in csv.DictReader(truth.open())}
    rows = {r["shot"]: r for r in csv.DictReader((res / "points.csv").open())}
    out = []
    for shot in json.loads((res / "report.json").read_text())["shots"]:
        for beam in shot.get("beams") or []:
            row = rows.get(shot["shot"], {})
            xyz = beam.get("point_rejected") or ([float(row[k]) for k in "xyz"] if row.get("x") else None)
            if xyz is None or not row.get("sigma_mm"):
                out.append({"status": beam["status"], "err": None})
                continue
            e = np.array(xyz) - t[shot["shot"]]
            b = np.array(beam["line"]["direction"], float)
            b = b / np.linalg.norm(b)
            out.append({"status": beam["status"], "err3d": float(np.linalg.norm(e)),
                        "err": abs(float(e @ b)), "lateral": float(np.linalg.norm(e - (e @ b) * b)),
                        "beam": float(row.get("sigma_beam_mm") or "nan"),
                        "sigma": float(row["sigma_mm"]), "stat": float(row.get("sigma_stat_mm") or row["sigma_mm"])})
    return out


def _cov(ps: list[dict], key: str) -> str:
    return f"{100 * np.mean([p['err'] <= p[key] for p in ps]):.0f} %"


def line(name: str, ps: list[dict]) -> str:
    measured = [p for p in ps if p["err"] is not None]
    statuses = ", ".join(f"{sum(p['status'] == s for p in ps)} {s}"
                         for s in sorted({p["status"] for p in ps}, key=lambda s: (s != "ok", s)))
    if not measured:
        return f"| {name} | {statuses} | – | – | – | – | – | – | – |"
    ok = [p for p in measured if p["status"] == "ok"]
    z = [p["err"] / p["sigma"] for p in ok]
    worst = f"{max(z):.1f}" if z else "–"
    return (f"| {name} | {statuses} | {np.median([p['err3d'] for p in measured]):.3f} | "
            f"{np.median([p['stat'] for p in measured]):.3f} → {np.median([p['sigma'] for p in measured]):.3f} | "
            f"{_cov(measured, 'stat')} → {_cov(measured, 'sigma')} | {worst} | {sum(v > 4 for v in z)} | "
            f"{np.median([p['lateral'] for p in measured]):.3f} / {np.median([p['beam'] for p in measured]):.3f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--glare-shots", type=int, default=3)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    results = {p.name[: -len("-res")]: [p] for p in sorted(args.work.glob("*-res")) if (p / "report.json").exists()}
    results.update({p.name[: -len("-res")]: [p] for p in glare_pair(args.work / "glare", args.glare_shots)})
    rigs = perturbed_rigs(args.work / "rig", args.rigs)
    results[f"plate-rig-own ({len(rigs)} rigs off by a calibration error)"] = rigs
    head = ["| set | statuses | median error (mm) | median σ: stat → total (mm) | 1σ coverage: stat → total "
            "| ok: max error / σ | ok: > 4σ | across the beam: median error / σ_beam (mm) |",
            "|---|---|---|---|---|---|---|---|"]
    lines = head + [line(name, [p for r in dirs for p in points(r)]) for name, dirs in results.items()]
    intro = ["# What the tool says about each point, on scans it did not make", "",
             "Written by `python benchmarks/bench_status.py --work W` (`benchmarks/bench_status.py`: what each "
             "row is) over the results of `benchmarks/bench_independent.py --work W` (Mitsuba's renders and "
             "our simulator's of the same geometry, `benchmarks/independent.md`). σ and errors along the beam; "
             "a flagged point's coordinates from the report. Statuses and σ: `docs/estimator-fit.md`, "
             "\"Whether the images agree about the point\".", ""]
    text = "\n".join(intro + lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
