"""The refractive bundle adjustment on board corners projected by our model (plus noise):
what it recovers, its covariance against the scatter of re-noised fits, and when the
boards cannot pin the wall down."""

from __future__ import annotations

import re

import numpy as np
import pytest

from scatterscan.calibrate.board import BoardDetection, BoardSpec
from scatterscan.calibrate.bundle import (
    BoardView,
    BundleSettings,
    RigStart,
    TankFreedom,
    WallLimits,
    adjust_bundle,
    check_pinned,
)
from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.synthetic import BoardPlan, plan_boards, rotation_from_euler
from scatterscan.calibrate.wall import TankFace, TankWalls
from scatterscan.geometry.camera import Camera
from scatterscan.geometry.camera_params import apply_camera_change, camera_parameter_names, rotation_vector
from scatterscan.io.scan import CameraSpec
from scatterscan.simulator.scenes import rig_cameras

TANK = TankWalls([-300.0] * 3, [300.0] * 3, 9.0, 1.49, 1.333)
SPEC = BoardSpec("checkerboard", 9, 6, 20.0)
CENTER = np.array([0.0, -60.0, 0.0])


def _views(cams, boards, noise, rng):
    out = []
    for b in boards:
        X = SPEC.object_points() @ b.R_wb.T + b.t_wb
        for c in cams:
            if c.name in b.cameras:
                uv = c.project(X) + rng.normal(0.0, noise, (len(X), 2))
                out.append(BoardView(c.name, b.image, BoardDetection(uv, SPEC.object_points(), np.arange(len(X)))))
    return out


def _oblique():
    cams = [CameraSpec(**c).to_camera() for c in rig_cameras(512, 384, yaw_deg=20.0)]
    return [TANK.attach(c, TANK.face_of(c)) for c in cams]


def _wide():
    """A wide-angle pinhole 220 mm before the wall, turned 10 deg: it sees the wall's refraction."""
    R = rotation_from_euler(0, 10, 0) @ np.diag([1.0, -1.0, -1.0])
    C = np.array([0.0, -60.0, 520.0])
    cam = Camera("w", "pinhole", 640, 480, [[400.0, 0, 319.5], [0, 400.0, 239.5], [0, 0, 1]], R, -R @ C,
                 [-0.2, 0.05, 0, 0, 0])
    return TANK.attach(cam, TANK.face_of(cam))


def _ortho_fit(cams, boards, views):
    known = {b.image: (b.R_wb, b.t_wb) for b in boards}
    start = RigStart({c.name: c.with_wall(None) for c in cams}, {}, TANK,
                     {c.name: TANK.face_of(c) for c in cams}, known, {})
    return adjust_bundle(start, views)


def test_orthographic_rig_from_corners_and_its_covariance():
    """Known poses, noise 0.02 px: the cameras project within 0.03 px of the truth, and the
    covariance predicts the spread of 25 re-noised fits (std ratios 0.7-1.4)."""
    cams = _oblique()
    boards = plan_boards(cams, SPEC, CENTER, BoardPlan(own=6, spread_mm=60), box=(TANK.min, TANK.max))
    rng = np.random.default_rng(3)
    fit = _ortho_fit(cams, boards, _views(cams, boards, 0.02, rng))
    X = CENTER + rng.uniform(-120, 120, (300, 3))
    for c in cams:
        d = np.linalg.norm(fit.cameras[c.name].project(X) - c.project(X), axis=1)
        assert np.median(d) < 0.01 and np.max(d) < 0.03  # observed 0.006 and 0.016 px
        assert fit.cameras[c.name].wall is not None
    assert fit.parameters[:8] == [f"front.{n}" for n in ("fx", "fy", "skew", "rx", "ry", "rz", "tx", "ty")]
    assert fit.sigma_px == pytest.approx(0.02, rel=0.15)
    # the scatter of repeated fits, expressed as changes of the first fit's parameters
    deltas = []
    for _ in range(25):
        again = _ortho_fit(cams, boards, _views(cams, boards, 0.02, rng))
        d = []
        for c in cams:
            a, b = fit.cameras[c.name], again.cameras[c.name]
            w = rotation_vector(a.R.T @ b.R)  # b.R = a.R @ Rodrigues(w)
            d += [b.K[0, 0] - a.K[0, 0], b.K[1, 1] - a.K[1, 1], b.K[0, 1] - a.K[0, 1], *w, *(b.t - a.t)[:2]]
        deltas.append(d)
    spread = np.std(np.asarray(deltas), axis=0)
    predicted = np.sqrt(np.diag(fit.covariance))
    ratio = spread / predicted
    assert np.all(ratio > 0.7) and np.all(ratio < 1.4), ratio


