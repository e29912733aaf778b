"""The Mitsuba renderer (``simulate --renderer mitsuba``) against our simulator, on tiny scenes.

Where both renderers model the same light (the halo scattered once, the trail, the lit
spot seen directly: the Mitsuba renderer's ``halo``, ``trail`` and ``spot`` components)
their images agree within the Monte Carlo noise; Mitsuba's dielectric walls take the
Fresnel transmission off (ours leaves it out); masks and room light agree; the scan folder
loads and reconstructs; bad input is one clear error. Tests that render need Mitsuba
(``@pytest.mark.mitsuba``) and are skipped, with the reason, where it does not run.
"""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

from scatterscan.cli import app
from scatterscan.io.scan import dumps_toml, load_scan
from scatterscan.physics.halo import Lobe
from scatterscan.simulator.mitsuba import (
    MitsubaRenderer,
    MitsubaSettings,
    MitsubaUnavailable,
    TransportSettings,
    load_mitsuba,
)
from scatterscan.simulator.render import check_scene, object_masks, render_camera, room_light, trace_shot
from scatterscan.simulator.scene import SceneError, scene_from_dict

W, H = 48, 36


@pytest.fixture(scope="module")
def mi():
    """The ``mitsuba`` module, or a skip with the reason."""
    try:
        return load_mitsuba()
    except MitsubaUnavailable as exc:
        pytest.skip(str(exc))


SIDE = dict(name="side", width=W, height=H, K=[[0.25, 0.0, 23.5], [0.0, 0.25, 17.5], [0.0, 0.0, 1.0]],
            R=[[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]], t=[0.0, 0.0, 1000.0])


