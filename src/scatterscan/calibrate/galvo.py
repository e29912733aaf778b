"""A two-mirror galvanometer scanner: mirror angles -> beam, fitted on calibration shots.

Model (galvo frame, mm, angles in degrees)
-------------------------------------------
* The laser arrives along the galvo frame's ``+x`` axis and meets mirror 1 at the
  origin. Mirror 1 turns about ``z``; its normal is
  ``n1 = Rz(phi1) [-1, 1, 0] / sqrt 2`` (at ``phi1 = 0`` it sends the beam along ``+y``).
* Mirror 2 turns about the line ``(0, e, 0) + s x`` (parallel to the incoming laser,
  ``e`` mm from mirror 1); its normal is ``n2 = Rx(phi2) [0, -1, 1] / sqrt 2`` (at
  ``phi2 = 0`` it sends the beam along ``+z``).
* The beam leaves from the point where it meets mirror 2's plane, in the direction
  reflected twice. Mechanical angles come from the commanded ones (degrees, volts
  or steps) by ``phi_i = k_i theta_i + o_i``.
* The galvo frame sits in the world by ``X_world = R X_galvo + T``.

Eleven parameters: the pose ``R`` (rotation vector, 3) and ``T`` (3), the mirror
distance ``e``, the scales ``k1, k2`` and offsets ``o1, o2``. They are fitted with
:func:`scipy.optimize.least_squares` to shots whose beams are known (from two
views, :mod:`scatterscan.calibrate.beam`): the residuals are the perpendicular
offsets of the model beam from two points of each measured beam, ``span_mm`` apart
(mm), and the difference of the unit directions times ``span_mm / 20`` (so a beam
and its reverse differ). The fit starts from several orientations (the model's beam at the mean
angles aligned with the nearest measured beam, turned about it in 45° steps, both
signs of each scale) and keeps the best, so no initial guess is needed. Use shots
that span the angle range in both mirrors (a 3 x 3 grid or more).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from ..geometry.lines import Line3D, closest_point_to_lines, closest_points
from ..geometry.primitives import box_intervals
from .csvfile import number, read_csv
from .errors import CalibrationError

__all__ = ["GalvoModel", "GalvoFit", "PARAMETERS", "fit_galvo", "fit_table", "laser_covariances", "read_covariance",
           "sweep_lasers", "read_galvo_shots", "read_angles", "beam_angle_deg", "line_gap_mm"]

_S2 = 1.0 / math.sqrt(2.0)

#: The names of :meth:`GalvoModel.vector`'s entries, in order
PARAMETERS = ("rvec_x", "rvec_y", "rvec_z", "T_x", "T_y", "T_z", "mirror_distance_mm", "k1", "k2", "o1", "o2")
N_PARAMETERS = len(PARAMETERS)


@dataclass(frozen=True)
class GalvoModel:
    """Galvanometer parameters (see the module doc).

    Parameters
    ----------
    R : (3, 3) array_like
        Galvo frame to world rotation.
    T : (3,) array_like
        Galvo frame origin (mirror 1) in the world, mm.
    mirror_distance_mm : float
        ``e``: mirror 1 to mirror 2's axis, mm.
    scale : (2,) array_like
        ``k1, k2``: mechanical degrees per command unit.
    offset_deg : (2,) array_like
        ``o1, o2``: mechanical angle at command 0, degrees.
    """

    R: NDArray[np.float64]
    T: NDArray[np.float64]
    mirror_distance_mm: float
    scale: NDArray[np.float64]
    offset_deg: NDArray[np.float64]

    def __post_init__(self) -> None:
        for k, shape in (("R", (3, 3)), ("T", (3,)), ("scale", (2,)), ("offset_deg", (2,))):
            a = np.asarray(getattr(self, k), dtype=np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"galvo.{k}: must be {shape} finite numbers")
            object.__setattr__(self, k, a)
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ValueError("galvo.R: must be a rotation matrix")

    # ----------------------------------------------------------- the beam
    def beams(self, angles: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Beams for commanded angles.

        Parameters
        ----------
        angles : (N, 2) or (2,) array_like
            Commanded ``(theta1, theta2)``.

        Returns
        -------
        origins, directions : (N, 3) ndarray
            Where each beam leaves mirror 2 (world, mm) and its unit direction.
        """
        th = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        p2, d2 = _local_beams(th, self.mirror_distance_mm, self.scale, self.offset_deg)
        return p2 @ self.R.T + self.T, d2 @ self.R.T

    def to_dict(self) -> dict[str, Any]:
        """Plain values for TOML (``[galvo]`` table)."""
        return {"R": self.R.tolist(), "T": self.T.tolist(), "mirror_distance_mm": float(self.mirror_distance_mm),
                "scale": self.scale.tolist(), "offset_deg": self.offset_deg.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "galvo") -> GalvoModel:
        """Read :meth:`to_dict`'s table; errors name the key."""
        keys = {"R", "T", "mirror_distance_mm", "scale", "offset_deg"}
        for k in d:
            if k not in keys:
                raise CalibrationError(f"{where}.{k}: unknown key")
        for k in sorted(keys):
            if k not in d:
                raise CalibrationError(f"{where}.{k}: missing required key")
        try:
            return cls(np.asarray(d["R"], float), np.asarray(d["T"], float), float(d["mirror_distance_mm"]),
                       np.asarray(d["scale"], float), np.asarray(d["offset_deg"], float))
        except (TypeError, ValueError) as e:
            msg = str(e)
            raise CalibrationError(msg if msg.startswith("galvo.") else f"{where}: {msg}") from None

    # -------------------------------------------------------- parameters
    def vector(self) -> NDArray[np.float64]:
        """The 11 fitted parameters ``[rvec(3), T(3), e, k1, k2, o1, o2]``."""
        rv = cv2.Rodrigues(self.R)[0].reshape(3)
        return np.concatenate([rv, self.T, [self.mirror_distance_mm], self.scale, self.offset_deg])

    @classmethod
    def from_vector(cls, p: ArrayLike) -> GalvoModel:
        """Inverse of :meth:`vector`."""
        p = np.asarray(p, dtype=np.float64)
        R = cv2.Rodrigues(p[:3].reshape(3, 1))[0]
        return cls(R, p[3:6], float(p[6]), p[7:9], p[9:11])


