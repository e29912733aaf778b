"""Exposure brackets to radiance (relative units: value per second of exposure).

Three paths:

* **linear** input (floating point, RAW, and by default 16-bit files): a
  per-pixel weighted mean of ``z / t`` over the exposures where the pixel is
  neither saturated (``z >= high * max_value``) nor under-exposed
  (``z <= low``). The weight is a hat (tent) function of ``z`` between ``low``
  and the saturation level, times the exposure time ``t`` (long exposures
  collect more photons, so for a linear sensor they deserve more weight than a
  plain hat gives them). Floating-point input has no saturation level
  (``max_value=None``): then the result is ``sum(z) / sum(t)``.
* **a stored response curve** (``[[cameras]] response = "curve:FILE"``,
  :class:`scatterscan.io.response.ResponseCurve`): each value becomes its relative
  exposure ``E(z)`` through the curve, and the radiance is the weighted mean of
  ``E(z) / t`` over the exposures where the pixel is neither dark nor saturated. The
  weight of a value is the inverse of the variance that one code step gives its log
  exposure, ``1 / g'(z)^2`` (``g = ln E``: small where the curve is steep, in a toe or a
  shoulder), tapered to zero over the last 5 % of the range before the dark and the
  saturation levels. A single file with a curve is linearised as it is.
* **non-linear** 8/16-bit camera output without a curve: the response is recovered from
  the shot's own bracket (:func:`scatterscan.io.response.recover_response`; a bracket of
  a static scene, ``scatterscan calibrate response``, determines it better) and the
  bracket is merged through it as above; the result has an arbitrary global scale.

Which files are linear is decided by :func:`scatterscan.io.imageio.read_image`:
16-bit non-RAW files count as linear unless ``response="nonlinear"`` (manifest
key ``[[cameras]] response``) says otherwise.

Pixels saturated in every exposure get the shortest exposure's value divided
by its time (a lower bound) and are flagged in :attr:`HDR.saturated`; pixels
with no well-exposed sample are not :attr:`HDR.valid`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .imageio import Image, Response, read_image
from .response import RecoverySettings, ResponseCurve, ResponseError, default_low, recover_response

__all__ = ["HDR", "HDRError", "as_radiance", "clip_radiance", "default_low", "merge_bracket", "merge_files"]

#: the merge weight through a curve falls to zero over this fraction of the range before
#: the dark and the saturation levels (no step in a pixel's radiance as it saturates)
TAPER = 0.05


class HDRError(ValueError):
    """Inputs that cannot be merged into radiance."""


@dataclass(frozen=True)
class HDR:
    """A merged radiance image.

    Attributes
    ----------
    radiance : (H, W) ndarray of float32
        Radiance in value per second (relative units).
    valid : (H, W) ndarray of bool
        At least one exposure was well exposed at the pixel.
    saturated : (H, W) ndarray of bool
        Saturated in every exposure (radiance is then a lower bound).
    """

    radiance: NDArray[np.float32]
    valid: NDArray[np.bool_]
    saturated: NDArray[np.bool_]


def _check(images: Sequence[ArrayLike], times: Sequence[float]) -> tuple[list[NDArray], NDArray]:
    if len(images) == 0:
        raise HDRError("no images to merge")
    if len(times) != len(images):
        raise HDRError(f"{len(images)} images but {len(times)} exposure times")
    t = np.asarray(times, dtype=np.float64)
    if not np.all(np.isfinite(t) & (t > 0)):
        raise HDRError(f"exposure times must be positive, got {list(times)}")
    arrays = [np.asarray(a) for a in images]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 2:
        raise HDRError(f"images must all be (H, W) of one size, got shapes {sorted(shapes)}")
    return arrays, t


class _Flags:
    """Per-pixel exposure flags, accumulated one exposure at a time."""

    def __init__(self, shape: tuple[int, ...], low: float, high: float) -> None:
        self.low, self.high = low, high
        self.valid = np.zeros(shape, dtype=bool)  # some exposure well exposed
        self.all_sat = np.ones(shape, dtype=bool)  # saturated in every exposure

    def add(self, z: NDArray) -> tuple[NDArray, NDArray]:
        sat = z >= self.high
        good = (z > self.low) & ~sat
        self.valid |= good
        self.all_sat &= sat
        return sat, good


def merge_bracket(
    images: Sequence[ArrayLike],
    times: Sequence[float],
    linear: bool,
    max_value: float | None,
    *,
    low: float | None = None,
    high: float = 0.98,
    copy: bool = True,
    curve: ResponseCurve | None = None,
) -> HDR:
    """Merge an exposure bracket into radiance.

    Parameters
    ----------
    images : sequence of (H, W) array_like
        The exposures of one camera (raw values, not rescaled).
    times : sequence of float
        Exposure times, s (any order).
    linear : bool
        Whether values are proportional to radiance (else: 8/16-bit camera
        output, merged through ``curve``, or through a curve recovered from the
        bracket itself).
    max_value : float or None
        Saturation level of the files (``255``, ``65535``), None for float data.
    low : float, optional
        Values ``<= low`` are under-exposed (default :func:`default_low`).
    high : float
        Values ``>= high * max_value`` are saturated.
    copy : bool
        False: a single float32 exposure of 1 s is returned as the radiance itself, not
        a copy (for a caller that owns the array, e.g. :func:`merge_files`).
    curve : ResponseCurve, optional
        The camera's calibrated response (non-linear integer input only).

    Returns
    -------
    HDR
    """
    arrays, t = _check(images, times)
    if not linear or curve is not None:
        if max_value is None:
            raise HDRError("non-linear input needs integer camera output (max_value)")
        if curve is None:
            curve = _curve_of_shot(arrays, t, float(max_value), low, high)
        return _merge_curve(arrays, t, float(max_value), curve, low, high)
    shape = arrays[0].shape
    if max_value is None:
        if len(arrays) == 1 and t[0] == 1.0 and arrays[0].dtype == np.float32:
            # z / 1 in float64, rounded to float32: z itself
            rad = arrays[0].copy() if copy else arrays[0]
        else:
            total = np.zeros(shape)
            for z in arrays:
                total += z
            rad = (total / t.sum()).astype(np.float32)
        return HDR(rad, np.ones(shape, dtype=bool), np.zeros(shape, dtype=bool))
    lo, hi = _levels(float(max_value), low, high)
    flags = _Flags(shape, lo, hi)
    num, wsum = np.zeros(shape), np.zeros(shape)
    ns_z, ns_t = np.zeros(shape), np.zeros(shape)  # sums over unsaturated samples
    for a, ti in zip(arrays, t, strict=True):
        z = a.astype(np.float64)
        sat, good = flags.add(z)
        hat = np.clip(np.minimum(z - lo, hi - z) / (0.5 * (hi - lo)), 0.0, 1.0)
        w = np.where(good, hat * ti, 0.0)
        num += w * (z / ti)
        wsum += w
        ns_z += np.where(sat, 0.0, z)
        ns_t += np.where(sat, 0.0, ti)
    return _finish(flags, num, wsum, ns_z, ns_t, arrays[int(np.argmin(t))] / t.min())


def _levels(max_value: float, low: float | None, high: float) -> tuple[float, float]:
    """The dark and the saturation levels of files of saturation level ``max_value``."""
    lo = default_low(max_value) if low is None else float(low)
    hi = high * max_value
    if not hi > lo:
        raise HDRError(f"saturation level {hi} must exceed the under-exposure level {lo}")
    return lo, hi


def _finish(flags: _Flags, num: NDArray, wsum: NDArray, ns_sum: NDArray, ns_t: NDArray,
            shortest: NDArray) -> HDR:
    """The weighted mean where a sample was well exposed; else the unsaturated samples'
    ``sum / sum(t)``; else (saturated everywhere) the shortest exposure's lower bound."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rad = np.where(flags.valid, num / wsum, ns_sum / ns_t)
    rad = np.where(flags.all_sat, shortest, rad)
    return HDR(rad.astype(np.float32), flags.valid, flags.all_sat)


