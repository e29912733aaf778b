"""Scene description for the simulator: tank, medium, laser shots, targets, occluders, cameras.

A scene is data, validated once (pydantic, unknown keys are errors naming the key),
and can be read from a TOML file (see ``docs/scenes.md``). Units: mm, W, seconds.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..constants import (
    N_ACRYLIC,
    N_WATER,
    PAPER_ALBEDO,
    PAPER_G,
    PAPER_SIGMA_T,
    PAPER_TANK_HALF_MM,
    PAPER_WALL_MM,
)
from ..geometry.camera import Camera
from ..geometry.primitives import Surfaces
from ..io.scan import PSFSpec
from ..physics.medium import Medium, preset

__all__ = [
    "SceneError",
    "MATERIAL_MODELS",
    "MICROFACET_MODELS",
    "Material",
    "Rect",
    "Disk",
    "Sphere",
    "Cap",
    "MeshShape",
    "Body",
    "CameraSpec",
    "LaserShot",
    "SensorSpec",
    "Scene",
    "load_scene",
    "pack_surfaces",
]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class SceneError(ValueError):
    """A scene that cannot be simulated; the message names the field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


#: Material models: ours (Lambertian + normalised Blinn–Phong + mirror, rendered by both
#: renderers) and the microfacet BRDFs that only ``--renderer mitsuba`` renders (Mitsuba's
#: ``roughplastic`` and ``roughconductor`` plugins; see ``docs/scenes.md``)
MATERIAL_MODELS = ("blinn-phong", "roughplastic", "roughconductor")
MICROFACET_MODELS = ("roughplastic", "roughconductor")


class Material(_Model):
    """Reflectance of a body.

    ``model = "blinn-phong"`` (the default): Lambertian ``rho_d`` + normalised Blinn–Phong
    ``rho_g``/``exponent`` + mirror ``rho_m``. The microfacet models (``roughplastic``: a
    diffuse base ``rho_d`` under a rough dielectric coating of index ``ior``;
    ``roughconductor``: Lambertian ``rho_d`` + a rough metal lobe scaled by ``rho_s``) take
    ``alpha`` (roughness) and ``distribution``; only the Mitsuba renderer renders them.
    """

    model: Literal["blinn-phong", "roughplastic", "roughconductor"] = "blinn-phong"
    rho_d: float = Field(0.8, ge=0, le=1)
    rho_g: float = Field(0.0, ge=0, le=1)
    exponent: float = Field(50.0, gt=0)
    rho_m: float = Field(0.0, ge=0, le=1)
    room_albedo: float | None = Field(None, ge=0, le=1)
    alpha: float | None = Field(None, gt=0, le=1)
    distribution: Literal["ggx", "beckmann"] | None = None
    ior: float | None = Field(None, gt=1)
    rho_s: float | None = Field(None, ge=0, le=1)

    @model_validator(mode="after")
    def _energy(self):
        if self.model == "blinn-phong":
            extra = [k for k in ("alpha", "distribution", "ior", "rho_s") if getattr(self, k) is not None]
            if extra:
                raise ValueError(f"{extra[0]} is only for the microfacet models "
                                 f"({', '.join(MICROFACET_MODELS)})")
            if self.rho_d + self.rho_g + self.rho_m > 1.0 + 1e-9:
                raise ValueError("rho_d + rho_g + rho_m must be <= 1")
            return self
        if self.rho_g or self.rho_m:
            raise ValueError(f"rho_g and rho_m are not part of model {self.model!r}")
        if self.alpha is None:
            raise ValueError(f"model {self.model!r} needs alpha (microfacet roughness, 0 < alpha <= 1)")
        if self.model == "roughplastic" and self.rho_s is not None:
            raise ValueError("rho_s is only for model 'roughconductor' (roughplastic's "
                             "specular part is the coating's Fresnel reflectance)")
        if self.model == "roughconductor" and self.ior is not None:
            raise ValueError("ior is only for model 'roughplastic' (roughconductor is an ideal "
                             "conductor, Fresnel reflectance 1, scaled by rho_s)")
        if self.rho_d + self.specular > 1.0 + 1e-9:
            raise ValueError("rho_d + rho_s must be <= 1")
        return self

    @property
    def microfacet(self) -> bool:
        """Whether the model is one of :data:`MICROFACET_MODELS`."""
        return self.model in MICROFACET_MODELS

    @property
    def specular(self) -> float:
        """``roughconductor``'s lobe scale (``rho_s``, default 1 - rho_d); 0 otherwise."""
        if self.model != "roughconductor":
            return 0.0
        return 1.0 - self.rho_d if self.rho_s is None else self.rho_s

    @property
    def albedo_room(self) -> float:
        """Albedo under room light (for background / foreground images)."""
        if self.room_albedo is not None:
            return self.room_albedo
        return min(1.0, self.rho_d + self.rho_g + self.rho_m + self.specular)


