"""Tests of scatterscan.geometry.camera: the one camera model (spec: scan-format.md)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from scatterscan.geometry.camera import Camera

SETTINGS = settings(max_examples=40, deadline=None)

# the sample scan's cameras (shared/samples/mitsuba-plate/scan.toml)
K_SAMPLE = [[3.2, 0.0, 319.5], [0.0, 3.2, 239.5], [0.0, 0.0, 1.0]]
R_FRONT = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
R_SIDE = [[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]
T_SAMPLE = [0.0, 0.0, 4000.0]


def _sample(name: str) -> Camera:
    R = R_FRONT if name == "front" else R_SIDE
    return Camera(name, "orthographic", 640, 480, K_SAMPLE, R, T_SAMPLE)


def _rot(q) -> np.ndarray:
    """Rotation matrix of a (not necessarily unit) quaternion ``(w, x, y, z)``."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# ----------------------------------------------------------------- strategies
_quat = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.2)
_vec = st.tuples(*[st.floats(-500, 500)] * 3)
_dist = st.tuples(
    st.floats(-0.2, 0.2),  # k1
    st.floats(-0.05, 0.05),  # k2
    st.floats(-2e-3, 2e-3),  # p1
    st.floats(-2e-3, 2e-3),  # p2
    st.floats(-0.01, 0.01),  # k3
)


