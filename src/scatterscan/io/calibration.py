"""The calibration's parameter covariance: a side file of a scan (format extension).

``scatterscan calibrate cameras --scan SCAN`` writes ``SCAN/calibration.toml`` and points
``scan.toml`` at it (``[calibration] covariance = "calibration.toml"``). The file holds
the covariance of the fitted camera and tank parameters (named as in
:mod:`scatterscan.geometry.camera_params`; every other parameter was held fixed), the RMS
reprojection error per image, and a copy of the cameras and ``[tank]`` it belongs to,
so that a reader can tell when ``scan.toml`` was changed afterwards
(:meth:`CalibrationRecord.matches`). Layout (``docs/scan-format-extensions.md``)::

    format = "scatterscan-calibration/1"
    rms_px = 0.021                 # RMS reprojection error over every corner
    residual_sigma_px = 0.021      # sqrt(sum of squares / dof): the covariance's scale
    dof = 2412                     # corners x 2 - fitted parameters
    parameters = ["front.fx", "front.rx", ..., "tank.max_z"]
    covariance = [[...], ...]      # len(parameters) x len(parameters)

    [tank]                         # the [tank] it belongs to (if any)
    [[cameras]]                    # name, model, K, R, t, dist it belongs to
    [[images]]                     # camera, image, rms_px, corners
"""

from __future__ import annotations

import functools
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..fileutil import atomic_write_text
from .scan import CameraSpec, Scan, ScanError, Tank, dumps_toml

__all__ = ["CALIBRATION_FORMAT", "CALIBRATION_NAME", "CalibrationRecord", "ImageResidual",
           "read_calibration", "scan_calibration", "write_calibration"]

CALIBRATION_FORMAT = "scatterscan-calibration/1"
#: The side file's default name in a scan folder.
CALIBRATION_NAME = "calibration.toml"

Float = Annotated[float, Field(strict=False, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ImageResidual(_Model):
    """One board image's reprojection error."""

    camera: str
    image: str
    rms_px: Annotated[Float, Field(ge=0)]
    corners: Annotated[int, Field(ge=0)]


class CalibrationRecord(_Model):
    """The contents of ``calibration.toml``.

    Attributes
    ----------
    parameters : list of str
        Fitted parameter names (``<camera>.<name>`` or ``tank.<name>``).
    covariance : list of list of float
        Their covariance, in the parameters' units (px, px/mm, rad, mm, 1).
    cameras : list of CameraSpec
        The cameras (as written into ``scan.toml``) the covariance belongs to.
    tank : Tank, optional
        The ``[tank]`` it belongs to.
    """

    format: str
    rms_px: Annotated[Float, Field(ge=0)]
    residual_sigma_px: Annotated[Float, Field(ge=0)]
    dof: Annotated[int, Field(ge=0)]
    parameters: list[str]
    covariance: list[list[Float]]
    tank: Tank | None = None
    cameras: Annotated[list[CameraSpec], Field(min_length=1)]
    images: list[ImageResidual] = Field(default_factory=list)

    @model_validator(mode="after")
    def _shape(self) -> CalibrationRecord:
        if self.format != CALIBRATION_FORMAT:
            raise ValueError(f"format must be {CALIBRATION_FORMAT!r}, got {self.format!r}")
        n = len(self.parameters)
        if len(set(self.parameters)) != n:
            raise ValueError("parameters: names must be unique")
        if len(self.covariance) != n or any(len(row) != n for row in self.covariance):
            raise ValueError(f"covariance must be {n} x {n} (one row and column per parameter)")
        C = np.asarray(self.covariance, dtype=np.float64).reshape(n, n)
        scale = np.sqrt(np.outer(np.abs(np.diag(C)), np.abs(np.diag(C))))
        with np.errstate(invalid="ignore"):
            if n and not np.all(np.abs(C - C.T) <= 1e-9 * scale):
                raise ValueError("covariance must be symmetric")
        return self

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The covariance as an ``(n, n)`` array."""
        n = len(self.parameters)
        return np.asarray(self.covariance, dtype=np.float64).reshape(n, n)

    def sigma(self, name: str) -> float:
        """Standard deviation of one parameter (KeyError if it was not fitted)."""
        i = self.parameters.index(name) if name in self.parameters else None
        if i is None:
            raise KeyError(f"parameter {name!r} was not fitted")
        return float(np.sqrt(self.matrix[i, i]))

    def matches(self, cameras: Sequence[CameraSpec], tank: Tank | None) -> bool:
        """Whether ``scan.toml``'s cameras and tank are still the ones calibrated here."""
        def core(c: CameraSpec) -> tuple:
            return (c.name, c.model, c.width, c.height, c.K, c.R, c.t, tuple(c.dist or ()))

        mine = {c.name: core(c) for c in self.cameras}
        theirs = {c.name: core(c) for c in cameras if c.name in mine}
        return mine == theirs and self.tank == tank


def write_calibration(path: str | os.PathLike[str], record: CalibrationRecord | Mapping[str, Any]) -> Path:
    """Write ``calibration.toml`` (atomically); ``record`` is validated first.

    Raises
    ------
    ScanError
        ``record`` does not make a valid file (naming the key).
    """
    rec = _validate(record if isinstance(record, Mapping) else record.model_dump(exclude_none=True), path)
    data = rec.model_dump(exclude_none=True, exclude_defaults=False)
    data["cameras"] = [{k: v for k, v in c.items() if k in _SNAPSHOT_KEYS} for c in data["cameras"]]
    return atomic_write_text(path, dumps_toml(data))


_SNAPSHOT_KEYS = ("name", "model", "width", "height", "K", "R", "t", "dist")


def read_calibration(path: str | os.PathLike[str]) -> CalibrationRecord:
    """Read and validate a ``calibration.toml``.

    Raises
    ------
    ScanError
        Missing or unreadable file, invalid TOML, or a key that breaks the layout.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ScanError(" ".join(f"{p}: cannot read the calibration: {e}".split())) from None
    return _validate(data, p)


def _validate(data: Mapping[str, Any], where: str | os.PathLike[str]) -> CalibrationRecord:
    try:
        return CalibrationRecord.model_validate(dict(data))
    except ValidationError as e:
        err = e.errors(include_url=False)[0]
        loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
        raise ScanError(" ".join(f"{where}: {loc}: {err['msg']}".split())) from None


def scan_calibration(scan: Scan) -> CalibrationRecord | None:
    """The covariance a scan points at, if it still belongs to its cameras and tank.

    Returns
    -------
    CalibrationRecord or None
        None when ``scan.toml`` has no ``[calibration]``, or when its cameras or
        ``[tank]`` were changed after the calibration (then the covariance is stale).

    Raises
    ------
    ScanError
        The file is missing or does not follow the layout.

    The file is read once per version (its modification time and size), not once per shot.
    """
    path = scan.calibration_path
    if path is None:
        return None
    try:
        st = os.stat(path)
    except OSError:
        rec = read_calibration(path)  # raises the ScanError that names the file
    else:
        rec = _read_once(os.fspath(path), st.st_mtime_ns, st.st_size)
    return rec if rec.matches(scan.manifest.cameras, scan.tank) else None


@functools.lru_cache(maxsize=8)
def _read_once(path: str, mtime_ns: int, size: int) -> CalibrationRecord:
    """:func:`read_calibration`, once per version of the file (its time and size): every
    shot of a scan asks for it (:func:`scan_calibration`)."""
    return read_calibration(path)