def _local_beams(th: NDArray[np.float64], e: float, k: NDArray[np.float64], o: NDArray[np.float64]):
    phi = np.radians(th * k + o)
    c1, s1 = np.cos(phi[:, 0]), np.sin(phi[:, 0])
    c2, s2 = np.cos(phi[:, 1]), np.sin(phi[:, 1])
    z = np.zeros_like(c1)
    # n1 = Rz(phi1) (-1, 1, 0)/sqrt2 ; n2 = Rx(phi2) (0, -1, 1)/sqrt2
    n1 = np.stack([(-c1 - s1) * _S2, (-s1 + c1) * _S2, z], axis=-1)
    n2 = np.stack([z, (-c2 - s2) * _S2, (-s2 + c2) * _S2], axis=-1)
    l_in = np.array([1.0, 0.0, 0.0])
    d1 = l_in - 2.0 * (n1 @ l_in)[:, None] * n1
    a2 = np.array([0.0, e, 0.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n2 @ a2) / np.sum(n2 * d1, axis=-1)
    p2 = s[:, None] * d1
    d2 = d1 - 2.0 * np.sum(d1 * n2, axis=-1)[:, None] * n2
    return p2, d2 / np.linalg.norm(d2, axis=-1, keepdims=True)


@dataclass
class GalvoFit:
    """A fitted galvo and its residuals.

    Attributes
    ----------
    model : GalvoModel
    rms_mm : float
        RMS perpendicular offset of the model beams at the residual points, mm.
    angle_rms_deg : float
        RMS angle between model and measured beam directions, degrees.
    per_shot_mm : ndarray
        RMS offset per shot, mm.
    cost : float
        Final least-squares cost.
    covariance : (11, 11) ndarray
        The covariance of ``model.vector()``, the fit linearised at its result, with each
        measured beam's errors of point and direction measured from the residuals
        (:func:`_parameter_covariance`; NaN with no degree of freedom left).
    """

    model: GalvoModel
    rms_mm: float
    angle_rms_deg: float
    per_shot_mm: NDArray[np.float64]
    cost: float
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.full((N_PARAMETERS, N_PARAMETERS), np.nan))


