"""Calibration boards rendered by Mitsuba 3 behind a real dielectric tank wall.

The board is an emitting rectangle whose radiance is the board's texture
(:meth:`scatterscan.calibrate.board.BoardSpec.texture`), inside a water-filled tank:
two nested ``cube`` shapes with ``dielectric`` surfaces, the outer one from air into
the wall's material (``n_wall``), the inner one from the wall into the medium
(``n_medium``), optionally holding a homogeneous medium. Mitsuba's path tracer bends
the camera's rays at both faces itself (and reflects a few per cent at each, Fresnel),
so the images test our refraction model, not use it. The camera is one of ours:
orthographic through :func:`~scatterscan.simulator.mitsuba.sensors.orthographic_to_world`,
pinhole through :func:`~scatterscan.simulator.mitsuba.sensors.pinhole_sensor`; a pinhole's
lens distortion (which Mitsuba's sensor lacks) is applied afterwards by resampling a
distortion-free render taken with a finer, wider pinhole (:func:`distort_render`).

Mitsuba works in single precision and starts each ray leaving a surface a little off it
(``spawn_ray``: about ``9e-5 (1 + max |p|)`` along the normal, 0.027 mm at the faces of a
600 mm tank). A ray crossing the wall at an angle is therefore moved sideways: traced by
Mitsuba at 20 deg off the wall's normal, a ray meets a plane 300 mm into the water
0.014 mm from where Snell's law (and Mitsuba's own unspawned refraction, to 4e-5 mm)
puts it. Its board images of an oblique camera are shifted by that much (0.016 px at
1.5 px/mm); at normal incidence by nothing. The offset grows with the coordinates, so
each render is set up in a frame whose origin is where the camera's central ray meets
its wall (:func:`recentre`): the oblique camera's mean offset then drops from -0.019 px
to -0.004 px at 512 x 384 (-0.003 px in air, where there is no wall to cross).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from ...geometry.camera import Camera
from ...geometry.refraction import wall_facing
from .sensors import orthographic_to_world, pinhole_sensor

__all__ = ["BoardRender", "MitsubaTank", "board_scene", "distort_render", "recentre", "render_board_mitsuba"]


@dataclass(frozen=True)
class MitsubaTank:
    """The tank around the board: inner faces of the medium box and its walls.

    Attributes
    ----------
    min, max : (3,) array_like
        Inner faces, mm.
    thickness : float
        Wall thickness, mm.
    n_wall, n_medium : float
        Indices of the walls and the medium.
    sigma_t : float
        Extinction of a homogeneous medium in the tank, 1/mm (0: clear water).
    """

    min: tuple[float, float, float]
    max: tuple[float, float, float]
    thickness: float
    n_wall: float
    n_medium: float
    sigma_t: float = 0.0


@dataclass(frozen=True)
class BoardRender:
    """How a board image is rendered.

    Attributes
    ----------
    spp : int
        Samples per pixel (the Fresnel choices at the faces add noise).
    texture_px_per_mm : float
        Resolution of the board's texture.
    black, white : float
        Emitted radiance of the black and the white squares.
    supersample : int
        Pinhole with distortion: the distortion-free render is this many times finer.
    seed : int
        Mitsuba's sampler seed.
    """

    spp: int = 64
    texture_px_per_mm: float = 10.0
    black: float = 0.08
    white: float = 0.92
    supersample: int = 2
    seed: int = 0


def _board_shape(mi, spec, R_wb: NDArray[np.float64], t_wb: NDArray[np.float64], render: BoardRender) -> dict:
    """An emitting rectangle showing the board's texture at its world pose."""
    tex, offset = spec.texture(render.texture_px_per_mm)
    h, w = tex.shape
    half = np.array([w, h]) / (2.0 * render.texture_px_per_mm)
    centre = half - offset  # the texture's centre in the board frame
    # Mitsuba's rectangle spans local [-1, 1]^2 and emits toward its local +z; the board
    # faces the camera with its -z (z = x cross y points away), so local (x, y, z) is
    # the board's (x, -y, -z) (a rotation, turned by 180 deg about x)
    m = np.eye(4)
    m[:3, 0] = R_wb[:, 0] * half[0]
    m[:3, 1] = -R_wb[:, 1] * half[1]
    m[:3, 2] = -R_wb[:, 2]
    m[:3, 3] = R_wb @ np.array([centre[0], centre[1], 0.0]) + t_wb
    radiance = render.black + (render.white - render.black) * tex
    # the texture's rows run along the board's y, i.e. along local -y, where Mitsuba's
    # v falls; its bitmap's first row is at v = 0: so the rows go in reversed
    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f(m.tolist()),
        "emitter": {"type": "area", "radiance": {
            "type": "bitmap", "bitmap": mi.Bitmap(radiance[::-1].astype(np.float32)[..., None]),
            "filter_type": "bilinear", "wrap_mode": "clamp", "raw": True}},
        "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.0}},
    }


