"""The Mitsuba renderer of a scene: what :func:`scatterscan.simulator.writer.simulate_scan`
needs from a renderer (object masks, room-light images, each shot's radiance), computed
with Mitsuba 3 instead of our own physics.

* shots: :class:`.transport.ShotTransport` in the ``laser`` world (bodies with their
  materials, dielectric tank walls), converted to the medium's radiance units
  (:attr:`.world.MitsubaWorld.radiance_scale`) like our simulator's images;
* room light: Mitsuba's ``volpath`` under a uniform environment of radiance
  ``room_light`` seen through the tank (walls, medium, bodies as Lambertian of their
  ``albedo_room``), in the environment's units;
* masks: the pixels where any of ``mask_subpixels^2`` rays, refracted by Mitsuba's walls,
  first meets a target (as our ``object_masks`` does with our refraction).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ...geometry.camera import Camera, subpixel_offsets
from ..render import ShotGeometry
from ..scene import Scene, SceneError
from ..surface import body_triangles
from .pixels import new_sampler, pixel_rays, render_pixels, sample_rays
from .runtime import load_mitsuba
from .transport import COMPONENTS, ShotTransport, TransportSettings
from .world import MitsubaWorld, build_world

__all__ = ["MitsubaSettings", "MitsubaRenderer", "check_mitsuba_scene"]


@dataclass(frozen=True)
class MitsubaSettings:
    """Settings of :class:`MitsubaRenderer`.

    Parameters
    ----------
    transport : TransportSettings
        Sampling of the laser's light (camera paths per pixel, depth, ...); its seed is
        the first of the render, each camera-shot gets its own.
    room_spp : int
        ``volpath`` samples per pixel of the room-light images.
    mask_subpixels : int
        Rays per pixel and axis of the object masks.
    exclude : tuple of str
        Components (:data:`.transport.COMPONENTS`) left out of the images, e.g.
        ``("beam_lit_surfaces",)`` for renders without the light that the trail sends to
        the bodies (as the shared sample was rendered); default: the full transport.
    """

    transport: TransportSettings = field(default_factory=TransportSettings)
    room_spp: int = 16
    mask_subpixels: int = 4
    exclude: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.room_spp < 1 or self.mask_subpixels < 1:
            raise ValueError("room_spp and mask_subpixels must be >= 1")
        unknown = [c for c in self.exclude if c not in COMPONENTS]
        if unknown:
            raise ValueError(f"exclude: unknown component {unknown[0]!r}; "
                             f"known: {', '.join(COMPONENTS)}")


def check_mitsuba_scene(scene: Scene, cameras: list[Camera]) -> None:
    """What the Mitsuba renderer needs beyond :func:`scatterscan.simulator.render.check_scene`.

    Raises
    ------
    SceneError
        A body not inside the medium box (paths outside it are traced through the walls
        alone), or a camera inside the tank when it has refracting walls (the cameras look
        from the air).
    """
    lo, hi = scene.box
    tol = 1e-6
    for i, body in enumerate(scene.bodies):
        pts = body_triangles(body, scene.base_dir).reshape(-1, 3)
        if np.any(pts < lo - tol) or np.any(pts > hi + tol):
            raise SceneError(f"bodies[{i}] ({body.name!r}): extends outside the tank's medium box "
                             f"{lo.tolist()}..{hi.tolist()}; the Mitsuba renderer needs every "
                             "body inside it")
    if not scene.refraction:
        return
    t = scene.tank
    for i, cam in enumerate(cameras):
        o, _ = cam.with_wall(None).rays(np.array([(cam.width - 1) / 2, (cam.height - 1) / 2]))
        if np.all(o > lo - t.wall_thickness) and np.all(o < hi + t.wall_thickness):
            raise SceneError(f"cameras[{i}] ({cam.name}): inside the tank; with refracting walls "
                             "the Mitsuba renderer needs cameras in the air outside it")


class MitsubaRenderer:
    """Renders a scene with Mitsuba (see the module).

    Parameters
    ----------
    scene : Scene
        A checked scene (:func:`scatterscan.simulator.render.check_scene` with
        ``own_materials=False``).
    cameras : list of Camera
        Its cameras (as ``check_scene`` returns them).
    settings : MitsubaSettings
        Sampling.

    Raises
    ------
    MitsubaUnavailable
        Mitsuba cannot be imported or does not run.
    SceneError
        See :func:`check_mitsuba_scene`.
    """

    def __init__(self, scene: Scene, cameras: list[Camera], settings: MitsubaSettings | None = None):
        check_mitsuba_scene(scene, cameras)
        self.mi = load_mitsuba()
        self.scene = scene
        self.settings = MitsubaSettings() if settings is None else settings
        self.laser = build_world(self.mi, scene, "laser")
        self._rooms: dict[str, MitsubaWorld] = {}
        self._renders = 0
        #: the components of the last :meth:`shot` (medium radiance units), for checks
        self.last_components: dict[str, np.ndarray] = {}
        #: seconds spent per kind of image
        self.seconds = {"shot": 0.0, "room": 0.0, "mask": 0.0}

    # ----------------------------------------------------------------- shots
    def shot(self, camera: Camera, geos: list[ShotGeometry]) -> np.ndarray:
        """Radiance image ``(H, W)`` float32 of a shot's beams (W/(mm^2 sr), medium units):
        the sum of the components not in ``settings.exclude``."""
        t0 = time.perf_counter()
        beams, on_surface = [], []
        for geo in geos:
            beams += geo.segments
            on_surface += [False] + [True] * (len(geo.segments) - 1)
        st = self.settings.transport
        tr = ShotTransport(self.mi, self.laser, beams, on_surface,
                           replace(st, seed=st.seed * 7919 + self._renders))
        self._renders += 1
        parts = tr.render(pixel_rays(camera))
        scale = self.laser.radiance_scale
        self.last_components = {c: parts[c] * scale for c in COMPONENTS}
        img = sum(v for c, v in self.last_components.items() if c not in self.settings.exclude)
        self.seconds["shot"] += time.perf_counter() - t0
        return img.astype(np.float32)

    # ----------------------------------------------------------------- room light
    def room(self, camera: Camera, with_objects: bool) -> np.ndarray:
        """Room-light image ``(H, W)`` float32: the tank (and its bodies, ``with_objects``)
        before a uniform backdrop of radiance ``room_light``."""
        import drjit as dr

        t0 = time.perf_counter()
        purpose = "room-foreground" if with_objects else "room-background"
        if purpose not in self._rooms:
            self._rooms[purpose] = build_world(self.mi, self.scene, purpose)
        world = self._rooms[purpose]
        integrator = world.scene.integrator()

        def trace(ray, lane, seed, acc):
            sampler = new_sampler(self.mi, seed, dr.width(acc["room"]))
            value, _, _ = integrator.sample(world.scene, sampler, ray, None, True)
            acc["room"] += value[0]

        self._renders += 1
        seed = self.settings.transport.seed * 7919 + self._renders
        img = render_pixels(self.mi, pixel_rays(camera), self.settings.room_spp,
                            self.settings.transport.wavefront, seed, trace, ("room",))["room"]
        self.seconds["room"] += time.perf_counter() - t0
        return img.astype(np.float32)

    # ----------------------------------------------------------------- masks
    def mask(self, camera: Camera) -> np.ndarray:
        """Boolean ``(H, W)``: pixels where any sub-pixel ray first meets a target."""
        mi = self.mi
        import drjit as dr

        t0 = time.perf_counter()
        ss = self.settings.mask_subpixels
        off = subpixel_offsets(ss) + 0.5
        H, W = camera.height, camera.width
        px = dr.arange(mi.UInt32, H * W * len(off)) // len(off)
        k = dr.arange(mi.UInt32, H * W * len(off)) % len(off)
        fx = dr.gather(mi.Float, mi.Float(off[:, 0]), k)
        fy = dr.gather(mi.Float, mi.Float(off[:, 1]), k)
        ray = sample_rays(mi, pixel_rays(camera), px, fx, fy)
        hit_target = self._first_body_is_target(ray)
        out = np.asarray(hit_target, dtype=bool).reshape(H, W, len(off)).any(axis=-1)
        self.seconds["mask"] += time.perf_counter() - t0
        return out

    def _first_body_is_target(self, ray, crossings: int = 8):
        """Whether each ray's first body (through the walls, always transmitted unless
        totally reflected) is a target."""
        mi = self.mi
        import drjit as dr

        scene = self.laser.scene
        ctx = mi.BSDFContext()
        target = dr.zeros(mi.Bool, dr.width(ray.o))
        active = dr.full(mi.Bool, True, dr.width(ray.o))
        for _ in range(crossings):
            si = scene.ray_intersect(ray, active)
            body = dr.zeros(mi.Bool, dr.width(ray.o))
            for shape, bi in self.laser.body_shapes:
                here = si.shape == mi.ShapePtr(shape)
                body |= here
                if self.scene.bodies[bi].role == "target":
                    target |= active & here
            wall = active & si.is_valid() & ~body
            bs, _ = si.bsdf().sample(ctx, si, 1.0, mi.Point2f(0.5, 0.5), wall)
            ray = dr.select(wall, si.spawn_ray(si.to_world(bs.wo)), ray)
            active = wall
            dr.eval(ray, active, target)
            if not dr.any(active):
                break
        return target
