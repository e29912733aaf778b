"""Named calibration parameters of a camera and of the tank, and how a change of them
moves a camera: the one parameterisation of the refractive fit and of the covariance
that ``scatterscan calibrate cameras`` writes (``docs/scan-format-extensions.md``).

A camera's parameters are changes from its written values:

* ``fx fy cx cy`` (pinhole) or ``fx fy skew`` (orthographic: ``K00 K11 K01``), px
  (orthographic: px/mm); ``k1 k2 p1 p2 k3``, the distortion;
* ``rx ry rz``, rad: a rotation vector ``w`` on the world side,
  ``R = R_written @ Rodrigues(w)``;
* ``tx ty tz``, mm: ``t = t_written + dt`` (``Xc = R Xw + t``); an orthographic camera
  has no ``tz`` (its images do not depend on it).

The tank's are ``tank.<side>_<axis>`` (a face's coordinate, e.g. ``tank.max_z``),
``tank.wall_thickness`` and ``tank.n_medium``. Full names are ``<camera>.<name>``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .camera import Camera
from .refraction import FlatWall

__all__ = ["AXES", "INTRINSICS", "POSE", "TankFace", "apply_camera_change", "apply_tank_change",
           "camera_parameter_names", "rodrigues", "rotation_vector"]

#: The intrinsic parameters of each model, in order.
INTRINSICS = {"pinhole": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
              "orthographic": ("fx", "fy", "skew")}
#: The pose parameters of each model, in order.
POSE = {"pinhole": ("rx", "ry", "rz", "tx", "ty", "tz"), "orthographic": ("rx", "ry", "rz", "tx", "ty")}

_K_INDEX = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2), "skew": (0, 1)}
_DIST_INDEX = {"k1": 0, "k2": 1, "p1": 2, "p2": 3, "k3": 4}


def rodrigues(w: ArrayLike) -> NDArray[np.float64]:
    """The rotation matrix of a rotation vector (rad)."""
    return cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3))[0]


def rotation_vector(R: ArrayLike) -> NDArray[np.float64]:
    """The rotation vector (rad) of a rotation matrix, exact for small angles too.

    ``w = theta / (2 sin theta) * vee(R - R^T)``; OpenCV's ``Rodrigues`` returns 0 below
    1e-5 rad, which is the size of a calibration's changes.
    """
    M = np.asarray(R, dtype=np.float64)
    v = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    s = float(np.linalg.norm(v))
    c = float(np.clip((np.trace(M) - 1.0) / 2.0, -1.0, 1.0))
    theta = float(np.arctan2(s, c))
    if theta > np.pi - 1e-6:  # near a half turn v vanishes: the axis from the symmetric part
        return cv2.Rodrigues(M)[0].ravel()
    return v * (theta / s if s > 1e-300 else 1.0)


def camera_parameter_names(camera: Camera, intrinsics: Sequence[str] | None = None,
                           pose: bool = True) -> list[str]:
    """A camera's free parameter names, in the canonical order.

    Parameters
    ----------
    camera : Camera
        Its model decides which names exist.
    intrinsics : sequence of str, optional
        The free intrinsics (default all of the model's); unknown names are an error.
    pose : bool
        Whether the pose is free.
    """
    known = INTRINSICS[camera.model]
    free = known if intrinsics is None else tuple(intrinsics)
    bad = [n for n in free if n not in known]
    if bad:
        raise ValueError(f"{camera.model} camera has no intrinsic parameter(s) {', '.join(bad)}")
    names = [n for n in known if n in free]
    return names + (list(POSE[camera.model]) if pose else [])


def apply_camera_change(camera: Camera, names: Sequence[str], delta: ArrayLike) -> Camera:
    """``camera`` with its parameters ``names`` changed by ``delta`` (see the module doc).

    Raises
    ------
    ValueError
        An unknown name, or a change that makes an invalid camera.
    """
    d = np.asarray(delta, dtype=np.float64).reshape(-1)
    if d.size != len(names):
        raise ValueError(f"{len(names)} parameter names but {d.size} values")
    K = camera.K.copy()
    dist = camera.dist.copy()
    w = np.zeros(3)
    dt = np.zeros(3)
    for name, v in zip(names, d, strict=True):
        if name in _K_INDEX:
            K[_K_INDEX[name]] += v
        elif name in _DIST_INDEX:
            dist[_DIST_INDEX[name]] += v
        elif name in ("rx", "ry", "rz"):
            w["xyz".index(name[1])] = v
        elif name in ("tx", "ty", "tz"):
            dt["xyz".index(name[1])] = v
        else:
            raise ValueError(f"unknown camera parameter {name!r}")
    R = camera.R @ rodrigues(w) if np.any(w) else camera.R
    return replace(camera, K=K, dist=dist, R=R, t=camera.t + dt)


#: Names of the world axes, as in the parameter names (``tank.max_z``).
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class TankFace:
    """One inner face of the tank box.

    Parameters
    ----------
    side : {"min", "max"}
        Which of ``[tank] min`` / ``max`` holds its coordinate.
    axis : int
        The world axis it is normal to (0, 1, 2).
    """

    side: Literal["min", "max"]
    axis: int

    @property
    def name(self) -> str:
        """``"max_z"``, ``"min_x"``, ...: the face's parameter name after ``tank.``."""
        return f"{self.side}_{AXES[self.axis]}"

    @classmethod
    def of_wall(cls, wall: FlatWall) -> TankFace:
        """The face of an axis-aligned wall (its normal points into the medium)."""
        axis = int(np.argmax(np.abs(wall.normal)))
        if abs(abs(float(wall.normal[axis])) - 1.0) > 1e-12:
            raise ValueError(f"wall normal {wall.normal.tolist()} is not along a world axis")
        return cls("min" if wall.normal[axis] > 0 else "max", axis)


def apply_tank_change(cam: Camera, key: str, value: float) -> Camera:
    """``cam`` with one of the tank's parameters (``key``: a face's ``max_z``, ...,
    ``wall_thickness``, ``n_wall``, ``n_medium``) changed by ``value``. Its wall moves
    only where it refracts at all and, for a face, where it looks through that face."""
    wall = cam.wall
    if wall is None:
        return cam
    if key in ("wall_thickness", "n_wall", "n_medium"):
        field = "thickness" if key == "wall_thickness" else key
        return cam.with_wall(replace(wall, **{field: getattr(wall, field) + value}))
    try:
        face = TankFace.of_wall(wall)
    except ValueError:  # a wall off the world's axes is no face of [tank]
        return cam
    if key != face.name:
        return cam
    # a min face is ``normal . X = min``, a max face ``-X = -max``: the offset moves with it
    return cam.with_wall(replace(wall, inner=wall.inner + (value if face.side == "min" else -value)))
