"""The point's uncertainty: what moves it, in parts, and their 3 x 3 covariance.

A point estimated on a beam moves for four reasons (``docs/uncertainty.md``):

* **statistical**: photon noise, the width of the fit's loss along the beam
  (``Estimate.sigma_mm`` as the estimator gives it, with its calibration factor and floor);
* **model**: light the model lacks or gets wrong moves the point further; the images say
  how much through the spread of their regions' minima beyond their noise
  (:mod:`scatterscan.estimate.fit.consistency`, ``tau``), scaled by :data:`MODEL_FACTOR`;
* **beam**: where the beam passes the point, from the trails' line fits
  (:func:`scatterscan.beam.line.lateral_covariance`), across the beam;
* **calibration**: the cameras' (and the wall's) parameter covariance, where the scan
  carries one.

The along-beam parts add in quadrature on the beam's direction ``b``; the beam's and the
calibration's are full 3 x 3 covariances. The point's ``sigma_mm`` is the square root of
the covariance's trace: the RMS of its 3D error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MODEL_FACTOR", "SUSPECT", "SUSPECT_P", "PointUncertainty", "combine", "isotropic"]

#: Factor on the regions' between-region spread ``tau`` that makes it the point's model
#: error (``benchmarks/bench_uncertainty.py``, set on the calibration half of the sets).
MODEL_FACTOR = 1.0

#: A point is ``suspect`` where its image's regions disagree about it at this significance:
#: the probability that regions which the model explains scatter as far as they do is
#: below 0.1 % (``Q`` against a chi-square of ``R - 1`` degrees of freedom,
#: :mod:`scatterscan.estimate.fit.consistency`).
SUSPECT_P = 1e-3
#: The reason of a ``suspect`` status.
SUSPECT = ("the image's regions disagree about the point beyond their noise (p = {p:.1e}): light or "
           "shadow the forward model lacks (light scattered again, reflected by other surfaces, a lens's "
           "glare, another BRDF)")


@dataclass(frozen=True)
class PointUncertainty:
    """A point's 1-sigma parts (mm) and its covariance (mm^2).

    Attributes
    ----------
    stat_mm, model_mm : float
        Along the beam: the statistical width and the model term.
    beam_mm, calibration_mm : float
        The square roots of the traces of the beam's and the calibration's covariances.
    covariance : (3, 3) ndarray
        All parts together.
    """

    stat_mm: float
    model_mm: float
    beam_mm: float
    calibration_mm: float
    covariance: NDArray[np.float64]

    @property
    def sigma_mm(self) -> float:
        """The RMS of the 3D error: ``sqrt(trace(covariance))``."""
        return float(np.sqrt(max(float(np.trace(self.covariance)), 0.0)))

    @property
    def along_mm(self) -> float:
        """The along-beam parts alone: ``hypot(stat, model)``."""
        return float(np.hypot(self.stat_mm, self.model_mm))

    def columns(self) -> dict[str, float]:
        """``points.csv``'s columns of the parts."""
        return {"sigma_stat_mm": self.stat_mm, "sigma_model_mm": self.model_mm,
                "sigma_beam_mm": self.beam_mm, "sigma_cal_mm": self.calibration_mm}

    def covariance_columns(self) -> dict[str, float]:
        """The covariance's six entries (``points.ply``'s ``cov_xx`` ... ``cov_zz``)."""
        c = self.covariance
        return {"cov_xx": float(c[0, 0]), "cov_xy": float(c[0, 1]), "cov_xz": float(c[0, 2]),
                "cov_yy": float(c[1, 1]), "cov_yz": float(c[1, 2]), "cov_zz": float(c[2, 2])}


def combine(direction: NDArray, stat_mm: float, tau_mm: float = 0.0,
            beam_cov: NDArray | None = None, calibration_cov: NDArray | None = None) -> PointUncertainty:
    """The parts of a point's uncertainty and their covariance (module docstring).

    A NaN statistical width (the fit's minimum at the end of its search) makes the
    covariance NaN: the point's uncertainty is unknown.
    """
    b = np.asarray(direction, float)
    b = b / np.linalg.norm(b)
    model = MODEL_FACTOR * float(tau_mm) if np.isfinite(tau_mm) else 0.0
    beam = np.zeros((3, 3)) if beam_cov is None else np.asarray(beam_cov, float)
    cal = np.zeros((3, 3)) if calibration_cov is None else np.asarray(calibration_cov, float)
    along = stat_mm**2 + model**2
    cov = along * np.outer(b, b) + beam + cal
    return PointUncertainty(float(stat_mm), model, float(np.sqrt(max(np.trace(beam), 0.0))),
                            float(np.sqrt(max(np.trace(cal), 0.0))), cov)


def isotropic(sigma_mm: float) -> PointUncertainty:
    """An uncertainty of RMS ``sigma_mm`` spread evenly in 3D (a mirror's trail crossing,
    whose error is not along a beam)."""
    return PointUncertainty(float(sigma_mm), 0.0, 0.0, 0.0, np.eye(3) * float(sigma_mm) ** 2 / 3.0)
