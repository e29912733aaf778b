"""``spot_hidden``: its one-pass kernel equals the boolean-indexing version it replaced."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.estimate.screens import band_and_mask_max, spot_hidden


def _reference(image, mask, trail_mask, ratio=100.0):
    band = trail_mask & ~mask
    if not band.any():
        return True
    trail_level = float(np.percentile(image[band], 99))
    inside = float(np.max(image[mask])) if mask.any() else 0.0
    return not inside > ratio * max(trail_level, 1e-300)


def _scene(seed, spot):
    rng = np.random.default_rng(seed)
    img = rng.gamma(2.0, 1.0, (60, 80))
    mask = np.zeros(img.shape, bool)
    mask[20:40, 50:70] = True
    trail = np.zeros(img.shape, bool)
    trail[28:32, :60] = True  # enters the mask
    img[trail] += 50.0
    img[30, 60] = spot
    return img, mask, trail


@pytest.mark.parametrize("spot", [1.0, 1e3, 1e4, 1e7])
def test_spot_hidden_equals_the_indexing_version(spot):
    img, mask, trail = _scene(int(spot), spot)
    assert spot_hidden(img, mask, trail) == _reference(img, mask, trail)
    assert spot_hidden(img, mask, trail) == (spot <= 100 * np.percentile(img[trail & ~mask], 99))


@pytest.mark.parametrize("spot", [1.0, 1e3, 1e4, 1e7])
def test_spot_hidden_on_the_trails_box_equals_the_whole_image(spot):
    img, mask, trail = _scene(int(spot), spot)
    box = (slice(28, 32), slice(0, 60))  # holds every trail pixel
    assert spot_hidden(img, mask, trail, trail_box=box) == _reference(img, mask, trail)
    # the spot outshines the trail only when the mask's own box is searched in full
    img2 = img.copy()
    img2[39, 69] = 1e9  # the mask's last corner
    assert not spot_hidden(img2, mask, trail, trail_box=box)
    empty = np.zeros_like(mask)
    assert spot_hidden(img, empty, trail, trail_box=box) == _reference(img, empty, trail)
    assert spot_hidden(img, mask, np.zeros_like(trail), trail_box=box)


def test_spot_hidden_edge_cases():
    img, mask, trail = _scene(0, 1e7)
    assert spot_hidden(img, mask, np.zeros_like(trail))  # no trail outside the mask
    assert spot_hidden(img, np.zeros_like(mask), trail) == _reference(img, np.zeros_like(mask), trail)
    band, mx, seen = band_and_mask_max(img, mask, trail)
    np.testing.assert_array_equal(band, img[trail & ~mask])
    assert seen and mx == img[mask].max()
    img[25, 55] = np.nan
    assert np.isnan(band_and_mask_max(img, mask, trail)[1])  # as np.max


# ------------------------------------------------------------ screens from the masks


@pytest.fixture(scope="module")
def occluded_views():
    """The `occluded-plate` rig at 1024 x 768: cameras and their masks of everything in
    the tank (one ray per pixel centre, as a binary mask holds), the sheets' top edge at
    y = -10 mm and the plate's top corner 1.8 mm above it."""
    from scatterscan.simulator.render import check_scene, object_masks
    from scatterscan.simulator.scenes import builtin_scene

    scene = builtin_scene("occluded-plate", 1024, 768, shots=1)
    surfaces, prim_body, _, cams = check_scene(scene)
    masks = [object_masks(scene, c, surfaces, prim_body, roles=("target", "occluder"), ss=1)
             for c in cams]
    plate = next(b for b in scene.bodies if b.role == "target").geometry.vertices()
    return cams, masks, float(plate[:, 1].max())