def _unit(v, name):
    a = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"{name} must be a non-zero vector")
    return a / n


class Rect(_Model):
    """Rectangle: centre, normal, in-plane ``u`` axis, ``size = [along u, along n x u]``."""

    shape: Literal["rect"] = "rect"
    center: Vec3
    normal: Vec3
    u: Vec3
    size: Annotated[list[float], Field(min_length=2, max_length=2)]

    @field_validator("size")
    @classmethod
    def _pos(cls, v):
        if min(v) <= 0:
            raise ValueError("size must be positive")
        return v

    def vertices(self) -> np.ndarray:
        n = _unit(self.normal, "normal")
        u = np.asarray(self.u, float)
        u = u - (u @ n) * n
        u = _unit(u, "u (in the plane)")
        v = np.cross(n, u)
        c = np.asarray(self.center, float)
        a, b = self.size[0] / 2, self.size[1] / 2
        return np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])


class Disk(_Model):
    """Flat disk."""

    shape: Literal["disk"] = "disk"
    center: Vec3
    normal: Vec3
    radius: float = Field(gt=0)


class Sphere(_Model):
    """Whole sphere."""

    shape: Literal["sphere"] = "sphere"
    center: Vec3
    radius: float = Field(gt=0)


class Cap(_Model):
    """Spherical cap: the points of the sphere within ``half_angle_deg`` of ``axis``."""

    shape: Literal["cap"] = "cap"
    center: Vec3
    radius: float = Field(gt=0)
    axis: Vec3
    half_angle_deg: float = Field(gt=0, le=180)


class MeshShape(_Model):
    """Triangle mesh from a PLY or OBJ file (path relative to the scene file)."""

    shape: Literal["mesh"] = "mesh"
    file: str
    scale: float = Field(1.0, gt=0)
    translate: Vec3 = [0.0, 0.0, 0.0]


Shape = Annotated[Rect | Disk | Sphere | Cap | MeshShape, Field(discriminator="shape")]


class Body(_Model):
    """A surface of the scene: a ``target`` (can be lit) or an ``occluder`` (black sheet)."""

    name: str = "body"
    role: Literal["target", "occluder"] = "target"
    geometry: Shape
    material: Material = Material()


class CameraSpec(_Model):
    """A camera, with the manifest's fields; ``psf``: its lens's point-spread function,
    applied to the rendered radiance before the sensor (not written to the manifest:
    a rig measures it with ``scatterscan calibrate psf``)."""

    name: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    model: Literal["orthographic", "pinhole"] = "orthographic"
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[list[float]]
    R: list[list[float]]
    t: Vec3
    dist: list[float] | None = None
    psf: PSFSpec | None = None

    def camera(self) -> Camera:
        return Camera(self.name, self.model, self.width, self.height, np.array(self.K),
                      np.array(self.R), np.array(self.t),
                      np.zeros(5) if self.dist is None else np.array(self.dist))


class BeamSpec(_Model):
    """One beam of a multi-beam shot: from ``origin`` towards ``aim`` or ``direction``."""

    origin: Vec3
    aim: Vec3 | None = None
    direction: Vec3 | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.aim is None) == (self.direction is None):
            raise ValueError("give exactly one of aim or direction")
        return self

    def unit_direction(self) -> np.ndarray:
        if self.direction is not None:
            return _unit(self.direction, "direction")
        return _unit(np.subtract(self.aim, self.origin), "aim - origin")