def _curve_of_shot(arrays: list[NDArray], t: NDArray, max_value: float, low: float | None,
                   high: float) -> ResponseCurve:
    """The response recovered from the bracket itself (no calibrated curve)."""
    if len(t) < 2:
        raise HDRError("non-linear camera output needs an exposure bracket (2+ exposures) "
                       "or a calibrated response curve")
    try:
        return recover_response(arrays, t, max_value, RecoverySettings(low=low, high=high)).curve
    except ResponseError as e:
        raise HDRError(f"recovering the camera response from the shot: {e}") from None


def _merge_curve(arrays: list[NDArray], t: NDArray, max_value: float, curve: ResponseCurve,
                 low: float | None, high: float) -> HDR:
    """The bracket through ``curve``: the weighted mean of ``E(z) / t`` (module docstring)."""
    lo, hi = _levels(max_value, low, high)
    top = int(round(max_value))
    exposure, slope = curve.tables(max_value)
    v = np.arange(top + 1, dtype=np.float64)
    span = TAPER * max_value
    taper = np.clip((v - lo) / span, 0.0, 1.0) * np.clip((hi - v) / span, 0.0, 1.0)
    weight = taper / np.maximum(slope, 1e-300) ** 2
    shape = arrays[0].shape
    flags = _Flags(shape, lo, hi)
    num, wsum = np.zeros(shape), np.zeros(shape)
    ns_e, ns_t = np.zeros(shape), np.zeros(shape)
    for a, ti in zip(arrays, t, strict=True):
        z = np.clip(np.rint(a), 0, top).astype(np.intp)
        sat, good = flags.add(a)
        w = np.where(good, weight[z], 0.0)
        e = exposure[z]
        num += w * (e / ti)
        wsum += w
        ns_e += np.where(sat, 0.0, e)
        ns_t += np.where(sat, 0.0, ti)
    k = int(np.argmin(t))
    shortest = exposure[np.clip(np.rint(arrays[k]), 0, top).astype(np.intp)] / t[k]
    return _finish(flags, num, wsum, ns_e, ns_t, shortest)


