"""The screens' depth fit (scatterscan.estimate.screen_depth) and Screens.shifted/depth_range."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from scatterscan.estimate.screens import Screens
from scatterscan.geometry.camera import Camera
from scatterscan.geometry.primitives import Surfaces

R_FRONT = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]  # looks along -z
R_SIDE = [[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]  # looks along -x


def _ortho(name, R, width=320, height=240, px_mm=1.6):
    Rm = np.asarray(R, float)
    C = -4000.0 * Rm[2]
    K = np.array([[px_mm, 0.0, (width - 1) / 2], [0.0, px_mm, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name, "orthographic", width, height, K, Rm, -Rm @ C)


def _screens():
    """One triangle per camera: the front's at z = 100, the side's at x = 90."""
    tri_f = np.array([[-50.0, -50.0, 100.0], [40.0, -50.0, 100.0], [-50.0, 10.0, 100.0]])
    tri_s = np.array([[90.0, -50.0, -40.0], [90.0, -50.0, 60.0], [90.0, 10.0, -40.0]])
    polys = np.zeros((2, 4, 3))
    for k, t in enumerate((tri_f, tri_s)):
        polys[k, :3], polys[k, 3] = t, t[2]
    surf = Surfaces(polys, np.full(2, 3, np.int64), np.full(2, -1, np.int64), np.zeros((0, 6)),
                    np.zeros((0, 7)), np.zeros((0, 8)))
    return Screens(surf, np.array([0, 1]), [_ortho("front", R_FRONT), _ortho("side", R_SIDE)])


def test_shifted_moves_each_face_along_its_cameras_rays_and_keeps_its_image():
    scr = _screens()
    moved = scr.shifted([3.0, -7.0])
    # the front camera's rays run along -z: +3 mm away from it is z - 3; the side's along -x
    np.testing.assert_allclose(moved.polys[0, :3, 2], 97.0)
    np.testing.assert_allclose(moved.polys[1, :3, 0], 97.0)
    np.testing.assert_allclose(moved.polys[0, :3, :2], scr.surfaces.polys[0, :3, :2])
    for k, cam in enumerate(scr.cameras):
        np.testing.assert_allclose(cam.project(moved.polys[k, :3]), cam.project(scr.surfaces.polys[k, :3]),
                                   atol=1e-9)
    assert scr.faces() == [0, 1]
    np.testing.assert_array_equal(scr.shifted([0.0, 0.0]).polys, scr.surfaces.polys)


def test_depth_range_keeps_the_face_in_the_tank_and_in_front_of_the_spot():
    scr = _screens()
    box = (np.full(3, -300.0), np.full(3, 300.0))
    spot = np.array([-10.0, -20.0, 5.0])
    lo, hi = scr.depth_range(0, spot, box, margin_mm=2.0)
    # towards the camera up to the wall at z = 300; away up to 2 mm in front of z = 5
    assert lo == pytest.approx(-200.0)
    assert hi == pytest.approx(100.0 - 5.0 - 2.0)
    lo, hi = scr.depth_range(1, spot, box, margin_mm=2.0)
    assert lo == pytest.approx(-210.0)
    assert hi == pytest.approx(90.0 + 10.0 - 2.0)


def _occluded_scene():
    """A plate hidden by two black sheets that cross at their corner (each 20 mm past the
    other) and lie partly outside the other camera's frame: the visual hull puts the
    front camera's face 5 mm and the side camera's 20 mm off its sheet."""
    n = np.array([0.9, 0.5, 0.8]) / np.linalg.norm([0.9, 0.5, 0.8])
    u = np.cross([0.0, 1.0, 0.0], n)
    u /= np.linalg.norm(u)
    c = np.array([-10.0, -20.0, 5.0])
    black = dict(rho_d=0.02, room_albedo=0.02)
    sheet = dict(role="occluder", material=black)
    cams = []
    for name, R in (("front", R_FRONT), ("side", R_SIDE)):
        Rm = np.asarray(R)
        C = c + [0.0, 40.0, 0.0] - 4000.0 * Rm[2]
        cams.append(dict(name=name, model="orthographic", width=320, height=240,
                         K=[[1.6, 0.0, 159.5], [0.0, 1.6, 119.5], [0.0, 0.0, 1.0]], R=R,
                         t=(-Rm @ C).tolist()))
    return dict(
        name="occluded-crossing", refraction=False, power=1.0, beam_radius=0.5, occlusion="subtraction",
        medium=dict(sigma_t=1.23e-4, albedo=0.95, g=0.714),
        tank=dict(min=[-300.0] * 3, max=[300.0] * 3, wall_thickness=9.0, n_wall=1.49, n_medium=1.333),
        bodies=[dict(name="plate", role="target", material=dict(rho_d=0.8),
                     geometry=dict(shape="rect", center=c.tolist(), normal=n.tolist(), u=u.tolist(),
                                   size=[110.0, 90.0])),
                dict(name="sheet-front", **sheet, geometry=dict(
                    shape="rect", center=[-10.0, -142.5, 110.0], normal=[0.0, 0.0, 1.0],
                    u=[1.0, 0.0, 0.0], size=[280.0, 305.0])),
                dict(name="sheet-side", **sheet, geometry=dict(
                    shape="rect", center=[110.0, -142.5, -10.0], normal=[1.0, 0.0, 0.0],
                    u=[0.0, 0.0, 1.0], size=[280.0, 305.0]))],
        cameras=cams,
        shots=[dict(id="p01", origin=[60.0, 285.0, 70.0], aim=(c - 30.0 * u).round(4).tolist())])


def test_fitted_depth_puts_the_faces_on_the_sheets_and_the_point_on_the_plate(tmp_path):
    """On the hull's faces this shot's point is 4.8 mm up the beam; with their depth
    fitted, the faces land on the sheets (-5 and -20 mm towards the cameras) and the point
    within 0.2 mm."""
    import scatterscan
    from scatterscan.simulator.scene import scene_from_dict

    scan = tmp_path / "scan"
    scatterscan.simulate(scene_from_dict(_occluded_scene(), "test"), scan, seed=1)
    res = scatterscan.reconstruct(scan)
    row = res.rows[0]
    truth = next(csv.DictReader((tmp_path / "scan.truth.csv").open()))
    err = np.linalg.norm(np.array(row.xyz) - [float(truth[k]) for k in "xyz"])
    assert row.status == "ok"
    assert err < 0.2
    est = res.report.shots[0].beams[0].estimate
    offsets = {s.camera: s.depth_offset_mm for s in est.screens}
    assert offsets["front"] == pytest.approx(-5.0, abs=1.5)
    assert offsets["side"] == pytest.approx(-20.0, abs=1.5)
    assert est.screen_chi2_hull > 2 * est.chi2
    # the depths trade off against the point: its width is the marginal one, wider
    assert est.screen_sigma_inflation > 1.0
    assert err <= 4 * float(row.extra["sigma_mm"])
