"""The scan manifest (``scan.toml``, format ``scatterscan-scan/1``) and scan folders.

The contract is ``shared/spec/scan-format.md``. The manifest is validated once,
here, at the boundary: every key is checked (unknown keys are errors that name
the key), every file path is checked to stay inside the scan folder, and the
files that the cameras need (mask, background, foreground) must exist. Past
:func:`load_scan`, code trusts the typed :class:`Scan`.

Validation errors are :class:`ScanError` with a one-line message naming the
file and the key path, e.g. ``scan.toml: cameras[1].K: must be 3x3``.

Interpretation of points the spec leaves open
---------------------------------------------
* ``[medium]``: all of ``sigma_t``, ``albedo``, ``g`` are required when the
  section is present; ``[tank]``: all of ``min``, ``max``, ``wall_thickness``,
  ``n_wall``, ``n_medium`` are required (no silent defaults for refraction).
* ``K`` must be an OpenCV intrinsic matrix: ``K[0][0] > 0``, ``K[1][1] > 0``,
  ``K[1][0] == 0`` and ``K[2] == [0, 0, 1]`` (the projection formulas ignore
  those entries, so other values would be silently wrong).
* ``dist`` is accepted only for ``pinhole`` cameras (4 or 5 entries).
* A shot needs at least one camera; ``images`` may name a subset of cameras.
  Exposure entries of one camera are returned sorted by time.
* Paths use ``/``; absolute paths, backslashes and ``..`` that leaves the
  folder are errors, as is any path that leaves the folder through a symlink.
* ``laser.direction`` is normalised on load.

Compatible extensions (optional keys, not in the spec)
------------------------------------------------------
* ``[[shots]] beams = N`` (default 1): the shot holds N laser beams at once (a
  multi-beam projector); the reconstruction finds N trails per image and one point
  per beam. ``[[shots]] lasers = [{origin, direction}, ...]``: the shot's N known
  beams (instead of ``laser``; ``beams`` may then be left out). See
  ``docs/scan-format-extensions.md``.
* ``[calibration] covariance = "calibration.toml"``: the file (in the scan folder) with
  the covariance of the calibrated cameras and tank, written by
  ``scatterscan calibrate cameras`` (:mod:`scatterscan.io.calibration`).
* ``[[cameras]] response = "auto" | "linear" | "nonlinear" | "curve:FILE"`` (default
  ``"auto"``): how 8/16-bit files of that camera map to radiance. ``auto``:
  float and RAW files are linear, 16-bit files are linear, 8-bit files are
  non-linear camera output (response recovered from the shot's bracket).
  ``curve:FILE``: the camera's calibrated response curve, a CSV in the scan folder
  (a path like the others: relative, inside the folder, must exist; its content is
  checked on load), written by ``scatterscan calibrate response``. See
  :mod:`scatterscan.io.hdr` and :mod:`scatterscan.io.response`.
* ``[[cameras]] psf = {core_px, tail_fraction, tail_px, tail_power}``: the camera
  lens's point-spread function (:mod:`scatterscan.physics.psf`), as measured by
  ``scatterscan calibrate psf``; the reconstruction removes its tail from every image
  of the camera. See ``docs/lens-psf.md``.
"""

from __future__ import annotations

import math
import os
import posixpath
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Annotated, Any, Literal

import numpy as np
import tomli_w
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from ..fileutil import atomic_write_text
from ..geometry.camera import Camera
from ..geometry.refraction import attach_wall
from .response import CURVE_PREFIX, ResponseCurve, ResponseError, read_response_curve

__all__ = [
    "FORMAT",
    "CalibrationRef",
    "CameraSpec",
    "Exposure",
    "Laser",
    "Manifest",
    "Medium",
    "PSFSpec",
    "Scan",
    "ScanError",
    "Shot",
    "Tank",
    "dumps_toml",
    "load_scan",
    "write_manifest",
]

FORMAT = "scatterscan-scan/1"
MANIFEST_NAME = "scan.toml"
_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")


class ScanError(ValueError):
    """A scan folder or manifest that breaks the contract (one-line message)."""


class _KeyProblem(ValueError):
    """Raised inside model validators to point at a key below the model."""

    def __init__(self, loc: tuple[str | int, ...], msg: str) -> None:
        super().__init__(f"{_format_loc(loc)}: {msg}")
        self.loc = loc
        self.msg = msg


# ----------------------------------------------------------------- field types
def _check_name(v: str) -> str:
    if not _NAME_RE.fullmatch(v):
        raise ValueError(f"must match [A-Za-z0-9_-]+, got {v!r}")
    return v


