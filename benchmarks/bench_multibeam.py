"""Several beams per shot (issue 5, item 5; issue 26): accuracy and time with 1, 2, 4 and 16
beams per shot.

Usage::

    python benchmarks/bench_multibeam.py [--work DIR] [--resolution 512x384] [--beams 1,2,4[,16]]
                                         [--shots N] [--shots16 N] [--mitsuba]

Simulates (seed 0, default noise) the white plate's 12 points lit one at a time
(``white-plate``), two at a time (``white-plate-2beams``, 6 shots) and four at a time
(``white-plate-4beams``, 3 shots), with the beams unknown to the reconstruction (two
views: trails matched across the cameras), and reconstructs each with the joint fit of
the superposed halos and, for comparison (two beams), with independent fits (each
beam's model lacking the other beams' halos, ``joint_rounds=0``; the trails are still
matched with the joint model). ``--beams 1,2,4,16`` adds the first ``--shots16`` shots (default 1)
of ``sweep-16beams`` (16 beams per shot on a sphere, a 4 x 4 grid from one unit), with
the beams known (``lasers``: 16 unknown beams have 16! pairings), and a second table of
each beam's error and how its trails were had. Prints a Markdown table and writes
``benchmarks/multibeam.md`` (only when every scene runs in full, ``--mitsuba`` included:
``--beams`` and ``--shots``, a subset or the first N shots of each scene, print the table
only). The
"1σ coverage" column is the share of ok points whose 1-sigma interval along the beam
holds the true point (``evaluate``'s ``sigma_coverage``). "Smallest lead" is, over the
shots matched by the model, the least lead of the chosen pairing over its closest fitted
rival in noise units (``report.json`` ``matching.lead``; a pairing needs
``beam.pairing.MATCH_EVIDENCE`` = 10), and "in doubt" the points that a close rival made
``suspect`` (``matching.doubted``). ``--mitsuba`` (extra ``[validation]``) adds the
four-beam scene rendered by Mitsuba 3 (``--renderer mitsuba``'s defaults: 64 paths per
pixel, depth 8, seed 0; it took 23 minutes at 512 x 384 on the 2 cores, shared with another
run), reconstructed the same way: images that our own physics did not make.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from scatterscan import evaluate
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("bench-multibeam"))
    ap.add_argument("--resolution", default="512x384")
    ap.add_argument("--beams", default="1,2,4", help="which scenes: beams per shot (1, 2, 4, 16)")
    ap.add_argument("--shots", type=int, default=None, help="the first N shots of each scene")
    ap.add_argument("--mitsuba", action="store_true", help="also the 4-beam scene rendered by Mitsuba 3")
    ap.add_argument("--shots16", type=int, default=1,
                    help="shots of the 16-beam scene (sweep-16beams, beams known) with --beams 16")
    args = ap.parse_args()
    wanted = {int(b) for b in args.beams.split(",")}
    w, h = (int(x) for x in args.resolution.lower().split("x"))
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    scenes = [("white-plate", 1, "own"), ("white-plate-2beams", 2, "own"), ("white-plate-4beams", 4, "own")]
    if args.mitsuba:
        scenes.append(("white-plate-4beams", 4, "mitsuba"))
    scenes.append(("sweep-16beams", 16, "own"))
    per_beam = []
    for name, beams, renderer in scenes:
        if beams not in wanted:
            continue
        folder = name if renderer == "own" else f"{renderer}-{name}"
        shots = args.shots16 if beams == 16 else args.shots
        scan = args.work / (folder if shots is None else f"{folder}-{shots}")
        if not scan.exists():
            t = time.perf_counter()
            simulate_scan(builtin_scene(name, w, h, shots=shots), scan, seed=0, renderer=renderer,
                          mitsuba=_mitsuba_settings() if renderer == "mitsuba" else None,
                          known_beam=beams == 16)
            print(f"simulated {folder} in {time.perf_counter() - t:.0f} s", flush=True)
        truth = scan.parent / f"{scan.name}.truth.csv"
        for joint in ((True,) if beams != 2 else (True, False)):
            out = args.work / f"out-{folder}-{'joint' if joint else 'independent'}"
            t = time.perf_counter()
            res = reconstruct_scan(scan, out, settings=ReconstructSettings(joint_rounds=8 if joint else 0))
            wall = time.perf_counter() - t
            rep = res.report
            ev = evaluate(out / "points.csv", truth)
            s = ev.summary
            if beams == 16:
                per_beam = _per_beam(ev, rep, wall)

            def fmt(v):
                return "–" if v is None else f"{v:.3f}"

            d2 = " / ".join(fmt(v) for v in s.median_2d_px.values()) or "–"
            how = "–" if beams == 1 else ("joint" if joint else "independent")
            how += " (beams known)" if beams == 16 else ""
            how += "" if renderer == "own" else f" ({renderer} render)"
            by_model = [sh.matching for sh in rep.shots if sh.matching is not None and sh.matching.by == "model fit"]
            matched = len(by_model)
            leads = [m.lead for m in by_model if m.lead is not None]
            lead = f"{min(leads):.0f}" if leads else "–"
            doubted = sum(len(m.doubted) for m in by_model)
            cover = ("–" if not s.sigma_n else
                     f"{100 * s.sigma_coverage:.0f} % of {s.sigma_n}")
            rows.append(f"| {beams} | {len(rep.shots)} | {how} | {s.n_ok}/{s.n} "
                        f"| {fmt(s.median_3d_mm)} | {fmt(s.max_3d_mm)} | {d2} "
                        f"| {cover} | {matched} | {lead} | {doubted} | {wall / max(len(rep.shots), 1):.0f} |")
            print(rows[-1], flush=True)
    head = ("| beams per shot | shots | fit | ok points | median 3D (mm) | max 3D (mm) "
            "| median 2D (px, per camera) | 1σ coverage | shots matched by the model | smallest lead "
            "| in doubt | s/shot |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|")
    table = (f"Resolution {w}x{h}, beams unknown (two views) but for the 16-beam scene's (`lasers`).\n\n"
             + head + "\n" + "\n".join(rows))
    if per_beam:
        table += "\n\n" + "\n".join(per_beam)
    if {1, 2, 4} <= wanted and args.shots is None and args.mitsuba:
        (HERE / "multibeam.md").write_text(table + "\n")
    print(table)


def _per_beam(ev, rep, wall: float) -> list[str]:
    """The 16-beam scene's table: each beam's status, 3D error, sigma and trails."""
    reports = {sh.shot: sh for sh in rep.shots}
    n_points = sum(len(sh.beams) for sh in rep.shots)
    out = [f"`sweep-16beams`, each beam ({wall / max(n_points, 1):.1f} s per point, "
           f"{wall / max(len(rep.shots), 1):.0f} s per shot; `predicted`: the cameras whose trail of the "
           "beam the search did not find, its band taken from the known beam's projection):", "",
           "| shot | beam | status | 3D error (mm) | sigma (mm) | predicted |", "|---|---|---|---|---|---|"]
    for e in ev.shots:
        shot, beam = e.shot.split(":")
        sh = reports[shot]
        idx = sh.beam_trails[int(beam) - 1] if sh.beam_trails else {}
        pred = [n for n, i in idx.items() if sh.trails[n][i].predicted]
        err = "–" if e.error_3d_mm is None else f"{e.error_3d_mm:.3f}"
        sig = "–" if e.sigma_mm is None else f"{e.sigma_mm:.3f}"
        out.append(f"| {shot} | {beam} | {e.status} | {err} | {sig} | {', '.join(pred) or '–'} |")
    return out


def _mitsuba_settings():
    """``scatterscan simulate --renderer mitsuba``'s defaults."""
    from scatterscan.simulator.mitsuba import MitsubaSettings, TransportSettings

    return MitsubaSettings(TransportSettings(spp=64, max_depth=8, seed=0))


if __name__ == "__main__":
    main()
