"""The mirror estimate: the point where the incident and reflected trails cross."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.detect.trail import Trail2D
from scatterscan.estimate.mirror import MirrorSettings, mirror_point, trail_crossing
from scatterscan.geometry.camera import Camera

W, H = 400, 300


def _trail(start, end, n=200, rms=0.05, width=1.2) -> Trail2D:
    start, end = np.asarray(start, float), np.asarray(end, float)
    d = (end - start) / np.linalg.norm(end - start)
    return Trail2D(point=0.5 * (start + end), direction=d, normal=np.array([-d[1], d[0]]),
                   start=start, end=end, mask_hit=end, width_px=width,
                   trail_mask=np.zeros((H, W), bool), threshold=3.0, noise_sigma=0.1,
                   hough_votes=100, residual_rms_px=rms, n_samples=n)


def _mask(center, r=40):
    vv, uu = np.mgrid[0:H, 0:W]
    return np.hypot(uu - center[0], vv - center[1]) < r


def _ortho(name, R):
    K = np.array([[1.5, 0, W / 2], [0, 1.5, H / 2], [0, 0, 1]])
    return Camera(name, "orthographic", W, H, K, R, [0.0, 0.0, 4000.0])


FRONT = np.diag([1.0, -1.0, -1.0])           # looks along -z
SIDE = np.array([[0.0, 0, -1], [0, -1, 0], [-1, 0, 0]])  # looks along -x


def test_crossing_of_two_trails_is_exact():
    # lines through (200, 150): one from the upper left, one from the right
    a = _trail([100, 50], [170, 120])
    b = _trail([390, 150 - 190 * 0.5], [230, 135])
    x, sig = trail_crossing(a, b, _mask([200, 150]))
    np.testing.assert_allclose(x, [200.0, 150.0], atol=1e-9)
    assert 0 < sig < 0.05


def test_crossing_rejected_when_parallel_on_the_visible_part_or_outside_the_mask():
    a = _trail([100, 50], [170, 120])
    # nearly parallel (5 deg < 10 deg)
    ang = np.radians(45 + 5)
    b = _trail([200 - 100 * np.cos(ang), 150 - 100 * np.sin(ang)],
               [200 - 40 * np.cos(ang), 150 - 40 * np.sin(ang)])
    assert trail_crossing(a, b, _mask([200, 150])) is None
    # a trail whose visible part already passes the crossing: no hidden point there
    c = _trail([390, 55], [150, 175])
    assert trail_crossing(a, c, _mask([200, 150])) is None
    # crossing outside the object mask
    d = _trail([390, 150 - 190 * 0.5], [230, 135])
    assert trail_crossing(a, d, _mask([300, 60], r=10)) is None
    # the angle rule follows the settings
    assert trail_crossing(a, b, _mask([200, 150]), MirrorSettings(min_angle_deg=2.0)) is not None


def test_crossing_rejected_when_one_trail_is_much_wider():
    """A reflected beam is as thin as the incident one; a wide streak (a glossy lobe's
    scattered light) crossing the trail is not a reflected beam."""
    a = _trail([100, 50], [170, 120])
    for width, ok in ((1.2, True), (2.4, True), (2.5, False), (4.5, False)):
        b = _trail([390, 150 - 190 * 0.5], [230, 135], width=width)
        assert (trail_crossing(a, b, _mask([200, 150])) is not None) is ok, width
        assert (trail_crossing(b, a, _mask([200, 150])) is not None) is ok, width
    wide = _trail([390, 150 - 190 * 0.5], [230, 135], width=4.5)
    assert trail_crossing(a, wide, _mask([200, 150]), MirrorSettings(max_width_ratio=4.0)) is not None


def _project_trails(cam, P, dirs, visible=(30.0, 150.0)):
    """Trails of beams through ``P`` along 3D ``dirs``, visible from ``visible[0]`` to
    ``visible[1]`` mm away from P, oriented towards P (as the detector does)."""
    out = []
    for d in dirs:
        far, near = cam.project(P + visible[1] * d), cam.project(P + visible[0] * d)
        out.append(_trail(far, near))
    return out


@settings(max_examples=40, deadline=None)
@given(st.floats(-40, 40), st.floats(-40, 40), st.floats(-40, 40),
       st.floats(0.3, 2.8), st.floats(-1.2, 1.2), st.floats(0.3, 2.8), st.floats(-1.2, 1.2))
def test_two_view_point_is_recovered(x, y, z, th1, ph1, th2, ph2):
    P = np.array([x, y, z])
    d1 = np.array([np.sin(th1) * np.cos(ph1), np.cos(th1), np.sin(th1) * np.sin(ph1)])
    d2 = np.array([-np.sin(th2) * np.cos(ph2), np.cos(th2), np.sin(th2) * np.sin(ph2)])
    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    found = {n: _project_trails(c, P, [d1, d2]) for n, c in cams.items()}
    masks = {n: _mask(c.project(P), r=30) for n, c in cams.items()}
    # lines that cross at a shallow angle in either view are rejected by rule
    ok = all(trail_crossing(*found[n], masks[n]) is not None for n in cams)
    mp = mirror_point(found, cams, masks)
    if ok:
        assert mp is not None and mp.mode == "two-view"
        np.testing.assert_allclose(mp.point, P, atol=1e-6)
        assert max(mp.reprojection_px.values()) < 1e-6
        if np.isfinite(mp.normal).all():
            n_true = (d1 + d2) / np.linalg.norm(d1 + d2)
            assert abs(mp.normal @ n_true) > 1 - 1e-6


def test_one_view_crossing_meets_the_other_cameras_trail_plane():
    P = np.array([5.0, -10.0, 3.0])
    d1 = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3])
    d2 = np.array([-0.6, 0.7, 0.4]) / np.linalg.norm([-0.6, 0.7, 0.4])
    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    found = {"front": _project_trails(cams["front"], P, [d1, d2]),
             "side": _project_trails(cams["side"], P, [d1])}
    masks = {n: _mask(c.project(P), r=30) for n, c in cams.items()}
    mp = mirror_point(found, cams, masks)
    assert mp is not None and mp.mode == "ray-plane"
    np.testing.assert_allclose(mp.point, P, atol=1e-6)
    assert mp.sigma_mm > 0


def test_one_view_crossing_needs_a_second_trail_of_substance():
    """Rule 3 rests on one view's crossing: a short segment (a tenth of the trail's Hough
    votes, as the one the detector found in a halo of the `sweep` scene) is not taken
    for a reflected beam; a quarter of the votes or more is."""
    P = np.array([5.0, -10.0, 3.0])
    d1 = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3])
    d2 = np.array([-0.6, 0.7, 0.4]) / np.linalg.norm([-0.6, 0.7, 0.4])
    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    masks = {n: _mask(c.project(P), r=30) for n, c in cams.items()}
    for votes, ok in ((12, False), (24, False), (25, True), (160, True)):
        front = _project_trails(cams["front"], P, [d1, d2])
        front[1] = replace(front[1], hough_votes=votes)
        found = {"front": front, "side": _project_trails(cams["side"], P, [d1])}
        mp = mirror_point(found, cams, masks)
        assert (mp is not None) is ok, votes
        if ok:
            assert mp.mode == "ray-plane"
            np.testing.assert_allclose(mp.point, P, atol=1e-6)
    # the ratio follows the settings
    front[1] = replace(front[1], hough_votes=12)
    found = {"front": front, "side": _project_trails(cams["side"], P, [d1])}
    assert mirror_point(found, cams, masks, MirrorSettings(single_view_votes_ratio=0.1)) is not None


def test_no_second_trail_no_mirror_point():
    P = np.zeros(3)
    d1 = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3])
    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    found = {n: _project_trails(c, P, [d1]) for n, c in cams.items()}
    masks = {n: _mask(c.project(P), r=30) for n, c in cams.items()}
    assert mirror_point(found, cams, masks) is None


def test_inconsistent_views_are_rejected():
    # each view's crossing is fine, but they are crossings of different 3D points
    P, Q = np.array([0.0, 0.0, 0.0]), np.array([0.0, 25.0, 0.0])
    d1 = np.array([0.5, 0.8, 0.3]) / np.linalg.norm([0.5, 0.8, 0.3])
    d2 = np.array([-0.6, 0.7, 0.4]) / np.linalg.norm([-0.6, 0.7, 0.4])
    cams = {"front": _ortho("front", FRONT), "side": _ortho("side", SIDE)}
    found = {"front": _project_trails(cams["front"], P, [d1, d2]),
             "side": _project_trails(cams["side"], Q, [d1, d2])}
    masks = {n: np.ones((H, W), bool) for n in cams}
    mp = mirror_point(found, cams, masks)
    # no two-view point; a ray-plane point may exist but then not at both P and Q
    assert mp is None or mp.mode == "ray-plane"

# End to end on the built-in spoon and CD-R: tests/test_accuracy.py::test_mirror_like_targets


def test_reach_grows_with_the_image():
    """The crossing may lie ``reach_px`` beyond the trails' ends at 1024 x 768, and as
    many more pixels as the image's diagonal is larger (a full-size frame: 4.6x)."""
    from scatterscan.estimate.mirror import pixel_scale

    assert pixel_scale((768, 1024)) == 1.0 and pixel_scale((300, 400)) == 1.0
    assert pixel_scale((3280, 4948)) == np.hypot(3280, 4948) / 1280.0
    for shape, x, gaps in (((768, 1024), (700.0, 600.0), {300.0: True, 600.0: False}),
                           ((3280, 4948), (2500.0, 2700.0), {600.0: True, 1800.0: True,
                                                             2000.0: False})):
        x = np.asarray(x)
        mask = np.zeros(shape, bool)
        mask[int(x[1]) - 50 : int(x[1]) + 50, int(x[0]) - 50 : int(x[0]) + 50] = True
        for gap, ok in gaps.items():  # trails from the left and from the top, ending gap px short
            a = _trail(x - (gap + 200) * np.array([1.0, 0.0]), x - gap * np.array([1.0, 0.0]))
            b = _trail(x - (gap + 200) * np.array([0.0, 1.0]), x - gap * np.array([0.0, 1.0]))
            got = trail_crossing(a, b, mask)
            assert (got is not None) == ok, (shape, gap)
            if ok:
                np.testing.assert_allclose(got[0], x, atol=1e-9)