def _check_relpath(v: str) -> str:
    if not v:
        raise ValueError("must be a non-empty relative path")
    if "\x00" in v:
        raise ValueError("must not contain NUL characters")
    if "\\" in v:
        raise ValueError(f"use '/' to separate folders, got {v!r}")
    if v.startswith("/") or re.match(r"[A-Za-z]:", v):
        raise ValueError(f"must be a path relative to the scan folder, got {v!r}")
    norm = posixpath.normpath(v)
    if norm == ".." or norm.startswith("../"):
        raise ValueError(f"must stay inside the scan folder, got {v!r}")
    if norm == ".":
        raise ValueError(f"must name a file, got {v!r}")
    return v


RESPONSE_MODES = ("auto", "linear", "nonlinear")


def _check_response(v: str) -> str:
    if v in RESPONSE_MODES:
        return v
    if not v.startswith(CURVE_PREFIX):
        raise ValueError(f"must be 'auto', 'linear', 'nonlinear' or 'curve:FILE' (a response curve "
                         f"CSV in the scan folder), got {v!r}")
    _check_relpath(v[len(CURVE_PREFIX):])
    return v


def _check_vec3(v: tuple[float, ...]) -> tuple[float, ...]:
    if len(v) != 3:
        raise ValueError(f"must have 3 entries, got {len(v)}")
    return v


