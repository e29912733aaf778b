"""Camera response curves: their file, their recovery from an exposure bracket.

A camera that writes 8/16-bit files through a tone curve (a gamma, a film-like S
curve) maps exposure ``X = radiance * time`` to a code ``z = f(X)``. What the merge
needs is the inverse, the relative exposure of each code, held here as its logarithm
``g(z) = ln f^-1(z)`` (Debevec & Malik 1997) in :class:`ResponseCurve`. The scale of
``g`` is arbitrary (a global factor of the radiance).

:func:`recover_response` finds ``g`` from a bracket of a static scene (or, as a
fallback, from a shot's own bracket) by Debevec and Malik's least squares: for sampled
pixels ``i`` and exposures ``j``, ``g(z_ij) = ln E_i + ln t_j``, with a smoothness prior
on ``g''``, weights that are zero for dark and saturated codes, and a strictly increasing
``g``: the sparse normal equations are solved directly, and where their solution does
not rise by ``min_step`` per code the problem is solved again over ``g``'s increments,
bounded below (SciPy's bounded linear least squares). Samples that disagree with the
first solution by more than 5 robust standard deviations (a pixel that moved, a hot
pixel) are dropped and the curve solved once more.

The curve file (``[[cameras]] response = "curve:FILE"``, ``docs/scan-format-extensions.md``)
is a CSV with a ``code,exposure`` header and one row per code ``0 .. n-1`` (``n`` = 256
for 8-bit cameras), exposure positive and strictly increasing; lines that start with
``#`` are comments.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.linalg import cho_factor, solve_triangular
from scipy.optimize import lsq_linear
from scipy.sparse.linalg import spsolve

from ..fileutil import atomic_write_text

__all__ = [
    "CURVE_PREFIX",
    "RecoverySettings",
    "ResponseCurve",
    "ResponseError",
    "ResponseRecovery",
    "default_low",
    "read_response_curve",
    "recover_response",
    "write_response_curve",
]

#: ``[[cameras]] response = "curve:FILE"``: the prefix of a stored curve's manifest value
CURVE_PREFIX = "curve:"
#: fewest and most codes a curve file may hold (a 1-bit curve says nothing; 16 bits is the most)
MIN_CODES, MAX_CODES = 16, 65536
_HEADER = ["code", "exposure"]


class ResponseError(ValueError):
    """A response curve or bracket that cannot be used (one-line message)."""


def default_low(max_value: float) -> float:
    """Default under-exposure level: ``max_value / 4096``, at least 2 counts for integer data."""
    return max(max_value / 4096.0, 2.0 if max_value >= 255 else 0.0)


@dataclass(frozen=True)
class ResponseCurve:
    """The inverse camera response: the log relative exposure of each code.

    Attributes
    ----------
    log_exposure : (n,) ndarray of float64
        ``g(z) = ln f^-1(z)`` for codes ``z = 0 .. n-1``, finite and strictly increasing,
        shifted on construction so that the top code has ``g = 0``: exposure is relative
        to the one that saturates the camera. The reconstruction compares the radiance of
        several cameras (one intensity for all), so their curves must share one scale; the
        saturation exposure is the one a bracket determines and a sensor fixes.
        A file of saturation level ``M`` maps its value ``v`` to code ``v (n-1) / M``
        (linear interpolation between codes), so an 8-bit curve also serves 16-bit files.
    """

    log_exposure: NDArray[np.float64]

    def __post_init__(self) -> None:
        g = np.asarray(self.log_exposure, dtype=np.float64)
        if g.ndim != 1 or not MIN_CODES <= g.size <= MAX_CODES:
            raise ResponseError(f"a response curve needs {MIN_CODES}-{MAX_CODES} codes, got shape {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ResponseError("a response curve must be finite")
        bad = np.flatnonzero(np.diff(g) <= 0)
        if bad.size:
            raise ResponseError(f"exposure must increase with the code (not at code {int(bad[0]) + 1})")
        object.__setattr__(self, "log_exposure", g - g[-1])

    @property
    def n_codes(self) -> int:
        """Number of codes (256 for an 8-bit camera)."""
        return int(self.log_exposure.size)

    @property
    def exposure(self) -> NDArray[np.float64]:
        """Relative exposure of each code, ``exp(g)``."""
        return np.exp(self.log_exposure)

    def tables(self, max_value: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """For every value ``0 .. max_value`` of a file: its relative exposure, and the
        slope ``dg/dv`` of the log exposure per file value (both interpolated)."""
        top = int(round(max_value))
        v = np.arange(top + 1, dtype=np.float64) * ((self.n_codes - 1) / top)
        codes = np.arange(self.n_codes, dtype=np.float64)
        g = np.interp(v, codes, self.log_exposure)
        slope = np.interp(v, codes, np.gradient(self.log_exposure)) * ((self.n_codes - 1) / top)
        return np.exp(g), slope


# ------------------------------------------------------------------ the file
def write_response_curve(path: str | os.PathLike[str], curve: ResponseCurve,
                         comments: Sequence[str] = ()) -> Path:
    """Write a curve as the documented CSV (atomically): the top code at exposure 1.

    Parameters
    ----------
    path : path-like
        Destination ``.csv``.
    curve : ResponseCurve
    comments : sequence of str
        Lines written first, each after ``# `` (what the curve was recovered from).
    """
    buf = io.StringIO()
    for c in comments:
        buf.write("# " + " ".join(str(c).split()) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_HEADER)
    for z, e in enumerate(curve.exposure):
        w.writerow([z, f"{e:.9g}"])
    return atomic_write_text(path, buf.getvalue())


def read_response_curve(path: str | os.PathLike[str]) -> ResponseCurve:
    """Read a curve file (see the module docstring).

    Raises
    ------
    ResponseError
        Missing or unreadable file, no ``code,exposure`` header, codes that are not
        ``0, 1, 2, ...``, an exposure that is not a positive number, or one that does not
        increase with the code; the message names the file and the line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ResponseError(f"{p}: response curve not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ResponseError(f"{p}: cannot read the response curve: {getattr(e, 'strerror', None) or e}") from None
    rows = [(n, r) for n, r in enumerate(csv.reader(io.StringIO(text)), 1)
            if r and not r[0].lstrip().startswith("#")]
    if not rows or [c.strip().lower() for c in rows[0][1]] != _HEADER:
        raise ResponseError(f"{p}: a response curve starts with the header 'code,exposure'")
    values = []
    for n, r in rows[1:]:
        values.append(_row_value(p, n, r, len(values)))
    try:
        return ResponseCurve(np.log(np.asarray(values, dtype=np.float64)))
    except ResponseError as e:
        raise ResponseError(f"{p}: {e}") from None


def _row_value(p: Path, line: int, row: list[str], code: int) -> float:
    """The exposure of one CSV row, which must hold code ``code``."""
    if len(row) != 2:
        raise ResponseError(f"{p}: line {line}: expected 2 values (code,exposure), got {len(row)}")
    try:
        z, e = int(row[0]), float(row[1])
    except ValueError:
        raise ResponseError(f"{p}: line {line}: expected an integer code and a number, got {row}") from None
    if z != code:
        raise ResponseError(f"{p}: line {line}: codes must run 0, 1, 2, ... without gaps, got {z} "
                            f"where {code} was due")
    if not (math.isfinite(e) and e > 0):
        raise ResponseError(f"{p}: line {line}: exposure must be a positive number, got {row[1]!r}")
    return e


# --------------------------------------------------------------- the recovery
@dataclass(frozen=True)
class RecoverySettings:
    """How :func:`recover_response` samples and solves.

    Attributes
    ----------
    smoothness : float
        Weight of the prior on ``g''`` per code, relative to the mean data weight per
        code (Debevec and Malik's lambda, made independent of the number of samples).
    per_code : int
        Pixels sampled per code of each exposure (rare codes, near a bright spot, are
        sampled as well as common ones).
    max_pixels : int
        Most sampled pixels.
    low : float or None
        File values ``<= low`` are dark and carry no weight (default :func:`default_low`).
    high : float
        File values ``>= high * max_value`` are saturated and carry no weight.
    min_step : float
        Least rise of ``g`` per code (per 256th of the range): the curve is strictly
        increasing.
    n_codes : int
        Codes of the recovered curve (files of another depth are mapped onto them).
    seed : int
        Seed of the pixel sampling.
    """

    smoothness: float = 1.0
    per_code: int = 3
    max_pixels: int = 5000
    low: float | None = None
    high: float = 0.98
    min_step: float = 1e-4
    n_codes: int = 256
    seed: int = 0


@dataclass(frozen=True)
class ResponseRecovery:
    """A recovered curve and how well the bracket determined it.

    Attributes
    ----------
    curve : ResponseCurve
    n_pixels : int
        Sampled pixels (each well exposed in at least two exposures).
    codes : tuple of int
        Lowest and highest code that a well-exposed sample had (outside them the curve
        is the prior's extrapolation).
    n_codes_seen : int
        Codes between ``low`` and the saturation level that had a sample.
    rms_log : float
        RMS of the samples' residuals, ln exposure (quantisation and noise).
    """

    curve: ResponseCurve
    n_pixels: int
    codes: tuple[int, int]
    n_codes_seen: int
    rms_log: float

    def summary(self) -> dict[str, float | int | list[int]]:
        """Plain numbers for printing or JSON."""
        return {"n_pixels": self.n_pixels, "codes": list(self.codes),
                "n_codes_seen": self.n_codes_seen, "rms_log": self.rms_log}


def _check_bracket(images: Sequence[ArrayLike], times: Sequence[float],
                   max_value: float) -> tuple[list[NDArray], NDArray]:
    if len(images) != len(times):
        raise ResponseError(f"{len(images)} images but {len(times)} exposure times")
    t = np.asarray(times, dtype=np.float64)
    if len(images) < 2 or np.unique(t).size < 2:
        raise ResponseError(f"recovering a response needs a bracket of 2+ different exposure times, "
                            f"got {len(images)} image(s) at {sorted(set(t.tolist()))} s")
    if not np.all(np.isfinite(t) & (t > 0)):
        raise ResponseError(f"exposure times must be positive, got {list(times)}")
    arrays = [np.asarray(a) for a in images]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 2:
        raise ResponseError(f"the images of a bracket must all be (H, W) of one size, got {sorted(shapes)}")
    if not (math.isfinite(max_value) and max_value > 0):
        raise ResponseError(f"the saturation level must be positive, got {max_value}")
    return arrays, t


def _sample_pixels(codes: list[NDArray], lo: float, hi: float, s: RecoverySettings) -> NDArray:
    """Flat indices of pixels well exposed twice or more, up to ``per_code`` per code of
    each exposure, drawn at random (seeded)."""
    rng = np.random.default_rng(s.seed)
    good = [(c > lo) & (c < hi) for c in codes]
    idx = np.flatnonzero(np.sum(good, axis=0) >= 2)
    picked = []
    for c, ok in zip(codes, good, strict=True):
        cand = idx[ok[idx]]
        cand = cand[rng.permutation(cand.size)]
        z = c[cand]
        order = np.argsort(z, kind="stable")
        z, cand = z[order], cand[order]
        rank = np.arange(z.size) - np.searchsorted(z, z, side="left")
        picked.append(cand[rank < s.per_code])
    pix = np.unique(np.concatenate(picked)) if picked else np.zeros(0, np.int64)
    if pix.size > s.max_pixels:
        pix = np.sort(rng.choice(pix, s.max_pixels, replace=False))
    return pix


def _hat(z: NDArray, lo: float, hi: float) -> NDArray:
    """Debevec and Malik's weight: a tent over ``(lo, hi)``, zero for dark and saturated codes."""
    return np.clip(np.minimum(z - lo, hi - z) / (0.5 * (hi - lo)), 0.0, 1.0)


@dataclass(frozen=True)
class _Rows:
    """The sampled pixels' well-exposed values, one row per (pixel, exposure): the equations
    ``w (g(z) - u_i - ln t) = 0`` of Debevec and Malik."""

    z: NDArray[np.intp]  # code
    i: NDArray[np.intp]  # pixel
    lnt: NDArray[np.float64]
    w: NDArray[np.float64]
    n: int  # codes
    m: int  # pixels

    def design(self) -> tuple[sparse.csr_matrix, NDArray]:
        """``(M, b)`` with ``M g - b`` the rows' residuals once each pixel's ``u_i`` is
        eliminated (its weighted least-squares value for a given ``g``: variable projection)."""
        w2 = self.w**2
        a = w2 / np.bincount(self.i, w2, self.m)[self.i]  # each row's share of its pixel
        rows = np.arange(self.z.size)
        ones = sparse.csr_matrix((self.w, (rows, self.z)), shape=(self.z.size, self.n))
        share = sparse.csr_matrix((a, (self.i, self.z)), shape=(self.m, self.n))  # pixel x code
        pick = sparse.csr_matrix((self.w, (rows, self.i)), shape=(self.z.size, self.m))
        mean_lnt = np.bincount(self.i, a * self.lnt, self.m)
        return (ones - pick @ share).tocsr(), self.w * (self.lnt - mean_lnt[self.i])

    def keep(self, ok: NDArray[np.bool_]) -> _Rows:
        """The rows where ``ok``."""
        return _Rows(self.z[ok], self.i[ok], self.lnt[ok], self.w[ok], self.n, self.m)


def _revcumsum(x: NDArray, axis: int) -> NDArray:
    """``sum over c >= k`` along ``axis``."""
    return np.flip(np.cumsum(np.flip(x, axis), axis), axis)


def _solve(rows: _Rows, s: RecoverySettings) -> NDArray:
    """``g`` (``g(0) = 0``): the least squares of the rows and of the smoothness prior, with
    every increment ``g(k+1) - g(k) >= min_step``.

    The normal equations are sparse in ``g`` (a pixel couples only its own codes, the prior
    its neighbours) and are solved as such (SuperLU); where that solution is not increasing
    enough, the problem is solved again over the increments with their lower bound
    (SciPy's bounded linear least squares, BVLS, on the Cholesky factor)."""
    n = rows.n
    M, b = rows.design()
    # the prior on g'': at each code, lambda times the data's weight there (a floor where
    # there is none), so that it smooths over the same number of codes everywhere
    wc = np.bincount(rows.z, rows.w**2, n)
    prior = s.smoothness * (wc[1:-1] + 1e-2 * wc[wc > 0].mean())
    D2 = sparse.diags([np.ones(n - 2), -2.0 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2], shape=(n - 2, n))
    A = (M.T @ M + D2.T @ sparse.diags(prior) @ D2).tocsc()
    rhs = M.T @ b
    g = np.concatenate([[0.0], spsolve(A[1:, 1:], rhs[1:])])
    step = s.min_step * 256.0 / n
    if np.all(np.diff(g) >= step):
        return g
    # over the increments d (g = cum d): the normal matrix cum' A cum, by cumulative sums
    normal = _revcumsum(_revcumsum(A.toarray(), 1)[:, 1:], 0)[1:]
    R = np.triu(cho_factor(normal + 1e-12 * np.trace(normal) * np.eye(n - 1), lower=False)[0])
    c = solve_triangular(R, _revcumsum(rhs, 0)[1:], trans="T", lower=False)
    d = lsq_linear(R, c, bounds=(np.full(n - 1, step), np.inf), method="bvls").x
    return np.concatenate([[0.0], np.cumsum(d)])


def _outliers(rows: _Rows, g: NDArray) -> NDArray[np.bool_]:
    """Rows whose code differs from what ``g`` and their pixel's other values predict by
    more than 5 robust standard deviations (and 2 codes): a pixel that moved, a hot pixel."""
    M, b = rows.design()
    slope = np.maximum(np.gradient(g), 1e-12)
    dz = (M @ g - b) / rows.w / slope[rows.z]  # the residual in codes
    sd = 1.4826 * float(np.median(np.abs(dz)))
    return np.abs(dz) > max(5.0 * sd, 2.0)


def recover_response(images: Sequence[ArrayLike], times: Sequence[float], max_value: float,
                     settings: RecoverySettings | None = None) -> ResponseRecovery:
    """Recover a camera's response from an exposure bracket of a static scene.

    Parameters
    ----------
    images : sequence of (H, W) array_like
        The exposures (raw file values, ``0 .. max_value``); the scene must not move
        between them.
    times : sequence of float
        Exposure times, s (2+ different ones).
    max_value : float
        Saturation level of the files (255, 65535).
    settings : RecoverySettings, optional

    Returns
    -------
    ResponseRecovery

    Raises
    ------
    ResponseError
        Fewer than two exposure times, mismatched image sizes, or too few pixels well
        exposed in two exposures to determine a curve.
    """
    s = RecoverySettings() if settings is None else settings
    arrays, t = _check_bracket(images, times, max_value)
    n = int(s.n_codes)
    scale = (n - 1) / float(max_value)
    codes = [np.rint(np.clip(a.reshape(-1), 0, max_value) * scale).astype(np.intp) for a in arrays]
    lo = (default_low(max_value) if s.low is None else float(s.low)) * scale
    hi = s.high * (n - 1)
    pix = _sample_pixels(codes, lo, hi, s)
    z = np.stack([c[pix] for c in codes], axis=1)  # (pixels, exposures)
    w = _hat(z.astype(np.float64), lo, hi)
    seen = np.unique(z[w > 0])
    if pix.size < 2 or seen.size < 3:
        raise ResponseError(f"too few pixels are well exposed in two exposures ({pix.size} pixels, "
                            f"{seen.size} codes between the dark and the saturation level)")
    i, j = np.nonzero(w > 0)
    rows = _Rows(z[i, j], i, np.log(t)[j], w[i, j], n, pix.size)
    g = _solve(rows, s)
    bad = _outliers(rows, g)
    if bad.any():
        rows = rows.keep(~bad)
        g = _solve(rows, s)
    M, b = rows.design()
    rms = float(np.sqrt(np.sum((M @ g - b) ** 2) / np.sum(rows.w**2)))
    return ResponseRecovery(ResponseCurve(g), int(pix.size), (int(seen[0]), int(seen[-1])), int(seen.size),
                            rms)