@st.composite
def pinhole_cameras(draw, distorted: bool = True, skew: bool = False) -> Camera:
    w = draw(st.integers(320, 1280))
    h = draw(st.integers(240, 960))
    fx = draw(st.floats(0.8, 2.0)) * w
    fy = fx * draw(st.floats(0.9, 1.1))
    cx = (w - 1) / 2 + draw(st.floats(-20, 20))
    cy = (h - 1) / 2 + draw(st.floats(-20, 20))
    s = draw(st.floats(-2.0, 2.0)) if skew else 0.0
    K = [[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    dist = draw(_dist) if distorted else (0.0,) * 5
    cam = Camera("p", "pinhole", w, h, K, _rot(draw(_quat)), draw(_vec), dist)
    assume(_invertible(cam))
    return cam


def _invertible(cam: Camera, margin: float = 0.2, slack: float = 1.05) -> bool:
    """Whether the radial distortion ``g(r) = r radial(r)`` is clearly monotonic on the
    radii that the image corners need (the range where undistortion is well defined)."""
    k1, k2, p1, p2, k3 = cam.dist
    K = cam.K
    cu = np.array([-0.5, cam.width - 0.5])
    cv = np.array([-0.5, cam.height - 0.5])
    uu, vv = np.meshgrid(cu, cv)
    y = (vv - K[1, 2]) / K[1, 1]
    x = (uu - K[0, 2] - K[0, 1] * y) / K[0, 0]
    rd = np.sqrt(x * x + y * y).max() * slack + 10 * (abs(p1) + abs(p2))
    r = np.linspace(0, 3, 3001)
    r2 = r * r
    g = r * (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
    dg = 1 + r2 * (3 * k1 + r2 * (5 * k2 + 7 * k3 * r2))
    reach = np.nonzero(g >= rd)[0]
    return reach.size > 0 and bool(np.all(dg[: reach[0] + 1] > margin))


@st.composite
def ortho_cameras(draw) -> Camera:
    w = draw(st.integers(64, 1280))
    h = draw(st.integers(64, 960))
    fx = draw(st.floats(0.5, 10.0))
    fy = fx * draw(st.floats(0.8, 1.25))
    s = draw(st.floats(-0.5, 0.5))
    K = [[fx, s, (w - 1) / 2], [0.0, fy, (h - 1) / 2], [0.0, 0.0, 1.0]]
    return Camera("o", "orthographic", w, h, K, _rot(draw(_quat)), draw(_vec))


def _pixels(draw, cam: Camera, n: int = 8) -> np.ndarray:
    u = draw(st.lists(st.floats(-0.5, cam.width - 0.5), min_size=n, max_size=n))
    v = draw(st.lists(st.floats(-0.5, cam.height - 0.5), min_size=n, max_size=n))
    return np.stack([u, v], axis=-1)


def _cv_project(cam: Camera, X: np.ndarray, rodrigues: bool = False) -> np.ndarray:
    """cv2.projectPoints; by default on camera-frame points (Rodrigues is ill-conditioned
    near 180 deg, which would test OpenCV's rotation rather than our projection)."""
    if rodrigues:
        rvec, _ = cv2.Rodrigues(cam.R)
        tvec = cam.t
    else:
        X = cam.to_camera(X)
        rvec = tvec = np.zeros(3)
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, tvec, cam.K, cam.dist)
    return uv.reshape(-1, 2)


# --------------------------------------------------------------- orthographic
def test_orthographic_spec_formula_by_hand():
    K = [[2.5, 0.25, 100.0], [0.0, 3.0, 50.0], [0.0, 0.0, 1.0]]
    R = _rot([0.9, 0.1, -0.3, 0.2])
    t = [10.0, -20.0, 300.0]
    cam = Camera("c", "orthographic", 200, 100, K, R, t)
    X = np.array([[1.0, 2.0, 3.0], [-40.0, 7.5, 12.0]])
    for Xw, uv in zip(X, cam.project(X), strict=True):
        xc = R @ Xw + np.array(t)
        u = 2.5 * xc[0] + 0.25 * xc[1] + 100.0
        v = 3.0 * xc[1] + 50.0
        assert uv == pytest.approx([u, v], abs=1e-12)


def test_orthographic_ignores_depth():
    cam = _sample("front")
    X = np.array([3.0, -4.0, 5.0])
    uv = cam.project([X, X + 1000 * cam.axis, X - 7000 * cam.axis])
    assert np.allclose(uv, uv[0], atol=1e-9)


def test_sample_scan_point():
    X = [-7.9046, 15.4055, 8.1451]
    assert _sample("front").project(X) == pytest.approx([294.2052, 190.2025], abs=1e-3)
    assert _sample("side").project(X) == pytest.approx([293.4356, 190.2025], abs=1e-3)


def test_sample_scan_truth_file_matches():
    import csv
    from pathlib import Path

    truth = Path(__file__).resolve().parents[3] / "shared" / "samples" / "mitsuba-plate.truth.csv"
    if not truth.exists():
        pytest.skip("sample scan not available")
    with truth.open() as f:
        rows = list(csv.DictReader(f))
    assert rows
    for row in rows:
        X = [float(row[k]) for k in "xyz"]
        for name in ("front", "side"):
            uv = _sample(name).project(X)
            assert uv == pytest.approx([float(row[f"u_{name}"]), float(row[f"v_{name}"])], abs=1e-3)


def test_sample_cameras_frames():
    front, side = _sample("front"), _sample("side")
    assert front.axis == pytest.approx([0, 0, -1])
    assert side.axis == pytest.approx([-1, 0, 0])
    # image y = world -y in both views
    for cam in (front, side):
        uv0, uv1 = cam.project([[0, 0, 0], [0, 10, 0]])
        assert uv1 - uv0 == pytest.approx([0, -32.0])
    # origin projects to the principal point
    assert front.project([0, 0, 0]) == pytest.approx([319.5, 239.5])


@given(data=st.data())
@SETTINGS
def test_orthographic_rays_roundtrip(data):
    cam = data.draw(ortho_cameras())
    uv = _pixels(data.draw, cam)
    depth = np.array(data.draw(st.lists(st.floats(-5000, 5000), min_size=8, max_size=8)))
    o, d = cam.rays(uv)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1.0)
    assert np.allclose(d, cam.axis)
    # origins lie on the plane Xc.z = 0
    assert np.allclose(cam.to_camera(o)[:, 2], 0.0, atol=1e-9)
    assert np.allclose(cam.project(o + depth[:, None] * d), uv, atol=1e-7)
    assert np.allclose(cam.depth(o + depth[:, None] * d), depth, atol=1e-7)


# -------------------------------------------------------------------- pinhole
def test_pinhole_by_hand():
    K = [[800.0, 0.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]]
    cam = Camera("p", "pinhole", 640, 480, K, np.eye(3), [0.0, 0.0, 100.0])
    uv = cam.project([[10.0, -20.0, 100.0], [0.0, 0.0, 0.0]])
    assert uv[0] == pytest.approx([320 + 800 * 10 / 200, 240 - 780 * 20 / 200])
    assert uv[1] == pytest.approx([320, 240])
    assert cam.center == pytest.approx([0, 0, -100])


def test_pinhole_behind_camera_is_nan():
    cam = Camera("p", "pinhole", 640, 480, [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                 np.eye(3), [0, 0, 0])
    uv = cam.project([[0, 0, -5.0], [0, 0, 0.0], [1, 1, 5.0]])
    assert np.isnan(uv[0]).all() and np.isnan(uv[1]).all()
    assert np.isfinite(uv[2]).all()
    assert cam.sees([[0, 0, -5.0], [0, 0, 5.0]]).tolist() == [False, True]


@given(cam=pinhole_cameras(), data=st.data())
@SETTINGS
def test_pinhole_matches_opencv_project_points(cam, data):
    uv = _pixels(data.draw, cam)
    depth = np.array(data.draw(st.lists(st.floats(10, 10000), min_size=8, max_size=8)))
    # points in front of the camera, well inside the region where distortion is monotonic
    o, d = cam.rays(uv)
    X = o + depth[:, None] * d
    assert np.allclose(cam.project(X), _cv_project(cam, X), atol=1e-6, rtol=0)


def test_pinhole_matches_opencv_fixed():
    K = np.array([[900.0, 0.0, 330.0], [0.0, 910.0, 245.0], [0.0, 0.0, 1.0]])
    dist = [-0.15, 0.04, 1e-3, -8e-4, -0.008]
    cam = Camera("p", "pinhole", 640, 480, K, _rot([1, 0.2, 0.1, -0.1]), [5, -3, 400], dist)
    rng = np.random.default_rng(3)
    X = cam.center + rng.normal(size=(200, 3)) * 40 + 400 * cam.axis
    assert np.allclose(cam.project(X), _cv_project(cam, X), atol=1e-6, rtol=0)
    assert np.allclose(cam.project(X), _cv_project(cam, X, rodrigues=True), atol=1e-6, rtol=0)
    # 4-entry dist means k3 = 0
    cam4 = Camera("p", "pinhole", 640, 480, K, np.eye(3), [0, 0, 400], dist[:4])
    assert cam4.dist.tolist() == [*dist[:4], 0.0]


@given(cam=pinhole_cameras(), data=st.data())
@SETTINGS
def test_pinhole_rays_match_opencv_undistort(cam, data):
    uv = _pixels(data.draw, cam)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, None, None, None, crit)
    xy = xy.reshape(-1, 2)
    o, d = cam.rays(uv)
    assert np.allclose(o, cam.center)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1.0)
    dc = d @ cam.R.T  # directions in camera frame
    assert (dc[:, 2] > 0).all()
    assert np.allclose(dc[:, :2] / dc[:, 2:], xy, atol=1e-9, rtol=0)


