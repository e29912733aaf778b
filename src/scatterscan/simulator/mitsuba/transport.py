"""The laser's light transport in a Mitsuba scene: camera paths with next-event estimation
to the lit spots and to the beams.

One estimator per pixel sample: a path from the camera (sub-pixel position stratified over
the pixel: the box filter) traced by Mitsuba through the scene, refracted and reflected at
the tank walls by Mitsuba's ``dielectric``, reflected at the bodies by their Mitsuba BSDFs,
and scattered in the homogeneous medium (a collision on every segment that ends on nothing,
and on half of those that end on a body, at a distance from the exponential cut to the
segment; Henyey–Greenstein directions). Light is collected by two kinds of next-event estimation, both checked
for visibility with Mitsuba's ray tests:

* **the lit spots** (one per beam segment that ends on a body): a spot emits the power the
  beam brings there through the surface's BSDF (``I(w) = P f(l, w) cos``, Mitsuba's
  ``eval``); its points are rays of the Gaussian beam (random points of its cross-section)
  traced to the surface (:data:`FOOTPRINT_POINTS` per spot; each path draws one). Every
  medium segment of the path connects a point to the spot, sampled in front of the spot's
  tangent plane, equiangularly about the spot and weighted by the phase function
  (:class:`_AngleTable`), mixed with plain equiangular sampling; every non-specular surface
  vertex connects to it directly. The halo, its multiple scattering, and the light that
  the spot sends to other surfaces (and they on).
* **the beams** (Gaussian profile of standard deviation ``width``, the scene's beam): the
  camera's ray (and its specular continuations through walls or mirrors) samples a point
  about its closest approach to each beam from the beam's profile (the trail), and its first
  surface sees the beam directly (the lit spot itself); every later vertex connects to a
  point of the beam's axis sampled equiangularly (the beam's light scattered twice, the
  glow, and the light the trail sends to surfaces; the beam's width enters as a
  regularisation ``1/(d^2 + width^2)`` of the inverse square law).

The directions after a vertex are sampled from the phase function or the BSDF mixed with
directions about the direction to a spot (:meth:`ShotTransport._cone`), which bounds the
weight of a segment that passes close to the spot.

No path is counted twice: a path whose last vertex before the light is a medium point on a
segment is collected by that segment's estimator, never by a vertex of its own.
``max_depth`` bounds the number of interactions of the laser light (scatterings and
non-specular reflections, the spot's included; refraction at the walls and mirror
reflections do not count).

The result is split into components (:data:`COMPONENTS`) so that each effect can be
measured; the image is their sum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ...physics.medium import hg_phase
from ...physics.trail import BeamSegment
from .pixels import PixelRays, new_sampler, render_pixels
from .world import MitsubaWorld

__all__ = ["COMPONENTS", "TransportSettings", "ShotTransport"]

#: The components of a rendered shot (the image is their sum).
#: ``halo``: the spot's light scattered once into the camera's ray (what our simulator
#: renders); ``halo_multiple``: the spot's light after two or more interactions;
#: ``lit_surfaces``: surfaces lit by the spot, seen directly; ``trail``: the beam scattered
#: once into the camera's ray; ``spot``: the lit spot seen directly; ``glow``: the beam's
#: light scattered twice (or more); ``beam_lit_surfaces``: light from the trail reflected by
#: surfaces; ``mirrored``: halo, trail and spot seen through a specular reflection (the tank
#: walls' Fresnel reflection, a mirror-like body). The camera's ray may be refracted by the
#: walls in all of them.
COMPONENTS = ("halo", "halo_multiple", "lit_surfaces", "trail", "spot", "glow",
              "beam_lit_surfaces", "mirrored")

#: What a camera path is so far: camera and refractions only; and a specular reflection;
#: after a non-specular vertex.
DIRECT, MIRRORED, AFTER_VERTEX = 0, 1, 2


@dataclass(frozen=True)
class TransportSettings:
    """Sampling settings of :class:`ShotTransport`.

    Parameters
    ----------
    spp : int
        Camera paths per pixel.
    halo_samples : int
        Connections to each spot from the camera's own segment per path (the halo's
        samples per pixel are ``spp * halo_samples``; the box filter and the rest of the
        path need fewer than the halo).
    max_depth : int
        Most interactions of the laser light (>= 2: the halo and the trail).
    defensive : float
        Share of plain equiangular sampling in that connection (> 0 keeps it unbiased
        where the table is zero).
    guide : float
        Share of the directions after a vertex that are sampled about the direction to a
        spot (:meth:`ShotTransport._cone`) instead of from the phase function or BSDF.
    collide : float
        Probability of a collision on a medium segment that ends on a body (1 where it ends
        on nothing), instead of the medium's own ``1 - exp(-tau)``: multiple scattering gets
        as many samples as the surface.
    wavefront : int
        Paths traced at once (memory: about 1 kB each).
    seed : int
        Seed of the first pass (a render is reproducible for a seed).
    """

    spp: int = 64
    halo_samples: int = 4
    max_depth: int = 8
    defensive: float = 0.1
    guide: float = 0.5
    collide: float = 0.5
    wavefront: int = 1 << 21
    seed: int = 0

    def __post_init__(self) -> None:
        if self.spp < 1:
            raise ValueError(f"spp must be >= 1, got {self.spp}")
        if self.max_depth < 2:
            raise ValueError(f"max_depth must be >= 2 (the halo and the trail), got {self.max_depth}")
        if not 0 < self.defensive <= 1:
            raise ValueError(f"defensive must be in (0, 1], got {self.defensive}")
        if not 0 <= self.guide < 1:
            raise ValueError(f"guide must be in [0, 1), got {self.guide}")
        if not 0 < self.collide < 1:
            raise ValueError(f"collide must be in (0, 1), got {self.collide}")
        if self.wavefront < 1 or self.halo_samples < 1:
            raise ValueError("wavefront and halo_samples must be >= 1")


#: Shortest connection from a surface point to a spot's point, mm.
MIN_LINK = 1e-2
#: Points of each lit spot's footprint that the paths draw from.
FOOTPRINT_POINTS = 4096
#: Probability of a collision on a segment that ends on a specular-only surface (the walls:
#: most paths leave the tank there; the few Fresnel reflections still get sampled).
COLLIDE_SPECULAR = 0.9


class _AngleTable:
    """The phase function along a ray as a density of the equiangular angle.

    A point ``s = s0 + D tan(theta)`` of a ray seen from a source at distance ``D`` from
    it is lit along ``w = cos(theta) e + sin(theta) d`` and scatters toward the camera
    (``-d``) with ``cos = -sin(theta)``: the phase function along any ray is the same
    function ``p(-sin theta)`` of ``theta`` in ``[-pi/2, pi/2]``. Tabulated (piecewise
    constant on ``n`` bins), it is sampled on any ``[theta_a, theta_b]`` by inverting its
    cumulative sum.
    """

    def __init__(self, mi, g: float, n: int = 512):
        import drjit as dr

        self.dr, self.mi, self.n = dr, mi, n
        self.step = math.pi / n
        th = -math.pi / 2 + (np.arange(n) + 0.5) * self.step
        w = hg_phase(-np.sin(th), g)
        self.w = mi.Float(w)
        self.cum = mi.Float(np.concatenate([[0.0], np.cumsum(w * self.step)]))

    def _bin(self, theta):
        dr = self.dr
        return self.mi.UInt32(dr.clip(dr.floor((theta + math.pi / 2) / self.step), 0, self.n - 1))

    def density(self, theta):
        """Unnormalised density at ``theta`` (the tabulated phase function)."""
        return self.dr.gather(self.mi.Float, self.w, self._bin(theta))

    def cdf(self, theta):
        """Its integral from ``-pi/2`` to ``theta``."""
        dr, mi = self.dr, self.mi
        i = self._bin(theta)
        left = -math.pi / 2 + mi.Float(i) * self.step
        return dr.gather(mi.Float, self.cum, i) + (theta - left) * dr.gather(mi.Float, self.w, i)

    def sample(self, c_lo, c_hi, u):
        """The angle whose integral is ``c_lo + u (c_hi - c_lo)``."""
        dr, mi = self.dr, self.mi
        c = c_lo + u * (c_hi - c_lo)
        i = dr.binary_search(0, self.n - 1, lambda j: dr.gather(mi.Float, self.cum, j + 1) <= c)
        left = -math.pi / 2 + mi.Float(i) * self.step
        return left + (c - dr.gather(mi.Float, self.cum, i)) / dr.gather(mi.Float, self.w, i)


@dataclass(frozen=True)
class _BeamVars:
    """A beam segment as opaque Mitsuba values (the same kernels serve every shot)."""

    A: object
    b: object
    length: object
    power: object
    width: object

    @classmethod
    def of(cls, mi, seg: BeamSegment) -> _BeamVars:
        import drjit as dr

        return cls(dr.opaque(mi.Point3f, seg.start.tolist()), dr.opaque(mi.Vector3f, seg.direction.tolist()),
                   dr.opaque(mi.Float, seg.length), dr.opaque(mi.Float, seg.power),
                   dr.opaque(mi.Float, seg.width))


@dataclass(frozen=True)
class _SpotBeam:
    """A beam segment that ends on a body: where its spot is, and that body's shape."""

    beam: BeamSegment
    lead: float  # the footprint rays start this far along the beam (past a mirror)
    shape: object
    bsdf: object


