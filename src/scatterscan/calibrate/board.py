"""Calibration boards: checkerboard and ChArUco, their 3D corners and their detection (OpenCV).

Board frame
-----------
Both kinds are described by their number of *squares* (``cols`` x ``rows``) and the
square size in mm. The board frame has its origin at the first inner corner (the
corner between the first two rows and columns of squares), ``x`` along the columns,
``y`` along the rows and ``z = x × y``; the board lies in ``z = 0``. On a checkerboard
the square in the first row and column (the one "before" the origin) is black.

A checkerboard is found with :func:`cv2.findChessboardCorners` (or, where that
fails, the sector-based :func:`cv2.findChessboardCornersSB`), and every corner is then
refined to the saddle point of the smoothed image (:func:`refine_saddle`). The
``(cols - 1) x (rows - 1)`` inner corners come back in row-major
order; OpenCV cannot tell a board from the same board turned by 180°, so the order
is fixed here from the colour of the square before the first corner, which needs one
of ``cols``, ``rows`` odd and the other even (such a board looks different turned by
180°; :class:`BoardSpec` refuses the others). A ChArUco board
(:class:`cv2.aruco.CharucoBoard`) identifies every corner by its markers (ids row-major as
above), so partly seen boards are usable too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["BoardKind", "BoardSpec", "BoardDetection", "detect_board", "why_no_board", "refine_saddle", "to_gray8"]

BoardKind = Literal["checkerboard", "charuco"]

_DICTS = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    Parameters
    ----------
    kind : {"checkerboard", "charuco"}
        Plain checkerboard or ChArUco (checkerboard with ArUco markers in the white squares).
    cols, rows : int
        Number of squares along the board's x and y (not inner corners).
    square_mm : float
        Side of one square, mm.
    marker_mm : float, optional
        ChArUco marker side, mm (default 0.7 of the square).
    dictionary : str
        ChArUco marker dictionary, a ``cv2.aruco.DICT_*`` name.

    Raises
    ------
    ValueError
        Fewer than 3 squares along a side, a non-positive size, a checkerboard that
        looks the same turned by 180°, or an unknown dictionary.
    """

    kind: BoardKind = "checkerboard"
    cols: int = 9
    rows: int = 6
    square_mm: float = 25.0
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"
    _charuco: object = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise ValueError(f"board kind must be 'checkerboard' or 'charuco', got {self.kind!r}")
        if int(self.cols) < 3 or int(self.rows) < 3:
            raise ValueError(f"a board needs at least 3 x 3 squares, got {self.cols} x {self.rows}")
        if not self.square_mm > 0:
            raise ValueError(f"square size must be > 0 mm, got {self.square_mm}")
        if self.kind == "checkerboard" and (self.cols + self.rows) % 2 == 0:
            raise ValueError(f"a {self.cols} x {self.rows} checkerboard looks the same turned by 180 deg: "
                             "use one odd and one even number of squares")
        if self.kind == "charuco":
            if self.dictionary not in _DICTS:
                raise ValueError(f"unknown ArUco dictionary {self.dictionary!r}")
            marker = self.marker_mm if self.marker_mm is not None else 0.7 * self.square_mm
            if not 0 < marker < self.square_mm:
                raise ValueError(f"marker size must be in (0, square size), got {marker} mm")
            board = cv2.aruco.CharucoBoard((int(self.cols), int(self.rows)), float(self.square_mm),
                                           float(marker), cv2.aruco.getPredefinedDictionary(_DICTS[self.dictionary]))
            object.__setattr__(self, "_charuco", board)

    @property
    def pattern_size(self) -> tuple[int, int]:
        """Inner corners ``(along x, along y)``."""
        return int(self.cols) - 1, int(self.rows) - 1

    @property
    def n_corners(self) -> int:
        """Number of inner corners."""
        a, b = self.pattern_size
        return a * b

    def object_points(self, ids: ArrayLike | None = None) -> NDArray[np.float64]:
        """Board-frame corners ``(N, 3)`` (mm, ``z = 0``), row-major, or those of ChArUco ``ids``."""
        a, b = self.pattern_size
        jj, ii = np.mgrid[0:b, 0:a]
        pts = np.stack([ii.ravel() * self.square_mm, jj.ravel() * self.square_mm, np.zeros(a * b)], axis=-1)
        if ids is None:
            return pts.astype(np.float64)
        return pts[np.asarray(ids, dtype=np.int64).reshape(-1)].astype(np.float64)

    @property
    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ChArUco board (``kind == "charuco"`` only)."""
        if self._charuco is None:
            raise ValueError("not a ChArUco board")
        return self._charuco  # type: ignore[return-value]

    def texture(self, px_per_mm: float, margin_squares: float = 1.0) -> tuple[NDArray[np.float64], float]:
        """The board as an image in ``[0, 1]`` with a white margin, for rendering.

        Returns
        -------
        image : (H, W) ndarray
            Row ``r`` column ``c`` is the board point ``x = (c + 0.5) / px_per_mm - offset``,
            ``y = (r + 0.5) / px_per_mm - offset``.
        offset : float
            Board-frame coordinate (mm) of the image's top-left edge, negated.
        """
        m = margin_squares * self.square_mm
        w = int(round((self.cols * self.square_mm + 2 * m) * px_per_mm))
        h = int(round((self.rows * self.square_mm + 2 * m) * px_per_mm))
        if self.kind == "charuco":
            margin_px = int(round(m * px_per_mm))
            img = self.charuco_board.generateImage((w, h), marginSize=margin_px, borderBits=1)
            tex = img.astype(np.float64) / 255.0
        else:
            c, r = np.meshgrid(np.arange(w), np.arange(h))
            x = (c + 0.5) / px_per_mm - m
            y = (r + 0.5) / px_per_mm - m
            tex = self.pattern_value(x - self.square_mm, y - self.square_mm)
        return tex, m + self.square_mm

    def pattern_value(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Checkerboard reflectance (0 black, 1 white) at board-frame points; white outside the squares."""
        a = np.floor(x / self.square_mm).astype(np.int64) + 1
        b = np.floor(y / self.square_mm).astype(np.int64) + 1
        inside = (a >= 0) & (a < self.cols) & (b >= 0) & (b < self.rows)
        return np.where(inside & ((a + b) % 2 == 0), 0.0, 1.0)


