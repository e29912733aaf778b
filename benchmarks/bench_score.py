"""Time the paper's score (eqs. 10-12): plain NumPy reference vs the Numba kernel of ``paper_scores``.

Usage::

    python benchmarks/bench_score.py [--quick] [--repeat 5] [--ref-repeat 2] [--out benchmarks/score.md]

Scene: a 1024 x 768 ideal anisotropic halo ``A(psi) / r`` with 1 % multiplicative noise,
a 120 px object mask around the spot and a 5 px wide trail band up to it (both excluded);
``K`` candidates evenly spaced on the beam line across the mask. Settings: the defaults
(rays to the border, 1 px spacing, ``min_samples = 8``, ``max_samples = 128``) with
``N = 16, 32, 64`` directions. Both implementations run side by side in one process on the
same inputs, every time the best of a few calls (``--ref-repeat`` for the reference,
``--repeat`` for ``paper_scores`` with all Numba threads, up to 3 with one thread), after
a warm-up call that compiles or loads the JIT cache. On a shared machine the load average
(recorded) inflates single timings; the best of several is the fairer number. The table
(markdown) is printed and written to ``--out``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

from scatterscan.estimate.paper.ratio import RatioResult, RatioSettings, paper_scores

# the plain NumPy reference is a test oracle: a module of the test tree
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.estimate.paper.reference_ratio import reference_scores  # noqa: E402


def make_scene(k_cand: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image (768, 1024), excluded mask, and ``k_cand`` candidates on the beam line in the mask."""
    h, w = 768, 1024
    p0 = np.array([500.3, 380.7])
    beam = np.array([math.cos(0.4), math.sin(0.4)])
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    du, dv = uu - p0[0], vv - p0[1]
    r = np.hypot(du, dv)
    psi = np.arctan2(dv, du)
    img = (1.0 + 0.4 * np.cos(psi) + 0.2 * np.sin(2.0 * psi)) / np.maximum(r, 1e-6)
    img *= 1.0 + 0.01 * np.random.default_rng(seed).standard_normal(img.shape)
    mask = r < 120.0
    along = du * beam[0] + dv * beam[1]
    across = -du * beam[1] + dv * beam[0]
    trail = (np.abs(across) <= 2.5) & (along <= 0.0)
    cand = p0 + np.linspace(-115.0, 115.0, k_cand)[:, None] * beam
    return img, mask | trail, cand


def max_rel_diff(a: RatioResult, b: RatioResult) -> float:
    """Largest ``|a - b| / |b|`` over the finite scores and per-ray errors (0 where both are 0)."""
    worst = 0.0
    for x, y in ((a.scores, b.scores), (a.direction_errors, b.direction_errors)):
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            return math.inf
        ok = np.isfinite(y)
        diff = np.abs(x[ok] - y[ok])
        scale = np.abs(y[ok])
        rel = np.where(diff == 0.0, 0.0, diff / np.where(scale > 0, scale, 1.0))
        worst = max(worst, float(rel.max(initial=0.0)))
    return worst