def tiny_scene(walls: bool = False, material: dict | None = None, side: bool = False,
               **extra) -> dict:
    """A white plate in a 300 mm tank of the paper's medium, lit from above, seen by an
    orthographic camera straight through the front wall (0.25 px/mm, 48 x 36 px); ``side``:
    and one through the side wall."""
    d = dict(
        name="tiny", refraction=walls, occlusion="mask",
        medium=dict(sigma_t=1.23e-4, albedo=0.95, g=0.714),
        tank=dict(min=[-150.0] * 3, max=[150.0] * 3, wall_thickness=9.0, n_wall=1.49,
                  n_medium=1.333),
        bodies=[dict(name="plate", role="target",
                     geometry=dict(shape="rect", center=[0.0, -40.0, 0.0], normal=[1.0, 0.4, 1.0],
                                   u=[1.0, 0.0, -1.0], size=[90.0, 70.0]),
                     material=material or dict(rho_d=0.8))],
        cameras=[dict(name="front", width=W, height=H,
                      K=[[0.25, 0.0, 23.5], [0.0, 0.25, 17.5], [0.0, 0.0, 1.0]],
                      R=[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
                      t=[0.0, 0.0, 1000.0])] + ([SIDE] if side else []),
        shots=[dict(id="a", origin=[100.0, 140.0, 100.0], aim=[10.0, -35.0, -5.0])],
    )
    d.update(extra)
    return d


def finer(d: dict, f: int) -> dict:
    """``d`` with every camera ``f`` times finer (same field)."""
    d = copy.deepcopy(d)
    for c in d["cameras"]:
        c["width"], c["height"] = c["width"] * f, c["height"] * f
        k = c["K"][0][0] * f
        c["K"] = [[k, 0.0, (c["width"] - 1) / 2], [0.0, k, (c["height"] - 1) / 2], [0.0, 0.0, 1.0]]
    return d


def _render(mi, scene_dict, spp=64, seed=1, **transport):
    sc = scene_from_dict(scene_dict)
    surfaces, prim_body, medium, cams = check_scene(sc, own_materials=False)
    geo = trace_shot(sc, sc.shots[0], surfaces, prim_body, medium)
    r = MitsubaRenderer(sc, cams, MitsubaSettings(TransportSettings(spp=spp, seed=seed, **transport)))
    total = r.shot(cams[0], [geo])
    return sc, surfaces, prim_body, medium, cams[0], geo, r, total


def _rings(cam, geo, rings):
    vv, uu = np.mgrid[0:H, 0:W]
    uv = cam.project(geo.spot)
    rr = np.hypot(uu - uv[0], vv - uv[1])
    return [((rr >= lo) & (rr < hi)) for lo, hi in rings]


RINGS = ((2, 4), (4, 8), (8, 16), (16, 40))


@pytest.mark.mitsuba
def test_light_both_model_agrees_with_our_simulator(mi):
    """Halo + trail + spot of the Mitsuba render match our render (same scene, no walls) in
    rings about the spot: 0.1-0.6 % measured at 64 x 4 samples per pixel; the rest of the
    transport (multiple scattering, the glow, light off the plate) is what ours lacks."""
    sc, surfaces, prim_body, medium, cam, geo, r, total = _render(mi, tiny_scene())
    c = r.last_components
    both = c["halo"] + c["trail"] + c["spot"]
    ours = render_camera(sc, cam, geo, surfaces, medium)
    for lo_hi, m in zip(RINGS, _rings(cam, geo, RINGS), strict=True):
        rel = both[m].mean() / ours[m].mean() - 1
        assert abs(rel) < 0.02, (lo_hi, rel)
    np.testing.assert_allclose(total, sum(c.values()), rtol=1e-5)
    # what ours lacks is there, and small at the paper's density
    extra = total.sum() / both.sum() - 1
    assert 0.0 < c["halo_multiple"].sum() / c["halo"].sum() < 0.1
    assert c["glow"].sum() > 0 and extra > 0


@pytest.mark.mitsuba
def test_dielectric_walls_take_the_fresnel_transmission(mi):
    """Through Mitsuba's walls (air | 1.49 | 1.333, looked at straight on) the image is ours
    times the two faces' Fresnel transmission at normal incidence (0.9585), in medium units."""
    t = ((1 - ((1.49 - 1) / 2.49) ** 2) * (1 - ((1.49 - 1.333) / 2.823) ** 2))
    sc, surfaces, prim_body, medium, cam, geo, r, total = _render(mi, tiny_scene(walls=True))
    c = r.last_components
    both = c["halo"] + c["trail"] + c["spot"]
    ours = render_camera(sc, cam, geo, surfaces, medium)
    for lo_hi, m in zip(RINGS, _rings(cam, geo, RINGS), strict=True):
        ratio = both[m].mean() / ours[m].mean()
        assert abs(ratio / t - 1) < 0.02, (lo_hi, ratio, t)
    # without the walls' refraction the image moves: the same pixels differ by far more
    assert r.laser.interfaces and r.laser.radiance_scale == pytest.approx(1.333**2)


@pytest.mark.mitsuba
def test_trail_level_along_the_beam(mi):
    """The trail's column sums (its cross-section integral) along the beam, away from the
    spot, agree with ours (a beam of 6 mm 1/e^2 radius: 1.5 px at 0.25 px/mm)."""
    sc, surfaces, prim_body, medium, cam, geo, r, total = _render(mi, tiny_scene(beam_radius=6.0))
    trail = r.last_components["trail"]
    from scatterscan.physics.trail import trail_radiance
    from scatterscan.simulator.render import view_rays

    vv, uu = np.mgrid[0:H, 0:W]
    off = (np.arange(4) + 0.5) / 4 - 0.5
    uv = np.stack(np.meshgrid(off, off), -1).reshape(-1, 2)
    base = np.stack([uu.ravel(), vv.ravel()], -1).astype(float)
    o, d, sn, sf, _ = view_rays(cam, (base[:, None] + uv[None]).reshape(-1, 2), sc, surfaces)
    ours = trail_radiance(o, d, sn, sf, geo.segments, medium).reshape(H, W, -1).mean(-1)
    # away from the spot and from the image's top and bottom rows, where the trail leaves
    # the image (a partly covered pixel is our 4 x 4 sub-pixel grid's estimate there, not
    # the exact box filter)
    u_spot = cam.project(geo.spot)[0]
    peak = ours.argmax(axis=0)
    cols = [c for c in range(W) if abs(c - u_spot) > 6 and 1 < peak[c] < H - 2
            and ours[:, c].sum() > 0]
    assert len(cols) >= 6
    rel = trail[:, cols].sum(0) / ours[:, cols].sum(0) - 1
    assert np.all(np.abs(rel) < 0.03), rel
    assert abs(rel.mean()) < 0.01, rel.mean()


@pytest.mark.mitsuba
def test_masks_and_room_light_agree(mi):
    """Masks: the same pixels as ours (no walls; with walls seen straight on). Room light:
    the backdrop through the tank is ``room_light`` within 1 %; a face-on Lambertian body
    is ``albedo x room_light`` as ours shades it, plus, through Mitsuba's walls, the
    front wall's Fresnel reflection of the room: ``R + (1 - R) albedo`` (measured 0.503
    without walls, 0.522 with, for ``R = 0.0415`` and albedo 0.5)."""
    R = 1 - (1 - ((1.49 - 1) / 2.49) ** 2) * (1 - ((1.49 - 1.333) / 2.823) ** 2)
    for walls in (False, True):
        sc = scene_from_dict(tiny_scene(walls=walls, bodies=[dict(
            name="card", role="target", material=dict(rho_d=0.5),
            geometry=dict(shape="rect", center=[0.0, 0.0, 0.0], normal=[0.0, 0.0, 1.0],
                          u=[1.0, 0.0, 0.0], size=[100.0, 60.0]))]))
        surfaces, prim_body, _, cams = check_scene(sc, own_materials=False)
        r = MitsubaRenderer(sc, cams, MitsubaSettings(room_spp=32))
        cam = cams[0]
        ours = object_masks(sc, cam, surfaces, prim_body)
        assert (r.mask(cam) ^ ours).sum() == 0
        bg = r.room(cam, with_objects=False)
        assert abs(bg.mean() / sc.room_light - 1) < 0.01, bg.mean()
        fg = r.room(cam, with_objects=True)
        ours_fg = room_light(sc, cam, surfaces, prim_body, True)
        inner = ours.copy()
        inner[[0, -1], :] = False
        core = inner & np.roll(inner, 1, 0) & np.roll(inner, -1, 0) & np.roll(inner, 1, 1) & np.roll(inner, -1, 1)
        want = ours_fg[core].mean() * (1 - R) + R * sc.room_light if walls else ours_fg[core].mean()
        assert abs(fg[core].mean() / want - 1) < 0.01, (walls, fg[core].mean(), want)
        assert abs(fg[~ours].mean() / bg[~ours].mean() - 1) < 0.01


@pytest.mark.mitsuba
def test_blinn_phong_plugin_is_our_lobe(mi):
    """The ``scatterscan_blinnphong`` plugin evaluates our :class:`Lobe` (times the cosine)
    and samples it consistently: the mean sample weight is the lobe's directional albedo."""
    import drjit as dr

    from scatterscan.simulator.mitsuba.bsdfs import bsdf_dict, register_plugins
    from scatterscan.simulator.scene import Material

    register_plugins(mi)
    mat = Material(rho_d=0.3, rho_g=0.5, exponent=20.0)
    bsdf = mi.load_dict(bsdf_dict(mat))
    rng = np.random.default_rng(0)
    wi = np.array([0.3, -0.2, 0.93])
    wi /= np.linalg.norm(wi)
    wo = rng.normal(size=(2000, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wo[:, 2] = np.abs(wo[:, 2])
    si = dr.zeros(mi.SurfaceInteraction3f, len(wo))
    si.wi = mi.Vector3f(*[mi.Float(np.full(len(wo), x, np.float32)) for x in wi])
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    ctx = mi.BSDFContext()
    f = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*[mi.Float(c.astype(np.float32)) for c in wo.T]))[0])
    want = Lobe(0.3, 0.5, 20.0).evaluate(np.array([0, 0, 1.0]), -wi, wo) * wo[:, 2]
    np.testing.assert_allclose(f, want, rtol=2e-4)
    # two-sided: the same from below
    si.wi = mi.Vector3f(float(wi[0]), float(wi[1]), float(-wi[2]))
    back = [mi.Float(c.astype(np.float32)) for c in (wo[:, 0], wo[:, 1], -wo[:, 2])]
    f_back = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(*back))[0])
    np.testing.assert_allclose(f_back, want, rtol=2e-4)
    # sampling: E[weight] = directional albedo (by quadrature of the lobe)
    n = 1 << 18
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(*map(float, wi))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    _, w = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d())
    mc = float(np.mean(np.asarray(w[0])))
    th, ph = np.meshgrid(np.linspace(0, np.pi / 2, 801)[1:], np.linspace(0, 2 * np.pi, 801)[1:],
                         indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    dA = (np.pi / 2 / 800) * (2 * np.pi / 800) * np.sin(th).ravel()
    albedo = float(np.sum(Lobe(0.3, 0.5, 20.0).evaluate(np.array([0, 0, 1.0]), -wi, d) * d[:, 2] * dA))
    assert mc == pytest.approx(albedo, rel=0.01), (mc, albedo)


@pytest.mark.mitsuba
def test_microfacet_plate_renders_a_glossy_halo(mi):
    """A ``roughconductor`` plate (Mitsuba only) reflects most of the spot's light into a
    lobe about the beam's mirror direction: its halo differs from the matte plate's, and
    the glossy plate's ``rho_d`` part alone is ``rho_d / 0.8`` of the matte halo where the
    lobe does not reach (the spot's back side of the mirror direction)."""
    glossy = dict(model="roughconductor", rho_d=0.2, rho_s=0.6, alpha=0.1, distribution="ggx")
    *_, cam, geo, r_g, _ = _render(mi, tiny_scene(material=glossy))
    *_, _, _, r_m, _ = _render(mi, tiny_scene())
    h_g, h_m = r_g.last_components["halo"], r_m.last_components["halo"]
    m = _rings(cam, geo, ((4, 30),))[0]
    ratio = h_g[m] / h_m[m]
    assert ratio.max() / ratio.min() > 3  # a lobe, not a scaled Lambertian
    assert np.percentile(ratio, 5) == pytest.approx(0.25, rel=0.15)


@pytest.mark.mitsuba
@pytest.mark.slow
def test_cli_writes_a_scan_that_loads_and_reconstructs(mi, tmp_path):
    """``simulate --renderer mitsuba`` writes the files and truth of ``--renderer own``;
    the scan loads and ``reconstruct`` finds the point (two cameras at 0.75 px/mm: measured
    0.14 mm off, 0.03 mm on our own render of the same scene)."""
    scene = tmp_path / "tiny.toml"
    scene.write_text(dumps_toml(finer(tiny_scene(walls=True, side=True), 3)))
    runner = CliRunner()
    out_m, out_o = tmp_path / "m", tmp_path / "o"
    r = runner.invoke(app, ["simulate", str(scene), "-o", str(out_m), "--renderer", "mitsuba",
                            "--spp", "16", "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simulate", str(scene), "-o", str(out_o), "--quiet"])
    assert r.exit_code == 0, r.output
    files = sorted(p.relative_to(out_m) for p in out_m.rglob("*"))
    assert files == sorted(p.relative_to(out_o) for p in out_o.rglob("*"))
    assert (tmp_path / "m.truth.csv").read_text() == (tmp_path / "o.truth.csv").read_text()
    assert (tmp_path / "m.surface.ply").read_bytes() == (tmp_path / "o.surface.ply").read_bytes()
    man_m = tomllib.loads((out_m / "scan.toml").read_text())
    man_o = tomllib.loads((out_o / "scan.toml").read_text())
    assert man_m == man_o
    scan = load_scan(out_m)
    assert scan.shot_ids == ["a"]
    res = tmp_path / "res"
    r = runner.invoke(app, ["reconstruct", str(out_m), "-o", str(res), "--quiet"])
    assert r.exit_code == 0, r.output
    row = (res / "points.csv").read_text().splitlines()[1].split(",")
    truth = (tmp_path / "m.truth.csv").read_text().splitlines()[1].split(",")
    err = np.linalg.norm(np.array(row[2:5], float) - np.array(truth[1:4], float))
    assert row[1] == "ok" and err < 0.5, (row, err)


# ---------------------------------------------------------------------- bad input (no Mitsuba)
def test_own_renderer_refuses_microfacet_materials(tmp_path):
    d = tiny_scene(material=dict(model="roughplastic", rho_d=0.5, alpha=0.2))
    with pytest.raises(SceneError, match=r"bodies\[0\] \('plate'\)\.material\.model: 'roughplastic'"):
        check_scene(scene_from_dict(d))
    scene = tmp_path / "s.toml"
    scene.write_text(dumps_toml(d))
    r = CliRunner().invoke(app, ["simulate", str(scene), "-o", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 2
    assert "bodies[0] ('plate').material.model" in r.output and "--renderer mitsuba" in r.output


@pytest.mark.parametrize("material, key, msg", [
    (dict(rho_d=0.5, alpha=0.2), "alpha", "only for the microfacet models"),
    (dict(model="roughconductor", rho_d=0.5), "model", "needs alpha"),
    (dict(model="roughconductor", rho_d=0.5, rho_s=0.6, alpha=0.2), "model", "rho_d + rho_s"),
    (dict(model="roughplastic", rho_d=0.5, rho_g=0.2, alpha=0.2), "model", "rho_g and rho_m"),
    (dict(model="roughplastic", rho_d=0.5, alpha=0.2, rho_s=0.3), "model", "rho_s is only"),
    (dict(model="phong"), "model", "Input should be"),
    (dict(model="roughplastic", alpha=0.2, distribution="cosine"), "distribution", "Input should be"),
])
def test_bad_materials_name_the_key(material, key, msg):
    with pytest.raises(SceneError, match=r"bodies\[0\]\.material") as e:
        scene_from_dict(tiny_scene(material=material))
    assert msg in str(e.value)


def test_unknown_renderer_and_missing_mitsuba_exit_2(tmp_path, monkeypatch):
    scene = tmp_path / "s.toml"
    scene.write_text(dumps_toml(tiny_scene()))
    runner = CliRunner()
    r = runner.invoke(app, ["simulate", str(scene), "-o", str(tmp_path / "o"), "--renderer", "povray"])
    assert r.exit_code == 2 and "--renderer: must be one of own, mitsuba" in r.output

    from scatterscan.simulator.mitsuba import renderer

    def missing():
        raise MitsubaUnavailable("mitsuba is not installed (pip install 'scatterscan[validation]')")

    monkeypatch.setattr(renderer, "load_mitsuba", missing)
    r = runner.invoke(app, ["simulate", str(scene), "-o", str(tmp_path / "o"), "--renderer", "mitsuba",
                            "--quiet"])
    assert r.exit_code == 2
    assert "--renderer mitsuba: mitsuba is not installed" in r.output
    assert not (tmp_path / "o").exists()


def test_mitsuba_renderer_refuses_bodies_outside_the_tank_and_cameras_inside():
    from scatterscan.simulator.mitsuba import check_mitsuba_scene

    d = tiny_scene()
    d["bodies"].append(dict(name="shelf", role="occluder", geometry=dict(
        shape="rect", center=[0.0, 0.0, 149.0], normal=[0.0, 0.0, 1.0], u=[1.0, 0.0, 0.0],
        size=[400.0, 20.0])))
    sc = scene_from_dict(d)
    cams = check_scene(sc)[3]
    with pytest.raises(SceneError, match=r"bodies\[1\] \('shelf'\): extends outside"):
        check_mitsuba_scene(sc, cams)
    d = copy.deepcopy(tiny_scene(walls=True))
    d["cameras"][0]["t"] = [0.0, 0.0, 155.0]  # the camera plane inside the front wall
    sc = scene_from_dict(d)
    with pytest.raises(SceneError, match=r"cameras\[0\] \(front\): inside the tank"):
        check_mitsuba_scene(sc, check_scene(sc)[3])


def test_no_mitsuba_import_without_the_renderer():
    import subprocess
    import sys

    code = ("import sys; import scatterscan.simulator.writer, scatterscan.simulator.mitsuba, "
            "scatterscan.cli.main; print('mitsuba' in sys.modules or 'drjit' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_settings_refuse_unknown_components_and_bad_sampling():
    with pytest.raises(ValueError, match="exclude: unknown component 'halos'"):
        MitsubaSettings(exclude=("halos",))
    with pytest.raises(ValueError, match="max_depth must be >= 2"):
        TransportSettings(max_depth=1)
    with pytest.raises(ValueError, match="guide must be in"):
        TransportSettings(guide=1.0)


@pytest.mark.mitsuba
def test_excluded_components_leave_the_image(mi):
    """``exclude`` takes a component out of the image and nothing else."""
    d = tiny_scene()
    sc = scene_from_dict(d)
    surfaces, prim_body, medium, cams = check_scene(sc)
    geo = trace_shot(sc, sc.shots[0], surfaces, prim_body, medium)
    st = TransportSettings(spp=16, seed=4)
    full = MitsubaRenderer(sc, cams, MitsubaSettings(st))
    part = MitsubaRenderer(sc, cams, MitsubaSettings(st, exclude=("beam_lit_surfaces", "glow")))
    a, b = full.shot(cams[0], [geo]), part.shot(cams[0], [geo])
    c = full.last_components
    assert c["beam_lit_surfaces"].sum() > 0 and c["glow"].sum() > 0
    # the same seed gives the same components; the image is the sum of those left in
    for name in c:
        np.testing.assert_array_equal(part.last_components[name], c[name])
    kept = sum(v for k, v in c.items() if k not in ("beam_lit_surfaces", "glow"))
    np.testing.assert_allclose(b, kept.astype(np.float32), rtol=1e-6)
    np.testing.assert_allclose(a, sum(c.values()).astype(np.float32), rtol=1e-6)
    off = (c["beam_lit_surfaces"] + c["glow"]) > 1e-3 * kept
    assert off.sum() > 100 and np.all(a[off] > b[off])


@pytest.mark.mitsuba
def test_pinhole_camera_with_lens_distortion(mi):
    """A pinhole camera with OpenCV distortion, through the walls: each sample's ray comes
    from our camera model, so the Mitsuba mask is ours (measured: no pixel differs), and off
    the trail the halo is ours times the walls' Fresnel transmission (measured 0.964 / 0.9583
    = 1.006; 0.958 without the distortion, 1.000 without the walls). The trail is left out:
    the 0.25 mm beam in 5 mm pixels gets few of a pixel's sub-pixel positions."""
    import cv2

    from scatterscan.simulator.render import beam_footprint

    d = tiny_scene(walls=True)
    d["cameras"] = [dict(name="front", model="pinhole", width=W, height=H,
                         K=[[190.0, 0.0, 23.5], [0.0, 190.0, 17.5], [0.0, 0.0, 1.0]],
                         R=[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
                         t=[0.0, -40.0, 1000.0], dist=[-0.15, 0.02, 0.0, 0.0, 0.0])]
    sc, surfaces, prim_body, medium, cam, geo, r, total = _render(mi, d)
    assert cam.model == "pinhole" and cam.wall is not None
    ours_mask = object_masks(sc, cam, surfaces, prim_body)
    assert ours_mask.sum() > 100
    assert (r.mask(cam) ^ ours_mask).sum() <= 2
    c = r.last_components
    ours = render_camera(sc, cam, geo, surfaces, medium)
    near = cv2.dilate(beam_footprint(cam, geo, sc).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    m = _rings(cam, geo, ((4, 40),))[0] & ~ours_mask & ~near
    assert m.sum() > 1000
    t = (1 - ((1.49 - 1) / 2.49) ** 2) * (1 - ((1.49 - 1.333) / 2.823) ** 2)
    ratio = c["halo"][m].mean() / ours[m].mean()
    assert abs(ratio / t - 1) < 0.02, ratio
