"""The point's uncertainty: what moves it, in parts, and their 3 x 3 covariance.

A point estimated on a beam moves for three reasons that the shot itself measures
(``docs/estimator-fit.md``, "The model term and the parts"):

* **statistical**: photon noise, the width of the fit's loss along the beam
  (``Estimate.sigma_mm`` as the estimator gives it, with its calibration factor and floor);
* **model**: light the model lacks or gets wrong moves the point further; the images say
  how much through the spread of their regions' minima beyond their noise
  (:mod:`scatterscan.estimate.fit.consistency`): what it adds to the pooled minimum's
  standard error (random effects over fixed effects, ``RegionCheck.model_mm``);
* **beam**: where the beam passes the point, from the trails' line fits
  (:func:`scatterscan.beam.line.lateral_covariance`), across the beam;
* **calibration**: where the scan carries the covariance of its cameras' and tank's
  calibrated parameters (``calibration.toml``), what it moves the point by
  (:func:`calibration_covariance`).

The first two lie along the beam's direction ``b`` and add in quadrature; the beam's and
the calibration's parts are 3 x 3 covariances (the beam's across the beam). The point's
``sigma_mm`` (``points.csv``) is the total along the beam, ``sqrt(b^T C b)`` of the
covariance ``C`` of all parts, which goes to ``points.ply``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.camera import Camera
from ..geometry.camera_params import apply_camera_change, apply_tank_change
from ..geometry.lines import closest_point_to_lines

__all__ = ["SUSPECT", "SUSPECT_P", "PointUncertainty", "calibration_covariance", "combine",
           "isotropic", "suspect"]

#: The regions' disagreement is significant below this p-value: regions that the model
#: explains scatter as far as they do in fewer than 0.1 % of shots (``Q`` against a
#: chi-square of ``R - 1`` degrees of freedom, :mod:`scatterscan.estimate.fit.consistency`).
SUSPECT_P = 1e-3
#: The reason of a ``suspect`` status.
SUSPECT = ("the image's regions disagree about the point beyond their noise (p = {p:.1e}) and by more than a "
           "pixel of the beam's image (spread {tau:.3f} mm, a pixel {pixel:.3f} mm): light or shadow the "
           "forward model lacks (light reflected by other surfaces, a lens's glare, another BRDF, ...)")


def suspect(p_value: float | None, tau_mm: float | None, pixel_mm: float | None) -> bool:
    """Whether the images disagree about the point beyond what it can be trusted with: the
    regions' disagreement is significant (``p < SUSPECT_P``) and they put the point more
    than one pixel of the beam's image apart (``tau > pixel``), the scale the images
    resolve; a smaller, significant spread only widens ``sigma_mm`` (its model term)."""
    if p_value is None or tau_mm is None or not p_value < SUSPECT_P:
        return False
    return bool(tau_mm > (pixel_mm or 0.0))


@dataclass(frozen=True)
class PointUncertainty:
    """A point's 1-sigma parts (mm) and its covariance (mm^2).

    Attributes
    ----------
    stat_mm, model_mm : float
        Along the beam: the statistical width and the model term.
    beam_mm : float
        The square root of the trace of the beam's covariance.
    calibration_mm : float or None
        The square root of the trace of the calibration's covariance; None where the scan
        has none.
    covariance : (3, 3) ndarray
        All parts together.
    direction : (3,) ndarray, optional
        The beam's unit direction; None: no beam (a mirror's crossing).
    """

    stat_mm: float
    model_mm: float
    beam_mm: float
    covariance: NDArray[np.float64]
    calibration_mm: float | None = None
    direction: NDArray[np.float64] | None = None

    @property
    def sigma_mm(self) -> float:
        """``points.csv``'s ``sigma_mm``: the total along the beam, ``sqrt(b^T C b)`` (the
        statistical and model parts and the calibration's share along the beam); without
        a beam, the statistical width."""
        if self.direction is None:
            return float(self.stat_mm)
        return float(np.sqrt(max(float(self.direction @ self.covariance @ self.direction), 0.0)))

    @property
    def rms_mm(self) -> float:
        """The RMS of the 3D error, all parts: ``sqrt(trace(covariance))``."""
        return float(np.sqrt(max(float(np.trace(self.covariance)), 0.0)))

    def columns(self) -> dict[str, float]:
        """``points.csv``'s columns of the parts."""
        out = {"sigma_stat_mm": self.stat_mm, "sigma_model_mm": self.model_mm, "sigma_beam_mm": self.beam_mm}
        if self.calibration_mm is not None:
            out["sigma_cal_mm"] = self.calibration_mm
        return out

    def covariance_columns(self) -> dict[str, float]:
        """The covariance's six entries (``points.ply``'s ``cov_xx`` ... ``cov_zz``)."""
        c = self.covariance
        return {"cov_xx": float(c[0, 0]), "cov_xy": float(c[0, 1]), "cov_xz": float(c[0, 2]),
                "cov_yy": float(c[1, 1]), "cov_yz": float(c[1, 2]), "cov_zz": float(c[2, 2])}


