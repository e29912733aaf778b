"""A shot's images: every camera's files merged into linear radiance, checked.

:func:`load_shot_images` reads the files of one shot (one thread per camera), merges a
bracket into an HDR (:mod:`scatterscan.io.hdr`), clips the radiance at 0 in place (the
stages read the HDR's own float32 array, never a float64 copy: ``docs/performance.md``)
and refuses an image that is dark, negative or not finite, naming its file. A camera
whose manifest entry has a lens ``psf`` gets the PSF's tail removed from its radiance
(:func:`correct_glare`), before any other stage sees it (``docs/lens-psf.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import ShotError
from ..geometry.camera import Camera
from ..io.hdr import HDR, HDRError, clip_radiance, merge_files
from ..io.imageio import ImageError
from ..io.scan import CameraSpec, Scan
from ..physics.psf import PSF, remove_tail
from ..threads import per_camera_or_raise

__all__ = ["ShotImages", "camera_psf", "camera_radiance", "correct_glare", "load_shot_images"]

#: Pixels of the regular subsample whose 99.9th percentile is the image's level for the
#: dark and negative checks (a full sort of a 16 Mpx image takes a second).
LEVEL_SAMPLE = 1_000_000
#: An image is refused as negative when its lowest radiance is below this fraction of
#: its level, or when more than this fraction of its pixels are negative.
NEGATIVE_FRACTION = 0.01


@dataclass(frozen=True)
class ShotImages:
    """A shot's radiance in every camera that has an image.

    Attributes
    ----------
    cameras : dict
        ``name -> Camera`` of every camera of the scan (refracted through the walls unless
        the reconstruction assumes straight rays).
    radiance : dict
        ``name -> (H, W) float32`` linear radiance, clipped at 0.
    saturated : dict
        ``name -> (H, W) bool``: pixels saturated in every exposure.
    """

    cameras: dict[str, Camera]
    radiance: dict[str, NDArray[np.float32]]
    saturated: dict[str, NDArray[np.bool_]]


def camera_radiance(scan: Scan, files: list[tuple[Path, float | None]], cam: Camera) -> HDR:
    """Merge one camera's files of a shot (``Scan.shot_files(...)[cam.name]``) into an HDR,
    with the camera's channel and response, checking the image size.

    Raises
    ------
    ImageError, HDRError
    """
    spec = scan.camera_spec(cam.name)
    return merge_files(files, spec.channel, response=scan.camera_response(cam.name),
                       shape=(cam.height, cam.width))


def camera_psf(spec: CameraSpec) -> PSF | None:
    """The lens PSF of a camera's manifest entry (``[[cameras]] psf``), or None."""
    return None if spec.psf is None else PSF(**spec.psf.model_dump())


def correct_glare(radiance: NDArray[np.float32], psf: PSF | None) -> NDArray[np.float32]:
    """The radiance without the lens's glare: the PSF's tail removed
    (:func:`scatterscan.physics.psf.remove_tail`), clipped at 0 again (the glare removed
    from a dark pixel may exceed its noisy value); ``radiance`` itself without a tail."""
    if psf is None or not psf.has_tail:
        return radiance
    out = remove_tail(radiance, psf).astype(np.float32)
    return np.maximum(out, 0.0, out=out)


def _checked(hdr: HDR, where: str) -> NDArray[np.float32]:
    """The HDR's radiance clipped at 0 in place, after the checks (``where``: its file)."""
    rad = hdr.radiance
    sub = rad.reshape(-1)[:: max(1, rad.size // LEVEL_SAMPLE)].astype(np.float64)
    img, n_bad, lo, top, n_neg = clip_radiance(rad)
    if n_bad:
        raise ShotError("bad_image", f"{where}: NaN or infinite radiance")
    hi = float(np.percentile(sub, 99.9))
    if hi <= 0 or top <= 0:
        raise ShotError("dark_image", f"{where}: the image is dark (no light)")
    if lo < -NEGATIVE_FRACTION * hi or n_neg / rad.size > NEGATIVE_FRACTION:
        raise ShotError("bad_image", f"{where}: negative radiance")
    return img


def load_shot_images(scan: Scan, shot_id: str, refraction: bool = True) -> ShotImages:
    """Every camera's radiance of shot ``shot_id`` (see the module docstring).

    Raises
    ------
    ShotError
        ``bad_image`` (unreadable, not finite, negative, or no image at all) or
        ``dark_image``; the first camera's problem, in the cameras' order.
    """
    cams = {c.name: c for c in scan.cameras(refraction)}
    files = scan.shot_files(shot_id)

    def load(name: str) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        try:
            hdr = camera_radiance(scan, files[name], cams[name])
        except (ImageError, HDRError) as e:
            raise ShotError("bad_image", str(e)) from None
        img = _checked(hdr, files[name][0][0].name)
        return correct_glare(img, camera_psf(scan.camera_spec(name))), np.asarray(hdr.saturated, bool)

    names = [n for n in cams if n in files]
    done = per_camera_or_raise(load, names)
    if not done:
        raise ShotError("bad_image", f"shot {shot_id}: no image for any camera")
    return ShotImages(cams, {n: r[0] for n, r in done.items()}, {n: r[1] for n, r in done.items()})
