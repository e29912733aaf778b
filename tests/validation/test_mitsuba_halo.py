"""The halo (eqs. 1-4) against Mitsuba 3's volumetric path tracer (single scattering).

Each case of :data:`mitsuba_scene.HALO_CASES` is rendered by Mitsuba (``volpath``,
``max_depth = 2``, the lit spot as a one-sided Lambertian disk emitter, several
independent passes) and by :func:`scatterscan.physics.halo.halo_radiance` at the
same pixels with the same box filter; annulus means around the spot must agree
within 3 % or within 3 standard errors of Mitsuba's own noise (measured from the
spread of the passes). See ``tests/validation/README.md``.
"""

import dataclasses

import mitsuba_scene as ms
import numpy as np
import pytest

from scatterscan.geometry.primitives import first_hits
from scatterscan.physics.medium import Medium

pytestmark = pytest.mark.mitsuba


@pytest.fixture(scope="module")
def halo_renders(mi):
    """Renders of the halo cases, made on first use and kept for this module."""
    cache: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}

    def get(case: ms.HaloCase):
        if case.name not in cache:
            ours = ms.render_ours_halo(case)
            passes, seconds = ms.render_mitsuba(mi, ms.mitsuba_halo_scene(mi, case), case.passes,
                                                case.spp)
            cache[case.name] = (ours, passes, seconds)
        return cache[case.name]

    return get


def test_pixel_convention(mi):
    """A 3D point lands on the pixel ``Camera.project`` gives, in Mitsuba's sensor too."""
    cam = ms.look_camera((0.0, 0.0, 0.0), (0.3, -0.2, -1.0), (0.1, 1.0, 0.0), 64, 48, 1.0,
                         offset_px=(0.27, -0.31))
    points = np.array([[10.3, -7.2, 5.0], [-15.0, 9.0, -20.0], [0.0, 0.0, 0.0]])
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    for p in points:
        img = np.asarray(mi.render(ms.mitsuba_point_scene(mi, cam, p, radius=4.0, spp=64), seed=1),
                         dtype=np.float64).reshape(cam.height, cam.width)
        w = img / img.sum()
        centroid = np.array([(w * uu).sum(), (w * vv).sum()])
        np.testing.assert_allclose(centroid, cam.project(p), atol=0.05)


@pytest.mark.parametrize("case", ms.HALO_CASES, ids=lambda c: c.name)
def test_halo_annuli_agree(case, halo_renders):
    """Annulus means (3-6, 6-12, 12-24, 24-40 px) within 3 % or 3 sigma of Mitsuba's noise."""
    ours, passes, seconds = halo_renders(case)
    table = ms.ring_table(ours, passes, case.spot_uv())
    report = "\n".join([f"{case.name}: Mitsuba {case.passes} x {case.spp} spp in {seconds:.1f} s"]
                       + [c.row() for c in table])
    print(report)
    assert all(c.ok(0.03, 3.0) for c in table), report
    # the comparison must have teeth: Mitsuba's noise well below the 3 % tolerance
    assert all(c.noise < 0.015 for c in table), report


def test_halo_shadow_region_agrees(halo_renders):
    """Where the plate shadows the reflected light, the remaining halo agrees too."""
    case = next(c for c in ms.HALO_CASES if c.occluder is not None)
    ours, passes, _ = halo_renders(case)
    free = ms.render_ours_halo(dataclasses.replace(case, occluder=None))
    cam = case.camera()
    o, d = ms.pixel_rays(cam, 1)
    sn, sf = ms.box_interval(o, d, case.half)
    hit, _ = first_hits(o, d, *case.surfaces().astuple(), sn.copy(), sf.copy())
    plate = np.isfinite(hit).reshape(cam.height, cam.width)
    uv = case.spot_uv()
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    rr = np.hypot(uu - uv[0], vv - uv[1])
    ring = (rr >= 6) & (rr < 40) & ~plate
    frac = ours / np.maximum(free, 1e-300)
    rows = []
    for label, m in [("shadowed", ring & (frac < 0.7)), ("lit", ring & (frac > 0.99))]:
        assert m.sum() > 100, f"{label}: only {m.sum()} pixels"
        c = ms.compare(label, ours[m], passes[:, m])
        rows.append(c)
    report = "\n".join(c.row() for c in rows)
    print(report)
    assert all(c.ok(0.03, 3.0) for c in rows), report
    # and the shadow is deep: it removes most of the light there
    assert rows[0].ours < 0.5 * free[ring & (frac < 0.7)].mean()


def test_flipped_g_is_detected(halo_renders):
    """The comparison is sensitive to the phase convention: ours with -g disagrees badly."""
    case = next(c for c in ms.HALO_CASES if c.name == "away-g")
    _, passes, _ = halo_renders(case)
    m = case.medium
    flipped = dataclasses.replace(case, medium=Medium(m.sigma_t, m.albedo, -m.g))
    table = ms.ring_table(ms.render_ours_halo(flipped), passes, case.spot_uv())
    print("\n".join(c.row() for c in table))
    assert max(abs(c.rel) for c in table) > 0.2


def test_mitsuba_halo_times_distance_not_flat(halo_renders):
    """Eq. (9)'s ``I ~ 1/k`` fails with tank walls in Mitsuba's render too (forward g).

    The annulus mean times the mean radius drops by more than 30 % from the 6-12 px
    ring to the 24-40 px ring (measured: about 50 %; our renderer agrees ring by ring).
    """
    case = next(c for c in ms.HALO_CASES if c.name == "forward-g")
    ours, passes, _ = halo_renders(case)
    uv = case.spot_uv()
    vv, uu = np.mgrid[0:case.height, 0:case.width]
    rr = np.hypot(uu - uv[0], vv - uv[1])
    ik = []
    for lo, hi in ms.RINGS:
        m = (rr >= lo) & (rr < hi)
        ik.append(passes[:, m].mean() * rr[m].mean())
    print("Mitsuba ring mean x radius:", np.array(ik) / ik[1])
    assert ik[3] < 0.7 * ik[1]