def combine(direction: NDArray, stat_mm: float, model_mm: float = 0.0,
            beam_cov: NDArray | None = None, calibration_cov: NDArray | None = None) -> PointUncertainty:
    """The parts of a point's uncertainty and their covariance (module docstring).

    A NaN statistical width (the fit's minimum at the end of its search) makes the
    covariance NaN: the point's uncertainty is unknown.
    """
    b = np.asarray(direction, float)
    b = b / np.linalg.norm(b)
    model = float(model_mm) if np.isfinite(model_mm) else 0.0
    beam = np.zeros((3, 3)) if beam_cov is None else np.asarray(beam_cov, float)
    along = stat_mm**2 + model**2
    cov = along * np.outer(b, b) + beam
    cal = None
    if calibration_cov is not None:
        c = np.asarray(calibration_cov, float)
        cov = cov + c
        cal = float(np.sqrt(max(np.trace(c), 0.0)))
    return PointUncertainty(float(stat_mm), model, float(np.sqrt(max(np.trace(beam), 0.0))), cov, cal, b)


def isotropic(sigma_mm: float) -> PointUncertainty:
    """An uncertainty of RMS ``sigma_mm`` spread evenly in 3D (a mirror's trail crossing,
    whose error is not along a beam)."""
    return PointUncertainty(float(sigma_mm), 0.0, 0.0, np.eye(3) * float(sigma_mm) ** 2 / 3.0)


def _triangulated(cameras: Sequence[Camera], uv: Sequence[NDArray]) -> NDArray[np.float64]:
    """The point nearest (least squares) to the cameras' rays through ``uv``."""
    rays = [cam.rays(np.asarray(p, float).reshape(1, 2)) for cam, p in zip(cameras, uv, strict=True)]
    return closest_point_to_lines([o[0] for o, _ in rays], [d[0] for _, d in rays])


def _changed(cam: Camera, name: str, value: float) -> Camera:
    """``cam`` with one calibration parameter changed: its own (``fx``, ``rx``, ...) or the
    tank's (``tank.<name>``, :func:`~scatterscan.geometry.camera_params.apply_tank_change`)."""
    if name.startswith("tank."):
        return apply_tank_change(cam, name[len("tank."):], value)
    return apply_camera_change(cam, [name], [value])


def calibration_covariance(cameras: Sequence[Camera], parameters: Sequence[str], covariance: ArrayLike,
                           point: ArrayLike) -> NDArray[np.float64]:
    """The 3 x 3 covariance (mm^2) that the calibration's parameter covariance gives the point.

    What a shot measures is where the point lies in each image; the point is where the
    cameras' rays through those pixels meet. A calibration error moves the rays and so
    the point: to first order ``J C J^T``, with ``C`` the parameters' covariance and each
    column of ``J`` the move of the triangulated point per unit of one parameter (central
    differences of +-1 sigma). ``parameters`` are ``calibration.toml``'s names
    (``<camera>.<name>``, ``tank.<name>``: :mod:`scatterscan.geometry.camera_params`);
    those of cameras not in ``cameras`` are left out.
    """
    P = np.asarray(point, float).reshape(3)
    C = np.asarray(covariance, float)
    cams = list(cameras)
    uv = [c.project(P) for c in cams]
    names = {c.name: i for i, c in enumerate(cams)}
    keep, cols = [], []
    for j, full in enumerate(parameters):
        owner, _, name = full.partition(".")
        if owner != "tank" and owner not in names:
            continue
        h = float(np.sqrt(max(C[j, j], 0.0)))
        if h == 0.0:
            continue
        moved = []
        for sign in (1.0, -1.0):
            if owner == "tank":
                trial = [_changed(c, full, sign * h) for c in cams]
            else:
                trial = [(_changed(c, name, sign * h) if c.name == owner else c) for c in cams]
            moved.append(_triangulated(trial, uv))
        keep.append(j)
        cols.append((moved[0] - moved[1]) / (2.0 * h))
    if not keep:
        return np.zeros((3, 3))
    J = np.stack(cols, axis=1)
    return J @ C[np.ix_(keep, keep)] @ J.T
