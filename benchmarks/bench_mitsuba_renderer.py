"""Checks of the Mitsuba renderer (``simulate --renderer mitsuba``), for docs/mitsuba-renderer.md.

Usage::

    python benchmarks/bench_mitsuba_renderer.py [--quick] [--out benchmarks/mitsuba-renderer.md]

Prints (and writes) Markdown tables:

1. **Our simulator vs the Mitsuba renderer where both model the same light**: the halo, the
   trail and the directly seen spot (the renderer's ``halo + trail + spot`` components)
   against ``render_camera`` on ``plate-masked`` (``benchmarks/scenes``) at 320 x 240
   (1.6 px/mm), in rings about the spot outside the target's mask, and the trail's
   column sums along the beam; the same through Mitsuba's dielectric walls (divided by
   the walls' Fresnel transmission at normal incidence); room light.
2. **The renderer's estimators vs Mitsuba's own ``volpath``** on small dense scenes: the
   lit spot as a Lambertian disk emitter inside a white bowl (halo, multiple scattering,
   interreflection), and a wide nearly collimated ``spot`` emitter over a white floor
   (trail, glow, light from the trail on the floor).
3. **What each extra effect adds**, in % of the single-scattered halo, in rings about the
   spot outside the mask (what the estimator fits): multiple scattering of the halo,
   surfaces lit by the spot, the glow, light from the trail on surfaces, reflections in the
   walls, and the walls' Fresnel loss; on ``plate-masked``, ``plate-8x``, ``cap``, ``bowl``
   and ``plate-occluded``.
4. **Depth**: the light beyond ``max_depth = 8`` (``16`` minus ``8``, same seed), in % of the
   halo.
5. **Time** of one 640 x 480 camera-shot at the default settings (wall and CPU seconds).
6. **Noise** per pixel of a 640 x 480 camera-shot at the default settings.

``--parts 5,6`` runs only those (the file then holds only them).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "validation"))

import independent_scenes as bs  # noqa: E402

from scatterscan.physics.trail import BeamSegment  # noqa: E402
from scatterscan.simulator.mitsuba import (  # noqa: E402
    MitsubaRenderer,
    MitsubaSettings,
    TransportSettings,
    load_mitsuba,
)
from scatterscan.simulator.mitsuba.pixels import new_sampler, pixel_rays, render_pixels  # noqa: E402
from scatterscan.simulator.mitsuba.transport import ShotTransport  # noqa: E402
from scatterscan.simulator.mitsuba.world import build_world  # noqa: E402
from scatterscan.simulator.render import check_scene, object_masks, render_camera, trace_shot  # noqa: E402
from scatterscan.simulator.scene import scene_from_dict  # noqa: E402

RINGS_MM = ((6, 12), (12, 25), (25, 50), (50, 100))
OUT = []


def say(line: str = "") -> None:
    print(line, flush=True)
    OUT.append(line)


def small(d: dict, width=320, height=240) -> dict:
    """``d`` with its cameras at ``width x height`` over the same field."""
    d = dict(d)
    cams = []
    for c in d["cameras"]:
        c = dict(c)
        f = width / c["width"]
        c["K"] = [[c["K"][0][0] * f, 0.0, (width - 1) / 2], [0.0, c["K"][1][1] * f, (height - 1) / 2],
                  [0.0, 0.0, 1.0]]
        c["width"], c["height"] = width, height
        cams.append(c)
    d["cameras"] = cams
    return d


class Shot:
    """One shot of a scene in one camera, rendered by the Mitsuba renderer (and ours)."""

    def __init__(self, d: dict, shot=0, cam=0, spp=64, max_depth=8, seed=1):
        self.sc = scene_from_dict(d)
        self.surfaces, self.pb, self.medium, cams = check_scene(self.sc, own_materials=False)
        self.cam = cams[cam]
        self.geo = trace_shot(self.sc, self.sc.shots[shot], self.surfaces, self.pb, self.medium)
        st = TransportSettings(spp=spp, max_depth=max_depth, seed=seed)
        self.r = MitsubaRenderer(self.sc, cams, MitsubaSettings(st))
        t0, c0 = time.perf_counter(), time.process_time()
        self.total = self.r.shot(self.cam, [self.geo])
        self.wall, self.cpu = time.perf_counter() - t0, time.process_time() - c0
        self.c = dict(self.r.last_components)
        mask = object_masks(self.sc, self.cam, self.surfaces, self.pb)
        import cv2

        k = 2 * self.sc.mask_dilate_px + 1
        self.mask = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
        uv = self.cam.project(self.geo.spot)
        vv, uu = np.mgrid[0 : self.cam.height, 0 : self.cam.width]
        self.r_mm = np.hypot(uu - uv[0], vv - uv[1]) / self.cam.image_length(self.geo.spot, 1.0)

    def ours(self):
        return render_camera(self.sc, self.cam, self.geo, self.surfaces, self.medium)

    def ring(self, lo, hi, on_target=False):
        m = (self.r_mm >= lo) & (self.r_mm < hi)
        return m & (self.mask if on_target else ~self.mask)


def fresnel_normal(n1, n2):
    return 1 - ((n1 - n2) / (n1 + n2)) ** 2


def check_against_ours(quick):
    say("## 1. Our simulator vs the Mitsuba renderer (light both model)")
    say()
    spp = 32 if quick else 64
    base = small(bs.plate_masked(2))
    say("`plate-masked` shot p01, camera front, 320 x 240 (1.6 px/mm), "
        f"{spp} x 4 samples per pixel; rings about the spot outside the (dilated) mask; "
        "Mitsuba = its `halo + trail + spot` components, `ours` = `render_camera`.")
    say()
    say("| rings (mm from the spot) | pixels | Mitsuba / ours - 1, no walls | with walls, / T - 1 |")
    say("|---|---|---|---|")
    a = Shot(base, spp=spp)
    w = Shot(dict(base, refraction=True), spp=spp)
    T = fresnel_normal(1.0, 1.49) * fresnel_normal(1.49, 1.333)
    oa, ow = a.ours(), w.ours()
    for lo, hi in RINGS_MM:
        m = a.ring(lo, hi)
        if m.sum() < 4:
            continue
        ra = (a.c["halo"] + a.c["trail"] + a.c["spot"])[m].mean() / oa[m].mean() - 1
        rw = (w.c["halo"] + w.c["trail"] + w.c["spot"])[m].mean() / ow[m].mean() / T - 1
        say(f"| {lo}-{hi} | {m.sum()} | {ra * 100:+.2f} % | {rw * 100:+.2f} % |")
    say()
    say(f"T = {T:.4f} (air | 1.49 | 1.333 at normal incidence). Trail: column sums of the "
        "`trail` component against our trail (`physics.trail`) where the trail is wholly in "
        "the image, more than 10 mm from the spot, in 8 bins along the beam:")
    from scatterscan.physics.trail import trail_radiance
    from scatterscan.simulator.render import view_rays

    cam, H, W = a.cam, a.cam.height, a.cam.width
    vv, uu = np.mgrid[0:H, 0:W]
    off = (np.arange(4) + 0.5) / 4 - 0.5
    sub = np.stack(np.meshgrid(off, off), -1).reshape(-1, 2)
    base_uv = np.stack([uu.ravel(), vv.ravel()], -1).astype(float)
    o, d, sn, sf, _ = view_rays(cam, (base_uv[:, None] + sub[None]).reshape(-1, 2), a.sc, a.surfaces)
    ours_t = trail_radiance(o, d, sn, sf, a.geo.segments, a.medium).reshape(H, W, -1).mean(-1)
    peak = ours_t.argmax(axis=0)
    u_spot = cam.project(a.geo.spot)[0]
    px_mm = cam.image_length(a.geo.spot, 1.0)
    cols = np.array([c for c in range(W) if abs(c - u_spot) > 10 * px_mm and 1 < peak[c] < H - 2
                     and ours_t[:, c].sum() > 0])
    bins = np.array_split(cols, 8)
    rel = [a.c["trail"][:, b].sum() / ours_t[:, b].sum() - 1 for b in bins if len(b)]
    say()
    say("| bin | " + " | ".join(str(i + 1) for i in range(len(rel))) + " |")
    say("|---|" + "---|" * len(rel))
    say("| Mitsuba / ours - 1 | " + " | ".join(f"{x * 100:+.2f} %" for x in rel) + " |")
    say()
    for walls in (False, True):
        sc = scene_from_dict(dict(base, refraction=walls))
        s, pb, _, cams = check_scene(sc)
        r = MitsubaRenderer(sc, cams, MitsubaSettings(room_spp=32))
        bg = r.room(cams[0], False)
        fg = r.room(cams[0], True)
        m = object_masks(sc, cams[0], s, pb)
        say(f"Room light ({'with' if walls else 'no'} walls): background mean / room_light = "
            f"{bg.mean() / sc.room_light:.4f}; foreground off the plate / background = "
            f"{fg[~m].mean() / bg[~m].mean():.4f}; plate (rho_d 0.8, "
            f"{np.degrees(np.arccos(abs(bs.PLATE_N[2]))):.0f} deg from the view): {fg[m].mean():.3f} "
            "(ours shades it 0.35 + 0.65 |n.d|: "
            f"{0.8 * (0.35 + 0.65 * abs(bs.PLATE_N[2])):.3f}).")
    say()


def _volpath(mi, scene, cam, spp, passes, seed0):
    integ = scene.integrator()
    import drjit as dr

    def trace(ray, lane, seed, acc):
        s = new_sampler(mi, seed, dr.width(acc["v"]))
        v, _, _ = integ.sample(scene, s, ray, None, True)
        acc["v"] += v[0]

    return np.stack([render_pixels(mi, pixel_rays(cam), spp, 1 << 21, seed0 + k, trace, ("v",))["v"]
                     for k in range(passes)])


def check_against_volpath(quick):
    import mitsuba_scene as ms

    mi = load_mitsuba()
    T4 = mi.ScalarTransform4f
    say("## 2. The renderer's estimators vs Mitsuba's `volpath`")
    say()
    passes, vspp = (4, 512) if quick else (8, 1024)
    half, sig_t, albedo, g = 100.0, 6e-3, 0.95, 0.5
    med = {"type": "homogeneous", "sigma_t": sig_t, "albedo": albedo, "phase": {"type": "hg", "g": g}}
    box = {"type": "cube", "to_world": T4().scale(half), "bsdf": {"type": "null"},
           "interior": {"type": "ref", "id": "med"}}
    cam_d = dict(name="c", width=48, height=36, K=[[0.4, 0, 23.5], [0, 0.4, 17.5], [0, 0, 1]],
                 R=[[1, 0, 0], [0, -1, 0], [0, 0, -1]], t=[0, 0, 1000.0])
    # (a) the spot in a bowl
    spot, nrm, r_disk = np.array([0.0, 0.0, -19.5]), np.array([0.0, 0.0, 1.0]), 0.2
    d = dict(name="v", refraction=False, medium=dict(sigma_t=sig_t, albedo=albedo, g=g),
             tank=dict(min=[-half] * 3, max=[half] * 3, wall_thickness=0.0),
             bodies=[dict(name="spot", geometry=dict(shape="disk", center=spot.tolist(),
                                                     normal=nrm.tolist(), radius=r_disk)),
                     dict(name="bowl", geometry=dict(shape="cap", center=[0, 0, 20.0], radius=40.0,
                                                     axis=[0, 0, -1.0], half_angle_deg=60.0))],
             cameras=[cam_d], shots=[dict(id="s", origin=[0, 50.0, 60.0], aim=spot.tolist())])
    sc = scene_from_dict(d)
    cam = sc.cameras[0].camera()
    world = build_world(mi, sc, "laser")
    o = np.array([0, 50.0, 60.0])
    b = (spot - o) / np.linalg.norm(spot - o)
    Lb = float(np.linalg.norm(spot - o))
    M = 4
    tr = ShotTransport(mi, world, [BeamSegment(o, b, Lb, 1.0, 0.02)], [False],
                       TransportSettings(spp=256, max_depth=M, seed=3))
    c = tr.render(pixel_rays(cam))
    mine = c["halo"] + c["halo_multiple"] + c["lit_surfaces"]
    a, bb, n = ms._frame(nrm)
    m4 = np.eye(4)
    m4[:3, 0], m4[:3, 1], m4[:3, 2], m4[:3, 3] = a * r_disk, bb * r_disk, n * r_disk, spot
    L = np.exp(-sig_t * Lb) * 0.8 / (np.pi**2 * r_disk**2)
    ref = mi.load_dict({"type": "scene", "integrator": {"type": "volpath", "max_depth": M,
                                                        "hide_emitters": True},
                        "med": med, "box": box,
                        "spot": {"type": "disk", "to_world": T4(m4.tolist()),
                                 "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.0}},
                                 "emitter": {"type": "area", "radiance": {"type": "uniform", "value": L}}},
                        "bowl": world.body_shapes[1][0]}, optimize=False)
    t0 = time.perf_counter()
    refs = _volpath(mi, ref, cam, vspp, passes, 100)
    say(f"(a) A lit spot (Lambertian, rho 0.8) at the bottom of a white bowl (R 40 mm, 60 deg, "
        f"rho 0.8), medium sigma_t = {sig_t}/mm, albedo {albedo}, g {g}, max_depth {M}; the "
        f"renderer (256 x 4 samples) against `volpath` with the spot as a disk area emitter "
        f"({passes} x {vspp} spp, {time.perf_counter() - t0:.0f} s); rings in px (2.5 mm).")
    say()
    say("| rings (px) | renderer / volpath - 1 | volpath s.e. | halo | multiple | lit surfaces |")
    say("|---|---|---|---|---|---|")
    uv = cam.project(spot)
    vv, uu = np.mgrid[0:36, 0:48]
    rr = np.hypot(uu - uv[0], vv - uv[1])
    for lo, hi in [(1, 3), (3, 6), (6, 10), (10, 16), (16, 30)]:
        k = (rr >= lo) & (rr < hi)
        per = refs[:, k].mean(axis=1)
        se = per.std(ddof=1) / np.sqrt(passes) / per.mean()
        share = [c[x][k].mean() / mine[k].mean() for x in ("halo", "halo_multiple", "lit_surfaces")]
        say(f"| {lo}-{hi} | {mine[k].mean() / per.mean() - 1:+.2%} | {se:.2%} | "
            + " | ".join(f"{s:.0%}" for s in share) + " |")
    say()
    # (b) the beam
    sc = scene_from_dict(dict(
        name="v", refraction=False, medium=dict(sigma_t=sig_t, albedo=albedo, g=g),
        tank=dict(min=[-half] * 3, max=[half] * 3, wall_thickness=0.0),
        bodies=[dict(name="floor", geometry=dict(shape="rect", center=[0, -30.0, 0], normal=[0, 1.0, 0],
                                                 u=[1.0, 0, 0], size=[190.0, 190.0]))],
        cameras=[dict(cam_d, K=[[0.24, 0, 23.5], [0, 0.24, 17.5], [0, 0, 1]],
                      R=[[1, 0, 0], [0, -0.8, 0.6], [0, -0.6, -0.8]])],
        shots=[dict(id="s", origin=[-99, 30.0, 0], direction=[1.0, 0, 0])]))
    cam = sc.cameras[0].camera()
    world = build_world(mi, sc, "laser")
    o, b, Lb, r_beam = np.array([-100.0, 30.0, 0]), np.array([1.0, 0, 0]), 200.0, 5.0
    apex = o - 1000.0 * b
    cut, bw = (float(np.degrees(np.arctan(f * r_beam / 1000.0))) for f in (1.1, 0.9))
    M = 3
    tr = ShotTransport(mi, world, [BeamSegment(o, b, Lb, 1.0, r_beam / 2)], [False],
                       TransportSettings(spp=256, max_depth=M, seed=5))
    c = tr.render(pixel_rays(cam))
    mine = c["trail"] + c["glow"] + c["beam_lit_surfaces"]
    case = ms.TrailCase("t", None, cutoff_deg=cut, beam_width_deg=bw)
    a, bb, _ = ms._frame(b)
    m4 = np.eye(4)
    m4[:3, 0], m4[:3, 1], m4[:3, 2], m4[:3, 3] = a, bb, b, apex
    ref = mi.load_dict({"type": "scene", "integrator": {"type": "volpath", "max_depth": M + 1,
                                                        "hide_emitters": True},
                        "med": med, "box": box,
                        "laser": {"type": "spot", "to_world": T4(m4.tolist()),
                                  "intensity": {"type": "uniform", "value": 1.0 / case.cone_solid_angle()},
                                  "cutoff_angle": cut, "beam_width": bw},
                        "floor": world.body_shapes[0][0]}, optimize=False)
    t0 = time.perf_counter()
    refs = _volpath(mi, ref, cam, vspp, passes, 200)
    say(f"(b) A beam (1 W) across the box 60 mm above a white floor (rho 0.8), max_depth {M}: the "
        "renderer's Gaussian beam (std 2.5 mm) against `volpath` with a `spot` emitter 1 m "
        f"behind the box (a cone of radius 5 mm at the box: nearly collimated; {passes} x {vspp} "
        f"spp, {time.perf_counter() - t0:.0f} s); regions by distance from the beam's image.")
    say()
    say("| px from the beam | renderer / volpath - 1 | volpath s.e. | trail | glow | floor lit by the trail |")
    say("|---|---|---|---|---|---|")
    from scipy.spatial import cKDTree

    uvb = cam.project(o + np.linspace(0, Lb, 200)[:, None] * b)
    dist = cKDTree(uvb).query(np.stack([uu.ravel(), vv.ravel()], -1))[0].reshape(36, 48)
    for lo, hi in [(0, 1.5), (3, 6), (6, 10), (10, 20), (20, 40)]:
        k = (dist >= lo) & (dist < hi)
        per = refs[:, k].mean(axis=1)
        se = per.std(ddof=1) / np.sqrt(passes) / per.mean()
        share = [c[x][k].mean() / mine[k].mean() for x in ("trail", "glow", "beam_lit_surfaces")]
        say(f"| {lo}-{hi} | {mine[k].mean() / per.mean() - 1:+.2%} | {se:.2%} | "
            + " | ".join(f"{s:.0%}" for s in share) + " |")
    say()


EXTRA = ("halo_multiple", "lit_surfaces", "glow", "beam_lit_surfaces", "mirrored")


def effects(quick):
    say("## 3. What each extra effect adds (% of the single-scattered halo)")
    say()
    spp = 32 if quick else 64
    say(f"320 x 240 (1.6 px/mm), shot 1, camera front, {spp} x 4 samples per pixel, rings in mm "
        "about the spot outside the dilated mask (`on target`: inside it). Columns: multiple "
        "scattering and bounces of the spot's light (`multiple`), surfaces lit by the spot seen "
        "directly (`lit`), the beam's glow, light from the trail off surfaces (`trail-lit`), "
        "halo/trail seen in a specular reflection (`mirrored`), and (walls row) the halo through "
        "the walls over the halo without them.")
    say()
    say("| scene | ring (mm) | pixels | multiple | lit | glow | trail-lit | mirrored | halo (W/(mm² sr)) |")
    say("|---|---|---|---|---|---|---|---|---|")
    cases = [("plate-masked", small(bs.plate_masked(1)), False),
             ("plate-8x", small(bs.plate_8x(1)), False),
             ("cap", small(bs.cap(1)), True),
             ("bowl", small(bs.bowl(1)), True),
             ("plate-occluded", small(bs.plate_occluded(1)), False),
             ("plate-masked, walls", small(dict(bs.plate_masked(1), refraction=True)), False)]
    shots = {}
    for name, d, target in cases:
        s = Shot(d, spp=spp)
        shots[name] = s
        for on in ((False, True) if target else (False,)):
            for lo, hi in RINGS_MM:
                m = s.ring(lo, hi, on)
                if m.sum() < 4:
                    continue
                h = s.c["halo"][m].mean()
                parts = " | ".join(f"{s.c[x][m].mean() / h * 100:.1f}" for x in EXTRA)
                label = f"{name}{', on target' if on else ''}"
                say(f"| {label} | {lo}-{hi} | {m.sum()} | {parts} | {h:.2e} |")
    a, w = shots["plate-masked"], shots["plate-masked, walls"]
    ratios = []
    for lo, hi in RINGS_MM:
        m = a.ring(lo, hi)
        if m.sum() < 4:
            continue
        ratios.append(f"{lo}-{hi} mm {w.c['halo'][m].mean() / a.c['halo'][m].mean():.4f}")
    say()
    say("Halo through Mitsuba's walls / without walls (plate-masked): " + ", ".join(ratios)
        + f" (normal-incidence Fresnel transmission {fresnel_normal(1, 1.49) * fresnel_normal(1.49, 1.333):.4f}).")
    say()
    return shots


def depth(quick):
    say("## 4. Depth: the light beyond max_depth 8")
    say()
    spp = 32 if quick else 64
    say("| scene | region | (max_depth 16 - 8) / halo |")
    say("|---|---|---|")
    for name, d in (("cap", small(bs.cap(1))), ("bowl", small(bs.bowl(1))),
                    ("plate-8x", small(bs.plate_8x(1)))):
        s8 = Shot(d, spp=spp, max_depth=8, seed=11)
        s16 = Shot(d, spp=spp, max_depth=16, seed=11)
        for label, m in (("outside the mask, 6-100 mm", s8.ring(6, 100)),
                         ("on target, 6-100 mm", s8.ring(6, 100, True))):
            if m.sum() < 4:
                continue
            rest = (s16.total[m].mean() - s8.total[m].mean()) / s8.c["halo"][m].mean()
            say(f"| {name} | {label} | {rest * 100:+.2f} % |")
    say()


def timing():
    say("## 5. Time of one 640 x 480 camera-shot (default settings: 64 x 4 samples, max_depth 8)")
    say()
    say("| scene | camera | wall s | CPU s |")
    say("|---|---|---|---|")
    for name, d in (("plate-masked", bs.plate_masked(1)), ("pinhole-walls", bs.pinhole_walls(1)),
                    ("cap", bs.cap(1))):
        s = Shot(d)
        # the kernels are compiled on the first render: the second is the steady state
        t0, c0 = time.perf_counter(), time.process_time()
        s.r.shot(s.cam, [s.geo])
        say(f"| {name} | {s.cam.name} | {time.perf_counter() - t0:.1f} (first: {s.wall:.1f}) | "
            f"{time.process_time() - c0:.1f} (first: {s.cpu:.1f}) |")
    say()


def noise():
    say("## 6. Monte Carlo noise per pixel (640 x 480, default settings)")
    say()
    say("`plate-masked` shot p01, camera front, rendered with two seeds; per pixel "
        "`(a - b) / ((a + b) / 2) / sqrt 2` outside the dilated mask and more than 3 mm from "
        "the trail, in rings about the spot: its standard deviation and median absolute value.")
    say()
    say("| ring (mm) | pixels | halo: std | halo: median abs | image: std | image: median abs |")
    say("|---|---|---|---|---|---|")
    a = Shot(bs.plate_masked(1), seed=21)
    b = Shot(bs.plate_masked(1), seed=22)
    import cv2

    from scatterscan.simulator.render import beam_footprint

    near = beam_footprint(a.cam, a.geo, a.sc)
    px3 = int(np.ceil(3 * a.cam.image_length(a.geo.spot, 1.0)))
    near = cv2.dilate(near.astype(np.uint8), np.ones((2 * px3 + 1, 2 * px3 + 1), np.uint8)) > 0
    for lo, hi in RINGS_MM:
        m = a.ring(lo, hi) & ~near
        if m.sum() < 4:
            continue
        cells = []
        for x, y in ((a.c["halo"], b.c["halo"]), (a.total, b.total)):
            rel = (x[m] - y[m]) / ((x[m] + y[m]) / 2) / np.sqrt(2)
            cells += [f"{np.std(rel) * 100:.1f} %", f"{np.median(np.abs(rel)) * 100:.1f} %"]
        say(f"| {lo}-{hi} | {m.sum()} | " + " | ".join(cells) + " |")
    say()
    core = (a.c["trail"] + b.c["trail"]) / 2
    m = (core > 0.3 * core.max(axis=0, keepdims=True)) & (core > 0) & ~a.mask
    rel = (a.c["trail"][m] - b.c["trail"][m]) / core[m] / np.sqrt(2)
    say(f"Trail core ({m.sum()} pixels within 30 % of their column's peak, outside the mask): "
        f"`trail` component std {np.std(rel) * 100:.1f} %, median abs "
        f"{np.median(np.abs(rel)) * 100:.1f} % per pixel.")
    say()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--out", type=Path, default=HERE / "mitsuba-renderer.md")
    ap.add_argument("--parts", default="1,2,3,4,5,6")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    t0 = time.perf_counter()
    say(f"# Mitsuba renderer checks (`python benchmarks/bench_mitsuba_renderer.py"
        f"{' --quick' if args.quick else ''}`)")
    say()
    if "1" in parts:
        check_against_ours(args.quick)
    if "2" in parts:
        check_against_volpath(args.quick)
    if "3" in parts:
        effects(args.quick)
    if "4" in parts:
        depth(args.quick)
    if "5" in parts:
        timing()
    if "6" in parts:
        noise()
    say(f"Total {time.perf_counter() - t0:.0f} s.")
    args.out.write_text("\n".join(OUT) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