@given(cam=pinhole_cameras(skew=True), data=st.data())
@SETTINGS
def test_pinhole_rays_roundtrip(cam, data):
    uv = _pixels(data.draw, cam)
    depth = np.array(data.draw(st.lists(st.floats(1, 10000), min_size=8, max_size=8)))
    o, d = cam.rays(uv)
    X = o + depth[:, None] * d
    assert np.allclose(cam.project(X), uv, atol=1e-6, rtol=0)
    inner = (np.abs(uv[:, 0] - (cam.width - 1) / 2) < cam.width / 2 - 1e-3) & (
        np.abs(uv[:, 1] - (cam.height - 1) / 2) < cam.height / 2 - 1e-3
    )
    assert cam.sees(X)[inner].all()


@pytest.mark.parametrize(
    "dist",
    [
        [-0.2, 0.0, 0.0, 0.0, 0.0],
        [-0.15, -0.04, 1e-3, -1e-3, -0.008],
        [0.2, 0.05, 2e-3, 2e-3, 0.01],
        [-0.19, 0.05, -2e-3, 1e-3, 0.0],
    ],
)
def test_pinhole_rays_roundtrip_at_corners(dist):
    """Strong (still invertible) barrel distortion at the image corners: the plain
    fixed-point undistortion stopped 1e-4 px short here (needs the Newton polish)."""
    K = [[512.0, 0.0, 319.5], [0.0, 512.0, 239.5], [0.0, 0.0, 1.0]]
    cam = Camera("p", "pinhole", 640, 480, K, _rot([1, 0.1, 0.2, 0.3]), [1, 2, 30], dist)
    assert _invertible(cam, margin=0.2, slack=1.0)
    uv = np.array([[-0.5, -0.5], [639.5, 479.5], [-0.5, 479.5], [639.5, -0.5],
                   [319.5, -0.5], [-0.5, 239.5], [319.5, 239.5]])
    o, d = cam.rays(uv)
    assert np.allclose(cam.project(o + 250 * d), uv, atol=1e-6, rtol=0)
    # single pixel (shape (2,)) works too
    o1, d1 = cam.rays(uv[0])
    assert o1.shape == d1.shape == (3,)
    assert np.allclose(d1, d[0])


@given(cam=pinhole_cameras(distorted=False), data=st.data())
@SETTINGS
def test_undistorted_pinhole_rays_are_exact(cam, data):
    uv = _pixels(data.draw, cam)
    o, d = cam.rays(uv)
    dc = d @ cam.R.T
    Kinv = np.linalg.inv(cam.K)
    ref = np.c_[uv, np.ones(len(uv))] @ Kinv.T
    ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
    assert np.allclose(dc, ref, atol=1e-12)