def _rodrigues(rv: NDArray[np.float64]) -> NDArray[np.float64]:
    a = float(np.linalg.norm(rv))
    if a < 1e-15:
        return np.eye(3)
    k = rv / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx


def _residuals(p: NDArray[np.float64], th: NDArray[np.float64], qa: NDArray[np.float64],
               qb: NDArray[np.float64], w_dir: float) -> NDArray[np.float64]:
    R = _rodrigues(p[:3])
    lo, ld = _local_beams(th, float(p[6]), p[7:9], p[9:11])
    o, d = lo @ R.T + p[3:6], ld @ R.T
    out = []
    for q in (qa, qb):
        v = q - o
        out.append(v - np.sum(v * d, axis=-1, keepdims=True) * d)
    # the travel direction too (perpendicular offsets alone cannot tell a beam from its reverse)
    dm = (qb - qa) / np.linalg.norm(qb - qa, axis=-1, keepdims=True)
    out.append(w_dir * (d - dm))
    r = np.concatenate(out, axis=-1).ravel()
    return np.where(np.isfinite(r), r, 1e6)


def _rotation_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation taking unit ``a`` to unit ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return cv2.Rodrigues(axis * math.pi)[0]
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def fit_galvo(angles: ArrayLike, beams: Sequence[Line3D] | Sequence[tuple[ArrayLike, ArrayLike]], *,
              span_mm: float = 300.0, initial: GalvoModel | None = None,
              mirror_distance_mm: float = 10.0) -> GalvoFit:
    """Fit the galvo model to calibration shots with known beams.

    Parameters
    ----------
    angles : (N, 2) array_like
        Commanded angles of each shot.
    beams : sequence of Line3D or (point, direction)
        The measured beam of each shot; ``point`` should lie in the working volume
        (e.g. the tank), the residuals are taken ``span_mm / 2`` either side of it.
    span_mm : float
        Distance between the two residual points of each beam, mm.
    initial : GalvoModel, optional
        Start from this model only (no multi-start).
    mirror_distance_mm : float
        Starting ``e`` for the multi-start.

    Returns
    -------
    GalvoFit

    Raises
    ------
    CalibrationError
        Fewer than 4 shots, or shape mismatches.
    """
    th = np.asarray(angles, dtype=np.float64).reshape(-1, 2)
    lines = [b if isinstance(b, Line3D) else Line3D(np.asarray(b[0], float), np.asarray(b[1], float)) for b in beams]
    if len(lines) != th.shape[0]:
        raise CalibrationError(f"{th.shape[0]} angle pairs but {len(lines)} beams")
    if len(lines) < 4:
        raise CalibrationError(f"a galvo fit needs at least 4 shots with known beams, got {len(lines)}")
    P = np.array([ln.point for ln in lines], dtype=np.float64)
    D = np.array([ln.direction / np.linalg.norm(ln.direction) for ln in lines], dtype=np.float64)
    qa, qb = P - 0.5 * span_mm * D, P + 0.5 * span_mm * D
    if initial is not None:
        starts = [initial.vector()]
    else:
        starts = _starts(th, P, D, mirror_distance_mm)
    args = (th, qa, qb, 0.05 * span_mm)
    # a short run from every start, then the best four to convergence
    scout = [least_squares(_residuals, p0, args=args, method="lm", x_scale="jac", max_nfev=20 * p0.size)
             for p0 in starts]
    scout.sort(key=lambda r: r.cost)
    done = [least_squares(_residuals, r0.x, args=args, method="lm", x_scale="jac", max_nfev=300 * r0.x.size)
            for r0 in scout[:4]]
    low = min(r.cost for r in done)
    # mirror-image geometries can give the very same beams: among equally good fits prefer positive scales
    tied = [r for r in done if r.cost <= low * (1 + 1e-6) + 1e-12]
    best = max(tied, key=lambda r: (int(np.sum(r.x[7:9] > 0)), -r.cost))
    model = GalvoModel.from_vector(best.x)
    res = _residuals(best.x, *args).reshape(-1, 3, 3)[:, :2]
    per = np.sqrt(np.mean(np.sum(res**2, axis=-1), axis=-1))
    _, d = model.beams(th)
    ang = np.degrees(np.arccos(np.clip(np.sum(d * D, axis=-1), -1.0, 1.0)))
    return GalvoFit(model, float(np.sqrt(np.mean(per**2))), float(np.sqrt(np.mean(ang**2))), per, float(best.cost),
                    _parameter_covariance(best.jac, _residuals(best.x, *args), D, 0.5 * span_mm, 0.05 * span_mm))


