"""The trail (single scattering of the beam) against Mitsuba 3, level and fall-off.

Mitsuba renders a thin ``spot`` cone (apex outside the medium box) with ``volpath``
``max_depth = 2``; ours renders a Gaussian :class:`~scatterscan.physics.trail.BeamSegment`
of the same power. The trail's cross-section integral (column sums of the image,
W/(mm sr)) does not depend on the beam profile, so both are compared in bins along
the beam; and, once the known attenuation along the view rays is divided out, the
column sums of both renders must fall along the beam as ``exp(-sigma_t d)``.
"""

import mitsuba_scene as ms
import numpy as np
import pytest

pytestmark = pytest.mark.mitsuba


@pytest.fixture(scope="module")
def trail_renders(mi):
    case = ms.TRAIL_CASE
    ours = ms.render_ours_trail(case)
    passes, seconds = ms.render_mitsuba(mi, ms.mitsuba_trail_scene(mi, case), case.passes,
                                        case.spp)
    t, comps = ms.trail_bins(case, ours, passes)
    return case, t, comps, seconds


def _view_path(case: ms.TrailCase, t: np.ndarray) -> np.ndarray:
    """Length (mm) of medium between the front wall and the beam point at ``t``, along the view."""
    seg = case.segment()
    p = seg.start + np.outer(t, seg.direction)
    d = np.broadcast_to(case.camera().axis, p.shape)
    sn, _ = ms.box_interval(p - 1000.0 * d, d, case.half)
    return 1000.0 - sn


def _fit_decay(t, values, noise):
    """Weighted least-squares slope of ``log(values)`` against ``t``, and its standard error."""
    y = np.log(values)
    w = 1.0 / np.maximum(noise, 1e-12) ** 2
    a = np.stack([np.ones_like(t), t], axis=1)
    cov = np.linalg.inv(a.T @ (a * w[:, None]))
    coef = cov @ (a.T @ (w * y))
    return coef[1], np.sqrt(cov[1, 1])


def test_trail_level_agrees(trail_renders):
    """Cross-section integrals in bins along the beam: within 3 % or 3 sigma of Mitsuba."""
    case, t, comps, seconds = trail_renders
    report = "\n".join([f"trail: Mitsuba {case.passes} x {case.spp} spp in {seconds:.1f} s"]
                       + [f"t={tt:6.1f} mm {c.row()}" for tt, c in zip(t, comps, strict=True)])
    print(report)
    assert len(comps) >= 6, report
    assert all(c.ok(0.03, 3.0) for c in comps), report
    assert all(c.noise < 0.015 for c in comps), report


def test_trail_falloff_is_exp_sigma_d(trail_renders):
    """Divided by the view-ray attenuation, the trail falls along the beam as exp(-sigma_t d)."""
    case, t, comps, _ = trail_renders
    sigma = case.medium.sigma_t
    corr = np.exp(sigma * _view_path(case, t))
    mit = np.array([c.mitsuba for c in comps]) * corr
    ours = np.array([c.ours for c in comps]) * corr
    noise = np.array([c.noise for c in comps])
    slope_mi, se_mi = _fit_decay(t, mit, noise)
    slope_ours, _ = _fit_decay(t, ours, np.ones_like(t))
    print(f"sigma_t {sigma:.4e}; Mitsuba decay {-slope_mi:.4e} +- {se_mi:.1e} /mm; "
          f"ours {-slope_ours:.8e} /mm; range {t[0]:.0f}-{t[-1]:.0f} mm")
    assert abs(-slope_ours / sigma - 1) < 1e-6
    assert abs(-slope_mi - sigma) <= max(0.05 * sigma, 3 * se_mi)