def merge_files(
    files: Sequence[tuple[str | os.PathLike[str], float | None]],
    channel: Literal["mean", "r", "g", "b"] = "mean",
    *,
    response: Response | ResponseCurve = "auto",
    shape: tuple[int, int] | None = None,
) -> HDR:
    """Read the files of one camera of a shot and merge them into radiance.

    Parameters
    ----------
    files : sequence of (path, time or None)
        As given by :meth:`scatterscan.io.scan.Scan.shot_files`; a single file may
        have no time (taken as 1 s).
    channel, shape
        Passed to :func:`scatterscan.io.imageio.read_image`.
    response : {"auto", "linear", "nonlinear"} or ResponseCurve
        Passed to :func:`~scatterscan.io.imageio.read_image`; a curve
        (:meth:`scatterscan.io.scan.Scan.camera_response`) makes integer files
        non-linear camera output merged through it, and refuses other files.

    Returns
    -------
    HDR

    Raises
    ------
    scatterscan.io.imageio.ImageError
        A file is missing or unreadable.
    HDRError
        Mixed file kinds, missing times in a bracket, a single non-linear file without
        a curve, a curve given for floating-point or RAW files, or a bracket whose
        response cannot be recovered.
    """
    if not files:
        raise HDRError("no image files")
    curve = response if isinstance(response, ResponseCurve) else None
    mode = "nonlinear" if curve is not None else response
    imgs: list[Image] = [read_image(p, channel, response=mode, shape=shape) for p, _ in files]
    times = [tm for _, tm in files]
    if len(files) == 1 and times[0] is None:
        times = [1.0]
    if any(tm is None for tm in times):
        raise HDRError("every file of an exposure bracket needs an exposure time")
    kinds = {(im.linear, im.bit_depth) for im in imgs}
    if len(kinds) != 1:
        raise HDRError(f"bracket mixes file kinds (linear, bits): {sorted(kinds, key=str)}")
    first = imgs[0]
    where = os.fspath(files[0][0])
    if curve is not None and first.linear:
        kind = "floating-point" if first.bit_depth is None else "camera RAW (linear)"
        raise HDRError(f"{where}: the camera's response curve applies to 8/16-bit camera output, "
                       f"not to {kind} files")
    if not first.linear and curve is None and len(imgs) == 1:
        raise HDRError(
            f"{where}: {first.bit_depth}-bit camera output needs an exposure bracket, "
            "a calibrated response curve (scatterscan calibrate response) or response = 'linear'"
        )
    # the arrays were read here: a single float exposure needs no copy
    return merge_bracket(
        [im.data for im in imgs], [float(x) for x in times], first.linear, first.max_value,
        copy=False, curve=curve,
    )