def _parameter_covariance(jac: NDArray[np.float64], resid: NDArray[np.float64], D: NDArray[np.float64],
                          half_span: float, w_dir: float) -> NDArray[np.float64]:
    """The covariance of the fitted parameters, ``B J^T S J B`` with ``B = (J^T J)^+``.

    Each measured beam is taken to be off by an error ``dp`` of its point and ``dd`` of
    its direction, independent, of variances ``s_p^2`` and ``s_d^2`` per axis across the
    beam. Its 9 residuals share them (the two points ``p -/+ h d`` move by
    ``dp -/+ h dd`` across the beam, the direction term by ``w dd``), which gives ``S``
    shot by shot; ``s_p^2`` and ``s_d^2`` are the mean squares of the residuals' middle
    ``(r_a + r_b) / 2`` and slope ``(r_b - r_a) / 2h`` per degree of freedom (4 per shot
    less the parameters). NaN where no degree of freedom is left."""
    J = np.asarray(jac, dtype=np.float64)
    n_shots, n = D.shape[0], J.shape[1]
    r = np.asarray(resid, dtype=np.float64).reshape(n_shots, 3, 3)
    dof = 4 * n_shots - n
    if dof <= 0:
        return np.full((n, n), np.nan)
    share = 4 * n_shots / dof  # each of the 4 error components' share of the lost dof
    s_p2 = share * float(np.sum((0.5 * (r[:, 0] + r[:, 1])) ** 2)) / (2 * n_shots)
    s_d2 = share * float(np.sum((0.5 * (r[:, 1] - r[:, 0]) / half_span) ** 2)) / (2 * n_shots)
    B = np.linalg.pinv(J.T @ J)
    meat = np.zeros((n, n))
    for k, d in enumerate(D):
        across = np.eye(3) - np.outer(d, d)
        # residuals of shot k per unit error of its point (columns 0-2) and direction (3-5)
        L = np.zeros((9, 6))
        L[0:3, :3], L[0:3, 3:] = across, -half_span * across
        L[3:6, :3], L[3:6, 3:] = across, half_span * across
        L[6:9, 3:] = -w_dir * across
        Jk = J[9 * k: 9 * k + 9]
        S = L @ np.diag([s_p2] * 3 + [s_d2] * 3) @ L.T
        meat += Jk.T @ S @ Jk
    return B @ meat @ B