class LaserShot(_Model):
    """One shot: the beam starts at ``origin`` (inside the tank) towards ``aim`` or
    ``direction``; or several beams at once (``beams``, a list of such beams)."""

    id: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    origin: Vec3 | None = None
    aim: Vec3 | None = None
    direction: Vec3 | None = None
    beams: list[BeamSpec] | None = Field(None, min_length=1, max_length=16)

    @model_validator(mode="after")
    def _one(self):
        if self.beams is not None:
            if self.origin is not None or self.aim is not None or self.direction is not None:
                raise ValueError("give either beams or origin with aim/direction, not both")
            return self
        if self.origin is None:
            raise ValueError("give origin (with aim or direction) or beams")
        if (self.aim is None) == (self.direction is None):
            raise ValueError("give exactly one of aim or direction")
        return self

    def beam_list(self) -> list[BeamSpec]:
        """The shot's beams (one for a single-beam shot)."""
        if self.beams is not None:
            return list(self.beams)
        return [BeamSpec(origin=self.origin, aim=self.aim, direction=self.direction)]

    def unit_direction(self) -> np.ndarray:
        """Direction of the (first) beam."""
        return self.beam_list()[0].unit_direction()


class SensorSpec(_Model):
    """Camera sensor: gain (electrons per unit radiance per second), noise, response."""

    exposure: float = Field(10.0, gt=0)
    gain: float = Field(2.0**36 / 10.0, gt=0)
    read_noise: float = Field(2.0, ge=0)
    full_well: float = Field(2.0**20, gt=0)
    response: Literal["linear", "gamma", "film"] = "linear"
    film_contrast: float = Field(1.3, gt=0)
    film_shoulder: float = Field(0.3, gt=0)
    bits: Literal[8, 16] = 16
    bracket: list[float] = [1.0, 2.0, 4.0, 8.0, 15.0, 20.0, 30.0]


class TankSpec(_Model):
    """The medium box (inner faces) and its walls."""

    min: Vec3 = [-PAPER_TANK_HALF_MM] * 3
    max: Vec3 = [PAPER_TANK_HALF_MM] * 3
    wall_thickness: float = Field(PAPER_WALL_MM, ge=0)
    n_wall: float = Field(N_ACRYLIC, ge=1)
    n_medium: float = Field(N_WATER, ge=1)

    @model_validator(mode="after")
    def _box(self):
        if any(a >= b for a, b in zip(self.min, self.max, strict=True)):
            raise ValueError("min must be < max on every axis")
        return self


class MediumSpec(_Model):
    """The medium, by value or by preset name."""

    preset: str | None = None
    sigma_t: float | None = None
    albedo: float = Field(PAPER_ALBEDO, ge=0, le=1)
    g: float = Field(PAPER_G, gt=-1, lt=1)

    @field_validator("sigma_t")
    @classmethod
    def _pos(cls, v):
        if v is not None and not v > 0:
            raise ValueError("sigma_t must be > 0 (1/mm)")
        return v

    def medium(self) -> Medium:
        if self.preset is not None:
            try:
                return preset(self.preset)
            except ValueError as e:
                raise SceneError(f"medium.preset: {e}") from None
        return Medium(PAPER_SIGMA_T if self.sigma_t is None else self.sigma_t, self.albedo, self.g)


class Scene(_Model):
    """A complete scene."""

    name: str = "scene"
    medium: MediumSpec = MediumSpec()
    tank: TankSpec = TankSpec()
    power: float = Field(1.0, gt=0)
    beam_radius: float = Field(0.5, gt=0)
    occlusion: Literal["mask", "subtraction"] = "mask"
    refraction: bool = True
    mask_dilate_px: int = Field(4, ge=0)
    room_light: float = Field(1.0, gt=0)
    bodies: list[Body]
    cameras: list[CameraSpec] = Field(min_length=1)
    shots: list[LaserShot] = Field(min_length=1)
    sensor: SensorSpec = SensorSpec()
    base_dir: str = "."

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.tank.min, float), np.array(self.tank.max, float)


