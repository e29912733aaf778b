"""Lens glare (issue 22): 3D error of a white-plate scan through a lens with a glare tail,
without and with the lens PSF calibrated.

Renders with ``scatterscan simulate`` (float images, noise on):

* ``clean``: the built-in ``white-plate`` at ``--resolution``, the first ``--shots`` shots;
* ``glare``: the same scene with every camera's ``psf`` set to the lens below (a scene
  file); its manifest has no ``psf``, so the reconstruction sees the glare;
* ``point``: the calibration image: one shot of the same rig in clear water
  (``sigma_t = 1e-9 /mm``, no halo, no trail), the lit spot on the plate a point source
  through the same lens.

``glare-calibrated`` is a copy of ``glare`` whose manifest gets each camera's PSF from
``scatterscan calibrate psf SCAN --camera NAME --image point/NAME/p01.tif``. Each scan is
reconstructed (``scatterscan reconstruct``) and evaluated (``scatterscan evaluate``).
The issue's target: the calibrated median 3D error within 50 % of the clean median.

Usage::

    python benchmarks/bench_psf.py [--resolution 256x192] [--shots 4] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import tomli_w

from scatterscan.simulator.scenes import BUILTIN_SCENES

#: The issue's lens: a 0.7 px core, 0.5 % of the light in a 15 px tail of power 1.5.
LENS = {"core_px": 0.7, "tail_fraction": 0.005, "tail_px": 15.0, "tail_power": 1.5}
#: The clear water of the point-source image, 1/mm.
CLEAR_SIGMA_T = 1e-9


def cli(*args: str) -> str:
    """Run ``scatterscan ARGS`` (this checkout's package), its stdout."""
    r = subprocess.run([sys.executable, "-m", "scatterscan.cli", *args], capture_output=True, text=True,
                       check=False)
    if r.returncode != 0:
        sys.exit(f"scatterscan {' '.join(args)} failed ({r.returncode}): {r.stderr.strip()}")
    return r.stdout


def scene_file(path: Path, width: int, height: int, shots: int, sigma_t: float | None = None) -> Path:
    """The white-plate scene with the lens on every camera, as a scene TOML file."""
    data = BUILTIN_SCENES["white-plate"](width, height, shots)
    for cam in data["cameras"]:
        cam["psf"] = dict(LENS)
    if sigma_t is not None:
        data["medium"] = {"sigma_t": sigma_t, "albedo": 1.0, "g": data["medium"].get("g", 0.714)}
    path.write_text(tomli_w.dumps(data))
    return path


def render(work: Path, res: str, shots: int) -> dict[str, Path]:
    """The three scans (see the module docstring), rendered into ``work``."""
    w, h = (int(x) for x in res.split("x"))
    sim = ("--no-known-beam", "--quiet", "--force")
    cli("simulate", "white-plate", "-o", str(work / "clean"), "--resolution", res, "--shots", str(shots), *sim)
    cli("simulate", str(scene_file(work / "glare.toml", w, h, shots)), "-o", str(work / "glare"), *sim)
    cli("simulate", str(scene_file(work / "point.toml", w, h, 1, CLEAR_SIGMA_T)), "-o", str(work / "point"), *sim)
    return {"clean": work / "clean", "glare": work / "glare", "point": work / "point"}


def calibrated_copy(glare: Path, point: Path, out: Path) -> dict[str, dict]:
    """A copy of the glare scan with each camera's PSF calibrated from the point image."""
    shutil.copytree(glare, out)
    shutil.copy(glare.with_suffix(".truth.csv"), out.with_suffix(".truth.csv"))
    fitted = {}
    for cam in tomllib.loads((out / "scan.toml").read_text())["cameras"]:
        name = cam["name"]
        fitted[name] = json.loads(cli("calibrate", "psf", str(out), "--camera", name,
                                      "--image", str(point / name / "p01.tif"), "--json"))["psf"]
    return fitted


def evaluate(scan: Path) -> dict:
    """Reconstruct ``scan`` and evaluate it against its truth: the summary and the time."""
    t0 = time.perf_counter()
    cli("reconstruct", str(scan), "-o", str(scan.with_name(scan.name + ".out")), "--quiet")
    dt = time.perf_counter() - t0
    ev = json.loads(cli("evaluate", str(scan.with_name(scan.name + ".out") / "points.csv"),
                        str(scan.with_suffix(".truth.csv")), "--json"))
    return {**ev["summary"], "seconds": dt}


def table(rows: dict[str, dict], clean_median: float) -> str:
    lines = ["| scan | ok | median 3D (mm) | max 3D (mm) | median / clean | reconstruct (s) |",
             "|---|---|---|---|---|---|"]
    for name, s in rows.items():
        lines.append(f"| {name} | {s['n_ok']}/{s['n']} | {s['median_3d_mm']:.3f} | {s['max_3d_mm']:.3f} | "
                     f"{s['median_3d_mm'] / clean_median:.2f} | {s['seconds']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--resolution", default="256x192")
    ap.add_argument("--shots", type=int, default=4)
    ap.add_argument("--workdir", type=Path, help="Keep the scans here (default: a temporary folder).")
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench_psf_"))
    work.mkdir(parents=True, exist_ok=True)
    scans = render(work, args.resolution, args.shots)
    fitted = calibrated_copy(scans["glare"], scans["point"], work / "glare-calibrated")
    rows = {name: evaluate(work / name) for name in ("clean", "glare", "glare-calibrated")}
    print(f"white-plate {args.resolution}, {args.shots} shots; lens {LENS}")
    for name, p in fitted.items():
        print(f"calibrated {name}: " + ", ".join(f"{k} = {v:.4g}" for k, v in p.items()))
    print(table(rows, rows["clean"]["median_3d_mm"]))
    ratio = rows["glare-calibrated"]["median_3d_mm"] / rows["clean"]["median_3d_mm"]
    print(f"target (calibrated median <= 1.5 x clean): {'met' if ratio <= 1.5 else 'NOT met'} ({ratio:.2f})")


if __name__ == "__main__":
    main()