@dataclass(frozen=True)
class BoardDetection:
    """Corners of a board found in one image.

    Attributes
    ----------
    image_points : (N, 2) ndarray
        Pixel positions ``(u, v)`` (the centre of pixel row r, column c is ``(c, r)``).
    object_points : (N, 3) ndarray
        The same corners in the board frame, mm.
    ids : (N,) ndarray of int
        Corner indices (row-major over the inner corners).
    """

    image_points: NDArray[np.float64]
    object_points: NDArray[np.float64]
    ids: NDArray[np.int64]


def _gray(image: ArrayLike) -> NDArray[np.float64]:
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].astype(np.float64).mean(axis=-1)
    if img.ndim != 2:
        raise ValueError(f"expected a 2D image, got shape {img.shape}")
    f = img.astype(np.float64)
    if not np.all(np.isfinite(f)):
        f = np.nan_to_num(f, nan=0.0, posinf=0.0, neginf=0.0)
    return f


def to_gray8(image: ArrayLike) -> NDArray[np.uint8]:
    """Any image (float, 8/16-bit, gray or colour) as 8-bit gray, contrast-stretched (0.5/99.5 %)."""
    f = _gray(image)
    lo, hi = np.percentile(f, [0.5, 99.5])
    if hi <= lo:
        return np.zeros(f.shape, np.uint8)
    return np.clip(np.round((f - lo) / (hi - lo) * 255.0), 0, 255).astype(np.uint8)