def _tank_shapes(mi, tank: MitsubaTank) -> dict:
    lo, hi = np.asarray(tank.min, float), np.asarray(tank.max, float)
    c, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    inner: dict = {"type": "cube", "to_world": mi.ScalarTransform4f().translate(c.tolist()).scale(half.tolist()),
                   "bsdf": {"type": "dielectric", "int_ior": tank.n_medium, "ext_ior": tank.n_wall}}
    if tank.sigma_t > 0:
        inner["interior"] = {"type": "homogeneous", "sigma_t": tank.sigma_t, "albedo": 0.0}
    outer = {"type": "cube",
             "to_world": mi.ScalarTransform4f().translate(c.tolist()).scale((half + tank.thickness).tolist()),
             "bsdf": {"type": "dielectric", "int_ior": tank.n_wall, "ext_ior": 1.0}}
    return {"tank_outer": outer, "tank_inner": inner}


def board_scene(mi, sensor: dict, spec, R_wb: ArrayLike, t_wb: ArrayLike, tank: MitsubaTank | None,
                render: BoardRender) -> object:
    """The Mitsuba scene of one board (``X_world = R_wb X_board + t_wb``) seen by ``sensor``."""
    R = np.asarray(R_wb, dtype=np.float64)
    t = np.asarray(t_wb, dtype=np.float64).reshape(3)
    integrator = "volpath" if tank is not None and tank.sigma_t > 0 else "path"
    scene = {"type": "scene", "integrator": {"type": integrator, "max_depth": 8},
             "sensor": sensor, "board": _board_shape(mi, spec, R, t, render)}
    if tank is not None:
        scene.update(_tank_shapes(mi, tank))
    return mi.load_dict(scene)


def _sensor(mi, camera: Camera, render: BoardRender) -> tuple[dict, Camera | None]:
    """Mitsuba's sensor for ``camera``, and for a distorting pinhole the finer distortion-free
    pinhole it renders with (then resampled by :func:`distort_render`)."""
    film = {"type": "hdrfilm", "pixel_format": "luminance", "rfilter": {"type": "box"}}
    sampler = {"type": "independent", "sample_count": render.spp}
    if camera.model == "orthographic":
        return ({"type": "orthographic", "to_world": mi.ScalarTransform4f(orthographic_to_world(camera).tolist()),
                 "film": {**film, "width": camera.width, "height": camera.height}, "sampler": sampler}, None)
    plain = camera if not np.any(camera.dist) else _wide_pinhole(camera, render.supersample)
    sensor = pinhole_sensor(plain)
    sensor["to_world"] = mi.ScalarTransform4f(sensor["to_world"].tolist())
    sensor.update({"film": {**film, "width": plain.width, "height": plain.height}, "sampler": sampler})
    return sensor, (plain if plain is not camera else None)


def _wide_pinhole(camera: Camera, s: int) -> Camera:
    """A distortion-free pinhole, ``s`` times finer, whose image holds all of ``camera``'s."""
    bare = camera.with_wall(None)
    uu, vv = np.meshgrid(np.arange(-1, camera.width + 1.0), np.arange(-1, camera.height + 1.0))
    xy = _normalised(bare, np.stack([uu, vv], axis=-1))
    f = s * float(max(camera.K[0, 0], camera.K[1, 1]))
    half = np.ceil(f * np.abs(xy).reshape(-1, 2).max(axis=0)) + 2
    w, h = (2 * half + 1).astype(int)
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(camera.name, "pinhole", int(w), int(h), K, camera.R, camera.t)


