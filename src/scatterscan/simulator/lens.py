"""The camera lens between the rendered radiance and the sensor: its point-spread function.

A scene camera's ``psf`` (``docs/scenes.md``) spreads the radiance that reaches the lens
by :func:`scatterscan.physics.psf.convolve`, the same PSF model that the reconstruction
removes (``docs/lens-psf.md``). Light sent beyond the frame is lost and none comes in
from beyond it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..io.scan import PSFSpec
from ..physics.psf import PSF, convolve

__all__ = ["through_lens"]


def through_lens(radiance: NDArray, psf: PSFSpec | None) -> NDArray[np.float32]:
    """``radiance`` (H, W) as the lens ``psf`` images it, float32; unchanged without one."""
    if psf is None:
        return radiance
    return convolve(np.asarray(radiance, np.float64), PSF(**psf.model_dump())).astype(np.float32)