def detect_board(image: ArrayLike, spec: BoardSpec) -> BoardDetection | None:
    """Find a board's inner corners in an image.

    Parameters
    ----------
    image : array_like
        The image (any dtype; colour is averaged).
    spec : BoardSpec
        The board.

    Returns
    -------
    BoardDetection or None
        ``None`` when no board is found (for ChArUco: fewer than 6 corners).
    """
    f = _gray(image)
    gray = to_gray8(f)
    if spec.kind == "charuco":
        det = _detect_charuco(gray, spec)
    else:
        # the classic detector is fast; the sector-based one finds boards it misses (blur, glare)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        ok, corners = cv2.findChessboardCorners(gray, spec.pattern_size, flags=flags)
        if not ok or corners is None:
            ok, corners = cv2.findChessboardCornersSB(gray, spec.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok or corners is None:
            return None
        uv = corners.reshape(-1, 2).astype(np.float64)
        if not _first_square_black(gray, uv, spec):
            uv = uv[::-1].copy()
        ids = np.arange(uv.shape[0], dtype=np.int64)
        det = BoardDetection(uv, spec.object_points(ids), ids)
    if det is None:
        return None
    return BoardDetection(refine_saddle(f, det.image_points), det.object_points, det.ids)


#: Fewest times the board's contrast must exceed the image noise to be found.
MIN_CONTRAST_TO_NOISE = 8.0
#: Widest edge (px, 10-90 % of the contrast) of a board that is sharp enough.
MAX_EDGE_PX = 3.0


def why_no_board(image: ArrayLike, spec: BoardSpec) -> str:
    """Why :func:`detect_board` found no board in ``image``: a short reason for the message.

    In this order: too dark (an 8/16-bit image whose brightest pixels stay below 10 %
    of full scale, or a contrast under :data:`MIN_CONTRAST_TO_NOISE` times the noise),
    blurred (edges wider than :data:`MAX_EDGE_PX`), partly outside the image (checker
    corners or ChArUco markers seen, some at the image's edge), a different number of
    corners than the board has, or no board pattern at all.
    """
    raw = np.asarray(image)
    f = _gray(raw)
    lo, hi = np.percentile(f, [0.5, 99.5])
    if np.issubdtype(raw.dtype, np.integer):
        full = float(np.iinfo(raw.dtype).max)
        if hi < 0.1 * full:
            return f"too dark: the brightest pixels reach {100 * hi / full:.1f} % of full scale"
    noise = _noise_sigma(f)
    contrast = hi - lo
    if contrast <= 0:
        return "a uniform image: nothing in view"
    if not contrast > MIN_CONTRAST_TO_NOISE * noise:
        ratio = contrast / noise if noise > 0 else 0.0
        return (f"too dark, too noisy or nothing in view: the contrast is {ratio:.1f} x the noise "
                f"(a board needs {MIN_CONTRAST_TO_NOISE:g} x)")
    edge = _edge_width(f, contrast)
    if edge > MAX_EDGE_PX:
        return f"blurred: edges spread over about {edge:.1f} px (a sharp board has under {MAX_EDGE_PX:g} px)"
    return _partial_reason(f, spec)


def _noise_sigma(f: NDArray[np.float64]) -> float:
    """Pixel noise from the median absolute deviation of the image minus its 3 x 3 mean."""
    from scipy import ndimage

    r = f - ndimage.uniform_filter(f, 3)
    return float(1.4826 * np.median(np.abs(r - np.median(r))) * np.sqrt(9.0 / 8.0))


def _edge_width(f: NDArray[np.float64], contrast: float) -> float:
    """Width (px) over which the steepest edges rise by the contrast: contrast / gradient."""
    from scipy import ndimage

    g = np.hypot(ndimage.sobel(f, axis=0), ndimage.sobel(f, axis=1)) / 8.0
    steep = float(np.percentile(g, 99.9))
    return 0.8 * contrast / steep if steep > 0 else np.inf


def _partial_reason(f: NDArray[np.float64], spec: BoardSpec) -> str:
    """A board partly outside the image, a wrong corner count, or no board at all."""
    h, w = f.shape
    if spec.kind == "charuco":
        corners, ids, markers, _ = cv2.aruco.CharucoDetector(spec.charuco_board).detectBoard(to_gray8(f))
        n = 0 if ids is None else len(ids)
        if markers:
            return (f"partly outside the image or hidden: {len(markers)} markers and {n} corners seen "
                    "(at least 6 corners needed)")
        return "no ChArUco markers found (wrong --dictionary, or the board is not in view)"
    pts = _saddles(f)
    need = spec.n_corners
    if len(pts) < 4:
        return "no checkerboard pattern found (the board is not in view)"
    margin = 0.02 * max(w, h) + 3
    at_edge = np.any((pts[:, 0] < margin) | (pts[:, 0] > w - 1 - margin) | (pts[:, 1] < margin)
                     | (pts[:, 1] > h - 1 - margin))
    if at_edge and len(pts) < need:
        return f"partly outside the image: about {len(pts)} of its {need} corners seen, some at the image's edge"
    return (f"about {len(pts)} checker corners seen where the board has {need} "
            f"({spec.cols} x {spec.rows} squares: check --cols/--rows)")


def _saddles(f: NDArray[np.float64]) -> NDArray[np.float64]:
    """Checker-corner-like points: local saddles (negative Hessian determinant) around
    which a ring of pixels alternates four times between dark and bright (an X, not the
    L of a board's outer corner or a plain edge)."""
    from scipy import ndimage

    g = ndimage.gaussian_filter(f, 1.5)
    hxx = ndimage.sobel(ndimage.sobel(g, axis=1), axis=1)
    hyy = ndimage.sobel(ndimage.sobel(g, axis=0), axis=0)
    hxy = ndimage.sobel(ndimage.sobel(g, axis=0), axis=1)
    s = np.maximum(hxy * hxy - hxx * hyy, 0.0)
    if not s.max() > 0:
        return np.empty((0, 2))
    peak = (s == ndimage.maximum_filter(s, 7)) & (s > 0.05 * np.percentile(s[s > 0], 99.9))
    r, c = np.nonzero(peak)
    a = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    rows = r[:, None] + 4.0 * np.sin(a)
    cols = c[:, None] + 4.0 * np.cos(a)
    ring = ndimage.map_coordinates(g, [rows.ravel(), cols.ravel()], order=1, mode="nearest").reshape(rows.shape)
    sign = ring > ring.mean(axis=1, keepdims=True)
    changes = np.sum(sign != np.roll(sign, 1, axis=1), axis=1)
    lo, hi = np.percentile(f, [0.5, 99.5])
    strong = np.ptp(ring, axis=1) > 0.3 * (hi - lo)
    keep = (changes == 4) & strong
    return np.stack([c[keep], r[keep]], axis=-1).astype(np.float64)


def refine_saddle(image: ArrayLike, uv: ArrayLike, *, radius: int | None = None, iterations: int = 5
                  ) -> NDArray[np.float64]:
    """Sub-pixel checker corners: the saddle point of the smoothed image.

    A checker corner is point-symmetric, and so is the image smoothed by a Gaussian:
    its gradient vanishes at the corner, which is a saddle. A quadratic surface is
    fitted (Gaussian-weighted least squares) to the smoothed image on a window
    centred on the current estimate (cubic-spline samples), and the estimate moves to
    the surface's stationary point, a few times. A plain window centred on the
    corner makes the odd terms vanish by symmetry, so the estimate is unbiased for
    any edge angle; OpenCV's detectors leave biases of about 0.1 px on antialiased
    corners (pixel locking), this leaves about 0.02 px.

    Parameters
    ----------
    image : (H, W) array_like
        Gray image (float).
    uv : (N, 2) array_like
        Initial corners, px.
    radius : int, optional
        Window half-size, px; default a fifth of the smallest distance between
        corners, clipped to 2..5 (the smoothing sigma is half of it, at least 1).
    iterations : int
        Re-centring steps.

    Returns
    -------
    (N, 2) ndarray
        Refined corners; a corner whose step would leave the window keeps its input.
    """
    from scipy import ndimage

    img = np.asarray(image, dtype=np.float64)
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2).copy()
    if radius is None:
        if len(pts) > 1:
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
            d[d == 0] = np.inf
            spacing = float(np.min(d))
        else:
            spacing = 10.0
        radius = int(np.clip(round(0.2 * spacing), 2, 5))
    sigma = max(1.0, radius / 2.0)
    coef = ndimage.spline_filter(ndimage.gaussian_filter(img, sigma), order=3)
    g = np.arange(-radius, radius + 1, dtype=np.float64)
    dx, dy = (a.ravel() for a in np.meshgrid(g, g))
    w = np.exp(-(dx * dx + dy * dy) / (2.0 * (radius / 1.5) ** 2))
    A = np.stack([dx * dx, dx * dy, dy * dy, dx, dy, np.ones_like(dx)], axis=-1) * w[:, None]
    P = np.linalg.pinv(A)  # the window is the same for every corner
    ok = np.ones(len(pts), bool)
    for _ in range(iterations):
        vals = ndimage.map_coordinates(coef, [pts[:, 1:2] + dy, pts[:, 0:1] + dx], order=3, prefilter=False,
                                       mode="nearest")
        p = (vals * w) @ P.T
        a, b, c, e, f = p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 4]
        det = 4 * a * c - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (-2 * c * e + b * f) / det
            sy = (-2 * a * f + b * e) / det
        step_ok = ok & (det < 0) & np.isfinite(sx) & np.isfinite(sy) & (np.hypot(sx, sy) < radius)
        ok &= step_ok
        pts[ok, 0] += sx[ok]
        pts[ok, 1] += sy[ok]
        if np.all(np.hypot(sx[ok], sy[ok]) < 1e-4):
            break
    bad = ~ok
    pts[bad] = np.asarray(uv, dtype=np.float64).reshape(-1, 2)[bad]
    return pts