def as_radiance(image: ArrayLike) -> np.ndarray:
    """A radiance image's array, float32 (an :class:`HDR`'s) or float64 as it is, else as
    float64: a full-size float32 image is not copied into a float64 one (twice its
    memory). Code that takes it promotes each value it reads to float64 (exact), so a
    float32 image gives the results of its float64 copy."""
    a = np.asarray(image)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


def clip_radiance(rad: np.ndarray) -> tuple[np.ndarray, int, float, float, int]:
    """``max(rad, 0)`` in place (float32), and of the float32 radiance ``rad`` (an
    :class:`HDR`'s) before it: the count of non-finite values, ``min(rad.min(), 0)``,
    ``max(rad.max(), 0)`` and the count of negative values (the last three meaningful
    only when all are finite). One branch-free pass on the bit patterns. ``rad`` is
    copied first when it is not a writeable C-contiguous array.

    Raises
    ------
    TypeError
        ``rad`` is not float32.
    """
    if rad.dtype != np.float32:
        raise TypeError(f"radiance must be float32 (an HDR's), got {rad.dtype}")
    if not (rad.flags.c_contiguous and rad.flags.writeable):
        rad = np.array(rad, np.float32, order="C")
    # in place: no new full-size array (a float64 copy would take twice the image's memory
    # and 0.25 s of page faults per 4948 x 3280 image on the development VM, whose freed
    # memory goes back to the host: docs/performance.md)
    bad, neg_mag, pos_mag, neg = _clip_float32(rad, rad.view(np.uint32), rad)
    mags = np.array([neg_mag, pos_mag], np.uint32).view(np.float32).astype(np.float64)
    return rad, int(bad), -float(mags[0]), float(mags[1]), int(neg)


@nb.njit(cache=True, nogil=True)
def _clip_float32(rad: np.ndarray, bits: np.ndarray, out: np.ndarray):  # pragma: no cover - compiled
    """:func:`clip_radiance` of float32 values (``bits``: their uint32 view) into
    ``out`` of the same shape (``rad`` itself: in place; each value is read before it is
    written): the counts, and the largest magnitude of the
    negative and of the positive values as float32 bit patterns (for non-negative floats
    the bits order as the values)."""
    h, w = rad.shape
    bad, neg, lo, top = 0, 0, 0, 0
    for r in range(h):
        row, orow, brow = rad[r], out[r], bits[r]
        nb_, nn, rt, rl = 0, 0, 0, 0
        for c in range(w):
            u = brow[c]
            mag = u & 0x7FFFFFFF
            sign = u >> 31
            nb_ += mag >= 0x7F800000  # inf or NaN
            nn += sign & (mag != 0)  # negative (not -0)
            rt = max(rt, mag * (1 - sign))
            rl = max(rl, mag * sign)
            x = np.float64(row[c])
            orow[c] = x if x > 0.0 else 0.0  # as np.maximum(x, 0.0): +0 for -0
        bad += nb_
        neg += nn
        top = max(top, rt)
        lo = max(lo, rl)
    return bad, lo, top, neg