@pytest.mark.parametrize("stride_px", [4, 8])
def test_screens_outline_the_sheets_at_their_top_edge(occluded_views, stride_px):
    """The faces' top edges lie on the sheets' (within half a pixel), not on the plate's
    corner seen above them (another depth) nor on the nearest grid row inside."""
    from scatterscan.estimate.screens import screens_from_masks

    cams, masks, plate_top = occluded_views
    assert plate_top > -10.0 + 1.5  # the plate's corner is seen above the sheets
    box = (np.full(3, -300.0), np.full(3, 300.0))
    scr, info = screens_from_masks(cams, masks, [True, True], box, stride_px=stride_px)
    assert [f["planar_faces"] for f in info] == [1, 1]
    px_mm = 1.0 / abs(cams[0].K[1, 1])
    P = scr.polys[:, :3].reshape(-1, 3)
    top = P[P[:, 1] > -100.0]
    assert top.size
    np.testing.assert_allclose(top[:, 1], -10.0, atol=0.5 * px_mm)
    # the front face on the front sheet's plane, the side face on the side sheet's
    n = np.cross(scr.polys[:, 1] - scr.polys[:, 0], scr.polys[:, 2] - scr.polys[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    front = np.abs(n[:, 2]) > 0.99
    assert front.any() and (~front).any()
    np.testing.assert_allclose(scr.polys[front, :3, 2], 110.0, atol=0.5)
    np.testing.assert_allclose(scr.polys[~front, :3, 0], 110.0, atol=0.5)


def test_close_seams_overlaps_the_faces_whichever_side_a_corner_lies():
    """Two faces meeting at a right angle end ``overlap_mm`` past each other's plane:
    a corner short of the other plane moves across it, one already past stays past."""
    from scatterscan.estimate.screens import close_seams

    def face(P, n):
        P = np.asarray(P, float)
        n = np.asarray(n, float)
        return (P, [], n, float(P[0] @ n))

    # a: the plane z = 110, x from -150 to 109.7 (short of b) / 110.2 (past b)
    # b: the plane x = 110, z from -150 to 110
    for x_end in (109.7, 110.2):
        a = face([[-150, -10, 110], [x_end, -10, 110], [x_end, -188, 110], [-150, -188, 110]],
                 [0, 0, 1])
        b = face([[110, -10, -150], [110, -10, 110], [110, -188, 110], [110, -188, -150]],
                 [1, 0, 0])
        faces = [a, b]
        close_seams(faces, overlap_mm=0.5)
        xs = faces[0][0][:, 0]
        np.testing.assert_allclose(sorted(xs), [-150, -150, 110.5, 110.5])
        # b's corners at z = 110 lie on a's plane: past it, away from b's centre (z < 110)
        np.testing.assert_allclose(sorted(faces[1][0][:, 2]), [-150, -150, 110.5, 110.5])


def test_screens_are_kept_for_the_same_masks_only(occluded_views):
    """A second call with the same cameras, masks and arguments gets the kept result;
    another mask (the sheets' top edge 3 px lower in both views) is computed anew."""
    from scatterscan.estimate import screens as S

    cams, masks, _ = occluded_views
    box = (np.full(3, -300.0), np.full(3, 300.0))
    S.clear_screens_cache()
    a, info_a = S.screens_from_masks(cams, masks, [True, True], box, stride_px=8)
    b, info_b = S.screens_from_masks(cams, [m.copy() for m in masks], [True, True], box,
                                     stride_px=8)
    assert b is a and info_b == info_a and info_b is not info_a
    lower = [m.copy() for m in masks]
    for m in lower:  # the sheets' first row: the first nearly as wide as the widest
        cnt = m.sum(axis=1)
        top = int(np.argmax(cnt > 0.9 * cnt.max()))
        m[: top + 3] = False
    c, _ = S.screens_from_masks(cams, lower, [True, True], box, stride_px=8)
    assert c is not a
    assert c.polys[:, :3, 1].max() < a.polys[:, :3, 1].max() - 0.5
    d, _ = S.screens_from_masks(cams, masks, [True, False], box, stride_px=8)  # other flags
    assert d is not a and d.polys.shape[0] < a.polys.shape[0]
    assert S.cached_screens() == 3
