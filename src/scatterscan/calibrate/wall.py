"""The tank's walls as calibration sees them: which face each camera looks through, and
the ``[tank]`` values that a refractive calibration may fit.

``[tank]`` (``shared/spec/scan-format.md``) is a box in world coordinates: the inner
faces ``min``/``max`` of the medium and one ``wall_thickness``, ``n_wall`` and
``n_medium`` for every wall. A camera looks through the face its central ray enters
(:func:`scatterscan.geometry.refraction.attach_wall`, the rule the reconstruction
uses), so a calibration that fits "the wall" of a camera fits that face's offset (its
``min`` or ``max`` coordinate) and, shared by all walls, the thickness and the medium's
index. :class:`TankWalls` holds those values and builds each camera's
:class:`~scatterscan.geometry.refraction.FlatWall` from them; it never refracts
anything itself.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry.camera import Camera
from ..geometry.camera_params import AXES, TankFace
from ..geometry.refraction import FlatWall, attach_wall

__all__ = ["AXES", "TankFace", "TankWalls", "wall_problems"]

@dataclass(frozen=True)
class TankWalls:
    """The values of ``[tank]``: inner faces of the medium box, wall thickness and indices.

    Parameters
    ----------
    min, max : (3,) array_like
        Inner faces of the medium box, mm.
    thickness : float
        Thickness of every wall, mm.
    n_wall, n_medium : float
        Refractive indices of the walls and of the medium (air is 1).
    """

    min: NDArray[np.float64]
    max: NDArray[np.float64]
    thickness: float
    n_wall: float
    n_medium: float

    def __post_init__(self) -> None:
        lo = np.asarray(self.min, dtype=np.float64).reshape(3)
        hi = np.asarray(self.max, dtype=np.float64).reshape(3)
        if not np.all(lo < hi):
            raise ValueError(f"tank max {hi.tolist()} must exceed min {lo.tolist()} in every axis")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)
        for k in ("thickness", "n_wall", "n_medium"):
            object.__setattr__(self, k, float(getattr(self, k)))
        if self.thickness < 0 or self.n_wall < 1 or self.n_medium < 1:
            raise ValueError("tank: wall thickness must be >= 0 and indices >= 1")

    @classmethod
    def from_mapping(cls, tank: Mapping[str, Any] | Any) -> TankWalls:
        """From a ``[tank]`` table (a mapping) or a :class:`scatterscan.io.scan.Tank`."""
        get = tank.get if isinstance(tank, Mapping) else lambda k: getattr(tank, k)
        return cls(np.asarray(get("min"), float), np.asarray(get("max"), float), get("wall_thickness"),
                   get("n_wall"), get("n_medium"))

    def to_dict(self) -> dict[str, Any]:
        """The ``[tank]`` table."""
        return {"min": self.min.tolist(), "max": self.max.tolist(), "wall_thickness": self.thickness,
                "n_wall": self.n_wall, "n_medium": self.n_medium}

    @property
    def refracts(self) -> bool:
        """Whether the walls bend rays at all (some index differs from air's)."""
        return not (self.n_wall == 1.0 and self.n_medium == 1.0)

    # ------------------------------------------------------------------ faces
    def offset(self, face: TankFace) -> float:
        """The face's coordinate (``min[axis]`` or ``max[axis]``), mm."""
        return float((self.min if face.side == "min" else self.max)[face.axis])

    def with_offset(self, face: TankFace, value: float) -> TankWalls:
        """These walls with one face moved to ``value`` (mm)."""
        lo, hi = self.min.copy(), self.max.copy()
        (lo if face.side == "min" else hi)[face.axis] = float(value)
        return replace(self, min=lo, max=hi)

    def value(self, name: str) -> float:
        """The value of a tank parameter (``wall_thickness``, ``n_medium``, ``n_wall`` or a face
        name such as ``max_z``)."""
        if name in ("wall_thickness", "n_wall", "n_medium"):
            return float(self.thickness if name == "wall_thickness" else getattr(self, name))
        side, axis = name.split("_")
        return self.offset(TankFace(side, AXES.index(axis)))  # type: ignore[arg-type]

    def wall(self, face: TankFace) -> FlatWall:
        """The :class:`FlatWall` of a face (normal into the medium)."""
        normal = np.zeros(3)
        if face.side == "min":
            normal[face.axis] = 1.0
            inner = float(self.min[face.axis])
        else:
            normal[face.axis] = -1.0
            inner = -float(self.max[face.axis])
        return FlatWall(normal, inner, self.thickness, self.n_wall, self.n_medium)

    def face_of(self, camera: Camera) -> TankFace | None:
        """The face ``camera``'s central ray enters (the reconstruction's rule), or None."""
        seen = attach_wall(camera, self.min, self.max, self.thickness, self.n_wall, self.n_medium)
        return None if seen.wall is None else TankFace.of_wall(seen.wall)

    def attach(self, camera: Camera, face: TankFace | None) -> Camera:
        """``camera`` looking through ``face`` (None or walls that do not refract: straight rays)."""
        if face is None or not self.refracts:
            return camera.with_wall(None)
        return camera.with_wall(self.wall(face))

    def same_as(self, other: TankWalls, tol: float = 1e-9) -> bool:
        """Whether two sets of values agree (to ``tol``, mm or index)."""
        a = np.concatenate([self.min, self.max, [self.thickness, self.n_wall, self.n_medium]])
        b = np.concatenate([other.min, other.max, [other.thickness, other.n_wall, other.n_medium]])
        return bool(np.all(np.abs(a - b) <= tol))


def wall_problems(cameras: Sequence[Camera], tank: TankWalls | None) -> list[str]:
    """Why ``cameras`` do not fit ``tank`` as the reconstruction will use it (empty: they do).

    The reconstruction attaches to each camera the wall its central ray enters
    (:meth:`TankWalls.face_of`); a camera fitted through another wall, through none
    where ``tank`` has one, or through one where there is no tank would see the medium
    differently from how it was calibrated.
    """
    out = []
    for cam in cameras:
        expect = None if tank is None else tank.attach(cam, tank.face_of(cam)).wall
        have = cam.wall
        if expect is None and have is None:
            continue
        if have is None:
            out.append(f"{cam.name} was fitted with straight rays, but [tank] puts it behind the "
                       f"{TankFace.of_wall(expect).name} wall (the reconstruction would refract its rays there)")
        elif expect is None:
            out.append(f"{cam.name} was fitted through a tank wall, but "
                       + ("there is no [tank]" if tank is None else "[tank] puts no wall before it"))
        elif not _same_wall(have, expect):
            out.append(f"{cam.name} was fitted through the wall {_describe(have)}, "
                       f"but [tank] gives {_describe(expect)}")
    return out


def _same_wall(a: FlatWall, b: FlatWall, tol: float = 1e-9) -> bool:
    va = np.concatenate([a.normal, [a.inner, a.thickness, a.n_wall, a.n_medium]])
    vb = np.concatenate([b.normal, [b.inner, b.thickness, b.n_wall, b.n_medium]])
    return bool(np.all(np.abs(va - vb) <= tol))


def _describe(w: FlatWall) -> str:
    return (f"{TankFace.of_wall(w).name} at {abs(w.inner):g} mm, {w.thickness:g} mm thick, "
            f"n_wall {w.n_wall:g}, n_medium {w.n_medium:g}")
