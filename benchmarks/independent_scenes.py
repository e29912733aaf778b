"""The benchmark set rendered by Mitsuba (issue 22): scene dicts, written as ``benchmarks/scenes/*.toml``.

Geometry, seeds and poses of our own choosing (none is one of the held-out scans): the
paper's medium (sigma_t = 1.23e-4 /mm, albedo 0.95, g = 0.714) in a 600 mm tank, two
orthographic cameras 640 x 480 at 3.2 px/mm (``front`` along -z, ``side`` along -x) aimed
at the target, and a laser above and in front of it. ``python benchmarks/independent_scenes.py``
rewrites the TOML files from these dicts.

* ``plate-masked``: a white Lambertian plate (rho_d 0.8), masked;
* ``plate-occluded``: the same plate hidden from both cameras by black matte sheets
  (rho_d 0.02), masks by subtraction of the room-light images;
* ``cap``: a white Lambertian concave spherical cap (R 40 mm, 40 deg), masked;
* ``bowl``: a deeper white bowl (R 50 mm, 65 deg, rho_d 0.9), masked;
* ``plate-8x``: ``plate-masked`` at 8x the paper's density;
* ``glossy-ggx``: the plate as diffuse 0.3 + an ideal-conductor GGX lobe 0.6 (alpha 0.25);
* ``glossy-plastic``: the plate as Mitsuba's rough plastic (Beckmann, alpha 0.15, ior 1.5);
* ``brackets-8bit``: ``plate-masked`` as 8-bit gamma brackets (render with ``--bracket``);
* ``pinhole-walls``: ``plate-masked`` seen by pinhole cameras 1 m away, turned 20 / 15 deg
  off the normals of the 9 mm walls (n 1.49) they look through into water (n 1.333), with
  lens distortion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCENES_DIR = HERE / "scenes"

MEDIUM = dict(sigma_t=1.23e-4, albedo=0.95, g=0.714)
TANK = dict(min=[-300.0] * 3, max=[300.0] * 3, wall_thickness=9.0, n_wall=1.49, n_medium=1.333)
PX_PER_MM = 3.2
R_FRONT = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
R_SIDE = [[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def ortho_cameras(center, width: int = 640, height: int = 480) -> list[dict]:
    """``front`` and ``side`` 4 m away, 3.2 px/mm, ``center`` at the image centre."""
    cams = []
    for name, R in (("front", R_FRONT), ("side", R_SIDE)):
        Rm = np.asarray(R)
        C = np.asarray(center, float) - 4000.0 * Rm[2]
        K = [[PX_PER_MM * width / 640, 0.0, (width - 1) / 2],
             [0.0, PX_PER_MM * width / 640, (height - 1) / 2], [0.0, 0.0, 1.0]]
        cams.append(dict(name=name, model="orthographic", width=width, height=height, K=K,
                         R=R, t=(-Rm @ C).tolist()))
    return cams


def pinhole_cameras(center, width: int = 640, height: int = 480) -> list[dict]:
    """Pinhole cameras 1 m from ``center``, ``front`` turned 20 deg and ``side`` 15 deg
    about the vertical off their walls' normals; about 3.2 px/mm at ``center`` through the
    walls; lens distortion k1 = -0.05."""
    cams = []
    for name, R, yaw in (("front", R_FRONT, 20.0), ("side", R_SIDE, 15.0)):
        a = np.radians(yaw)
        Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
        Rm = np.asarray(R) @ Ry.T
        C = np.asarray(center, float) - 1000.0 * Rm[2]
        # apparent distance through ~9 mm of acrylic and ~300 mm of water
        f = PX_PER_MM * width / 640 * (1000.0 - 309.0 + 9.0 / 1.49 + 300.0 / 1.333)
        K = [[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]]
        cams.append(dict(name=name, model="pinhole", width=width, height=height, K=K,
                         R=Rm.tolist(), t=(-Rm @ C).tolist(), dist=[-0.05, 0.0, 0.0, 0.0, 0.0]))
    return cams


PLATE_C = np.array([-10.0, -20.0, 5.0])
PLATE_N = _unit([0.9, 0.5, 0.8])
PLATE_U = _unit(np.cross([0.0, 1.0, 0.0], PLATE_N))
PLATE_V = np.cross(PLATE_N, PLATE_U)
LASER = [140.0, 285.0, 190.0]


def _plate(material=None) -> dict:
    return dict(name="plate", role="target",
                geometry=dict(shape="rect", center=PLATE_C.tolist(), normal=PLATE_N.tolist(),
                              u=PLATE_U.tolist(), size=[110.0, 90.0]),
                material=material or dict(rho_d=0.8))


def _plate_points(n: int):
    grid = [(-20.0, 15.0), (5.0, 20.0), (25.0, 10.0), (-20.0, -15.0), (5.0, -10.0),
            (25.0, -20.0)]
    return [PLATE_C + a * PLATE_U + b * PLATE_V for a, b in grid[:n]]


def _shots(points, origin=LASER, prefix="p"):
    return [dict(id=f"{prefix}{i + 1:02d}", origin=list(map(float, origin)),
                 aim=np.round(p, 4).tolist()) for i, p in enumerate(points)]


def _base(name, bodies, shots, cameras, occlusion="mask", refraction=False, medium=None, **extra):
    d = dict(name=name, medium=dict(medium or MEDIUM), tank=dict(TANK), refraction=refraction,
             power=1.0, beam_radius=0.5, occlusion=occlusion, bodies=bodies, cameras=cameras,
             shots=shots)
    d.update(extra)
    return d


def plate_masked(n=6):
    return _base("plate-masked", [_plate()], _shots(_plate_points(n)), ortho_cameras(PLATE_C))


def plate_occluded(n=6):
    black = dict(rho_d=0.02, room_albedo=0.02)
    top, bottom = 10.0, -295.0
    h = top - bottom
    sheets = [
        dict(name="sheet-front", role="occluder", material=black,
             geometry=dict(shape="rect", center=[-10.0, bottom + h / 2, 110.0], normal=[0.0, 0.0, 1.0],
                           u=[1.0, 0.0, 0.0], size=[280.0, h])),
        dict(name="sheet-side", role="occluder", material=black,
             geometry=dict(shape="rect", center=[110.0, bottom + h / 2, -10.0], normal=[1.0, 0.0, 0.0],
                           u=[0.0, 0.0, 1.0], size=[280.0, h])),
    ]
    # points 15-45 mm below the sheets' top edge, lit from inside the sheets' corner
    pts = [PLATE_C + a * PLATE_U + b * PLATE_V
           for a, b in [(-30.0, 0.0), (0.0, 5.0), (30.0, -5.0), (-20.0, -25.0), (10.0, -20.0),
                        (35.0, -30.0)][:n]]
    return _base("plate-occluded", [_plate()] + sheets, _shots(pts, origin=[60.0, 285.0, 70.0]),
                 ortho_cameras(PLATE_C + [0.0, 40.0, 0.0]), occlusion="subtraction")


def _cap(name, R, half_angle, rho, n, center_bottom=(0.0, -40.0, 0.0)):
    opening = _unit([1.0, 0.8, 1.0])  # toward both cameras and the laser
    bottom = np.asarray(center_bottom, float)
    c = bottom + R * opening
    body = dict(name=name, role="target", material=dict(rho_d=rho),
                geometry=dict(shape="cap", center=c.tolist(), radius=R, axis=(-opening).tolist(),
                              half_angle_deg=half_angle))
    u = _unit(np.cross(opening, [0.0, 1.0, 0.0]))
    v = np.cross(opening, u)
    pts = []
    for a, b in [(0, 0), (18, 0), (-18, 0), (0, 18), (0, -18), (12, 12)][:n]:
        d = -opening * np.cos(np.radians(np.hypot(a, b))) + np.sin(np.radians(a)) * u \
            + np.sin(np.radians(b)) * v
        pts.append(c + R * _unit(d))
    origin = c + 320.0 * _unit([0.45, 0.8, 0.4])
    origin[1] = min(origin[1], 285.0)
    return body, pts, origin, c


def cap(n=6):
    body, pts, origin, c = _cap("cap", 40.0, 40.0, 0.8, n)
    return _base("cap", [body], _shots(pts, origin, "c"), ortho_cameras(c))


def bowl(n=6):
    body, pts, origin, c = _cap("bowl", 50.0, 65.0, 0.9, n)
    return _base("bowl", [body], _shots(pts, origin, "b"), ortho_cameras(c))


def plate_8x(n=6):
    med = dict(MEDIUM, sigma_t=8 * MEDIUM["sigma_t"])
    return _base("plate-8x", [_plate()], _shots(_plate_points(n)), ortho_cameras(PLATE_C),
                 medium=med)


def glossy_ggx(n=6):
    mat = dict(model="roughconductor", rho_d=0.3, rho_s=0.6, alpha=0.25, distribution="ggx")
    return _base("glossy-ggx", [_plate(mat)], _shots(_plate_points(n)), ortho_cameras(PLATE_C))


def glossy_plastic(n=6):
    mat = dict(model="roughplastic", rho_d=0.5, alpha=0.15, distribution="beckmann", ior=1.5)
    return _base("glossy-plastic", [_plate(mat)], _shots(_plate_points(n)), ortho_cameras(PLATE_C))


def brackets_8bit(n=3):
    d = plate_masked(n)
    d["name"] = "brackets-8bit"
    d["sensor"] = dict(bits=8, response="gamma", bracket=[1.0, 2.0, 4.0, 8.0, 15.0, 20.0, 30.0])
    return d


def pinhole_walls(n=6):
    return _base("pinhole-walls", [_plate()], _shots(_plate_points(n)), pinhole_cameras(PLATE_C),
                 refraction=True)


#: name -> (scene builder, simulate with --bracket)
SCENES = {
    "plate-masked": (plate_masked, False),
    "plate-occluded": (plate_occluded, False),
    "cap": (cap, False),
    "bowl": (bowl, False),
    "plate-8x": (plate_8x, False),
    "glossy-ggx": (glossy_ggx, False),
    "glossy-plastic": (glossy_plastic, False),
    "brackets-8bit": (brackets_8bit, True),
    "pinhole-walls": (pinhole_walls, False),
}


def write_scenes(directory: Path = SCENES_DIR) -> list[Path]:
    """Write every scene as ``directory/NAME.toml``."""
    from scatterscan.io.scan import dumps_toml
    from scatterscan.simulator.scene import scene_from_dict

    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for name, (build, _) in SCENES.items():
        d = build()
        scene_from_dict(d, name)  # valid
        p = directory / f"{name}.toml"
        p.write_text(f"# {name}: see benchmarks/independent_scenes.py (generated from it)\n"
                     + dumps_toml(d))
        out.append(p)
    return out


if __name__ == "__main__":
    for p in write_scenes():
        print(p)