def _normalised(camera: Camera, uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Undistorted normalised coordinates ``(x, y)`` of pixels, from the camera's own rays."""
    _, d = camera.with_wall(None).rays(uv)
    dc = d @ camera.R.T
    return dc[..., :2] / dc[..., 2:3]


def distort_render(image: ArrayLike, plain: Camera, camera: Camera, ss: int = 3) -> NDArray[np.float64]:
    """``camera``'s image from ``plain``'s distortion-free render of the same scene.

    Each pixel is the mean over ``ss x ss`` sub-pixel points of the render, sampled
    (bilinearly) where ``plain`` sees the direction that ``camera``'s lens model gives
    that point (:meth:`Camera.rays`).
    """
    img = np.asarray(image, dtype=np.float64)
    g = (np.arange(ss) + 0.5) / ss - 0.5
    out = np.zeros((camera.height, camera.width))
    vv, uu = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    K = plain.K
    for dv in g:
        for du in g:
            xy = _normalised(camera, np.stack([uu + du, vv + dv], axis=-1))
            u = K[0, 0] * xy[..., 0] + K[0, 2]
            v = K[1, 1] * xy[..., 1] + K[1, 2]
            out += ndimage.map_coordinates(img, [v, u], order=1, mode="nearest")
    return out / (ss * ss)


def recentre(camera: Camera, t_wb: ArrayLike, tank: MitsubaTank | None
             ) -> tuple[Camera, NDArray[np.float64], MitsubaTank | None]:
    """The camera, board position and tank in a frame moved to where the camera's central
    ray meets the outer face of its wall (unchanged without a tank, or when it meets none).

    Mitsuba's ray offset at a surface grows with the point's coordinates (module doc), so
    a frame centred on the crossings makes it smaller; the images are the same.
    """
    t = np.asarray(t_wb, dtype=np.float64).reshape(3)
    if tank is None:
        return camera, t, tank
    bare = camera.with_wall(None)
    o, d = bare.rays(np.array([(camera.width - 1) / 2.0, (camera.height - 1) / 2.0]))
    wall = wall_facing(o, d, tank.min, tank.max, tank.thickness, tank.n_wall, tank.n_medium)
    if wall is None:
        return camera, t, tank
    c = o + (wall.outer - o @ wall.normal) / (d @ wall.normal) * d
    moved = replace(tank, min=tuple(np.asarray(tank.min) - c), max=tuple(np.asarray(tank.max) - c))
    return replace(bare, t=bare.t + bare.R @ c), t - c, moved


def render_board_mitsuba(mi, camera: Camera, R_wb: ArrayLike, t_wb: ArrayLike, spec,
                         tank: MitsubaTank | None, render: BoardRender | None = None) -> NDArray[np.float64]:
    """A board image ``(H, W)`` rendered by Mitsuba (see the module doc).

    Parameters
    ----------
    mi : module
        Mitsuba (:func:`~scatterscan.simulator.mitsuba.load_mitsuba`).
    camera : Camera
        Our camera (its ``wall`` is ignored: the tank's dielectric faces refract).
    R_wb, t_wb : array_like
        The board's world pose, ``X_world = R_wb X_board + t_wb`` (its z axis away from
        the camera, as a board faces it).
    spec : BoardSpec
        The board.
    tank : MitsubaTank or None
        The tank (None: the board in air).
    render : BoardRender, optional
        Samples, texture resolution, grey levels.
    """
    render = render or BoardRender()
    camera, t_wb, tank = recentre(camera, t_wb, tank)
    sensor, plain = _sensor(mi, camera, render)
    scene = board_scene(mi, sensor, spec, R_wb, t_wb, tank, render)
    img = np.asarray(mi.render(scene, seed=render.seed, spp=render.spp), dtype=np.float64)
    img = img.reshape(img.shape[0], img.shape[1])
    return img if plain is None else distort_render(img, plain, camera)
