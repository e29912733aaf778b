"""Our scene materials as Mitsuba BSDFs.

* ``model = "blinn-phong"`` (ours: Lambertian ``rho_d`` + normalised Blinn–Phong
  ``rho_g (e + 2) / (2 pi) (n . h)^e`` + mirror ``rho_m``, two-sided) has no Mitsuba plugin:
  :func:`register_plugins` registers one written here, ``scatterscan_blinnphong``, with the
  same definition as :class:`scatterscan.physics.halo.Lobe` (whose parameters it takes) and
  the mirror part as a delta reflection.
* ``roughplastic``: Mitsuba's ``roughplastic`` (diffuse base ``rho_d`` under a rough
  dielectric coating of index ``ior`` against the medium's index).
* ``roughconductor``: ``rho_d / pi`` + ``rho_s`` times Mitsuba's ideal ``roughconductor``
  (Fresnel reflectance 1), mixed by ``blendbsdf``.

Every target BSDF is two-sided (Mitsuba's microfacet plugins are wrapped in ``twosided``), as
our renderer's surfaces are. Under room light a body is a two-sided Lambertian of albedo
``material.albedo_room`` (the key's meaning in both renderers).
"""

from __future__ import annotations

from ..scene import Material

__all__ = ["PLUGIN", "register_plugins", "bsdf_dict", "room_bsdf_dict"]

#: Name of the registered plugin of our ``blinn-phong`` material.
PLUGIN = "scatterscan_blinnphong"

_REGISTERED: set[str] = set()


def bsdf_dict(material: Material, ext_ior: float = 1.0) -> dict:
    """Mitsuba dict of ``material`` (``ext_ior``: index of the medium around the body)."""
    if material.model == "blinn-phong":
        return {"type": PLUGIN, "rho_d": material.rho_d, "rho_g": material.rho_g,
                "exponent": material.exponent, "rho_m": material.rho_m}
    rough = {"distribution": material.distribution or "ggx", "alpha": material.alpha}
    if material.model == "roughplastic":
        inner = {"type": "roughplastic", **rough, "int_ior": material.ior or 1.5,
                 "ext_ior": ext_ior, "nonlinear": False,
                 "diffuse_reflectance": {"type": "uniform", "value": material.rho_d}}
        return {"type": "twosided", "bsdf": inner}
    total = material.rho_d + material.specular
    if total == 0:
        return {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.0}}
    # blendbsdf: (1 - w) first + w second, both scaled by the total reflectance
    lobe = {"type": "roughconductor", **rough, "material": "none",
            "specular_reflectance": {"type": "uniform", "value": total}}
    diffuse = {"type": "diffuse", "reflectance": {"type": "uniform", "value": total}}
    inner = {"type": "blendbsdf", "weight": {"type": "uniform", "value": material.specular / total},
             "bsdf_0": diffuse, "bsdf_1": lobe}
    return {"type": "twosided", "bsdf": inner}


def room_bsdf_dict(material: Material) -> dict:
    """The body under room light: two-sided Lambertian of albedo ``material.albedo_room``."""
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
        "type": "uniform", "value": material.albedo_room}}}


def register_plugins(mi) -> None:
    """Register :data:`PLUGIN` with the loaded ``mi`` module (once per variant)."""
    if mi.variant() in _REGISTERED:
        return
    cls = _blinn_phong_class(mi)
    mi.register_bsdf(PLUGIN, lambda props: cls(props))
    _REGISTERED.add(mi.variant())


