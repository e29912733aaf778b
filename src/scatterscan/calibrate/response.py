"""A camera's response curve from a bracket of a static scene, stored in the scan.

``scatterscan calibrate response SCAN --camera NAME --bracket FILE ... --times T,...``
(or ``--shot ID``: a calibration shot of the scan) recovers the camera's response
(:func:`scatterscan.io.response.recover_response`), writes it as a curve CSV inside the
scan folder (``NAME_response.csv`` unless told otherwise) and sets the camera's
``response = "curve:FILE"`` in ``scan.toml`` in place
(:func:`scatterscan.calibrate.manifest_edit.set_camera_key_text`: only that value
changes, or is added after the table's last key; the edit is parsed back and validated
before the curve and the file are written). The HDR merge then
linearises the camera's files through the curve (:mod:`scatterscan.io.hdr`).

A good calibration scene is static, textured and well lit, with parts from deep shadow
to highlights, so that every code is well exposed in two exposures or more; a shot of a
faint halo and a saturated spot is a poor one.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileutil import atomic_write_bytes
from ..io.imageio import ImageError, read_image
from ..io.response import (
    CURVE_PREFIX,
    RecoverySettings,
    ResponseError,
    ResponseRecovery,
    recover_response,
    write_response_curve,
)
from ..io.scan import MANIFEST_NAME, CameraSpec, Scan, ScanError, validate_manifest
from .errors import CalibrationError
from .manifest_edit import set_camera_key_text

__all__ = ["ResponseCalibration", "calibrate_response", "read_bracket"]

#: the curve covers too little of the range when its data lie only within this share of it
COVERAGE_WARNING = 0.8


@dataclass(frozen=True)
class ResponseCalibration:
    """What :func:`calibrate_response` recovered and wrote.

    Attributes
    ----------
    camera : str
    recovery : ResponseRecovery
        The curve and how well the bracket determined it.
    curve_file : str
        The curve's path in the scan folder (the manifest's ``curve:`` value).
    written : list of Path
        Files written (the curve, the manifest); empty when nothing was written.
    warnings : list of str
        What makes the curve doubtful (a bracket that covers too few codes).
    """

    camera: str
    recovery: ResponseRecovery
    curve_file: str
    written: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """Plain values for printing or JSON."""
        return {"camera": self.camera, "curve": self.curve_file, **self.recovery.summary(),
                "written": [str(p) for p in self.written], "warnings": list(self.warnings)}


def read_bracket(files: Sequence[tuple[Path, float]], spec: CameraSpec) -> tuple[list[np.ndarray], float]:
    """The camera's bracket files as arrays of raw values, and their saturation level.

    Raises
    ------
    CalibrationError
        A missing or unreadable file, one of another size than the camera's, a
        floating-point or RAW file (already linear), or files of different bit depths.
    """
    images, depth = [], None
    for p, _ in files:
        try:
            im = read_image(p, spec.channel, response="nonlinear", shape=(spec.height, spec.width))
        except ImageError as e:
            raise CalibrationError(f"{e} (camera {spec.name})") from None
        if im.linear or im.max_value is None:
            raise CalibrationError(f"{p}: a response is recovered from 8/16-bit camera output; this file "
                                   "is floating-point or RAW (already linear)")
        if depth is not None and im.bit_depth != depth[0]:
            raise CalibrationError(f"{p}: {im.bit_depth}-bit, but {depth[1]} is {depth[0]}-bit: "
                                   "one bracket has one bit depth")
        depth = depth or (im.bit_depth, p)
        images.append(im.data)
    return images, float(2 ** int(depth[0]) - 1) if depth else 255.0


def _manifest(scan: str | os.PathLike[str]) -> tuple[Path, str, Scan]:
    """The manifest's path and text, and the scan it describes (its files not checked: a
    broken curve file of the camera is what a calibration replaces)."""
    p = Path(scan)
    path = p / MANIFEST_NAME if p.is_dir() else p
    if not path.is_file():
        raise CalibrationError(f"{path}: not found (a scan folder holds a {MANIFEST_NAME})")
    try:
        text = path.read_bytes().decode("utf-8")
        data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CalibrationError(" ".join(f"{path}: cannot read: {e}".split())) from None
    try:
        manifest = validate_manifest(data, path)
    except ScanError as e:
        raise CalibrationError(str(e)) from None
    return path, text, Scan(root=path.parent.resolve(), manifest=manifest, manifest_path=path)


def _shot_bracket(scan: Scan, shot: str, camera: str) -> list[tuple[Path, float]]:
    if shot not in scan.shot_ids:
        raise CalibrationError(f"{scan.manifest_path}: no shot {shot!r} (shots: {', '.join(scan.shot_ids)})")
    files = scan.shot_files(shot).get(camera, [])
    if any(t is None for _, t in files) or len(files) < 2:
        raise CalibrationError(f"{scan.manifest_path}: shot {shot!r} has no exposure bracket for camera "
                               f"{camera!r} (2+ exposures)")
    return [(p, float(t)) for p, t in files if t is not None]


def _coverage_warnings(rec: ResponseRecovery, n_codes: int) -> list[str]:
    lo, hi = rec.codes
    if (hi - lo) >= COVERAGE_WARNING * (n_codes - 1):
        return []
    return [f"the bracket's well-exposed values cover codes {lo}-{hi} of 0-{n_codes - 1} only: outside "
            "them the curve is extrapolated (use a scene with deeper shadows and brighter highlights, "
            "or more exposures)"]


def calibrate_response(scan: str | os.PathLike[str], camera: str, *,
                       files: Sequence[str | os.PathLike[str]] = (), times: Sequence[float] = (),
                       shot: str | None = None, output: str | None = None,
                       settings: RecoverySettings | None = None, write: bool = True) -> ResponseCalibration:
    """Recover a camera's response from a bracket and store it in the scan (module docstring).

    Parameters
    ----------
    scan : path-like
        The scan folder or its ``scan.toml``.
    camera : str
        The camera's name in the manifest.
    files, times : sequences
        The bracket's files (any place) and their exposure times, s, in the same order.
    shot : str, optional
        Instead of ``files``: a shot of the scan whose exposures of ``camera`` are the
        bracket (a calibration shot of a static scene).
    output : str, optional
        The curve's path in the scan folder (default ``CAMERA_response.csv``).
    settings : RecoverySettings, optional
    write : bool
        False: recover and report only.

    Raises
    ------
    CalibrationError
        Bad input, each with one line naming the file, camera or key: no such camera or
        shot, files and times of different counts, fewer than two exposure times, a
        missing or unreadable file, sizes that differ from the camera's, a bracket with
        too few well-exposed pixels, an output path outside the scan folder.
    """
    path, text, s = _manifest(scan)
    bracket = _bracket(s, camera, files, times, shot)
    images, top = read_bracket(bracket, s.camera_spec(camera))
    try:
        rec = recover_response(images, [t for _, t in bracket], top, settings)
    except ResponseError as e:
        raise CalibrationError(f"camera {camera}: {e}") from None
    rel = output if output is not None else f"{camera}_response.csv"
    new_text, target = _edited_manifest(path, text, s.root, camera, rel)
    warnings = _coverage_warnings(rec, rec.curve.n_codes)
    if not write:
        return ResponseCalibration(camera, rec, rel, warnings=warnings)
    target.parent.mkdir(parents=True, exist_ok=True)
    written = [write_response_curve(target, rec.curve, _notes(camera, shot, bracket, rec))]
    if new_text != text:
        written.append(atomic_write_bytes(path, new_text.encode("utf-8")))
    return ResponseCalibration(camera, rec, rel, written, warnings)


def _bracket(scan: Scan, camera: str, files: Sequence[str | os.PathLike[str]], times: Sequence[float],
             shot: str | None) -> list[tuple[Path, float]]:
    """The bracket's files and times: given, or the camera's exposures in ``shot``."""
    if camera not in scan.camera_names:
        raise CalibrationError(f"{scan.manifest_path}: no camera {camera!r} "
                               f"(cameras: {', '.join(scan.camera_names)})")
    if (shot is None) == (not files):
        raise CalibrationError("give either bracket files (with their times) or a shot of the scan")
    if shot is not None:
        return _shot_bracket(scan, shot, camera)
    if len(files) != len(times):
        raise CalibrationError(f"{len(files)} bracket files but {len(times)} exposure times")
    return [(Path(f), float(t)) for f, t in zip(files, times, strict=True)]


def _edited_manifest(path: Path, text: str, root: Path, camera: str, rel: str) -> tuple[str, Path]:
    """The manifest text with the camera's ``response = "curve:REL"`` (validated), and the
    curve's path, which must lie inside the scan folder ``root``."""
    new_text = set_camera_key_text(text, camera, "response", CURVE_PREFIX + rel, str(path))
    try:
        validate_manifest(tomllib.loads(new_text), path)
    except ScanError as e:
        raise CalibrationError(str(e)) from None
    target = (root / rel).resolve()
    if not target.is_relative_to(root):
        raise CalibrationError(f"{path}: {rel!r} leaves the scan folder (through a symbolic link)")
    return new_text, target


def _notes(camera: str, shot: str | None, bracket: Sequence[tuple[Path, float]],
           rec: ResponseRecovery) -> list[str]:
    """The curve file's comment lines: what it was recovered from, and how well."""
    source = f"shot {shot}" if shot is not None else ", ".join(f"{p.name} ({t:g} s)" for p, t in bracket)
    return [f"response of camera {camera}, recovered by scatterscan calibrate response from {source}",
            f"{rec.n_pixels} pixels, codes {rec.codes[0]}-{rec.codes[1]} well exposed, "
            f"RMS residual {rec.rms_log:.4f} (ln exposure)"]