def _starts(th: NDArray[np.float64], P: NDArray[np.float64], D: NDArray[np.float64], e: float
            ) -> list[NDArray[np.float64]]:
    """Starting models: the beam at the reference (most central) shot along local +z, the local x
    axis along the measured change of direction with theta1 (either sign), both signs of each scale;
    and, should that change be unmeasurable, local x turned about the beam in 45 degree steps."""
    T0 = closest_point_to_lines(P, D)
    mean = th.mean(axis=0)
    ref = int(np.argmin(np.linalg.norm(th - mean, axis=-1)))
    z = D[ref]
    A = np.hstack([th - th[ref], np.ones((len(th), 1))])
    J = np.linalg.lstsq(A, D, rcond=None)[0][:2]  # dD/dtheta1, dD/dtheta2
    x = J[0] - (J[0] @ z) * z
    xs = []
    if np.linalg.norm(x) > 1e-9:
        x /= np.linalg.norm(x)
        xs = [x, -x]
    else:
        base = _rotation_between(np.array([0.0, 0.0, 1.0]), z)
        xs = [cv2.Rodrigues(z * (a * math.pi / 4))[0] @ base[:, 0] for a in range(8)]
    out = []
    for xa in xs:
        R = np.stack([xa, np.cross(z, xa), z], axis=-1)  # columns: local axes in the world
        for k1 in (1.0, -1.0):
            for k2 in (1.0, -1.0):
                k = np.array([k1, k2])
                o = -k * th[ref]  # the reference shot at mechanical zero
                o_ref, _ = GalvoModel(R, np.zeros(3), e, k, o).beams(th[ref])
                # mirror 1 placed so that the reference beam passes near the lines' meeting point
                out.append(GalvoModel(R, T0 - o_ref[0], e, k, o).vector())
    return out


def sweep_lasers(model: GalvoModel, angles: ArrayLike, box: tuple[ArrayLike, ArrayLike] | None = None,
                 covariance: ArrayLike | None = None) -> list[dict[str, Any]]:
    """The manifest ``laser`` entries of a sweep.

    Parameters
    ----------
    model : GalvoModel
    angles : (N, 2) array_like
        Commanded angles of each shot.
    box : (min, max), optional
        The tank's medium box; each origin is then moved along its beam to where the
        beam enters the box (when it does).
    covariance : (11, 11) array_like, optional
        The model's parameter covariance (:attr:`GalvoFit.covariance`): each entry then
        gets the ``covariance`` of its origin and direction (:func:`laser_covariances`).

    Returns
    -------
    list of dict
        ``{"origin": [x, y, z], "direction": [dx, dy, dz]}`` per shot (and
        ``"covariance"``, 6 x 6, with ``covariance`` given and finite).
    """
    o, d = _entry_beams(model, angles, box)
    out: list[dict[str, Any]] = [{"origin": [float(x) for x in oi], "direction": [float(x) for x in di]}
                                 for oi, di in zip(o, d, strict=True)]
    if covariance is not None and np.all(np.isfinite(covariance)):
        for entry, c in zip(out, laser_covariances(model, angles, covariance, box), strict=True):
            entry["covariance"] = c.tolist()
    return out


