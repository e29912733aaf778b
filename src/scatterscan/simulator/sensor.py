"""Camera sensor: exposure, photon and read noise, saturation, response curve.

Radiance ``L`` (W/(mm^2 sr) per the scene's beam power) becomes electrons
``e = Poisson(G L t) + Normal(0, read_noise)`` for an exposure of ``t`` seconds
(``G`` electrons per unit radiance per second), clipped at the full well.

* Float HDR output: ``max(e, 0) / (G t)``, radiance units again (no saturation), as the
  Mitsuba sample (``shared/samples``) does.
* Exposure brackets: the fraction of the well ``x = e / full_well`` through the
  response (:func:`tone_curve`) and quantised; saturated pixels stay at the top code.
  Responses: ``linear`` (16-bit linear), ``gamma`` (``x^(1/2.2)``, a camera's tone
  curve) and ``film``, an S curve in log exposure with a toe and a shoulder,
  ``y = (1 + k) x^p / (x^p + k)`` (``p = film_contrast``, ``k = film_shoulder``): for small
  ``x`` it rises as ``x^p`` (p > 1: a toe that compresses the shadows), and it bends
  over toward ``1 + k`` before the well is full (the shoulder); ``y(1) = 1``.
* A static, textured, well-lit calibration target (:func:`calibration_radiance`) and
  its bracket (:func:`calibration_bracket`, :func:`write_calibration_bracket`): what
  ``scatterscan calibrate response`` recovers a camera's response from.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from ..io.imageio import write_uint_tiff
from .scene import SensorSpec

__all__ = [
    "GAMMA",
    "auto_gain",
    "calibration_bracket",
    "calibration_radiance",
    "expose_bracket",
    "expose_float",
    "inverse_tone_curve",
    "tone_curve",
    "write_calibration_bracket",
]

#: the exponent of the ``gamma`` response, ``y = x^(1/GAMMA)`` (sRGB-like cameras)
GAMMA = 2.2


def _electrons(radiance, gain, time, read_noise, rng, noise: bool):
    mean = np.maximum(np.asarray(radiance, np.float64), 0.0) * gain * time
    if not noise:
        return mean
    e = rng.poisson(mean).astype(np.float64)
    if read_noise > 0:
        e += rng.normal(0.0, read_noise, size=e.shape)
    return e


def expose_float(radiance, spec: SensorSpec, rng: np.random.Generator, noise: bool = True,
                 gain: float | None = None):
    """Float HDR image in radiance units (``e / (G t)``), float32."""
    G = spec.gain if gain is None else gain
    e = np.maximum(_electrons(radiance, G, spec.exposure, spec.read_noise, rng, noise), 0.0)
    return (e / (G * spec.exposure)).astype(np.float32)


def expose_bracket(radiance, spec: SensorSpec, rng: np.random.Generator, gain: float,
                   noise: bool = True) -> list[tuple[float, np.ndarray]]:
    """Integer images of an exposure bracket: list of ``(time, uint8/uint16 array)``."""
    top = 2**spec.bits - 1
    out = []
    for t in spec.bracket:
        e = _electrons(radiance, gain, t, spec.read_noise, rng, noise)
        x = tone_curve(np.clip(e / spec.full_well, 0.0, 1.0), spec)
        q = np.round(x * top).astype(np.uint16 if spec.bits == 16 else np.uint8)
        out.append((float(t), q))
    return out


def auto_gain(peak_radiance: float, spec: SensorSpec) -> float:
    """Bracket gain (e-/radiance/s) so that ``peak_radiance`` fills half the well at the shortest time."""
    return 0.5 * spec.full_well / (max(peak_radiance, 1e-30) * min(spec.bracket))


def tone_curve(x, spec: SensorSpec) -> np.ndarray:
    """The response: the fraction of the well ``x`` in ``[0, 1]`` -> output in ``[0, 1]``."""
    x = np.asarray(x, dtype=np.float64)
    if spec.response == "gamma":
        return x ** (1 / GAMMA)
    if spec.response == "film":
        p, k = spec.film_contrast, spec.film_shoulder
        xp = x**p
        return (1.0 + k) * xp / (xp + k)
    return x


def inverse_tone_curve(y, spec: SensorSpec) -> np.ndarray:
    """The inverse of :func:`tone_curve`: output in ``[0, 1]`` -> fraction of the well."""
    y = np.asarray(y, dtype=np.float64)
    if spec.response == "gamma":
        return y**GAMMA
    if spec.response == "film":
        p, k = spec.film_contrast, spec.film_shoulder
        return (k * y / (1.0 + k - y)) ** (1.0 / p)
    return y


def calibration_radiance(shape: tuple[int, int], rng: np.random.Generator, decades: float = 5.0,
                         blur_px: float = 1.5) -> np.ndarray:
    """A static textured target: radiance spread evenly in log over ``decades`` decades,
    brightest 1 (relative units), in blobs of about ``blur_px`` pixels (a printed texture
    under bright, even light)."""
    noise = gaussian_filter(rng.standard_normal(shape), blur_px)
    rank = np.argsort(np.argsort(noise, axis=None)).reshape(shape)
    u = (rank + 0.5) / rank.size  # uniform on (0, 1)
    return 10.0 ** (decades * (u - 1.0))


def calibration_bracket(spec: SensorSpec, shape: tuple[int, int], rng: np.random.Generator,
                        noise: bool = True, decades: float = 5.0) -> list[tuple[float, np.ndarray]]:
    """The bracket ``spec.bracket`` of :func:`calibration_radiance` through the sensor: the
    brightest texels fill the well twice over in the shortest exposure (saturated in every
    exposure), the darkest reach ``2 * 10^-decades`` of it."""
    rad = calibration_radiance(shape, rng, decades)
    gain = 2.0 * spec.full_well / min(spec.bracket)
    return expose_bracket(rad, spec, rng, gain, noise)


def write_calibration_bracket(folder: str | Path, spec: SensorSpec, shape: tuple[int, int],
                              seed: int = 0, prefix: str = "calibration",
                              decades: float = 5.0) -> list[tuple[Path, float]]:
    """Write :func:`calibration_bracket` as ``folder/PREFIX_<t>s.tif`` files (``spec.bits``).

    Returns
    -------
    list of (Path, float)
        The files and their exposure times, shortest first.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for t, q in calibration_bracket(spec, shape, np.random.default_rng(seed), decades=decades):
        out.append((write_uint_tiff(folder / f"{prefix}_{t:g}s.tif", q, spec.bits), t))
    return sorted(out, key=lambda ft: ft[1])