def _check_3x3(v: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    if len(v) != 3 or any(len(row) != 3 for row in v):
        raise ValueError("must be 3x3")
    return v


def _check_covariance6(v: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    if len(v) != 6 or any(len(row) != 6 for row in v):
        raise ValueError("must be 6x6 (the origin's and the direction's covariance, stacked)")
    C = np.array(v, dtype=np.float64)
    scale = float(np.max(np.abs(C))) or 1.0
    if not np.allclose(C, C.T, rtol=0.0, atol=1e-9 * scale):
        raise ValueError("must be symmetric")
    low = float(np.linalg.eigvalsh(0.5 * (C + C.T))[0])
    if low < -1e-9 * scale:
        raise ValueError(f"must be positive semi-definite (smallest eigenvalue {low:.3g})")
    return v


Float = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Name = Annotated[str, Field(strict=True), AfterValidator(_check_name)]
RelPath = Annotated[str, Field(strict=True), AfterValidator(_check_relpath)]
Vec3 = Annotated[tuple[Float, ...], AfterValidator(_check_vec3)]
Matrix3 = Annotated[tuple[tuple[Float, ...], ...], AfterValidator(_check_3x3)]
Covariance6 = Annotated[tuple[tuple[Float, ...], ...], AfterValidator(_check_covariance6)]
ResponseKey = Annotated[str, Field(strict=True), AfterValidator(_check_response)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------- models
class Medium(_Model):
    """``[medium]``: homogeneous scattering medium (1/mm)."""

    sigma_t: Annotated[Float, Field(gt=0)]
    albedo: Annotated[Float, Field(ge=0, le=1)]
    g: Annotated[Float, Field(gt=-1, lt=1)]


class Tank(_Model):
    """``[tank]``: inner faces of the medium box (mm) and refractive indices."""

    min: Vec3
    max: Vec3
    wall_thickness: Annotated[Float, Field(ge=0)]
    n_wall: Annotated[Float, Field(ge=1)]
    n_medium: Annotated[Float, Field(ge=1)]

    @model_validator(mode="after")
    def _box(self) -> Tank:
        if not all(a < b for a, b in zip(self.min, self.max, strict=True)):
            raise _KeyProblem(("max",), f"must exceed min in every axis, got {list(self.max)}")
        return self


class PSFSpec(_Model):
    """``[[cameras]] psf``: the lens's point-spread function (px), every key required.

    The ranges are those of :class:`scatterscan.physics.psf.PSF`: a core of
    ``core_px >= 0``, a tail that holds less light than the core (its removal converges)
    and falls fast enough to hold a finite amount (``tail_power > 1``).
    """

    core_px: Annotated[Float, Field(ge=0)]
    tail_fraction: Annotated[Float, Field(ge=0, lt=0.5)]
    tail_px: Annotated[Float, Field(gt=0)]
    tail_power: Annotated[Float, Field(gt=1)]


class CameraSpec(_Model):
    """One ``[[cameras]]`` entry."""

    name: Name
    model: Literal["orthographic", "pinhole"]
    width: Annotated[int, Field(strict=True, gt=0)]
    height: Annotated[int, Field(strict=True, gt=0)]
    K: Matrix3
    R: Matrix3
    t: Vec3
    dist: tuple[Float, ...] | None = None
    channel: Literal["mean", "r", "g", "b"] = "mean"
    background: RelPath | None = None
    foreground: RelPath | None = None
    mask: RelPath | None = None
    response: ResponseKey = "auto"
    psf: PSFSpec | None = None

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, K: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        if not (K[0][0] > 0 and K[1][1] > 0):
            raise ValueError("focal entries K[0][0] and K[1][1] must be positive")
        if K[1][0] != 0 or list(K[2]) != [0, 0, 1]:
            raise ValueError("must have K[1][0] = 0 and K[2] = [0, 0, 1]")
        return K

    @field_validator("R")
    @classmethod
    def _rotation(cls, R: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        m = np.asarray(R, dtype=np.float64)
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
            raise ValueError("must be a rotation matrix (orthonormal, det +1)")
        return R

    @field_validator("dist")
    @classmethod
    def _dist(cls, d: tuple[float, ...] | None, info: ValidationInfo) -> tuple[float, ...] | None:
        if d is None:
            return d
        model = info.data.get("model")
        if model is not None and model != "pinhole":
            raise ValueError(f"only allowed for pinhole cameras (this one is {model})")
        if len(d) not in (4, 5):
            raise ValueError(f"must have 4 or 5 entries (k1 k2 p1 p2 [k3]), got {len(d)}")
        return d

    @property
    def response_file(self) -> str | None:
        """The relative path of the camera's response curve (``response = "curve:FILE"``), or None."""
        return self.response[len(CURVE_PREFIX):] if self.response.startswith(CURVE_PREFIX) else None

    def to_camera(self) -> Camera:
        """The :class:`~scatterscan.geometry.camera.Camera` of this entry."""
        return Camera(
            name=self.name,
            model=self.model,
            width=self.width,
            height=self.height,
            K=np.asarray(self.K, dtype=np.float64),
            R=np.asarray(self.R, dtype=np.float64),
            t=np.asarray(self.t, dtype=np.float64),
            dist=np.asarray(self.dist if self.dist is not None else np.zeros(5), dtype=np.float64),
        )


class Exposure(_Model):
    """One ``[[shots.exposures]]`` entry: a file of a bracket."""

    camera: Name
    file: RelPath
    time: Annotated[Float, Field(gt=0)]


class Laser(_Model):
    """A known beam: ``origin`` (mm) and unit ``direction`` (normalised on load), and
    (extension) the ``covariance`` of both stacked (6 x 6: mm^2, mm, 1), as
    ``scatterscan calibrate beam`` / ``galvo`` write it; None: an exact beam."""

    origin: Vec3
    direction: Vec3
    covariance: Covariance6 | None = None

    @field_validator("direction")
    @classmethod
    def _unit(cls, d: tuple[float, ...]) -> tuple[float, ...]:
        n = math.sqrt(sum(x * x for x in d))
        if not (n > 0 and math.isfinite(n)):
            raise ValueError("must be a non-zero vector")
        return (d[0] / n, d[1] / n, d[2] / n)


class Shot(_Model):
    """One ``[[shots]]`` entry: single images per camera, or an exposure bracket."""

    id: Name
    images: Annotated[dict[Name, RelPath], Field(min_length=1)] | None = None
    exposures: Annotated[list[Exposure], Field(min_length=1)] | None = None
    laser: Laser | None = None
    beams: Annotated[int, Field(strict=True, ge=1, le=16)] | None = None
    lasers: Annotated[list[Laser], Field(min_length=1)] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Shot:
        if (self.images is None) == (self.exposures is None):
            raise ValueError("needs exactly one of 'images' or 'exposures'")
        if self.lasers is not None:
            if self.laser is not None:
                raise _KeyProblem(("lasers",), "give either 'laser' or 'lasers', not both")
            if self.beams is not None and self.beams != len(self.lasers):
                raise _KeyProblem(("beams",), f"is {self.beams} but 'lasers' lists "
                                  f"{len(self.lasers)} beams")
        elif self.laser is not None and self.beams not in (None, 1):
            raise _KeyProblem(("laser",), f"gives one beam but 'beams' is {self.beams}: "
                              "use 'lasers' (a list) for known beams of a multi-beam shot")
        return self

    @property
    def n_beams(self) -> int:
        """Number of beams in the shot (``beams``, or the length of ``lasers``; default 1)."""
        if self.lasers is not None:
            return len(self.lasers)
        return 1 if self.beams is None else self.beams

    def known_beams(self) -> list[Laser] | None:
        """The shot's known beams (``laser`` or ``lasers``), or None when they are unknown."""
        if self.lasers is not None:
            return list(self.lasers)
        return None if self.laser is None else [self.laser]

    def camera_names(self) -> list[str]:
        """Cameras this shot has files for (first appearance order)."""
        if self.images is not None:
            return list(self.images)
        return list(dict.fromkeys(e.camera for e in self.exposures or ()))


class CalibrationRef(_Model):
    """``[calibration]`` (extension): where the calibration's covariance is."""

    covariance: RelPath


class Manifest(_Model):
    """The whole ``scan.toml``."""

    format: Annotated[str, Field(strict=True)]
    name: Annotated[str, Field(strict=True)] | None = None
    medium: Medium | None = None
    tank: Tank | None = None
    calibration: CalibrationRef | None = None
    cameras: Annotated[list[CameraSpec], Field(min_length=1)]
    shots: list[Shot] = Field(default_factory=list)

    @field_validator("format")
    @classmethod
    def _format(cls, v: str) -> str:
        if v != FORMAT:
            raise ValueError(f"must be {FORMAT!r}, got {v!r}")
        return v

    @model_validator(mode="after")
    def _references(self) -> Manifest:
        seen: set[str] = set()
        for i, cam in enumerate(self.cameras):
            if cam.name in seen:
                raise _KeyProblem(("cameras", i, "name"), f"duplicate camera name {cam.name!r}")
            seen.add(cam.name)
        ids: set[str] = set()
        for i, shot in enumerate(self.shots):
            if shot.id in ids:
                raise _KeyProblem(("shots", i, "id"), f"duplicate shot id {shot.id!r}")
            ids.add(shot.id)
            for cam in shot.images or {}:
                if cam not in seen:
                    raise _KeyProblem(("shots", i, "images", cam), f"unknown camera {cam!r}")
            for j, exp in enumerate(shot.exposures or ()):
                if exp.camera not in seen:
                    raise _KeyProblem(
                        ("shots", i, "exposures", j, "camera"), f"unknown camera {exp.camera!r}"
                    )
        return self

    def file_keys(self) -> list[tuple[tuple[str | int, ...], str, bool]]:
        """All manifest paths as ``(key path, relative path, must exist)``."""
        out: list[tuple[tuple[str | int, ...], str, bool]] = []
        if self.calibration is not None:
            out.append((("calibration", "covariance"), self.calibration.covariance, True))
        for i, cam in enumerate(self.cameras):
            for key in ("background", "foreground", "mask"):
                rel = getattr(cam, key)
                if rel is not None:
                    out.append((("cameras", i, key), rel, True))
            if cam.response_file is not None:
                out.append((("cameras", i, "response"), cam.response_file, True))
        for i, shot in enumerate(self.shots):
            for cam, rel in (shot.images or {}).items():
                out.append((("shots", i, "images", cam), rel, False))
            for j, exp in enumerate(shot.exposures or ()):
                out.append((("shots", i, "exposures", j, "file"), exp.file, False))
        return out


# ------------------------------------------------------------------ the folder
@dataclass(frozen=True)
class Scan:
    """A validated scan folder.

    Attributes
    ----------
    root : Path
        The scan folder (absolute, symlinks resolved).
    manifest : Manifest
        The validated ``scan.toml``.
    manifest_path : Path
        The manifest file as it was given.
    responses : mapping
        ``camera -> ResponseCurve`` of the cameras with ``response = "curve:FILE"``, read
        and checked by :func:`load_scan` (a Scan made otherwise reads them on demand).
    """

    root: Path
    manifest: Manifest
    manifest_path: Path
    responses: Mapping[str, ResponseCurve] = field(default_factory=dict)

    @property
    def name(self) -> str | None:
        """Free-text scan name."""
        return self.manifest.name

    @property
    def medium(self) -> Medium | None:
        """The ``[medium]`` section, if any."""
        return self.manifest.medium

    @property
    def tank(self) -> Tank | None:
        """The ``[tank]`` section, if any."""
        return self.manifest.tank

    @property
    def calibration_path(self) -> Path | None:
        """The calibration covariance file (``[calibration] covariance``), if any."""
        ref = self.manifest.calibration
        return None if ref is None else self.path(ref.covariance)

    @property
    def camera_names(self) -> list[str]:
        """Camera names in manifest order."""
        return [c.name for c in self.manifest.cameras]

    @property
    def shot_ids(self) -> list[str]:
        """Shot ids in manifest order."""
        return [s.id for s in self.manifest.shots]

    def cameras(self, refraction: bool = True) -> list[Camera]:
        """The cameras as :class:`~scatterscan.geometry.camera.Camera`, in manifest order.

        Parameters
        ----------
        refraction : bool
            With a ``[tank]``, each camera looks through the wall its central ray enters
            (:func:`~scatterscan.geometry.refraction.attach_wall`): its rays are refracted
            by Snell's law. False gives straight rays (to measure what refraction costs).
        """
        cams = [c.to_camera() for c in self.manifest.cameras]
        tank = self.manifest.tank
        if not refraction or tank is None:
            return cams
        return [attach_wall(c, tank.min, tank.max, tank.wall_thickness, tank.n_wall,
                            tank.n_medium) for c in cams]

    def camera_spec(self, name: str) -> CameraSpec:
        """The manifest entry of camera ``name`` (KeyError if unknown)."""
        for c in self.manifest.cameras:
            if c.name == name:
                return c
        raise KeyError(f"unknown camera {name!r}")

    def camera_file(
        self, name: str, kind: Literal["mask", "background", "foreground"]
    ) -> Path | None:
        """Absolute path of a camera's mask/background/foreground file, or None."""
        rel = getattr(self.camera_spec(name), kind)
        return None if rel is None else self.path(rel)

    def camera_response(self, name: str) -> Literal["auto", "linear", "nonlinear"] | ResponseCurve:
        """What :func:`scatterscan.io.hdr.merge_files` takes as the camera's ``response``:
        the manifest's mode, or the curve read from its ``curve:FILE``.

        Raises
        ------
        ScanError
            The curve file is no longer readable or valid (it was when the scan loaded).
        """
        spec = self.camera_spec(name)
        if spec.response_file is None:
            return spec.response  # type: ignore[return-value]
        if name in self.responses:
            return self.responses[name]
        i = self.camera_names.index(name)
        return _read_curve(self.manifest_path, ("cameras", i, "response"), self.path(spec.response_file))

    def shot(self, shot_id: str) -> Shot:
        """The manifest entry of shot ``shot_id`` (KeyError if unknown)."""
        for s in self.manifest.shots:
            if s.id == shot_id:
                return s
        raise KeyError(f"unknown shot {shot_id!r}")

    def shot_files(self, shot_id: str) -> dict[str, list[tuple[Path, float | None]]]:
        """Image files of a shot, per camera.

        Returns
        -------
        dict
            ``camera -> [(absolute path, exposure time in s or None), ...]``,
            cameras in manifest order; one ``(path, None)`` entry for ``images``,
            the bracket sorted by time for ``exposures``. The files may be
            missing: that is a per-shot ``bad_image``, not a manifest error.
        """
        shot = self.shot(shot_id)
        files: dict[str, list[tuple[Path, float | None]]] = {}
        for cam in self.camera_names:
            if shot.images is not None:
                if cam in shot.images:
                    files[cam] = [(self.path(shot.images[cam]), None)]
            else:
                exps = sorted(
                    (e for e in shot.exposures or () if e.camera == cam), key=lambda e: e.time
                )
                if exps:
                    files[cam] = [(self.path(e.file), e.time) for e in exps]
        return files

    def path(self, rel: str) -> Path:
        """Absolute path of a manifest-relative path."""
        return self.root / posixpath.normpath(rel)


# --------------------------------------------------------------------- loading
def _format_loc(loc: tuple[str | int, ...]) -> str:
    out = ""
    for part in loc:
        if part == "[key]":  # pydantic's marker for an invalid mapping key
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        elif _NAME_RE.fullmatch(part):
            out += f".{part}" if out else part
        else:
            out += f"[{part!r}]"
    return out or "(top level)"


def _short(v: Any, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


def _describe(err: Mapping[str, Any]) -> str:
    loc = tuple(err["loc"])
    kind = err["type"]
    exc = err.get("ctx", {}).get("error")
    if isinstance(exc, _KeyProblem):
        return f"{_format_loc(loc + exc.loc)}: {exc.msg}"
    if kind == "extra_forbidden":
        msg = "unknown key"
    elif kind == "missing":
        msg = "missing required key"
    elif kind in ("value_error", "assertion_error"):
        msg = str(exc) if exc is not None else err["msg"]
    else:
        m = err["msg"]
        msg = f"{m[:1].lower()}{m[1:]} (got {_short(err.get('input'))})"
    return f"{_format_loc(loc)}: {msg}"


def _error_line(where: str | os.PathLike[str], e: ValidationError) -> str:
    errors = e.errors(include_url=False)
    line = f"{where}: {_describe(errors[0])}"
    if len(errors) > 1:
        line += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return " ".join(line.split())


def validate_manifest(
    data: Mapping[str, Any],
    where: str | os.PathLike[str] = MANIFEST_NAME,
) -> Manifest:
    """Validate parsed manifest data (no file checks).

    Raises
    ------
    ScanError
        With a one-line message ``<where>: <key path>: <problem>``.
    """
    try:
        return Manifest.model_validate(data)
    except ValidationError as e:
        raise ScanError(_error_line(where, e)) from None


def load_scan(path: str | os.PathLike[str]) -> Scan:
    """Read and validate a scan folder.

    Parameters
    ----------
    path : path-like
        The scan folder, or its ``scan.toml``.

    Returns
    -------
    Scan

    Raises
    ------
    ScanError
        Missing folder or manifest, invalid TOML, a key that breaks the contract,
        a path leaving the folder, or a missing mask/background/foreground file.
    """
    p = Path(path)
    if p.is_dir():
        manifest_path = p / MANIFEST_NAME
    elif p.is_file():
        manifest_path = p
    else:
        raise ScanError(f"{p}: scan folder not found")
    if not manifest_path.is_file():
        raise ScanError(f"{manifest_path}: not found (a scan folder holds a {MANIFEST_NAME})")
    try:
        data = tomllib.loads(manifest_path.read_bytes().decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScanError(" ".join(f"{manifest_path}: invalid TOML: {e}".split())) from None
    except OSError as e:
        raise ScanError(f"{manifest_path}: cannot read: {e.strerror or e}") from None
    manifest = validate_manifest(data, manifest_path)
    root = manifest_path.parent.resolve()
    responses: dict[str, ResponseCurve] = {}
    for loc, rel, must_exist in manifest.file_keys():
        target = (root / posixpath.normpath(rel)).resolve()
        if not target.is_relative_to(root):
            raise ScanError(
                f"{manifest_path}: {_format_loc(loc)}: {rel!r} leaves the scan folder "
                "(through a symbolic link)"
            )
        if must_exist and not target.is_file():
            raise ScanError(f"{manifest_path}: {_format_loc(loc)}: file not found: {rel}")
        if loc[-1] == "response":
            responses[manifest.cameras[int(loc[1])].name] = _read_curve(manifest_path, loc, target)
    return Scan(root=root, manifest=manifest, manifest_path=manifest_path, responses=responses)


def _read_curve(manifest_path: Path, loc: tuple[str | int, ...], path: Path) -> ResponseCurve:
    """A camera's response curve file, its problems as a :class:`ScanError` naming the key."""
    try:
        return read_response_curve(path)
    except ResponseError as e:
        raise ScanError(f"{manifest_path}: {_format_loc(loc)}: {e}") from None


# --------------------------------------------------------------------- writing
def _plain(v: Any) -> Any:
    """Numpy, paths, tuples and models to plain TOML-able Python; drops None values."""
    if isinstance(v, BaseModel):
        return _plain(v.model_dump(exclude_none=True, exclude_defaults=True))
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, PurePath):
        return v.as_posix()
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def dumps_toml(data: Mapping[str, Any]) -> str:
    """Serialise a manifest-like mapping to TOML text (``tomli_w``).

    Mappings become ``[tables]``, lists of mappings ``[[arrays.of.tables]]``; floats are
    written so that they read back exactly; ``None`` values are left out. Numpy
    arrays/scalars, tuples, paths and pydantic models are accepted.
    """
    return tomli_w.dumps(_plain(data))


def write_manifest(
    path: str | os.PathLike[str], data: Mapping[str, Any], *, validate: bool = True
) -> Path:
    """Write ``data`` as a ``scan.toml`` (atomically).

    Parameters
    ----------
    path : path-like
        The manifest file, or an existing folder (then ``folder/scan.toml``).
    data : mapping
        Manifest content (plain Python, numpy or :class:`Manifest`).
    validate : bool
        Check the content against the models first (file existence is not
        checked); ``False`` lets tests write broken manifests.

    Returns
    -------
    Path
        The file written.
    """
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_NAME
    plain = _plain(data)
    if validate:
        validate_manifest(plain, p)
    return atomic_write_text(p, dumps_toml(plain))
