"""Our halo renderer against Mitsuba 3 on the same small scene: time to reach the same error.

Renders one case of ``tests/validation/mitsuba_scene.py`` (default ``forward-g``:
84 x 84 px, a lit spot in a 200 mm box of medium, sigma_t = 4e-3 /mm, g = 0.714)
side by side in one run:

* ours at a few quadrature settings (Gauss-Legendre nodes per view ray, sub-pixel
  rays per pixel for the box filter); the error of each is measured against a
  reference 4x finer in both (4x the nodes, 4x the sub-pixel rays);
* Mitsuba (``volpath``, ``max_depth = 2``, ``llvm_ad_mono``) for ``--passes``
  independent passes; its noise is the spread of the passes. Monte Carlo noise
  falls as ``1/sqrt(spp)``, so the time Mitsuba needs to reach our error is
  extrapolated from the measured time and noise.

Errors are relative, over the pixels 3-40 px from the spot: per pixel (RMS) and of
the 3-6 px annulus mean (the noisiest of the test's annuli).

Usage::

    python benchmarks/bench_vs_mitsuba.py [--case forward-g] [--passes 8] [--spp 256]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "validation"))

import mitsuba_scene as ms  # noqa: E402


def _region(case: ms.HaloCase):
    uv = case.spot_uv()
    vv, uu = np.mgrid[0:case.height, 0:case.width]
    rr = np.hypot(uu - uv[0], vv - uv[1])
    return (rr >= 3) & (rr < 40), (rr >= 3) & (rr < 6)


def _timed(fn, repeat: int = 3):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="forward-g", choices=[c.name for c in ms.HALO_CASES])
    ap.add_argument("--passes", type=int, default=8, help="independent Mitsuba passes")
    ap.add_argument("--spp", type=int, default=256, help="samples per pixel of each pass")
    args = ap.parse_args(argv)
    case = next(c for c in ms.HALO_CASES if c.name == args.case)
    region, inner = _region(case)

    m = case.medium
    print(f"scene {case.name}: {case.width}x{case.height} px, box +-{case.half:g} mm, "
          f"sigma_t {m.sigma_t:g}/mm, albedo {m.albedo:g}, g {m.g:g}; "
          f"{os.cpu_count()} CPU cores (both renderers use all of them)")

    # ------------------------------------------------------------------ ours
    t0 = time.perf_counter()
    ms.render_ours_halo(case, ss=1, n_nodes=8)
    t_jit = time.perf_counter() - t0
    rows = []
    finest = None
    for ss, nn in [(1, 8), (1, 16), (2, 16), (2, 32), (4, 64)]:
        img, dt = _timed(lambda ss=ss, nn=nn: ms.render_ours_halo(case, ss=ss, n_nodes=nn))
        # the error of a setting: against 4x the nodes and 4x the sub-pixel rays
        finest = ms.render_ours_halo(case, ss=2 * ss, n_nodes=4 * nn)
        rel = img[region] / finest[region] - 1
        ring = img[inner].mean() / finest[inner].mean() - 1
        rows.append((f"ours  nodes {nn:3d}, {ss}x{ss} rays/px", dt,
                     float(np.sqrt(np.mean(rel**2))), abs(float(ring))))

    # ------------------------------------------------------------------ Mitsuba
    try:
        mi = ms.load_mitsuba()
    except ms.MitsubaUnavailable as exc:
        print(f"Mitsuba unavailable, ours only: {exc}")
        mi = None
    if mi is not None:
        scene = ms.mitsuba_halo_scene(mi, dataclasses.replace(case, spp=args.spp))
        ms.render_mitsuba(mi, scene, 1, 4)  # compile the kernel outside the timing
        passes, t_mi = ms.render_mitsuba(mi, scene, args.passes, args.spp, seed0=1000)
        mean = passes.mean(axis=0)
        se = passes.std(axis=0, ddof=1) / np.sqrt(args.passes)
        pix = float(np.sqrt(np.mean((se[region] / mean[region]) ** 2)))
        ring_per = passes[:, inner].mean(axis=1)
        ring = float(ring_per.std(ddof=1) / np.sqrt(args.passes) / ring_per.mean())
        bias = float(finest[inner].mean() / mean[inner].mean() - 1)

    # ------------------------------------------------------------------ table
    print(f"ours: first call (numba compile or load from its disk cache) {t_jit:.2f} s; "
          "each setting's error is against 4x its nodes and 4x its sub-pixel rays")
    head = (f"{'renderer / settings':34s} {'time s':>8s} {'px err':>8s} {'3-6px err':>9s}"
            f" {'Mitsuba s, same px err':>23s} {'ratio':>8s}")
    print(head)
    print("-" * len(head))
    for label, dt, e_pix, e_ring in rows:
        line = f"{label:34s} {dt:8.3g} {e_pix:8.1e} {e_ring:9.1e}"
        if mi is not None:
            t_eq = t_mi * (pix / e_pix) ** 2  # Monte Carlo noise ~ 1/sqrt(time)
            line += f" {t_eq:23.3g} {t_eq / dt:8.2g}"
        print(line)
    if mi is not None:
        spp = args.passes * args.spp
        print(f"{f'Mitsuba {spp} spp (measured)':34s} {t_mi:8.3g} {pix:8.1e} {ring:9.1e}")
        print("-" * len(head))
        dt, e_ring = rows[-1][1], rows[-1][3]
        t_ring = t_mi * (ring / e_ring) ** 2
        print(f"to our finest setting's 3-6 px annulus error ({e_ring:.1e}) Mitsuba needs about "
              f"{t_ring:.3g} s ({t_ring / dt:.2g}x ours)")
        print(f"ours (nodes 256, 8x8 rays/px) / Mitsuba - 1 on the 3-6 px annulus: {bias:+.4f} "
              f"(Mitsuba noise {ring:.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
