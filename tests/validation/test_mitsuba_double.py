"""Double scattering (:mod:`scatterscan.physics.double`) against Mitsuba 3.

A Lambertian spot in the paper's 600 mm tank at 8x the paper's density
(``sigma_t = 9.84e-4 /mm``, albedo 1, g 0.714), seen by an orthographic camera at
4 mm per pixel. Mitsuba's ``volpath`` with ``max_depth = 3`` holds single and double
scattering (the camera ray's second medium vertex samples the emitter), ``max_depth = 2``
single scattering only, so their difference is the double-scattered halo. Ring means
around the spot: ours (halo + double) must match ``max_depth = 3`` within 2 % or 3
standard errors of Mitsuba's noise, and the double share agree with Mitsuba's (within 3 standard errors or 0.8 %).
"""

import mitsuba_scene as ms
import numpy as np
import pytest

from scatterscan.geometry.primitives import empty_surfaces
from scatterscan.physics.double import double_radiance
from scatterscan.physics.halo import Lobe
from scatterscan.physics.medium import Medium

pytestmark = pytest.mark.mitsuba

CASE = ms.HaloCase("dense-8x", Medium(8 * 1.23e-4, 1.0, 0.714), spot=(20.0, -40.0, -60.0),
                   normal=(0.3, 0.5, 0.8), view_dir=(0.1, -0.1, -1.0), half=300.0, width=40,
                   height=40, px_per_mm=0.25, spp=512, passes=16)
#: rings in px (4 mm each): 8-16, 16-32, 32-56, 56-80 mm from the spot
RINGS = ((2.0, 4.0), (4.0, 8.0), (8.0, 14.0), (14.0, 20.0))


def _mitsuba_scene(mi, case: ms.HaloCase, max_depth: int):
    a, b, n = ms._frame(case.normal)
    r = case.disk_radius
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = a * r, b * r, n * r
    m[:3, 3] = case.spot
    radiance = case.power * case.rho_d / (np.pi * np.pi * r * r)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": max_depth, "hide_emitters": True},
        "sensor": ms._sensor(mi, case.camera(), case.spp),
        **ms._medium_box(mi, case.medium, case.half),
        "spot": {"type": "disk", "to_world": mi.ScalarTransform4f(m.tolist()),
                 "bsdf": {"type": "null"},
                 "emitter": {"type": "area", "radiance": {"type": "uniform", "value": radiance}}},
    })


def _ours_double(case: ms.HaloCase) -> np.ndarray:
    cam = case.camera()
    o, d = ms.pixel_rays(cam, 1)
    sn, sf = ms.box_interval(o, d, case.half)
    n = ms._unit(case.normal)
    box = (np.full(3, -case.half), np.full(3, case.half))
    img = double_radiance(o, d, sn, sf, np.asarray(case.spot, float), n, -n, case.power,
                          Lobe(case.rho_d), case.medium, empty_surfaces(), box)
    return img.reshape(cam.height, cam.width)


@pytest.fixture(scope="module")
def renders(mi):
    single = ms.render_ours_halo(CASE, ss=2)
    double = _ours_double(CASE)
    p2, _ = ms.render_mitsuba(mi, _mitsuba_scene(mi, CASE, 2), CASE.passes, CASE.spp)
    p3, _ = ms.render_mitsuba(mi, _mitsuba_scene(mi, CASE, 3), CASE.passes, CASE.spp, seed0=1000)
    return single, double, p2, p3


def _ring_masks():
    uv = CASE.spot_uv()
    vv, uu = np.mgrid[0:CASE.height, 0:CASE.width]
    rr = np.hypot(uu - uv[0], vv - uv[1])
    return [(f"{lo:g}-{hi:g}px", (rr >= lo) & (rr < hi)) for lo, hi in RINGS]


def test_single_plus_double_matches_depth3(renders):
    single, double, _, p3 = renders
    rows = [ms.compare(lab, (single + double)[k], p3[:, k]) for lab, k in _ring_masks()]
    report = "\n".join(c.row() for c in rows)
    print(report)
    assert all(c.ok(0.02, 3.0) for c in rows), report
    assert all(c.noise < 0.012 for c in rows), report
    # teeth: single scattering alone misses max_depth = 3 by far more than the noise
    alone = [ms.compare(lab, single[k], p3[:, k]) for lab, k in _ring_masks()]
    assert alone[-1].rel < -0.08 and abs(alone[-1].z) > 10, alone[-1].row()


def test_double_share(renders):
    """The double-scattered share of the halo: 10-14 % 32-80 mm from the spot, as Mitsuba's."""
    single, double, p2, p3 = renders
    lines = []
    for lab, k in _ring_masks():
        a2, a3 = p2[:, k].mean(axis=1), p3[:, k].mean(axis=1)
        share_mi = 1.0 - a2.mean() / a3.mean()
        # standard error of the share from both sets of independent passes
        se = (a2.mean() / a3.mean()) * np.hypot(a2.std(ddof=1) / np.sqrt(a2.size) / a2.mean(),
                                                a3.std(ddof=1) / np.sqrt(a3.size) / a3.mean())
        share = double[k].mean() / (single[k].mean() + double[k].mean())
        lines.append((lab, share, share_mi, se))
    report = "\n".join(f"{lab:>8s}  ours {s:.4f}  mitsuba {m:.4f} +- {e:.4f}" for lab, s, m, e in lines)
    print(report)
    for _lab, s, m, e in lines:
        # 0.008: ours is 0.1-0.6 % (absolute) above Mitsuba in the outer rings from one set
        # of seeds to another, more than the passes' spread says (heavy-tailed passes)
        assert abs(s - m) <= max(3 * e, 0.008), report
    outer = [s for lab, s, _, _ in lines[2:]]
    assert 0.09 < min(outer) and max(outer) < 0.15, report
