"""Time per stage of the reconstruction, end to end, for one two-camera shot.

Usage::

    python benchmarks/bench_reconstruct.py [--full] [--work DIR] [--profile] [--repeat N]

Simulates one `white-plate` shot at the default 1024 x 768 (and with ``--full`` at
the paper's 4948 x 3280; the scans are kept in ``--work`` and reused), reconstructs it
with both estimators and prints the time of every stage (from ``report.json``) and the
time to merely read the images, as a Markdown table (also written to
``benchmarks/reconstruct.md``, quoted in ``docs/performance.md``). The small shot is
reconstructed once first, untimed, so that compiling (or loading) the Numba kernels is
not in the times; the read and each reconstruction are timed ``--repeat`` times
(default 2), in turn (read, fit, paper, read, ...), and the fastest run of each counts
(on a shared machine one time varies by 2x, and the host's speed drifts over minutes);
the last column gives each round's ratio (a read and the reconstructions right after it).
*shot* is the sum of the shot's stages in ``report.json`` (what "s/shot" is in the other
tables); *total* is the whole ``reconstruct_scan`` of the one-shot scan, which also
loads the manifest, decodes the cameras' mask files and writes the results (costs of
a scan, not of each of its shots).
``--profile`` runs the fit of the largest size under pyinstrument and appends its call
tree (functions over 2 % of the time).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from scatterscan.io.imageio import read_image
from scatterscan.io.report import read_report
from scatterscan.io.scan import load_scan
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.scenes import builtin_scene
from scatterscan.simulator.writer import simulate_scan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--full", action="store_true", help="also the 4948 x 3280 shot")
    ap.add_argument("--work", type=Path, default=Path("bench-reconstruct"))
    ap.add_argument("--profile", action="store_true", help="pyinstrument call tree of the fit")
    ap.add_argument("--repeat", type=int, default=2,
                    help="times each is run; the fastest counts (the machine is shared)")
    args = ap.parse_args()
    sizes = [(1024, 768)] + ([(4948, 3280)] if args.full else [])
    lines = ["| size | estimator | read images | images → radiance | trail | beam | medium | estimate "
             "| shot | total | shot / read | total / read | total / read, each round |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for w, h in sizes:
        scan = args.work / f"wp-{w}x{h}"
        if not scan.exists():
            simulate_scan(builtin_scene("white-plate", w, h, shots=1), scan, seed=0)
    for model in ("fit", "paper"):  # JIT warm-up (Numba compiles, or loads its cache)
        w, h = sizes[0]
        reconstruct_scan(args.work / f"wp-{w}x{h}", args.work / f"out-warmup-{model}",
                         ReconstructSettings(model=model))
    print("\n".join(lines))
    for w, h in sizes:
        scan = args.work / f"wp-{w}x{h}"
        s = load_scan(scan)
        reads = []
        best: dict[str, tuple[float, dict]] = {}
        rounds: dict[str, list[float]] = {"fit": [], "paper": []}
        # the read and the two reconstructions in turn, --repeat times: each one's fastest
        # run comes from the same minutes of the (shared, drifting) host, and each round's
        # ratio compares a read with the reconstructions right after it
        for _ in range(args.repeat):
            t = time.perf_counter()
            for files in s.shot_files(s.shot_ids[0]).values():
                for p, _ in files:
                    read_image(p)
            reads.append(time.perf_counter() - t)
            for model in ("fit", "paper"):
                out = args.work / f"out-{w}x{h}-{model}"
                t = time.perf_counter()
                reconstruct_scan(scan, out, ReconstructSettings(model=model))
                total = time.perf_counter() - t
                rounds[model].append(total / reads[-1])
                if model not in best or total < best[model][0]:
                    rep = read_report(out / "report.json").shots[0]
                    best[model] = (total, rep.timings_s)
        t_read = min(reads)
        for model in ("fit", "paper"):
            total, tm = best[model]
            # the shot's own stages (report.json's timings_s; what "s/shot" is elsewhere):
            # the total less the scan's one-off costs (its manifest, decoding its masks,
            # writing the results)
            shot = sum(tm.values())
            r = sorted(rounds[model])
            lines.append(f"| {w}x{h} | {model} | {t_read:.2f} s | {tm.get('images', 0):.2f} s | "
                         f"{tm.get('trail', 0):.2f} s | {tm.get('beam', 0):.3f} s | "
                         f"{tm.get('medium', 0):.2f} s | {tm.get('estimate', 0):.2f} s | "
                         f"{shot:.2f} s | {total:.2f} s | {shot / t_read:.1f}x | "
                         f"{total / t_read:.1f}x | {r[0]:.1f}–{r[-1]:.1f}x, median "
                         f"{r[len(r) // 2]:.1f}x |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.profile:
        from pyinstrument import Profiler

        w, h = sizes[-1]
        prof = Profiler(interval=0.005)
        prof.start()
        reconstruct_scan(args.work / f"wp-{w}x{h}", args.work / f"out-{w}x{h}-profile",
                         ReconstructSettings(model="fit"))
        prof.stop()
        tree = prof.output_text(unicode=False, color=False, show_all=False)
        kept = [ln for ln in tree.splitlines() if ln.strip()]
        text += f"\nProfile of the fit, {w}x{h} (pyinstrument):\n\n```\n" + "\n".join(kept[:80]) + "\n```\n"
        print(text.split("\n\nProfile", 1)[1])
    (Path(__file__).with_name("reconstruct.md")).write_text(text)


if __name__ == "__main__":
    main()
