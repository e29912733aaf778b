"""The simulator's per-camera passes: the truth masks and the room-light images."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.simulator.render import (
    check_scene,
    object_masks,
    outline_image_bounds,
    outline_points,
    room_light,
)
from scatterscan.simulator.scenes import builtin_scene


@pytest.mark.parametrize("name, roles", [
    ("white-plate", ("target",)),               # a rect, orthographic, through the wall
    ("white-plate-perspective", ("target",)),   # pinhole with lens distortion
    ("white-plate-oblique", ("target",)),       # 20 deg off the walls' normals (refraction)
    ("occluded-plate", ("target", "occluder")),  # several bodies, occluders in the mask
    ("occluded-plate", ("occluder",)),
    ("spoon", ("target",)),                     # a spherical cap
    ("cd-r", ("target",)),                      # a disk
    ("sweep", ("target",)),                     # the sweep's target
])
def test_culled_mask_is_the_full_trace(name, roles):
    """Tracing only the pixels within the bounds of the bodies' outline gives the mask
    of tracing every pixel's 16 sub-pixel rays, and it leaves pixels out."""
    scene = builtin_scene(name, 160, 120, shots=1)
    surfaces, prim_body, _, cams = check_scene(scene)
    keep = np.array([b.role in roles for b in scene.bodies] + [False])
    for cam in cams:
        full = object_masks(scene, cam, surfaces, prim_body, roles=roles, cull=False)
        fast = object_masks(scene, cam, surfaces, prim_body, roles=roles)
        assert full.any(), (name, cam.name)
        np.testing.assert_array_equal(fast, full, err_msg=f"{name} {cam.name} {roles}")
        r0, r1, c0, c1 = outline_image_bounds(cam, outline_points(surfaces, prim_body, keep))
        assert (r1 - r0) * (c1 - c0) < cam.width * cam.height
        inside = np.zeros_like(full)
        inside[r0:r1, c0:c1] = True
        assert not (full & ~inside).any()


def test_no_body_of_the_roles_no_mask():
    scene = builtin_scene("white-plate", 64, 48, shots=1)
    surfaces, prim_body, _, cams = check_scene(scene)
    assert not object_masks(scene, cams[0], surfaces, prim_body, roles=("occluder",)).any()


def test_bounds_of_an_outline_outside_the_image_are_none():
    scene = builtin_scene("white-plate", 64, 48, shots=1)
    cam = check_scene(scene)[3][0]
    far = np.array([[5000.0, 0.0, 0.0], [5001.0, 0.0, 0.0]])
    assert outline_image_bounds(cam, far) is None
    assert outline_image_bounds(cam, np.zeros((0, 3))) is None


def test_room_light_background_is_the_backdrop():
    """The background image (no bodies) is the backdrop's radiance everywhere; the
    foreground shades the bodies and keeps the backdrop elsewhere."""
    scene = builtin_scene("white-plate", 64, 48, shots=1)
    surfaces, prim_body, _, cams = check_scene(scene)
    bg = room_light(scene, cams[0], surfaces, prim_body, with_objects=False)
    assert bg.dtype == np.float32 and bg.shape == (48, 64)
    assert np.all(bg == np.float32(scene.room_light))
    fg = room_light(scene, cams[0], surfaces, prim_body, with_objects=True)
    mask = object_masks(scene, cams[0], surfaces, prim_body, ss=1)
    assert mask.any() and not mask.all()
    np.testing.assert_array_equal(fg[~mask], bg[~mask])  # the pixel centre's ray sees no body
    assert np.all(fg[mask] < bg[mask])