def _first_square_black(gray: NDArray[np.uint8], uv: NDArray[np.float64], spec: BoardSpec) -> bool:
    """Whether the square before corner 0 (diagonally, outside the grid) is darker than its neighbour
    along x (those two differ in colour; turned by 180° the board shows the opposite colours there)."""
    a, _ = spec.pattern_size
    c0, cx, cy = uv[0], uv[1], uv[a]
    before = c0 - 0.5 * (cx - c0) - 0.5 * (cy - c0)
    beside = c0 + 0.5 * (cx - c0) - 0.5 * (cy - c0)
    return _sample(gray, before) < _sample(gray, beside)


def _sample(gray: NDArray[np.uint8], p: NDArray[np.float64]) -> float:
    h, w = gray.shape
    c = int(np.clip(round(float(p[0])), 1, w - 2))
    r = int(np.clip(round(float(p[1])), 1, h - 2))
    return float(gray[r - 1 : r + 2, c - 1 : c + 2].mean())


def _detect_charuco(gray: NDArray[np.uint8], spec: BoardSpec) -> BoardDetection | None:
    detector = cv2.aruco.CharucoDetector(spec.charuco_board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if corners is None or ids is None or len(ids) < 6:
        return None
    uv = corners.reshape(-1, 2).astype(np.float64)
    idx = ids.reshape(-1).astype(np.int64)
    order = np.argsort(idx)
    return BoardDetection(uv[order], spec.object_points(idx[order]), idx[order])