def _fmt_loc(loc) -> str:
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def scene_from_dict(data: dict, source: str = "scene") -> Scene:
    """Validate a scene dict; errors name the field (``SceneError``)."""
    try:
        return Scene.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = _fmt_loc(err["loc"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        raise SceneError(f"{source}: {loc}: {msg}") from None


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SceneError(f"{p}: no such scene file") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{p}: invalid TOML: {e}") from None
    data.setdefault("base_dir", str(p.parent.resolve()))
    return scene_from_dict(data, str(p))


# ------------------------------------------------------------------- meshes & packing
def read_mesh(path: Path) -> np.ndarray:
    """Triangles ``(T, 3, 3)`` of a PLY or OBJ file (see :func:`scatterscan.geometry.mesh.read_mesh`).

    Raises
    ------
    SceneError
        Missing file, unknown format or no faces.
    """
    from ..geometry.mesh import MeshError
    from ..geometry.mesh import read_mesh as _read

    try:
        return _read(path)
    except MeshError as e:
        raise SceneError(str(e)) from None


def pack_surfaces(scene: Scene) -> tuple[Surfaces, list[int]]:
    """Pack all bodies into :class:`Surfaces`; returns also the body index of each primitive id."""
    polys, nv, pgroup, groups, disks, spheres = [], [], [], [], [], []
    poly_body, disk_body, sph_body = [], [], []
    for bi, body in enumerate(scene.bodies):
        g = body.geometry
        if isinstance(g, Rect):
            polys.append(g.vertices())
            nv.append(4)
            pgroup.append(-1)
            poly_body.append(bi)
        elif isinstance(g, MeshShape):
            tris = read_mesh(Path(scene.base_dir) / g.file) * g.scale + np.asarray(g.translate)
            gi = len(groups)
            flat = tris.reshape(-1, 3)
            groups.append(np.concatenate([flat.min(0) - 1e-6, flat.max(0) + 1e-6]))
            for tri in tris:
                if np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0])) == 0:
                    continue
                polys.append(np.vstack([tri, tri[2:3]]))
                nv.append(3)
                pgroup.append(gi)
                poly_body.append(bi)
        elif isinstance(g, Disk):
            disks.append(np.concatenate([g.center, _unit(g.normal, "normal"), [g.radius]]))
            disk_body.append(bi)
        elif isinstance(g, Sphere):
            spheres.append(np.concatenate([g.center, [g.radius], [0, 0, 1], [-1.0]]))
            sph_body.append(bi)
        elif isinstance(g, Cap):
            ax = _unit(g.axis, "axis")
            spheres.append(np.concatenate([g.center, [g.radius], ax,
                                           [np.cos(np.radians(g.half_angle_deg))]]))
            sph_body.append(bi)
    s = Surfaces(
        np.asarray(polys, float).reshape(-1, 4, 3),
        np.asarray(nv, np.int64),
        np.asarray(pgroup, np.int64),
        np.asarray(groups, float).reshape(-1, 6),
        np.asarray(disks, float).reshape(-1, 7),
        np.asarray(spheres, float).reshape(-1, 8),
    )
    return s, poly_body + disk_body + sph_body


def surface_normal(surfaces: Surfaces, pid: int, x: np.ndarray) -> np.ndarray:
    """Unit geometric normal of primitive ``pid`` at point ``x`` (orientation arbitrary)."""
    if pid < surfaces.n_polys:
        p = surfaces.polys[pid]
        nvtx = surfaces.poly_nv[pid]
        n = np.cross(p[1] - p[0], p[nvtx - 1] - p[0])
    elif pid < surfaces.n_polys + surfaces.n_disks:
        n = surfaces.disks[pid - surfaces.n_polys, 3:6]
    else:
        sph = surfaces.spheres[pid - surfaces.n_polys - surfaces.n_disks]
        n = x - sph[:3]
    return n / np.linalg.norm(n)