def test_pinhole_through_the_wall_with_air_intrinsics_fits_the_wall_offset():
    """The wide camera, intrinsics known (from air), noise 0.005 px: the wall's offset comes
    out within 3 sigma of the truth, which was 3 mm from the start, and sigma under 0.5 mm."""
    cam = _wide()
    boards = plan_boards([cam], SPEC, [0, -60, 50], BoardPlan(own=10, depth_mm=200, spread_mm=100, tries=3000),
                         box=(TANK.min, TANK.max), rng=np.random.default_rng(5))
    rng = np.random.default_rng(6)
    views = _views([cam], boards, 0.005, rng)
    known = {"world": (boards[0].R_wb, boards[0].t_wb)}
    poses = {b.image: (b.R_wb @ rotation_from_euler(0.5, -0.5, 0.3), b.t_wb + 1.0) for b in boards[1:]}
    names = camera_parameter_names(cam)
    start_cam = apply_camera_change(cam.with_wall(None), names, np.r_[np.zeros(9), 3e-3, -2e-3, 1e-3, 2, -2, 3])
    face = TankFace("max", 2)
    start = RigStart({"w": start_cam}, {"w": ()}, TANK.with_offset(face, 303.0), {"w": face}, known, poses)
    fit = adjust_bundle(start, views, BundleSettings(tank=TankFreedom(offsets=True)))
    s = fit.sigma("tank.max_z")
    assert s < 0.5
    assert abs(fit.tank.value("max_z") - 300.0) < 3 * s
    check_pinned(fit, WallLimits())  # no error
    X = np.array([0, -60, 0]) + rng.uniform(-150, 150, (300, 3))
    ok = cam.sees(X)
    assert np.median(np.linalg.norm(fit.cameras["w"].project(X[ok]) - cam.project(X[ok]), axis=1)) < 0.02


def test_a_wall_the_boards_cannot_pin_is_refused_with_advice():
    """Every board at one depth and facing the wall: the offset trades against the camera's
    distance, and the error says where the boards are and what to add."""
    cam = _wide()
    boards = plan_boards([cam], SPEC, [0, -60, 50], BoardPlan(own=4, depth_mm=0.0, spread_mm=80, tilt_deg=0.0,
                                                            spin_deg=10, tries=3000),
                         box=(TANK.min, TANK.max), rng=np.random.default_rng(5))
    views = _views([cam], boards, 0.02, np.random.default_rng(7))
    known = {"world": (boards[0].R_wb, boards[0].t_wb)}
    poses = {b.image: (b.R_wb, b.t_wb) for b in boards[1:]}
    face = TankFace("max", 2)
    start = RigStart({"w": cam.with_wall(None)}, {}, TANK, {"w": face}, known, poses)
    fit = adjust_bundle(start, views, BundleSettings(tank=TankFreedom(offsets=True)))
    with pytest.raises(CalibrationError) as e:
        check_pinned(fit, WallLimits())
    msg = str(e.value)
    assert msg.startswith("the boards cannot separate the wall from the camera poses: tank.max_z +- ")
    assert re.search(r"mm \(limit 0.5 mm\)\. w's boards lie 2\d\d-2\d\d mm behind the max_z wall, "
                     r"tilted up to 10 deg from it\. ", msg), msg
    assert "Add boards near the wall and far from it" in msg and "(--fit-wall none)" in msg


def test_a_parameter_left_free_is_refused():
    """The covariance of a direction the data do not see is infinite, and named."""
    from scatterscan.calibrate.bundle import check_constrained

    cam = _wide()
    boards = plan_boards([cam], SPEC, [0, -60, 50], BoardPlan(own=2), box=(TANK.min, TANK.max))
    views = _views([cam], boards, 0.02, np.random.default_rng(0))
    # a tank that does not refract: the wall's offset moves nothing
    flat = TankWalls(TANK.min, TANK.max, 9.0, 1.0, 1.0)
    start = RigStart({"w": cam.with_wall(None)}, {"w": ()}, flat, {"w": TankFace("max", 2)},
                     {"world": (boards[0].R_wb, boards[0].t_wb)}, {b.image: (b.R_wb, b.t_wb) for b in boards[1:]})
    fit = adjust_bundle(start, views, BundleSettings(tank=TankFreedom(offsets=True)))
    assert not np.isfinite(fit.sigma("tank.max_z"))
    with pytest.raises(CalibrationError, match=r"the boards leave these parameters free: tank.max_z \(add boards"):
        check_constrained(fit)


def test_bundle_input_errors():
    cam = _wide()
    boards = plan_boards([cam], SPEC, [0, -60, 50], BoardPlan(own=1), box=(TANK.min, TANK.max))
    views = _views([cam], boards, 0.02, np.random.default_rng(0))
    start = RigStart({"w": cam.with_wall(None)}, {}, TANK, {"w": TankFace("max", 2)},
                     {"world": (boards[0].R_wb, boards[0].t_wb)}, {})
    with pytest.raises(CalibrationError, match="w: w00: no starting pose for this board"):
        adjust_bundle(start, views)