def timed(fn, *args, repeat: int = 1) -> tuple[float, RatioResult]:
    """Best wall time of ``repeat`` calls, and the last result."""
    best = math.inf
    res = None
    for _ in range(repeat):
        t = time.perf_counter()
        res = fn(*args)
        best = min(best, time.perf_counter() - t)
    assert res is not None
    return best, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only K = 200, 400 (a minute instead of several)")
    ap.add_argument("--repeat", type=int, default=5, help="timed calls of paper_scores per size (best taken)")
    ap.add_argument("--ref-repeat", type=int, default=2, help="timed calls of the reference per size (best taken)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("score.md"))
    args = ap.parse_args()
    ks = (200, 400) if args.quick else (200, 400, 800, 1600)
    ns = (16, 32, 64)
    threads = nb.get_num_threads()
    load0 = os.getloadavg()[0]

    img, excl, cand = make_scene(8)
    paper_scores(img, cand, excl)  # warm the JIT (compile or load the cache)

    rows = []
    for n_dir in ns:
        cfg = RatioSettings(n_directions=n_dir)
        for k_cand in ks:
            img, excl, cand = make_scene(k_cand)
            t_ref, ref = timed(reference_scores, img, cand, excl, cfg, repeat=args.ref_repeat)
            t_new, new = timed(paper_scores, img, cand, excl, cfg, repeat=args.repeat)
            nb.set_num_threads(1)
            try:
                t_one, _ = timed(paper_scores, img, cand, excl, cfg, repeat=min(3, args.repeat))
            finally:
                nb.set_num_threads(threads)
            rows.append(
                {
                    "K": k_cand,
                    "N": n_dir,
                    "ref": t_ref,
                    "new": t_new,
                    "one": t_one,
                    "rel": max_rel_diff(new, ref),
                    "same_rays": bool(np.array_equal(new.direction_errors, ref.direction_errors, equal_nan=True)),
                    "same_best": new.best == ref.best,
                }
            )
            r = rows[-1]
            print(f"K={k_cand:5d} N={n_dir:3d}: reference {t_ref:7.2f} s, numba {t_new:6.3f} s "
                  f"({t_ref / t_new:5.1f}x), 1 thread {t_one:6.3f} s", flush=True)

    load1 = os.getloadavg()[0]
    lines = [
        "# Speed of the paper's score (eqs. 10-12)",
        "",
        f"`python benchmarks/bench_score.py{' --quick' if args.quick else ''}` — "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Numba {nb.__version__} "
        f"({threads} threads, layer `{nb.threading_layer()}`), NumPy {np.__version__}, {time.strftime('%Y-%m-%d')}; "
        f"load average {load0:.1f} at the start, {load1:.1f} at the end.",
        "",
        "Scene: 1024 x 768 ideal anisotropic halo with 1 % noise, 120 px object mask and trail band excluded, "
        "K candidates across the mask; default settings (rays to the border, 1 px spacing, "
        "`max_samples = 128`). *reference*: `reference_scores` of `tests/estimate/paper/reference_ratio.py` (plain "
        f"NumPy, loops over candidates and directions, single-threaded, best of {args.ref_repeat}); *numba*: "
        f"`paper_scores` (best of {args.repeat}, {threads} threads; *1 thread*: best of {min(3, args.repeat)} "
        "with `numba.set_num_threads(1)`). "
        "*us/ray*: time per candidate x direction. *max rel diff*: over scores and per-ray errors; "
        "*rays equal*: per-ray errors bit for bit; *winner*: same `best`.",
        "",
        "| K | N | rays K·N | reference (s) | numba (s) | speed-up | numba 1 thread (s) | speed-up 1 thread "
        "| reference us/ray | numba us/ray | max rel diff | rays equal | winner |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|:-:|",
    ]
    for r in rows:
        m = r["K"] * r["N"]
        lines.append(
            f"| {r['K']} | {r['N']} | {m} | {r['ref']:.2f} | {r['new']:.3f} | **{r['ref'] / r['new']:.0f}x** | "
            f"{r['one']:.3f} | {r['ref'] / r['one']:.0f}x | {1e6 * r['ref'] / m:.0f} | {1e6 * r['new'] / m:.1f} | "
            f"{r['rel']:.1e} | {'yes' if r['same_rays'] else 'NO'} | {'yes' if r['same_best'] else 'NO'} |"
        )
    ref_t = np.array([r["ref"] for r in rows])
    new_t = np.array([r["new"] for r in rows])
    speed = ref_t / new_t
    lines += [
        "",
        f"Speed-up: min {speed.min():.0f}x, median {np.median(speed):.0f}x, max {speed.max():.0f}x; "
        f"max relative difference {max(r['rel'] for r in rows):.1e}; per-ray errors identical in "
        f"{sum(r['same_rays'] for r in rows)}/{len(rows)} sizes, winner identical in "
        f"{sum(r['same_best'] for r in rows)}/{len(rows)}.",
        "",
        "## Cost curve (numba, us per candidate x direction; linear growth = a flat row)",
        "",
        "| | " + " | ".join(f"K={k}" for k in ks) + " |",
        "|---|" + "---:|" * len(ks),
    ]
    for n_dir in ns:
        cells = [1e6 * r["new"] / (r["K"] * r["N"]) for k in ks for r in rows if r["K"] == k and r["N"] == n_dir]
        lines.append(f"| N={n_dir} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
    kk = np.array([r["K"] * r["N"] for r in rows], dtype=np.float64)
    slope, icpt = np.polyfit(kk, new_t, 1)
    fit = slope * kk + icpt
    r2 = 1.0 - float(((new_t - fit) ** 2).sum() / ((new_t - new_t.mean()) ** 2).sum())
    lines += [
        "",
        f"Least-squares line over all sizes: numba time = {1e6 * slope:.1f} us x K·N + {1e3 * icpt:.1f} ms "
        f"(R² = {r2:.4f}).",
        "",
    ]
    text = "\n".join(lines)
    print()
    print(text)
    args.out.write_text(text)
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
