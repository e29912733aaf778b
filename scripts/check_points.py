"""Check that a refactor moved no point: ``points.csv`` byte-identical on a fixed set of scans.

Every built-in scene is simulated at 512 x 384 (some with fewer shots, to keep the run short),
plus a bracketed white plate and the Mitsuba sample of ``../shared/samples`` (or
``SCATTERSCAN_SAMPLE``), and each is reconstructed through the command line, which is the
same before and after a refactor. The SHA-256 of every ``points.csv`` (and of every
simulated image, to tell a simulator change from a reconstruction change) is compared with
``scripts/points-golden.json``.

    python scripts/check_points.py            # compare (exit 1 on any difference)
    python scripts/check_points.py --write    # store the current hashes as the reference
    python scripts/check_points.py --write --only sweep   # replace one case's (an intended change)

The hashes are exact floating-point results: they hold for the package versions recorded
in the reference file. Where NumPy, SciPy, Numba or OpenCV differ from those, a difference
is reported with the largest coordinate change, and the check passes when every point is
within ``--tolerance-mm`` (default 1e-6 mm) and every status equal.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "points-golden.json"
#: (name, simulate arguments, reconstruct arguments)
CASES: list[tuple[str, list[str], list[str]]] = [
    ("white-plate", ["white-plate", "--shots", "6"], []),
    ("white-plate-paper", ["white-plate", "--shots", "6"], ["--model", "paper"]),
    ("white-plate-exact", ["white-plate", "--shots", "3"], ["--model", "paper", "--falloff", "exact"]),
    ("white-plate-bracket", ["white-plate", "--shots", "4", "--bracket"], []),
    ("glossy-plate", ["glossy-plate", "--shots", "4"], []),
    ("white-plate-perspective", ["white-plate-perspective", "--shots", "4"], []),
    ("white-plate-oblique", ["white-plate-oblique", "--shots", "4"], []),
    ("white-plate-oblique-norefr", ["white-plate-oblique", "--shots", "2"], ["--no-refraction"]),
    ("white-plate-2beams", ["white-plate-2beams", "--shots", "2"], []),
    ("white-plate-4beams", ["white-plate-4beams", "--shots", "1"], []),
    ("occluded-plate", ["occluded-plate", "--shots", "4"], []),
    ("spoon", ["spoon", "--shots", "3"], []),
    ("spoon-nomirror", ["spoon", "--shots", "2"], ["--no-mirror"]),
    ("cd-r", ["cd-r", "--shots", "3"], []),
    ("cd-r-nomirror", ["cd-r", "--shots", "3"], ["--no-mirror"]),
    ("sweep", ["sweep", "--shots", "6"], []),
    ("white-plate-double", ["white-plate", "--shots", "2"], ["--double-scattering"]),
]
PACKAGES = ("numpy", "scipy", "numba", "opencv-python-headless", "tifffile", "imagecodecs")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _run(args: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "scatterscan.cli", *args], capture_output=True,
                       text=True)
    if r.returncode not in (0, 1):  # 1: some shot not ok, which is a result too
        raise SystemExit(f"scatterscan {' '.join(args)} failed ({r.returncode}):\n{r.stderr}")


def _sample() -> Path | None:
    env = os.environ.get("SCATTERSCAN_SAMPLE")
    cands = [Path(env)] if env else []
    cands.append(HERE.parent.parent / "shared" / "samples" / "mitsuba-plate")
    return next((p for p in cands if (p / "scan.toml").is_file()), None)


def _rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open(newline="") as fh:
        return {(r["shot"], r.get("beam", "")).__repr__(): r for r in csv.DictReader(fh)}


def run_cases(work: Path, only: set[str] | None) -> dict[str, dict]:
    out: dict[str, dict] = {}
    sims: dict[tuple[str, ...], Path] = {}
    cases = list(CASES)
    sample = _sample()
    for name, sim, rec in cases + ([("mitsuba-plate", [], [])] if sample else []) + (
            [("mitsuba-plate-paper", [], ["--model", "paper"])] if sample else []):
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        entry: dict = {}
        if sim:
            key = tuple(sim)
            if key not in sims:
                scan = work / f"scan-{len(sims)}"
                _run(["simulate", *sim, "-o", str(scan), "--resolution", "512x384", "--quiet"])
                sims[key] = scan
            scan = sims[key]
            entry["images"] = {p.relative_to(scan).as_posix(): _sha(p)
                               for p in sorted(scan.rglob("*")) if p.is_file()}
        else:
            scan = sample  # type: ignore[assignment]
        res = work / f"out-{name}"
        _run(["reconstruct", str(scan), "-o", str(res), "--quiet", *rec])
        entry["points_sha256"] = _sha(res / "points.csv")
        entry["points_csv"] = (res / "points.csv").read_text()
        out[name] = entry
        print(f"{name:28s} {entry['points_sha256'][:12]}  {time.perf_counter() - t0:6.1f} s",
              flush=True)
    return out


def _compare_values(old: str, new: str, tol: float) -> tuple[bool, str]:
    import io

    a = {(r["shot"], r.get("beam")): r for r in csv.DictReader(io.StringIO(old))}
    b = {(r["shot"], r.get("beam")): r for r in csv.DictReader(io.StringIO(new))}
    if a.keys() != b.keys():
        return False, "different rows"
    worst = 0.0
    for k, ra in a.items():
        rb = b[k]
        if ra["status"] != rb["status"]:
            return False, f"{k}: status {ra['status']} -> {rb['status']}"
        for c in ("x", "y", "z"):
            if ra[c] and rb[c]:
                worst = max(worst, abs(float(ra[c]) - float(rb[c])))
            elif ra[c] != rb[c]:
                return False, f"{k}: {c} {ra[c]!r} -> {rb[c]!r}"
    return worst <= tol, f"largest coordinate change {worst:.3g} mm"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="store the current hashes")
    ap.add_argument("--work", type=Path, help="folder for the scans (default: a temporary one)")
    ap.add_argument("--only", nargs="*", help="only these cases")
    ap.add_argument("--tolerance-mm", type=float, default=1e-6)
    a = ap.parse_args()
    known = {name for name, _, _ in CASES} | {"mitsuba-plate", "mitsuba-plate-paper"}
    unknown = sorted(set(a.only or ()) - known)
    if unknown:  # a name that matches no case would compare nothing and say "identical"
        ap.error(f"--only: no case named {', '.join(unknown)} (cases: {', '.join(sorted(known))}; "
                 "give names separated by spaces)")
    versions = {p: metadata.version(p) for p in PACKAGES}
    with tempfile.TemporaryDirectory() as tmp:
        work = a.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        got = run_cases(work, set(a.only) if a.only else None)
    if a.write:  # with --only: those cases replaced, the others kept
        cases = json.loads(GOLDEN.read_text())["cases"] if a.only and GOLDEN.exists() else {}
        GOLDEN.write_text(json.dumps({"versions": versions, "cases": cases | got}, indent=1) + "\n")
        print(f"wrote {GOLDEN}")
        return 0
    ref = json.loads(GOLDEN.read_text())
    same_versions = ref["versions"] == versions
    bad = 0
    for name, entry in got.items():
        old = ref["cases"].get(name)
        if old is None:
            print(f"{name}: not in the reference")
            bad += 1
            continue
        if entry["points_sha256"] == old["points_sha256"]:
            continue
        sim_same = entry.get("images") == old.get("images")
        ok, why = _compare_values(old["points_csv"], entry["points_csv"], a.tolerance_mm)
        what = "the simulated images are the same" if sim_same else "the simulated images differ"
        print(f"{name}: points.csv differs ({why}; {what})")
        if same_versions or not ok:
            bad += 1
    if not same_versions:
        print(f"package versions differ from the reference ({ref['versions']} vs {versions}): "
              f"exact hashes compared within {a.tolerance_mm:g} mm")
    print("identical" if not bad else f"{bad} case(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
