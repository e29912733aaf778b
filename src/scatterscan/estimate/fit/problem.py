"""The fit's problem: the pixels of every view, the forward model at a candidate point,
and the robust weighted least-squares solve of its linear parts.

For a hypothesised reflecting point ``P(t) = B + t b`` on the 3D beam, the spot is a
one-sided Lambertian point source of unknown intensity vector ``m = E rho / pi * n``
(W/sr; its direction is the surface normal). The radiance of pixel ``i`` of camera ``c``
is ``y_i ~ G_i(t) . m + c_c`` (:func:`scatterscan.physics.halo.halo_basis`, the
simulator's own kernel), integrated along the view ray between the tank walls, clamped
to ``m . omega > 0``, plus a constant ``c_c`` per camera. With ``m`` the model is linear,
so for each ``t`` the unknowns ``(m, c)`` are solved by weighted least squares; the clamp
is an active set (:meth:`FitProblem.evaluate`). The noise model is
``var_i = a (yhat_i + y0) + (r yhat_i)^2`` (``a`` measured from the image,
:mod:`~scatterscan.estimate.fit.noise`), the loss Huber's (``docs/estimator-fit.md``).
"""

from __future__ import annotations

import copy

import numpy as np
from numpy.typing import NDArray

from ...geometry.camera import HALO_SUBPIXELS, subpixel_offsets
from ...geometry.lines import Line3D
from ...geometry.primitives import Surfaces, box_intervals
from ...physics.halo import Lobe, halo_basis, halo_basis_footprint, halo_radiance
from ...threads import per_camera_or_raise
from .irls import irls
from .noise import noise_gain_at
from .pixels import candidate_pixels, draw_pixels
from .types import FitSettings

__all__ = ["FOOTPRINT_MAX_POLYGONS", "FOOTPRINT_SS", "FitProblem", "incident"]


def incident(b: NDArray, n: NDArray, reflected: bool) -> NDArray:
    """The lobe's incident direction: the beam's direction ``b``, or, when the beam is a
    mirror's reflected beam (``reflected``; its line points back at the spot), the
    direction whose mirror image is ``-b``: ``-b + 2 (b.n) n``."""
    b = np.asarray(b, float)
    return -b + 2.0 * float(b @ n) * n if reflected else b


#: Sub-pixel rays per axis of a pixel's footprint where a polygon's shadow edge crosses it
#: (:func:`~scatterscan.physics.halo.halo_basis_footprint`; the simulator's ``ss_halo``,
#: both :data:`~scatterscan.geometry.camera.HALO_SUBPIXELS`); 1: centre rays only
FOOTPRINT_SS = HALO_SUBPIXELS

#: Footprints only with at most this many blocker polygons. Planar screens (sheets) are a
#: few triangles; a curved visual-hull face is hundreds, and on the `sweep` scene's 50
#: shots with such a face (243 triangles, 512 x 384) footprints made the estimate 3x
#: slower (median 15.9 s against 5.4 s) for the same points (median error 0.0223 against
#: 0.0224 mm)
FOOTPRINT_MAX_POLYGONS = 64