def _blinn_phong_class(mi):
    """The ``blinn-phong`` BSDF class for ``mi``'s variant (Mitsuba plugins subclass ``mi.BSDF``)."""
    import drjit as dr

    Flags = mi.BSDFFlags
    both = Flags.FrontSide | Flags.BackSide
    pi = float(dr.pi)

    class BlinnPhongBSDF(mi.BSDF):
        """``f = rho_d/pi + rho_g (e+2)/(2 pi) (n.h)^e`` (+ ``rho_m`` mirror), two-sided."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.rho_d = float(props["rho_d"]) if "rho_d" in props else 0.8
            self.rho_g = float(props["rho_g"]) if "rho_g" in props else 0.0
            self.exponent = float(props["exponent"]) if "exponent" in props else 50.0
            self.rho_m = float(props["rho_m"]) if "rho_m" in props else 0.0
            total = self.rho_d + self.rho_g + self.rho_m
            # component choice in sample(): in proportion to the reflectances
            self.p_d = self.rho_d / total if total > 0 else 0.0
            self.p_g = self.rho_g / total if total > 0 else 0.0
            comps = []
            if self.rho_d > 0:
                comps.append(Flags.DiffuseReflection | both)
            if self.rho_g > 0:
                comps.append(Flags.GlossyReflection | both)
            if self.rho_m > 0:
                comps.append(Flags.DeltaReflection | both)
            flags = Flags.Empty
            for c in comps:
                flags = flags | c
            self.m_components = comps or [Flags.DiffuseReflection | both]
            self.m_flags = flags if comps else Flags.DiffuseReflection | both

        @staticmethod
        def _upper(v):
            """``v`` mirrored into the upper hemisphere (the side the light comes from)."""
            return mi.Vector3f(v.x, v.y, dr.abs(v.z))

        def _value(self, wi, wo):
            """Non-delta BRDF times ``|cos(wo)|`` (zero for ``wo`` on the other side)."""
            same = wi.z * wo.z > 0
            wi_u, wo_u = self._upper(wi), self._upper(wo)
            f = mi.Float(self.rho_d / pi)
            if self.rho_g > 0:
                h = dr.normalize(wi_u + wo_u)
                f += self.rho_g * (self.exponent + 2) / (2 * pi) * dr.power(dr.maximum(h.z, 0.0),
                                                                             self.exponent)
            return dr.select(same, f * wo_u.z, 0.0)

        def _pdf(self, wi, wo):
            same = wi.z * wo.z > 0
            wi_u, wo_u = self._upper(wi), self._upper(wo)
            p = self.p_d * wo_u.z / pi
            if self.rho_g > 0:
                h = dr.normalize(wi_u + wo_u)
                ph = (self.exponent + 1) / (2 * pi) * dr.power(dr.maximum(h.z, 0.0), self.exponent)
                p += self.p_g * ph / dr.maximum(4 * dr.dot(wo_u, h), 1e-12)
            return dr.select(same, p, 0.0)

        def eval(self, ctx, si, wo, active=True):
            return mi.Spectrum(dr.select(active, self._value(si.wi, wo), 0.0))

        def pdf(self, ctx, si, wo, active=True):
            return dr.select(active, self._pdf(si.wi, wo), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            wi_u = self._upper(si.wi)
            diffuse = sample1 < self.p_d
            mirror = sample1 >= self.p_d + self.p_g
            wo_d = mi.warp.square_to_cosine_hemisphere(sample2)
            cos_h = dr.power(sample2.x, 1.0 / (self.exponent + 1))
            sin_h = dr.safe_sqrt(1 - cos_h * cos_h)
            s, c = dr.sincos(2 * pi * sample2.y)
            h = mi.Vector3f(sin_h * c, sin_h * s, cos_h)
            wo_g = 2 * dr.dot(wi_u, h) * h - wi_u
            wo_m = mi.Vector3f(-wi_u.x, -wi_u.y, wi_u.z)
            wo_u = dr.select(diffuse, wo_d, dr.select(mirror, wo_m, wo_g))
            wo = mi.Vector3f(wo_u.x, wo_u.y, dr.mulsign(wo_u.z, si.wi.z))
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = wo
            bs.eta = 1.0
            p_m = 1.0 - self.p_d - self.p_g
            bs.pdf = dr.select(mirror, p_m, self._pdf(si.wi, wo))
            bs.sampled_type = dr.select(mirror, mi.UInt32(+Flags.DeltaReflection),
                                        dr.select(diffuse, mi.UInt32(+Flags.DiffuseReflection),
                                                  mi.UInt32(+Flags.GlossyReflection)))
            bs.sampled_component = dr.select(diffuse, mi.UInt32(0), mi.UInt32(1))
            value = dr.select(mirror, self.rho_m, self._value(si.wi, wo))
            ok = active & (wo_u.z > 0) & (bs.pdf > 0) & (si.wi.z != 0)
            weight = dr.select(ok, value / dr.maximum(bs.pdf, 1e-30), 0.0)
            bs.pdf = dr.select(ok, bs.pdf, 0.0)
            return bs, mi.Spectrum(weight)

        def to_string(self):
            return (f"BlinnPhongBSDF[rho_d={self.rho_d}, rho_g={self.rho_g}, "
                    f"exponent={self.exponent}, rho_m={self.rho_m}]")

    return BlinnPhongBSDF
