"""The built-in scenes: valid, every shot lands on its target, the truth is in view."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.simulator.render import check_scene, trace_shot, view_rays
from scatterscan.simulator.scene import Scene, scene_from_dict
from scatterscan.simulator.scenes import BUILTIN_SCENES, builtin_scene

NAMES = ["white-plate", "glossy-plate", "occluded-plate", "spoon", "cd-r", "white-plate-perspective",
         "white-plate-oblique"]
MULTI = ["white-plate-2beams", "white-plate-4beams"]
RESOLUTIONS = [(1024, 768), (160, 120), (4948, 3280)]


def test_the_built_in_scenes():
    assert sorted(BUILTIN_SCENES) == sorted([*NAMES, *MULTI, "sweep", "sweep-16beams"])  # sweep: test_surface.py
    with pytest.raises(KeyError):
        builtin_scene("teapot")


@pytest.mark.parametrize("name", [*NAMES, *MULTI, "sweep", "sweep-16beams"])
def test_builtin_scene_validates_and_round_trips(name):
    sc = builtin_scene(name)
    assert isinstance(sc, Scene) and sc.name == name
    check_scene(sc)
    again = scene_from_dict(sc.model_dump(), name)
    assert again == sc


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("res", RESOLUTIONS, ids=lambda r: f"{r[0]}x{r[1]}")
def test_every_shot_hits_its_target_and_projects_into_the_images(name, res):
    sc = builtin_scene(name, *res)
    surfaces, prim_body, medium, cams = check_scene(sc)
    assert [(c.width, c.height) for c in cams] == [res, res]
    for shot in sc.shots:
        geo = trace_shot(sc, shot, surfaces, prim_body, medium)
        assert geo.body.role == "target"
        # the beam lands on the aimed point (built-in aims lie on the target, to the
        # 1e-4 mm rounding of the scene file)
        np.testing.assert_allclose(geo.spot, shot.aim, rtol=0, atol=2e-4)
        assert 0 < geo.power_at_spot < sc.power
        assert geo.normal @ geo.direction < 0  # normal on the lit side
        lo, hi = sc.box
        assert np.all(geo.spot > lo) and np.all(geo.spot < hi)
        for cam in cams:
            u, v = cam.project(geo.spot)
            assert 0 <= u <= cam.width - 1 and 0 <= v <= cam.height - 1, (shot.id, cam.name)


@pytest.mark.parametrize("name", MULTI)
def test_every_beam_of_a_multibeam_shot_lands_in_view(name):
    sc = builtin_scene(name, 512, 384)
    k = int(name.split("-")[-1][0])
    surfaces, prim_body, medium, cams = check_scene(sc)
    assert len(sc.shots) == 12 // k
    aims = []
    for shot in sc.shots:
        assert len(shot.beam_list()) == k
        for b, spec in enumerate(shot.beam_list()):
            geo = trace_shot(sc, shot, surfaces, prim_body, medium, b)
            np.testing.assert_allclose(geo.spot, spec.aim, rtol=0, atol=2e-4)
            aims.append(tuple(spec.aim))
            for cam in cams:
                u, v = cam.project(geo.spot)
                assert 0 <= u <= cam.width - 1 and 0 <= v <= cam.height - 1
    # the 12 plate points, each once
    assert len(set(aims)) == 12
    assert sorted(aims) == sorted(tuple(s.aim) for s in builtin_scene("white-plate").shots)


def test_white_plate_has_twelve_shots_on_a_grid():
    sc = builtin_scene("white-plate")
    assert len(sc.shots) == 12
    assert [s.id for s in sc.shots] == [f"p{i:02d}" for i in range(1, 13)]
    assert sc.occlusion == "mask"
    assert len(builtin_scene("white-plate", shots=3).shots) == 3
    assert len(sc.cameras) == 2


def test_field_of_view_does_not_depend_on_the_resolution():
    small = builtin_scene("white-plate", 160, 120)
    big = builtin_scene("white-plate", 4948, 3280)
    for a, b in zip(small.cameras, big.cameras, strict=True):
        assert a.K[0][0] * 4948 == pytest.approx(b.K[0][0] * 160)


def test_occluded_plate_is_hidden_from_both_cameras():
    sc = builtin_scene("occluded-plate")
    assert sc.occlusion == "subtraction"
    surfaces, prim_body, medium, cams = check_scene(sc)
    for shot in sc.shots:
        geo = trace_shot(sc, shot, surfaces, prim_body, medium)
        for cam in cams:
            uv = cam.project(geo.spot)[None]
            _, _, _, _, pid = view_rays(cam, uv, sc, surfaces)
            assert pid[0] >= 0
            assert sc.bodies[prim_body[pid[0]]].role == "occluder", (shot.id, cam.name)


@pytest.mark.parametrize("name", ["spoon", "cd-r"])
def test_mirror_targets_send_a_reflected_beam(name):
    sc = builtin_scene(name)
    surfaces, prim_body, medium, _ = check_scene(sc)
    geo = trace_shot(sc, sc.shots[0], surfaces, prim_body, medium)
    assert len(geo.segments) == 2
    refl = geo.segments[1]
    np.testing.assert_allclose(refl.start, geo.spot)
    n = geo.normal
    np.testing.assert_allclose(refl.direction, geo.direction - 2 * (n @ geo.direction) * n,
                               atol=1e-12)
    assert refl.power == pytest.approx(geo.power_at_spot * geo.body.material.rho_m)
    assert refl.length > 0


def test_sweep_16beams_lights_the_sweep_raster_16_beams_at_a_time():
    """16 shots of a 4 x 4 grid of beams, four raster steps apart: together the sweep's
    256 directions, each once, every beam on the sphere and in both images."""
    sc = builtin_scene("sweep-16beams", 256, 192)
    sweep = builtin_scene("sweep")
    surfaces, prim_body, medium, cams = check_scene(sc)
    assert len(sc.shots) == 16 and [s.id for s in sc.shots[:2]] == ["b01", "b02"]
    dirs = []
    for shot in sc.shots:
        beams = shot.beam_list()
        assert len(beams) == 16
        for b, spec in enumerate(beams):
            np.testing.assert_array_equal(spec.origin, sweep.shots[0].origin)
            geo = trace_shot(sc, shot, surfaces, prim_body, medium, b)
            assert geo.body.role == "target"
            for cam in cams:
                u, v = cam.project(geo.spot)
                assert 0 <= u <= cam.width - 1 and 0 <= v <= cam.height - 1
            dirs.append(spec.unit_direction())
    # each of the sweep's directions is one beam's (to the scene files' 1e-9 rounding)
    raster = np.array([np.asarray(s.direction) / np.linalg.norm(s.direction) for s in sweep.shots])
    gaps = np.linalg.norm(np.array(dirs)[:, None, :] - raster[None], axis=2)
    assert len(dirs) == 256 and np.all(gaps.min(axis=1) < 1e-8)
    assert sorted(np.argmin(gaps, axis=1).tolist()) == list(range(256))
    # within a shot, neighbouring beams are four raster steps apart
    first = [np.asarray(b.unit_direction()) for b in sc.shots[0].beam_list()]
    step = np.degrees(np.arccos(np.clip(raster[0] @ raster[1], -1, 1)))
    gap = np.degrees(np.arccos(np.clip(first[0] @ first[1], -1, 1)))
    assert gap == pytest.approx(4 * step, rel=0.02)