class FitProblem:
    """Stacked pixels of all views and the weighted least-squares solve per candidate.

    The model evaluated depends on a few fixed parts, each set by a ``with_*`` method
    that returns a view of the same pixels (the arrays are shared, never copied):
    :attr:`lobe` (the glossy model, :meth:`with_lobe`), :attr:`extra` and :attr:`hint`
    (other beams' halos, :meth:`with_others`), :attr:`double` (double scattering,
    :meth:`with_double`) and :attr:`beam` (the line the point lies on, :meth:`with_beam`).
    """

    def __init__(self, views, beam, seg, medium, box, surfaces, settings):
        rng = np.random.default_rng(settings.seed)
        self.settings = settings
        self.medium = medium
        self.surfaces = surfaces
        self.beam = beam
        O, D, SN, SF, Y, CAM, A, SUB = [], [], [], [], [], [], [], []
        self.names = []
        #: the cameras of the fit (those with pixels), in the order of :attr:`names`
        self.cameras = []
        self.n_pixels = {}
        self.gains = {}
        # each camera's candidate pixels in threads, the draws in the cameras' order
        cands = per_camera_or_raise(lambda i: candidate_pixels(views[i], seg, settings.radius_mm),
                                    list(range(len(views))))
        # the draws in the cameras' order (one generator), then each camera's rays and
        # noise gains in threads
        draws = [draw_pixels(cands[ci], v.image.shape[1], settings.n_pixels, rng)
                 for ci, v in enumerate(views)]

        # with a few polygon blockers (sheets), each pixel's footprint too (FOOTPRINT_SS^2
        # sub-pixel rays): a shadow's edge along a pixel makes its centre ray a step of the
        # spot's position
        footprint = (surfaces is not None and 0 < surfaces.polys.shape[0] <= FOOTPRINT_MAX_POLYGONS
                     and FOOTPRINT_SS > 1)

        def camera_pixels(ci):
            v, uv = views[ci], draws[ci]
            o, d = v.camera.rays(uv)
            sn, sf = box_intervals(o, d, *box)
            keep = sf > sn
            o, d, sn, sf, uv = o[keep], d[keep], sn[keep], sf[keep], uv[keep]
            rr, cc = np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)
            sub = None
            if footprint:
                off = subpixel_offsets(FOOTPRINT_SS)
                o9, d9 = v.camera.rays((uv[:, None, :] + off[None]).reshape(-1, 2))
                sn9, sf9 = box_intervals(o9, d9, *box)
                k = off.shape[0]
                sub = (o9.reshape(-1, k, 3), d9.reshape(-1, k, 3), sn9.reshape(-1, k),
                       sf9.reshape(-1, k))
            y = np.asarray(v.image[rr, cc], np.float64)  # a float32 image's values as float64
            return (o, d, sn, sf, y, noise_gain_at(v.image, v.excluded, rr, cc), sub)

        drawn = [ci for ci in range(len(views)) if draws[ci].shape[0] > 0]
        pixels = per_camera_or_raise(camera_pixels, drawn)
        for ci, v in enumerate(views):
            if ci not in pixels or pixels[ci][4].size == 0:
                # nothing drawn, or every drawn pixel's ray misses the tank: not a camera of
                # this fit (its name would have no pixels, nor a column of the model)
                self.n_pixels[v.camera.name] = 0
                continue
            o, d, sn, sf, y, gain, sub = pixels[ci]
            if sub is not None:
                SUB.append(sub)
            O.append(o)
            D.append(d)
            SN.append(sn)
            SF.append(sf)
            Y.append(y.astype(np.float64))
            CAM.append(np.full(y.size, ci))
            A.append(gain)
            self.names.append(v.camera.name)
            self.cameras.append(v.camera)
            self.n_pixels[v.camera.name] = int(y.size)
            self.gains[v.camera.name] = float(np.median(gain))
        if not O:
            raise ValueError("no pixel to fit: every pixel near the beam is masked")
        self.o = np.concatenate(O)
        self.d = np.concatenate(D)
        self.sn = np.concatenate(SN)
        self.sf = np.concatenate(SF)
        self.y = np.concatenate(Y)
        self.cam = np.concatenate(CAM)
        self.gain = np.concatenate(A)
        if SUB:
            self.o_sub, self.d_sub, self.sn_sub, self.sf_sub = (
                np.concatenate([t[k] for t in SUB]) for k in range(4))
        cams = np.unique(self.cam)
        self.onehot = (self.cam[:, None] == cams[None, :]).astype(np.float64)
        ymax = float(np.max(np.abs(self.y))) if self.y.size else 1.0
        # Poisson floor: the variance of a pixel at 10 % of the median brightness, so
        # that a prediction of 0 where light is seen is a large but finite residual
        self.y_floor = 0.1 * float(np.median(np.maximum(self.y, 0.0)))
        self.v0 = (1e-6 * ymax) ** 2 + 1e-300

    def subset(self, per_camera: int) -> FitProblem:
        """A view of at most ``per_camera`` pixels of each camera (seeded draw, in order),
        sharing the settings; ``self`` when no camera has more."""
        rng = np.random.default_rng(self.settings.seed + 2)
        keep = []
        for ci in np.unique(self.cam):
            idx = np.flatnonzero(self.cam == ci)
            if idx.size > per_camera:
                idx = np.sort(rng.choice(idx, size=per_camera, replace=False))
            keep.append(idx)
        keep = np.concatenate(keep)
        if keep.size == self.y.size:
            return self
        sub = self._view()
        for name in ("o", "d", "sn", "sf", "y", "cam", "gain", "onehot"):
            setattr(sub, name, getattr(self, name)[keep])
        for name in ("extra", "double", "o_sub", "d_sub", "sn_sub", "sf_sub"):
            v = getattr(self, name)
            if v is not None:
                setattr(sub, name, v[keep])
        return sub

    def _view(self) -> FitProblem:
        out = object.__new__(FitProblem)
        out.__dict__.update(self.__dict__)
        return out

    def with_settings(self, settings: FitSettings) -> FitProblem:
        """A view of the same pixels with other settings (e.g. fewer nodes)."""
        out = self._view()
        out.settings = settings
        return out

    def with_lobe(self, lobe: tuple[NDArray, float, bool] | None) -> FitProblem:
        """A view whose every evaluation is the glossy model with this fixed normal, exponent
        and beam hypothesis ``(n, e, reflected)`` (None: the Lambertian model)."""
        out = self._view()
        out.lobe = lobe
        return out

    def with_others(self, extra: NDArray | None, hint: NDArray | None) -> FitProblem:
        """A view with other beams' halos as fixed extra columns ``(N, k)`` fitted with ``m``,
        and ``hint`` (a direction of ``m``) as a further start of the clamp's active set."""
        out = self._view()
        out.extra, out.hint = extra, hint
        return out

    def with_double(self, double: NDArray | None) -> FitProblem:
        """A view with a fixed double-scattering basis ``(N, 3)`` added to the halo's."""
        out = self._view()
        out.double = double
        return out

    def with_surfaces(self, surfaces: Surfaces) -> FitProblem:
        """A view with other blockers of reflected light (e.g. screens moved in depth); the
        pixels' footprints, set at construction, stay as they are."""
        out = self._view()
        out.surfaces = surfaces
        return out

    def with_beam(self, beam: Line3D) -> FitProblem:
        """A view whose candidate points lie on ``beam``."""
        out = self._view()
        out.beam = beam
        return out

    @classmethod
    def union(cls, probs: list[FitProblem]) -> FitProblem:
        """One problem over the union of the pixels of ``probs`` (a pixel drawn for two of
        them is kept once), with the first one's settings, beam and medium; the pixels'
        footprints where every one of them has footprints."""
        base = copy.copy(probs[0])
        keys = ("o", "d", "sn", "sf", "y", "gain")
        cat = {k: np.concatenate([getattr(p, k) for p in probs]) for k in keys}
        # camera index: re-map each problem's local indices to camera names
        names: list[str] = []
        for p in probs:
            for n in p.names:
                if n not in names:
                    names.append(n)
        cams_of = []
        for p in probs:  # p.cam holds view indices, in the order of p.names
            lut = np.array([names.index(n) for n in p.names], dtype=np.int64)
            cams_of.append(lut[np.unique(p.cam, return_inverse=True)[1].reshape(-1)])
        cam = np.concatenate(cams_of)
        # the same pixel selected for two beams has the same ray: keep it once
        rows = np.concatenate([cat["o"], cat["d"], cam[:, None].astype(np.float64)], axis=1)
        _, first = np.unique(rows, axis=0, return_index=True)
        first = np.sort(first)
        for k in keys:
            setattr(base, k, cat[k][first])
        # each pixel's footprint rays with it, where every problem has them (else the
        # centre rays only)
        feet = ("o_sub", "d_sub", "sn_sub", "sf_sub")
        with_feet = all(p.o_sub is not None for p in probs)
        for k in feet:
            setattr(base, k, np.concatenate([getattr(p, k) for p in probs])[first] if with_feet else None)
        base.cam = cam[first]
        base.names = names
        by_name = {c.name: c for p in probs for c in p.cameras}
        base.cameras = [by_name[n] for n in names]
        cams = np.arange(len(names))
        base.onehot = (base.cam[:, None] == cams[None, :]).astype(np.float64)
        base.n_pixels = {n: int(np.sum(base.cam == i)) for i, n in enumerate(names)}
        base.gains = {n: float(np.median(base.gain[base.cam == i])) for i, n in enumerate(names)
                      if np.any(base.cam == i)}
        ymax = float(np.max(np.abs(base.y))) if base.y.size else 1.0
        base.y_floor = 0.1 * float(np.median(np.maximum(base.y, 0.0)))
        base.v0 = (1e-6 * ymax) ** 2 + 1e-300
        base.extra = None
        base.lobe = None
        return base

    def centre_rays(self) -> FitProblem:
        """A view of the same pixels without their footprints (:attr:`o_sub`): each pixel
        its centre ray; ``self`` when it has none."""
        if self.o_sub is None:
            return self
        out = self.with_settings(self.settings)
        out.o_sub = out.d_sub = out.sn_sub = out.sf_sub = None
        return out

    #: the glossy model's fixed normal, exponent and beam hypothesis ``(n, e, reflected)``
    #: (:mod:`scatterscan.estimate.fit.glossy`): when set, every evaluation is that model's;
    #: None: the Lambertian model
    lobe: tuple[NDArray, float, bool] | None = None
    #: fixed extra model columns ``(N, k)`` fitted with ``m`` (the halos of a shot's
    #: other beams, :mod:`scatterscan.estimate.fit.multi`); None: none
    extra: NDArray | None = None

    #: fixed double-scattering basis ``(N, 3)`` added to the halo's (``fit_point`` with
    #: ``FitSettings.double_scattering``); None: single scattering only
    double: NDArray | None = None

    #: each pixel's sub-pixel rays ``(N, K, 3)``, ``(N, K)`` (:data:`FOOTPRINT_SS`), when the
    #: blockers have polygons (:func:`~scatterscan.physics.halo.halo_basis_footprint`);
    #: None: the centre rays only
    o_sub: NDArray | None = None
    d_sub: NDArray | None = None
    sn_sub: NDArray | None = None
    sf_sub: NDArray | None = None

    def basis(self, P, clamp):
        if self.o_sub is not None:
            G = halo_basis_footprint(self.o_sub, self.d_sub, self.sn_sub, self.sf_sub, P,
                                     self.medium, self.surfaces, clamp=clamp,
                                     n_nodes=self.settings.n_nodes)
        else:
            G = halo_basis(self.o, self.d, self.sn, self.sf, P, self.medium, self.surfaces,
                           clamp=clamp, n_nodes=self.settings.n_nodes)
        return G if self.double is None else G + self.double

    def double_basis(self, P, clamp, box):
        """The double-scattering basis at ``P`` on every pixel: exact on up to
        ``double_pixels`` per camera, linearly interpolated in between (over the view
        rays' closest approach to ``P``, in the plane across the camera's mean ray)."""
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        from ...physics.double import double_basis

        out = np.zeros((self.y.size, 3))
        rng = np.random.default_rng(self.settings.seed + 1)
        for ci in np.unique(self.cam):
            idx = np.flatnonzero(self.cam == ci)
            k = min(idx.size, max(self.settings.double_pixels, 3))
            sub = np.sort(rng.choice(idx, size=k, replace=False)) if k < idx.size else idx
            G2 = double_basis(self.o[sub], self.d[sub], self.sn[sub], self.sf[sub], P, self.medium,
                              self.surfaces, box, clamp=clamp)
            if sub.size == idx.size or sub.size < 8:
                out[sub] = G2
                continue
            dm = self.d[idx].mean(axis=0)
            dm /= np.linalg.norm(dm)
            a1 = np.cross(dm, [1.0, 0.0, 0.0] if abs(dm[0]) < 0.9 else [0.0, 1.0, 0.0])
            a1 /= np.linalg.norm(a1)
            a2 = np.cross(dm, a1)
            o, d = self.o[idx], self.d[idx]
            s0 = np.sum((P - o) * d, axis=1)
            e = o + s0[:, None] * d - P
            xy = np.stack([e @ a1, e @ a2], -1)
            pos = np.searchsorted(idx, sub)
            lin = LinearNDInterpolator(xy[pos], G2)(xy)
            near = NearestNDInterpolator(xy[pos], G2)(xy)
            out[idx] = np.where(np.isfinite(lin), lin, near)
            out[sub] = G2
        return out

    def double_fraction(self, P: NDArray, m: NDArray, box: tuple[NDArray, NDArray]) -> float:
        """The light scattered twice over the single-scattered halo at ``P`` for the
        intensity vector ``m``: the sums of both over a seeded subset of
        ``settings.double_probe_pixels`` pixels per camera (their centre rays)."""
        from ...physics.double import double_basis

        rng = np.random.default_rng(self.settings.seed + 3)
        sub = []
        for ci in np.unique(self.cam):
            idx = np.flatnonzero(self.cam == ci)
            k = min(idx.size, max(self.settings.double_probe_pixels, 1))
            sub.append(np.sort(rng.choice(idx, size=k, replace=False)))
        sel = np.concatenate(sub)
        G1 = halo_basis(self.o[sel], self.d[sel], self.sn[sel], self.sf[sel], P, self.medium, self.surfaces,
                        clamp=m, n_nodes=self.settings.n_nodes)
        G2 = double_basis(self.o[sel], self.d[sel], self.sn[sel], self.sf[sel], P, self.medium, self.surfaces,
                          box, clamp=m)
        single = float(np.sum(G1 @ m))
        return float(np.sum(G2 @ m)) / single if single > 0 else 0.0

    def var(self, pred):
        p = np.maximum(pred, 0.0)
        return self.gain * (p + self.y_floor) + (self.settings.rel_floor * p) ** 2 + self.v0

    def solve(self, G):
        """Robust weighted least squares for ``(m, c)``; returns the solution and ``2 rho(r)``.

        IRLS with Huber weights (``settings.irls`` re-weightings) in one Numba kernel
        (:func:`irls`); a singular normal matrix falls back to :meth:`solve_numpy`,
        which solves that pass by least squares."""
        A = np.ascontiguousarray(np.concatenate([G, self.onehot], axis=1))
        try:
            return irls(A, self.y, self.gain, float(self.y_floor), float(self.settings.rel_floor),
                         float(self.v0), float(self.settings.huber), int(self.settings.irls) + 1)
        except np.linalg.LinAlgError:
            return self.solve_numpy(G)

    def solve_numpy(self, G):
        """:meth:`solve` in NumPy (the same numbers to rounding), with a least-squares
        solve of a pass whose normal matrix is singular."""
        A = np.concatenate([G, self.onehot], axis=1)
        var = self.var(np.maximum(self.y, 0.0))
        hub = np.ones_like(self.y)
        k = self.settings.huber
        x = None
        for _ in range(self.settings.irls + 1):
            w = hub / var
            Aw = A * w[:, None]
            try:
                x = np.linalg.solve(A.T @ Aw, Aw.T @ self.y)
            except np.linalg.LinAlgError:
                x = np.linalg.lstsq(A * np.sqrt(w)[:, None], self.y * np.sqrt(w), rcond=None)[0]
            pred = A @ x
            var = self.var(pred)
            r = np.abs(self.y - pred) / np.sqrt(var)
            hub = np.where(r <= k, 1.0, k / np.maximum(r, 1e-300))
        # Huber loss, scaled so that it equals chi2 for inliers
        rho2 = np.where(r <= k, r * r, 2 * k * r - k * k)
        return x, rho2

    #: a further start of the clamp's active set (:meth:`evaluate`): the direction of the
    #: other beams' ``m`` in a joint fit of several beams (:mod:`scatterscan.estimate.fit.multi`)
    hint: NDArray | None = None

    def evaluate(self, t, clamp):
        """Loss at ``P(t)``, the best of the starts of the clamp's active set: ``-b`` (a
        surface facing the beam), ``clamp`` (e.g. the previous candidate's ``m``) and
        :attr:`hint` when set. The other starts run first; the start from ``-b`` stops
        once its ``m`` reaches the direction one of them settled on (the same active set:
        its further passes would repeat that start's)."""
        if self.lobe is not None:
            return self.evaluate_point(self.beam.at(t), clamp)
        done = [self._evaluate(t, start) for start in (clamp, self.hint) if start is not None]
        best = self._evaluate(t, -self.beam.direction, [d[1] for d in done])
        for other in done:
            if other[0] < best[0]:
                best = other
        return best

    def _evaluate(self, t, clamp, stop_at=()):
        """Loss at ``P(t)``: the clamp ``m . omega > 0`` is an active set, re-solved
        (at most ``clamp_passes`` times) until the direction of ``m`` is stable."""
        return self.evaluate_point(self.beam.at(t), clamp, stop_at=stop_at)

    def evaluate_point(self, P, clamp, passes=None, stop_at=()):
        """Loss at the 3D point ``P`` (on the beam or off it), as :meth:`_evaluate`
        (``passes``: at most that many active-set passes, default ``clamp_passes``;
        ``stop_at``: directions of ``m`` at which to stop, see :meth:`evaluate`); with
        :attr:`lobe` set, the glossy model's loss at ``P`` (``clamp`` unused)."""
        if self.lobe is not None:
            return self.lobe_loss(P, *self.lobe)[:3]
        best = None
        for _ in range(self.settings.clamp_passes if passes is None else passes):
            G = self.basis(P, clamp)
            if self.extra is not None:
                G = np.concatenate([G, self.extra], axis=1)
            x, r2 = self.solve(G)
            m = x[:3]
            loss = float(r2.sum())
            if best is None or loss < best[0]:
                best = (loss, m, r2)
            nm = np.linalg.norm(m)
            if clamp is not None and nm > 0 and \
                    np.dot(m, clamp) >= (1.0 - self.settings.clamp_tol) * nm * np.linalg.norm(clamp):
                break
            if nm == 0:
                break
            if any(np.dot(m, q) >= (1.0 - self.settings.clamp_stop_tol) * nm * np.linalg.norm(q)
                   for q in stop_at
                   if np.linalg.norm(q) > 0):
                break
            clamp = m
        return best

    def lobe_loss(self, P: NDArray, n: NDArray, exponent: float,
                  reflected: bool = False) -> tuple[float, NDArray, NDArray, float]:
        """The glossy model's loss at the point ``P`` with the normal ``n`` and the exponent.

        The model is ``y = a (G(P; n) n) + s L(P; n, b, e) + c_cam``: the Lambertian halo of
        the unit intensity vector ``n`` and the halo of a unit normalised Blinn-Phong lobe
        about the mirror direction of the incident beam (:func:`incident`), with ``a, s >= 0``
        and the per-camera offsets linear. Amplitudes that come out negative are dropped and
        the rest refitted (a lobe or a diffuse part cannot emit negative light).

        Parameters
        ----------
        P : (3,) ndarray
            The point, mm.
        n : (3,) ndarray
            Unit normal.
        exponent : float
            The lobe's Blinn-Phong exponent.
        reflected : bool
            Whether the beam is a mirror's reflected beam (:func:`incident`): the lobe is
            then about ``-b`` (where that beam goes), not about the mirror image of ``b``.

        Returns
        -------
        loss : float
            ``sum 2 rho(r)`` (the Huber loss of the fit, as :meth:`solve`).
        m : (3,) ndarray
            ``a n``: the diffuse part's intensity vector (its direction is the normal).
        r2 : ndarray
            Per-pixel loss terms.
        lobe : float
            ``s``, the lobe's amplitude.
        """
        G = self.basis(P, n)
        wi = incident(self.beam.direction, n, reflected)
        cols = [G @ n, halo_radiance(self.o, self.d, self.sn, self.sf, P, n, wi, 1.0,
                                     Lobe(0.0, 1.0, float(exponent)), self.medium, self.surfaces,
                                     self.settings.n_nodes)]
        keep = [0, 1]
        while True:
            # no column left: the offsets alone (a zero column keeps the solve's shape)
            A = np.stack([cols[k] for k in keep], 1) if keep else np.zeros((self.y.size, 1))
            if self.extra is not None:
                A = np.concatenate([A, self.extra], axis=1)
            x, r2 = self.solve(A)
            amps = x[: len(keep)]
            if np.all(amps >= 0):
                break
            keep = [k for k, a in zip(keep, amps, strict=True) if a >= 0]
        amp = dict(zip(keep, amps, strict=True))
        return float(r2.sum()), amp.get(0, 0.0) * np.asarray(n, float), r2, float(amp.get(1, 0.0))