@dataclass
class _Source:
    """Per path: a sampled point of a lit spot (its surface interaction) and its power."""

    si: object
    power: object


class ShotTransport:
    """The transport of one shot's beams in a :class:`MitsubaWorld` (see the module).

    Parameters
    ----------
    mi : module
        Mitsuba, loaded.
    world : MitsubaWorld
        The scene (``purpose="laser"``).
    beams : list of BeamSegment
        Every beam segment of the shot (all beams, and their mirror reflections), as
        :func:`scatterscan.simulator.render.trace_shot` finds them.
    on_surface : list of bool
        Per segment: whether it starts on a surface (a mirror's reflected beam) rather
        than at a laser.
    settings : TransportSettings
        Sampling.
    """

    def __init__(self, mi, world: MitsubaWorld, beams: list[BeamSegment], on_surface: list[bool],
                 settings: TransportSettings = TransportSettings()):
        import drjit as dr

        self.mi, self.dr = mi, dr
        self.world = world
        self.scene = world.scene
        self.beams = [_BeamVars.of(mi, seg) for seg in beams]
        self.settings = settings
        med = world.medium
        self.sigma_t, self.sigma_s = float(med.sigma_t), float(med.sigma_s)
        self.albedo = float(med.albedo)
        self.phase = mi.load_dict({"type": "hg", "g": float(med.g)})
        self.angles = _AngleTable(mi, float(med.g))
        self.bbox = mi.BoundingBox3f(world.box[0].tolist(), world.box[1].tolist())
        self.bsdf_ctx = mi.BSDFContext()
        self.phase_ctx = mi.PhaseFunctionContext(None)
        found = [self._spot_beam(seg, on) for seg, on in zip(beams, on_surface, strict=True)]
        self.spot_beams = []
        self.footprints = []
        for sb in found:
            if sb is not None:
                self.footprints.append(self._footprint(sb, FOOTPRINT_POINTS))
                self.spot_beams.append(sb)
        self.seconds = 0.0

    # ---------------------------------------------------------------- helpers
    def _phase(self, wi, wo):
        """Henyey–Greenstein value for ``wi`` (toward where the light goes on) and ``wo``
        (toward where it came from), Mitsuba's convention."""
        mi = self.mi
        mei = self.dr.zeros(mi.MediumInteraction3f)
        mei.wi = wi
        mei.sh_frame = mi.Frame3f(wi)
        return self.phase.eval_pdf(self.phase_ctx, mei, wo)[0][0]

    def _eval(self, si, wo_world, active):
        """``f cos`` of the BSDF at ``si`` toward world direction ``wo_world``."""
        bsdf = si.bsdf()
        return bsdf.eval(self.bsdf_ctx, si, si.to_local(wo_world), active)[0]

    def _visible(self, ray, active):
        return active & ~self.scene.ray_test(ray, active)

    def _gauss2(self, sampler):
        """Two independent standard normal numbers (Box–Muller)."""
        dr = self.dr
        u = sampler.next_2d()
        r = dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - u.x, 1e-30)))
        s, c = dr.sincos(2.0 * math.pi * u.y)
        return r * c, r * s

    # ---------------------------------------------------------------- sources
    def _spot_beam(self, beam: BeamSegment, on_surface: bool) -> _SpotBeam | None:
        """The body whose surface ``beam``'s axis meets (None: a wall, or nothing)."""
        mi, dr = self.mi, self.dr
        # a reflected beam starts on the mirror: its rays begin past the mirror's surface
        lead = 10.0 * beam.width if on_surface else 0.0
        ray = mi.Ray3f(mi.Point3f(*(beam.start + lead * beam.direction).tolist()),
                       mi.Vector3f(*beam.direction.tolist()))
        ray.maxt = beam.length - lead + 1.0
        si = self.scene.ray_intersect(ray)
        for shape, _ in self.world.body_shapes:
            if dr.all(si.is_valid() & (si.shape == mi.ShapePtr(shape))):
                return _SpotBeam(beam, lead, shape, shape.bsdf())
        return None

    def _footprint(self, sb: _SpotBeam, n: int) -> _Source:
        """``n`` points of ``sb``'s spot: rays of the Gaussian beam (random points of its
        cross-section) traced to the spot's body; power 0 where a ray meets another body.
        Each path draws one of them (:meth:`_sources`)."""
        mi, dr = self.mi, self.dr
        beam = sb.beam
        b = np.asarray(beam.direction, float)
        e1 = np.cross(b, [1.0, 0, 0] if abs(b[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(b, e1)
        g1, g2 = self._gauss2(self._sampler(self.settings.seed, 1000 + len(self.spot_beams), n))
        start = beam.start + sb.lead * b
        o = mi.Point3f(*start.tolist()) + beam.width * (g1 * mi.Vector3f(*e1.tolist())
                                                       + g2 * mi.Vector3f(*e2.tolist()))
        ray = mi.Ray3f(o, mi.Vector3f(*b.tolist()))
        ray.maxt = beam.length - sb.lead + 10.0 + 20.0 * beam.width
        hit = self.scene.ray_intersect(ray)
        valid = hit.is_valid() & (hit.shape == mi.ShapePtr(sb.shape))
        power = beam.power * dr.exp(-self.sigma_t * (hit.t + sb.lead))
        # what the spot's BSDF and the shadow rays read
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.p, si.n, si.sh_frame, si.wi, si.uv, si.t = (hit.p, hit.n, hit.sh_frame, hit.wi, hit.uv,
                                                       hit.t)
        src = _Source(si, dr.select(valid, power, 0.0))
        dr.eval(src.si, src.power)
        return src

    def _sources(self, sampler) -> list[_Source]:
        """Per path, one point of each spot's footprint table."""
        mi, dr = self.mi, self.dr
        out = []
        for table in self.footprints:
            n = dr.width(table.power)
            i = mi.UInt32(dr.minimum(sampler.next_1d() * n, n - 1))
            out.append(_Source(dr.gather(type(table.si), table.si, i),
                               dr.gather(mi.Float, table.power, i)))
        return out

    def _spot_intensity(self, sb: _SpotBeam, src: _Source, w, active):
        """Intensity (W/sr) of the sampled spot toward unit direction ``w``."""
        f = sb.bsdf.eval(self.bsdf_ctx, src.si, src.si.to_local(w), active & (src.power > 0))[0]
        return src.power * f

    # ---------------------------------------------------------------- spot connections
    def _halo_segment(self, ray, a, b, active, sb: _SpotBeam, src: _Source, sampler):
        """Light of ``src`` scattered once on the medium segment ``[a, b]`` of ``ray``.

        The point is sampled on the part of the segment in front of the spot's tangent
        plane (the spot reflects only there), equiangularly about the spot
        (``s = s0 + D tan(theta)``, which takes out the inverse square law) and from the
        phase function along the ray (:class:`_AngleTable`), mixed with plain equiangular
        sampling (share ``defensive``).
        """
        dr, st = self.dr, self.settings
        o, d = ray.o, ray.d
        P = src.si.p
        n = src.si.sh_frame.n
        n = dr.mulsign(n, dr.dot(n, src.si.to_world(src.si.wi)))  # the lit side
        nd = dr.dot(n, d)
        s_plane = dr.dot(n, P - o) / dr.select(nd == 0, 1e-30, nd)
        front = dr.dot(n, o - P) > 0
        lo = dr.select(nd > 0, dr.maximum(a, s_plane), a)
        hi = dr.select(nd < 0, dr.minimum(b, s_plane), b)
        lit = dr.select(nd == 0, front, hi > lo)
        s0 = dr.dot(P - o, d)
        D = dr.maximum(dr.norm(o + s0 * d - P), 1e-6)
        tha = dr.atan2(lo - s0, D)
        thb = dr.atan2(hi - s0, D)
        width = dr.maximum(thb - tha, 0.0)
        ca, cb = self.angles.cdf(tha), self.angles.cdf(thb)
        u_mix, u = sampler.next_1d(), sampler.next_1d()
        th = dr.select(u_mix < st.defensive, tha + u * width, self.angles.sample(ca, cb, u))
        th = dr.clip(th, tha, thb)
        pdf_th = (st.defensive / dr.maximum(width, 1e-30)
                  + (1 - st.defensive) * self.angles.density(th) / dr.maximum(cb - ca, 1e-30))
        s = s0 + D * dr.tan(th)
        y = o + s * d
        wv = y - P
        dist = dr.norm(wv)
        w = wv / dr.maximum(dist, 1e-12)
        ok = active & lit & (src.power > 0) & (width > 0)
        vis = self._visible(src.si.spawn_ray_to(y), ok)
        # ds / dist^2 = dtheta / D: the 1/dist^2 of the spot is in the sampling density
        val = (self.sigma_s * self._phase(-d, -w) * self._spot_intensity(sb, src, w, ok)
               * dr.exp(-self.sigma_t * (s - a + dist)) / (D * dr.maximum(pdf_th, 1e-30)))
        return dr.select(vis, val, 0.0)

    def _spot_at_surface(self, si, active, sb: _SpotBeam, src: _Source):
        """Light of ``src`` reflected toward the path at surface vertex ``si``."""
        dr = self.dr
        wv = si.p - src.si.p
        dist2 = dr.squared_norm(wv)
        w = wv * dr.rsqrt(dr.maximum(dist2, 1e-24))
        # closer than MIN_LINK the float32 positions decide the cosines (a flat surface's
        # own spot: exactly 0); a curved one gives 1/(4 R^2) there: nothing is lost
        ok = active & (src.power > 0) & (dist2 > MIN_LINK**2)
        vis = self._visible(si.spawn_ray_to(src.si.p), ok)
        val = (self._eval(si, -w, ok) * self._spot_intensity(sb, src, w, ok)
               * dr.exp(-self.sigma_t * dr.sqrt(dist2)) / dr.maximum(dist2, 1e-24))
        return dr.select(vis, val, 0.0)

    # ---------------------------------------------------------------- beam connections
    def _trail_segment(self, ray, a, b, active, beam: _BeamVars, sampler):
        """The beam scattered once into the medium segment ``[a, b]`` of ``ray`` (a point
        sampled from the beam's Gaussian profile along the ray, about its closest approach)."""
        mi, dr = self.mi, self.dr
        A, bb, sig = beam.A, beam.b, beam.width
        o, d = ray.o, ray.d
        c = dr.dot(d, bb)
        r = o - A
        sin2 = dr.maximum(1.0 - c * c, 1e-8)
        rd, rb = dr.dot(r, d), dr.dot(r, bb)
        s_star = (c * rb - rd) / sin2
        sig_s = sig / dr.sqrt(sin2)
        g, _ = self._gauss2(sampler)
        s = s_star + sig_s * g
        pdf = dr.exp(-0.5 * g * g) / (math.sqrt(2 * math.pi) * sig_s)
        y = o + s * d
        tb = dr.dot(y - A, bb)
        q = y - A - tb * bb
        ok = active & (s > a) & (s < b) & (tb > 0) & (tb < beam.length)
        back = mi.Ray3f(y, -bb)
        back.maxt = dr.maximum(tb - 1e-3, 0.0)
        vis = self._visible(back, ok)
        E = (beam.power / (2 * math.pi * sig * sig) * dr.exp(-self.sigma_t * tb)
             * dr.exp(-0.5 * dr.squared_norm(q) / (sig * sig)))
        val = (self.sigma_s * self._phase(-d, -bb) * E * dr.exp(-self.sigma_t * (s - a))
               / dr.maximum(pdf, 1e-30))
        return dr.select(vis, val, 0.0)

    def _beam_at_surface(self, si, active, beam: _BeamVars):
        """The beam's light reflected at ``si`` (the lit spot seen by the camera)."""
        dr = self.dr
        A, bb, sig = beam.A, beam.b, beam.width
        tb = dr.dot(si.p - A, bb)
        q = si.p - A - tb * bb
        ok = active & (tb > 0)
        back = si.spawn_ray(-bb)
        back.maxt = dr.maximum(tb - 1e-3, 0.0)
        vis = self._visible(back, ok)
        E = (beam.power / (2 * math.pi * sig * sig) * dr.exp(-self.sigma_t * tb)
             * dr.exp(-0.5 * dr.squared_norm(q) / (sig * sig)))
        return dr.select(vis, self._eval(si, -bb, ok) * E, 0.0)

    def _beam_line(self, p, active, beam: _BeamVars, sampler, si=None, d_in=None):
        """Light of ``beam`` scattered once on its way to vertex ``p`` (a point of the axis
        sampled equiangularly about ``p``), reflected there by the surface ``si`` or, for a
        medium vertex (``si`` None), scattered by the phase function from the path's
        direction ``d_in``."""
        mi, dr = self.mi, self.dr
        A, bb, sig = beam.A, beam.b, beam.width
        t0 = dr.dot(p - A, bb)
        foot = p - A - t0 * bb
        D = dr.sqrt(dr.squared_norm(foot) + sig * sig)
        tha = dr.atan2(-t0, D)
        width = dr.atan2(beam.length - t0, D) - tha
        th = tha + sampler.next_1d() * width
        t = t0 + D * dr.tan(th)
        z = A + t * bb
        wv = p - z
        dist = dr.norm(wv)
        w = wv / dr.maximum(dist, 1e-12)
        ok = active & (width > 0)
        if si is None:
            ray = mi.Ray3f(z, w)
            ray.maxt = dist * (1 - 1e-4)
        else:
            ray = si.spawn_ray_to(z)
        vis = self._visible(ray, ok)
        line = self.sigma_s * self._phase(-bb, w) * beam.power * dr.exp(-self.sigma_t * t)
        # 1 / (dist^2 + sig^2) over the equiangular density in t: width / D
        f = self._phase(-d_in, -w) if si is None else self._eval(si, -w, ok)
        val = f * line * dr.exp(-self.sigma_t * dist) * width / D
        return dr.select(vis, val, 0.0)

    # ---------------------------------------------------------------- paths
    def _trace(self, ray, lane, seed: int, acc: dict) -> None:
        """Trace camera paths ``ray`` (one per ``lane`` of ``acc``), adding their light.

        After each vertex the paths still alive are compacted, so that the later (rarer)
        vertices cost what they hold; every step draws fresh random numbers (seeded by
        ``seed`` and the step).
        """
        mi, dr, st = self.mi, self.dr, self.settings
        M = st.max_depth
        n = dr.width(lane)
        sampler = self._sampler(seed, 0, n)
        beta = dr.full(mi.Float, 1.0, n)
        k = dr.zeros(mi.UInt32, n)  # non-specular vertices on the camera path so far
        # what the path is so far: DIRECT (camera and refractions), MIRRORED (and a specular
        # reflection: the walls' Fresnel reflection, a mirror), or after a non-specular vertex
        view = dr.full(mi.UInt32, DIRECT, n)
        sources = self._sources(sampler)
        for step in range(M + 8):
            if step:
                sampler = self._sampler(seed, step, dr.width(lane))

            keep = mi.Bool(True)
            if self.world.walls is not None:
                ray, beta, view, keep = self._skip_specular(ray, beta, view,
                                                            seed * 1000003 + 101 * (step + 1))
            if not dr.all(keep):
                idx = dr.compress(keep)
                if dr.width(idx) == 0:
                    break
                ray, beta, k, view, lane, sources = self._gather(idx, ray, beta, k, view, lane, sources)
                sampler = self._sampler(seed, 32 + step, dr.width(lane))
            local = {c: dr.zeros(mi.Float, dr.width(lane)) for c in COMPONENTS}
            si = self.scene.ray_intersect(ray)
            hit = si.is_valid()
            bhit, mint, maxt = self.bbox.ray_intersect(ray)
            a = dr.maximum(mint, 0.0)
            b = dr.minimum(maxt, dr.select(hit, si.t, dr.inf))
            seg = bhit & (b > a)
            first = k == 0
            spec = view <= MIRRORED
            direct = view == DIRECT
            # the camera's own segment (the first step) gets several spot connections
            n_nee = st.halo_samples if step == 0 else 1
            for sb, src in zip(self.spot_beams, sources, strict=True):
                for _ in range(n_nee):
                    v = self._halo_segment(ray, a, b, seg & (k + 2 <= M), sb, src, sampler) / n_nee
                    self._add(local, beta, "halo", first & direct, v)
                    self._add(local, beta, "mirrored", first & ~direct, v)
                    self._add(local, beta, "halo_multiple", ~first, v)
            for bm in self.beams:
                v = self._trail_segment(ray, a, b, seg & spec, bm, sampler)
                self._add(local, beta, "trail", direct, v)
                self._add(local, beta, "mirrored", ~direct, v)
            # the next vertex: a collision on the segment, with probability q, at a distance
            # from the exponential cut to the segment, or the surface (weights (1 - T) albedo
            # / q and T / (1 - q), T the segment's transmittance). q = 1 where the segment
            # ends on nothing, ``collide`` where it ends on a body, COLLIDE_SPECULAR on a
            # specular-only surface (the walls), 0 where a collision adds no light (depth):
            # many more paths scatter than the medium's few per cent would send
            bsdf = si.bsdf()
            smooth_hit = hit & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            T = dr.exp(-self.sigma_t * dr.select(seg, b - a, 0.0))
            q = dr.select(hit, dr.select(smooth_hit, st.collide, COLLIDE_SPECULAR), 1.0)
            q = dr.select(seg & (k + 2 <= M), q, 0.0)  # the glow (laser, beam point, y) counts
            scat = sampler.next_1d() < q
            u = sampler.next_1d()
            tff = a - dr.log(dr.maximum(1.0 - u * (1.0 - T), 1e-30)) / self.sigma_t
            surf = hit & ~scat
            y = ray(tff)
            beta = dr.select(scat, beta * self.albedo * (1.0 - T) / dr.maximum(q, 1e-30),
                             dr.select(surf, beta * T / dr.maximum(1.0 - q, 1e-30), beta))
            # -- medium vertex
            for bm in self.beams:
                self._add(local, beta, "glow", scat, self._beam_line(y, scat, bm, sampler, d_in=ray.d))
            scat = scat & (k + 3 <= M)  # a later vertex still adds light
            spots = [src.si.p for src in sources]
            wo_m, w_m = self._continue_medium(ray.d, y, spots, sampler, scat)
            # -- surface vertex
            smooth = surf & smooth_hit
            nee = smooth & (k + 2 <= M)
            for sb, src in zip(self.spot_beams, sources, strict=True):
                v = self._spot_at_surface(si, nee, sb, src)
                self._add(local, beta, "lit_surfaces", first, v)
                self._add(local, beta, "halo_multiple", ~first, v)
            for bm in self.beams:
                v = self._beam_at_surface(si, smooth & spec, bm)
                self._add(local, beta, "spot", direct, v)
                self._add(local, beta, "mirrored", ~direct, v)
                self._add(local, beta, "beam_lit_surfaces", nee, self._beam_line(si.p, nee, bm, sampler, si=si))
            wo_s, weight, delta, eta = self._continue_surface(si, bsdf, smooth, spots, sampler, surf)
            k_surf = dr.select(delta, k, k + 1)
            go_surf = surf & (weight > 0) & (k_surf + 2 <= M)
            # -- continue the paths still alive, compacted
            alive = scat | go_surf
            o_next = dr.select(scat, y, si.spawn_ray(wo_s).o)
            ray = mi.Ray3f(o_next, dr.select(scat, wo_m, wo_s))
            beta = dr.select(go_surf, beta * weight, dr.select(scat, beta * w_m, beta))
            k = dr.select(scat, k + 1, dr.select(go_surf, k_surf, k))
            view = dr.select(go_surf & delta, dr.select(eta == 1, dr.maximum(view, MIRRORED), view),
                             AFTER_VERTEX)
            dr.eval(ray, beta, k, view, alive, local)
            for c in COMPONENTS:
                dr.scatter_reduce(dr.ReduceOp.Add, acc[c], local[c], lane)
            idx = dr.compress(alive)
            if dr.width(idx) == 0:
                break
            ray, beta, k, view, lane, sources = self._gather(idx, ray, beta, k, view, lane, sources)

    # ---------------------------------------------------------------- continuations
    def _cone(self, x, spots, sampler):
        """A direction from ``x`` about the direction to one of ``spots`` (picked at random),
        its angle ``gamma`` from it uniform in ``[0, pi]``: density ``1 / (2 pi^2 sin gamma)``,
        which cancels the ``1/D`` of a segment passing at ``D = r sin gamma`` from the spot."""
        mi, dr = self.mi, self.dr
        u = sampler.next_1d()
        axis = spots[0] - x
        for j in range(1, len(spots)):
            axis = dr.select(u * len(spots) >= j, spots[j] - x, axis)
        frame = mi.Frame3f(dr.normalize(axis))
        v = sampler.next_2d()
        sg, cg = dr.sincos(math.pi * v.x)
        sp, cp = dr.sincos(2 * math.pi * v.y)
        return frame.to_world(mi.Vector3f(sg * cp, sg * sp, cg))

    def _cone_pdf(self, x, spots, w):
        """Density of :meth:`_cone` at unit direction ``w`` (the mean over the spots)."""
        dr = self.dr
        pdf = 0.0
        for P in spots:
            c = dr.dot(w, dr.normalize(P - x))
            pdf += 1.0 / (2 * math.pi**2 * dr.maximum(dr.safe_sqrt(1 - c * c), 1e-12))
        return pdf / len(spots)

    def _continue_medium(self, d, y, spots, sampler, active):
        """Next direction from medium vertex ``y`` (the path arrived along ``d``) and its
        weight: the phase function's sampling mixed with :meth:`_cone` (share ``guide``),
        the weight ``p / pdf_mix``."""
        mi, dr, g = self.mi, self.dr, self.settings.guide
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.wi = -d
        mei.sh_frame = mi.Frame3f(mei.wi)
        mei.p = y
        wo_p, _, pdf_p = self.phase.sample(self.phase_ctx, mei, sampler.next_1d(),
                                           sampler.next_2d(), active)
        if not spots or g == 0:
            return wo_p, mi.Float(1.0)
        use_cone = sampler.next_1d() < g
        wo = dr.select(use_cone, self._cone(y, spots, sampler), wo_p)
        p = dr.select(use_cone, self._phase(-d, wo), pdf_p)
        pdf = (1 - g) * p + g * self._cone_pdf(y, spots, wo)
        return wo, p / dr.maximum(pdf, 1e-30)

    def _continue_surface(self, si, bsdf, smooth, spots, sampler, active):
        """Next direction (world), weight and whether it is a delta event, at surface
        ``si``: the BSDF's sampling, mixed with :meth:`_cone` (share ``guide``) where the
        BSDF has a non-delta part."""
        mi, dr, g = self.mi, self.dr, self.settings.guide
        bs, w = bsdf.sample(self.bsdf_ctx, si, sampler.next_1d(), sampler.next_2d(), active)
        w = w[0]
        delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        wo_b = si.to_world(bs.wo)
        if not spots or g == 0:
            return wo_b, w, delta, bs.eta
        guided = smooth & active
        use_cone = guided & (sampler.next_1d() < g)
        wo_c = self._cone(si.p, spots, sampler)
        f_c, pdf_c = bsdf.eval_pdf(self.bsdf_ctx, si, si.to_local(wo_c), use_cone)
        wo = dr.select(use_cone, wo_c, wo_b)
        f = dr.select(use_cone, f_c[0], w * bs.pdf)
        pdf_b = dr.select(use_cone, pdf_c, bs.pdf)
        mix = f / dr.maximum((1 - g) * pdf_b + g * self._cone_pdf(si.p, spots, wo), 1e-30)
        weight = dr.select(guided, dr.select(delta & ~use_cone, w / (1 - g), mix), w)
        return wo, weight, delta & ~use_cone, dr.select(use_cone, 1.0, bs.eta)

    def _gather(self, idx, ray, beta, k, view, lane, sources):
        """The paths ``idx`` of the path state (evaluated)."""
        dr = self.dr
        ray, beta, k, view, lane = (dr.gather(type(x), x, idx) for x in (ray, beta, k, view, lane))
        sources = [_Source(dr.gather(type(src.si), src.si, idx),
                           dr.gather(type(src.power), src.power, idx)) for src in sources]
        dr.eval(ray, beta, k, view, lane, [(src.si, src.power) for src in sources])
        return ray, beta, k, view, lane, sources

    def _skip_specular(self, ray, beta, view, seed: int, steps: int = 4):
        """Carry paths across the tank walls while their segment has no medium: nothing is
        collected there (the bodies are inside the medium box), so the full step is not
        needed, and the walls alone (:attr:`MitsubaWorld.walls`) are traced. Returns the
        rays, weights, views (a reflection makes a DIRECT path MIRRORED), and which paths
        go on (a path that leaves the tank stops). Each round works on the paths that the
        previous one carried on only."""
        mi, dr = self.mi, self.dr
        keep = dr.full(mi.Bool, True, dr.width(beta))
        cur = dr.arange(mi.UInt32, dr.width(beta))
        dr.eval(ray, beta, view, keep)
        for i in range(steps):
            # which paths cross a wall next (a cheap test), then the crossing for those only
            r = dr.gather(mi.Ray3f, ray, cur)
            pi = self.world.walls.ray_intersect_preliminary(r)
            bhit, mint, maxt = self.bbox.ray_intersect(r)
            b = dr.minimum(maxt, dr.select(pi.is_valid(), pi.t, dr.inf))
            empty = ~(bhit & (b > dr.maximum(mint, 0.0)))
            dr.scatter(keep, False, cur, empty & ~pi.is_valid())
            go = empty & pi.is_valid()
            dr.eval(keep, go)
            cur = dr.gather(mi.UInt32, cur, dr.compress(go))
            if dr.width(cur) == 0:
                break
            sampler = self._sampler(seed, i, dr.width(cur))
            r = dr.gather(mi.Ray3f, ray, cur)
            si = self.world.walls.ray_intersect(r)
            bsdf = si.bsdf()
            bs, w = bsdf.sample(self.bsdf_ctx, si, sampler.next_1d(), sampler.next_2d(), si.is_valid())
            ok = si.is_valid() & (w[0] > 0)
            dr.scatter(ray, si.spawn_ray(si.to_world(bs.wo)), cur, ok)
            dr.scatter(beta, dr.gather(mi.Float, beta, cur) * w[0], cur, ok)
            dr.scatter(view, dr.maximum(dr.gather(mi.UInt32, view, cur), MIRRORED), cur,
                       ok & (bs.eta == 1))
            dr.scatter(keep, False, cur, ~ok)
            dr.eval(ray, beta, view, keep)
        return ray, beta, view, keep

    def _add(self, local, beta, name, mask, value):
        """Add ``beta * value`` of the paths in ``mask`` to ``local[name]`` (per path)."""
        v = beta * value
        local[name] = local[name] + self.dr.select(mask & self.dr.isfinite(v), v, 0.0)

    def _sampler(self, seed: int, step: int, n: int):
        return new_sampler(self.mi, seed * 64 + step, n)

    def render(self, rays: PixelRays) -> dict[str, np.ndarray]:
        """Mean radiance of each :data:`COMPONENTS` over every pixel's footprint, ``(H, W)``
        float64, in radiance at the camera (air)."""
        st = self.settings
        t0 = time.perf_counter()
        out = render_pixels(self.mi, rays, st.spp, st.wavefront, st.seed, self._trace, COMPONENTS)
        self.seconds = time.perf_counter() - t0
        return out