def _entry_beams(model: GalvoModel, angles: ArrayLike, box: tuple[ArrayLike, ArrayLike] | None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:meth:`GalvoModel.beams`, each origin moved to where its beam enters ``box``."""
    o, d = model.beams(angles)
    if box is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in box)
        t0, t1 = box_intervals(o, d, lo, hi)
        enter = t1 > t0
        o = np.where(enter[:, None], o + t0[:, None] * d, o)
    return o, d


def laser_covariances(model: GalvoModel, angles: ArrayLike, covariance: ArrayLike,
                      box: tuple[ArrayLike, ArrayLike] | None = None) -> NDArray[np.float64]:
    """The ``(N, 6, 6)`` covariance of each sweep beam's origin (as :func:`sweep_lasers`
    places it) and unit direction, ``J C J^T`` with ``C`` the parameter covariance and
    ``J`` the central differences of the beam over :meth:`GalvoModel.vector` (each moved
    beam's origin taken nearest to the unmoved one: a slide along the beam is no error)."""
    p = model.vector()
    C = np.asarray(covariance, dtype=np.float64).reshape(p.size, p.size)
    o0, _ = _entry_beams(model, angles, box)
    J = np.zeros((o0.shape[0], 6, p.size))
    for k in range(p.size):
        h = 1e-6 * max(1.0, abs(float(p[k])))
        sides = []
        for sign in (1.0, -1.0):
            q = p.copy()
            q[k] += sign * h
            o, d = GalvoModel.from_vector(q).beams(angles)
            o = o + np.sum((o0 - o) * d, axis=-1, keepdims=True) * d
            sides.append(np.concatenate([o, d], axis=-1))
        J[:, :, k] = (sides[0] - sides[1]) / (2.0 * h)
    return J @ C @ np.swapaxes(J, 1, 2)


def fit_table(fit: GalvoFit) -> dict[str, Any]:
    """The galvo TOML's ``[fit]`` table: ``rms_mm`` and, when finite, ``parameters``
    (:data:`PARAMETERS`) and ``covariance`` (what :func:`read_covariance` reads back)."""
    table: dict[str, Any] = {"rms_mm": float(fit.rms_mm)}
    if np.all(np.isfinite(fit.covariance)):
        table |= {"parameters": list(PARAMETERS), "covariance": fit.covariance.tolist()}
    return table


def read_covariance(table: Mapping[str, Any], where: str) -> NDArray[np.float64] | None:
    """A galvo TOML's ``[fit] covariance`` (11 x 11 over :data:`PARAMETERS`), None without
    one; errors name the key."""
    if "covariance" not in table:
        return None
    try:
        C = np.asarray(table["covariance"], dtype=np.float64)
    except (TypeError, ValueError):
        C = np.zeros(0)
    if C.shape != (N_PARAMETERS, N_PARAMETERS) or not np.all(np.isfinite(C)):
        raise CalibrationError(f"{where}.covariance: must be {N_PARAMETERS} x {N_PARAMETERS} finite numbers "
                               f"(over {', '.join(PARAMETERS)})")
    return C


def beam_angle_deg(a: Line3D, b: Line3D) -> float:
    """Angle between two lines' directions, degrees (orientation ignored)."""
    c = abs(float(a.direction @ b.direction) / (np.linalg.norm(a.direction) * np.linalg.norm(b.direction)))
    return float(np.degrees(np.arccos(min(1.0, c))))


def line_gap_mm(a: Line3D, b: Line3D) -> float:
    """Closest distance between two lines, mm."""
    t1, t2 = closest_points(a.point, a.direction, b.point, b.direction)
    return float(np.linalg.norm(a.at(t1) - b.at(t2)))


# ------------------------------------------------------------------ CSV input
def read_angles(path: str | Path) -> tuple[list[str], NDArray[np.float64]]:
    """Read a sweep CSV ``shot,theta1,theta2``: shot ids and commanded angles."""
    p, rows = read_csv(path, ("shot", "theta1", "theta2"))
    ids, th = [], []
    for i, row in enumerate(rows, start=2):
        ids.append(row["shot"])
        th.append([number(p, i, row, "theta1"), number(p, i, row, "theta2")])
    return ids, np.asarray(th, dtype=np.float64)


def read_galvo_shots(path: str | Path) -> tuple[list[str], NDArray[np.float64], list[Line3D]]:
    """Read calibration shots ``shot,theta1,theta2,px,py,pz,dx,dy,dz`` (the beam: a point and a direction).

    ``calibrate beam --csv`` writes ``shot,px,py,pz,dx,dy,dz,...``; add the two angle columns.
    """
    cols = ("shot", "theta1", "theta2", "px", "py", "pz", "dx", "dy", "dz")
    p, rows = read_csv(path, cols)
    ids, th, lines = [], [], []
    for i, row in enumerate(rows, start=2):
        v = [number(p, i, row, c) for c in cols[1:]]
        d = np.asarray(v[5:8])
        if not np.linalg.norm(d) > 0:
            raise CalibrationError(f"{p}: row {i}: dx,dy,dz: must be a non-zero vector")
        ids.append(row["shot"])
        th.append(v[:2])
        lines.append(Line3D(np.asarray(v[2:5]), d / np.linalg.norm(d)))
    return ids, np.asarray(th, dtype=np.float64), lines