# ------------------------------------------------------------------- frames
@given(q=_quat, t=_vec, X=st.lists(_vec, min_size=1, max_size=5))
@SETTINGS
def test_to_camera_and_center(q, t, X):
    R = _rot(q)
    cam = Camera("c", "pinhole", 10, 10, [[10, 0, 5], [0, 10, 5], [0, 0, 1]], R, t)
    X = np.array(X)
    assert np.allclose(cam.to_camera(X), (R @ X.T).T + t, atol=1e-9)
    assert np.allclose(cam.to_camera(cam.center), 0.0, atol=1e-9)
    assert np.allclose(cam.axis, R.T @ [0, 0, 1])
    assert np.allclose(cam.depth(X), cam.to_camera(X)[:, 2])
    assert cam.to_camera(X.reshape(-1, 1, 3)).shape == (len(X), 1, 3)


def test_sees_bounds():
    cam = _sample("front")
    # pixel edges: [-0.5, width - 0.5] x [-0.5, height - 0.5]
    o, d = cam.rays([[-0.5, -0.5], [639.5, 479.5], [-0.51, 100], [100, 479.51], [320, 240]])
    assert cam.sees(o + 10 * d).tolist() == [True, True, False, False, True]
    assert cam.sees(np.zeros((2, 3, 3))).shape == (2, 3)


def test_pixel_grid():
    cam = Camera("c", "orthographic", 4, 3, K_SAMPLE, np.eye(3), [0, 0, 0])
    g = cam.pixel_grid()
    assert g.shape == (3, 4, 2)
    assert g[2, 1].tolist() == [1.0, 2.0]  # row 2, column 1 -> (u, v) = (1, 2)


@pytest.mark.parametrize("model", ["orthographic", "pinhole"])
def test_to_dict_roundtrip(model):
    dist = [0.1, -0.01, 1e-3, 2e-3, 0.001] if model == "pinhole" else [0.0] * 5
    K = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]
    cam = Camera("left-1", model, 640, 480, K, _rot([1, 2, 3, 4]), [1.0, 2.0, 3.0], dist)
    d = cam.to_dict()
    assert ("dist" in d) == (model == "pinhole")
    assert d["name"] == "left-1" and d["model"] == model
    assert d["width"] == 640 and d["height"] == 480
    assert isinstance(d["K"][0][0], float) and isinstance(d["t"][0], float)
    again = Camera(**d)
    for key in ("K", "R", "t", "dist"):
        assert np.array_equal(getattr(again, key), getattr(cam, key))
    X = np.array([[1.0, 2.0, 900.0]])
    assert np.array_equal(again.project(X), cam.project(X))


# ---------------------------------------------------------------- bad inputs
K_OK = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "R",
    [
        2 * np.eye(3),  # scaled
        np.diag([1.0, 1.0, -1.0]),  # reflection (det -1)
        [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # sheared
        np.eye(2),  # wrong shape
        [[np.nan, 0, 0], [0, 1, 0], [0, 0, 1]],
    ],
)
def test_bad_rotation(R):
    with pytest.raises(ValueError):
        Camera("c", "pinhole", 640, 480, K_OK, R, [0, 0, 0])


@pytest.mark.parametrize(
    "K", [np.eye(2), np.ones((3, 4)), [1.0, 2.0, 3.0], [[np.inf, 0, 0], [0, 1, 0], [0, 0, 1]]]
)
def test_bad_K(K):
    with pytest.raises(ValueError):
        Camera("c", "pinhole", 640, 480, K, np.eye(3), [0, 0, 0])


@pytest.mark.parametrize("wh", [(0, 480), (640, 0), (-1, 480), (640, -5)])
def test_bad_resolution(wh):
    with pytest.raises(ValueError, match="resolution"):
        Camera("c", "orthographic", wh[0], wh[1], K_SAMPLE, np.eye(3), [0, 0, 0])


def test_dist_on_orthographic():
    with pytest.raises(ValueError, match="pinhole"):
        Camera("c", "orthographic", 640, 480, K_SAMPLE, np.eye(3), [0, 0, 0], [0.1, 0, 0, 0, 0])
    # all-zero distortion is the default and allowed
    Camera("c", "orthographic", 640, 480, K_SAMPLE, np.eye(3), [0, 0, 0], [0.0] * 5)


@pytest.mark.parametrize(
    "kw",
    [
        {"t": [0, 0]},
        {"t": [0, 0, np.nan]},
        {"dist": [0.1, 0.2, 0.3]},
        {"dist": [0.0] * 6},
        {"model": "fisheye"},
    ],
)
def test_other_bad_inputs(kw):
    args = {"name": "c", "model": "pinhole", "width": 640, "height": 480, "K": K_OK,
            "R": np.eye(3), "t": [0, 0, 0]}
    args.update(kw)
    with pytest.raises(ValueError):
        Camera(**args)


def test_camera_is_frozen():
    cam = _sample("front")
    with pytest.raises(AttributeError):
        cam.width = 3  # type: ignore[misc]
