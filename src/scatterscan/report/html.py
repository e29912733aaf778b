"""``RESULTS/report.html``: a self-contained page of a reconstruction.

One HTML file with no external reference, that works offline: inline CSS, figures
as base64 PNG (:mod:`scatterscan.report.figures`, matplotlib) and one interactive 3D
view (:mod:`scatterscan.report.interactive`, plotly, with the plotly.js bundle
inlined: 4.8 MB of the page; each figure adds about 100 kB).

The page holds

- a summary: scan, shots ok / failed with their reasons, settings, object masks, and
  links to every shot;
- the error table against the truth (``--truth``);
- all points in an interactive 3D view with the tank box, the cameras and the beams
  (the paper's Figs. 8f, 9d-h), the true and the rejected points;
- per shot: the point, truth and error, and per camera

  * the input on a log scale with a colour bar, the object and trail masks overlaid,
    the detected 2D trail and its extension, the point, the truth and the profile
    rays (Fig. 10a);
  * the candidates coloured by score with the winner marked (Fig. 8e);
  * the intensity along the best directions with the model's curve (Fig. 10b-g);

  and the score along the beam.

What the reconstruction does not keep in ``report.json`` is recomputed here from the scan,
the masks and the stored trails, beam and estimate: the trail band (as
:func:`scatterscan.detect.trail.detect_trail` builds it from the stored trail), for
``--model paper`` the candidates and their scores
(:func:`scatterscan.estimate.paper.ratio.paper_scores`, whose winner is the stored one) and
the rays of the winner (:class:`scatterscan.estimate.paper.ratio.RayDetail`); for the
default ``fit`` estimator the candidates are the beam positions of the χ² scan
(``t_grid``, ``chi2_grid``) projected into each image, and the profiles compare the
measured radiance with the fitted model ``G(P) . m + c`` (the stored spot ``P`` and
intensity vector ``m``; the per-camera constant ``c`` is not kept, it is taken as the
median residual along the rays; glossy lobes, when the fit used them, are left out).

:func:`write_report` also writes every figure as a PNG file (``--png DIR``).
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..constants import paper_tank_box
from ..fileutil import atomic_write_bytes, atomic_write_text
from ..io.report import BeamReport, ScanReport, ShotReport, TrailInfo, read_report
from . import figures

__all__ = ["write_report_html", "render_report_html", "write_report", "ReportFiles",
           "PROFILE_RAYS"]

log = logging.getLogger(__name__)

#: Rays per camera shown in the profile figures (the paper's Fig. 10 shows six).
PROFILE_RAYS = 6

#: ``progress(done, total)`` after every shot.
Progress = Callable[[int, int], None]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em auto;
max-width:1300px;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}h3{font-size:1.05em;margin-bottom:.3em}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f2f2f2}td.l,th.l{text-align:left}
tr.bad td{color:#b00}tr.sum td{font-weight:bold;background:#fafafa}
.ok{color:#070}.fail{color:#b00}
.figs{display:flex;flex-wrap:wrap;gap:.8em;align-items:flex-start}
.figs img{max-width:100%;border:1px solid #ddd}
pre{background:#f6f6f6;padding:.6em;font-size:.8em;overflow:auto;max-height:24em}
.note{color:#666;font-size:.9em}
nav a{margin-right:.6em}
"""


def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return escape(str(v))
    return "-" if not np.isfinite(x) else f"{x:.{digits}f}"


def _img(b64: str, alt: str) -> str:
    return f'<img src="data:image/png;base64,{b64}" alt="{escape(alt)}">'


def _load_report(results: Path) -> ScanReport:
    rj = results / "report.json"
    if not results.is_dir():
        raise FileNotFoundError(f"{results}: no such results folder")
    if not rj.is_file():
        raise FileNotFoundError(f"{rj}: file not found (run `scatterscan reconstruct` first)")
    return read_report(rj)


def _tank_box(scan, rep: ScanReport) -> tuple[np.ndarray, np.ndarray]:
    if scan.tank is not None:
        return np.asarray(scan.tank.min, float), np.asarray(scan.tank.max, float)
    for sh in rep.shots:
        if sh.tank is not None:
            return np.asarray(sh.tank.min, float), np.asarray(sh.tank.max, float)
    return paper_tank_box()


def _beam_trail(s: ShotReport, k: int, cam: str) -> TrailInfo | None:
    """Beam ``k``'s (0-based) trail in camera ``cam``."""
    if k >= len(s.beam_trails) or cam not in s.beam_trails[k]:
        return None
    return s.trails[cam][s.beam_trails[k][cam]]


def _other_trails(s: ShotReport, cam: str) -> list[TrailInfo]:
    """``cam``'s trails that are no beam's (e.g. a mirror's reflected beam)."""
    mine = {bt[cam] for bt in s.beam_trails if cam in bt}
    return [t for i, t in enumerate(s.trails.get(cam, [])) if i not in mine]


def _summary(rep: ScanReport, scan, results: Path) -> str:
    shots = rep.shots
    ok = [s for s in shots if s.status == "ok"]
    bad = [s for s in shots if s.status != "ok"]
    name = scan.name or Path(rep.scan).name
    h = [f"<h1>scatterscan report: {escape(str(name))}</h1>",
         '<table><tbody>',
         f'<tr><th class="l">scan</th><td class="l">{escape(rep.scan)}</td></tr>',
         f'<tr><th class="l">results</th><td class="l">{escape(str(results))}</td></tr>',
         f'<tr><th class="l">cameras</th><td class="l">{escape(", ".join(scan.camera_names))}'
         '</td></tr>',
         f'<tr><th class="l">model</th><td class="l">'
         f'{escape(str(rep.settings.get("model", "?")))}</td></tr>',
         f'<tr><th class="l">shots</th><td class="l">{len(shots)}: '
         f'<span class="ok">{len(ok)} ok</span>, '
         f'<span class="{"fail" if bad else "ok"}">{len(bad)} failed</span></td></tr>',
         "</tbody></table>"]
    if bad:
        h.append("<h3>Failed shots</h3><table><thead><tr><th class='l'>shot</th>"
                 "<th class='l'>status</th><th class='l'>reason</th></tr></thead><tbody>")
        for s in bad:
            h.append(f"<tr class='bad'><td class='l'>{escape(s.shot)}</td>"
                     f"<td class='l'>{escape(s.status)}</td>"
                     f"<td class='l'>{escape(s.reason or '')}</td></tr>")
        h.append("</tbody></table>")
    h.append("<details><summary><b>Settings</b></summary><pre>"
             + escape(json.dumps(rep.settings, indent=2)) + "</pre></details>")
    if rep.masks:
        masks = {n: m.model_dump(exclude_none=True) for n, m in rep.masks.items()}
        h.append("<details><summary><b>Object masks</b></summary><pre>"
                 + escape(json.dumps(masks, indent=2)) + "</pre></details>")
    return "\n".join(h)


def _error_table(ev) -> str:
    cams = ev.cameras
    s = ev.summary.model_dump()
    h = ["<h2>Errors against the ground truth</h2>",
         f"<p class='note'>truth: {escape(str(ev.truth))}; {s['n_ok']}/{s['n']} shots ok"
         + (f"; missing from points: {escape(', '.join(ev.missing_in_points))}"
            if ev.missing_in_points else "")
         + (f"; not in truth: {escape(', '.join(ev.missing_in_truth))}"
            if ev.missing_in_truth else "") + "</p>",
         "<table class='errors'><thead><tr><th class='l'>shot</th><th class='l'>status</th>"
         "<th>3D error (mm)</th>"
         + "".join(f"<th>2D {escape(c)} (px)</th>" for c in cams) + "</tr></thead><tbody>"]
    for e in ev.shots:
        cls = "" if e.status == "ok" and e.in_truth else " class='bad'"
        st = e.status if e.in_truth else f"{e.status} (no truth)"
        h.append(f"<tr{cls}><td class='l'>{escape(e.shot)}</td><td class='l'>{escape(st)}"
                 f"</td><td>{_f(e.error_3d_mm)}</td>"
                 + "".join(f"<td>{_f(e.error_2d_px.get(c))}</td>" for c in cams) + "</tr>")
    for label, key in (("median", "median"), ("mean", "mean"), ("max", "max")):
        h.append(f"<tr class='sum'><td class='l'>{label}</td><td></td>"
                 f"<td>{_f(s[f'{key}_3d_mm'])}</td>"
                 + "".join(f"<td>{_f(s[f'{key}_2d_px'].get(c))}</td>" for c in cams) + "</tr>")
    h.append("</tbody></table>")
    return "\n".join(h)


# --------------------------------------------------------------------------- figures kept


@dataclass
class _Figures:
    """The report's figures in page order: ``(file name, base64 PNG)``."""

    items: list[tuple[str, str]] = field(default_factory=list)

    def img(self, b64: str, name: str, alt: str) -> str:
        """The ``<img>`` of a figure, kept under a unique PNG file name."""
        base = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "figure"
        fname, k = f"{base}.png", 1
        taken = {n for n, _ in self.items}
        while fname in taken:
            k += 1
            fname = f"{base}_{k}.png"
        self.items.append((fname, b64))
        return _img(b64, alt)


# --------------------------------------------------------------------------- recomputation


def _shot_images(scan, shot_id: str) -> tuple[dict[str, np.ndarray], list[str]]:
    from ..io.hdr import HDRError
    from ..io.imageio import ImageError
    from ..shot.images import camera_radiance

    out, notes = {}, []
    try:
        files = scan.shot_files(shot_id)
    except KeyError:
        return out, [f"shot {shot_id} is not in the scan's manifest"]
    for cam in scan.cameras():
        if cam.name not in files:
            continue
        try:
            hdr = camera_radiance(scan, files[cam.name], cam)
        except (ImageError, HDRError) as e:
            notes.append(f"{cam.name}: {e}")
            continue
        out[cam.name] = np.nan_to_num(np.asarray(hdr.radiance, np.float64), nan=0.0,
                                      posinf=0.0, neginf=0.0)
    return out, notes


def _trail_band(info: TrailInfo, mask: np.ndarray, width_fwhm: float = 3.0) -> np.ndarray:
    """The trail band the reconstruction left out of the estimate, rebuilt from ``report.json``.

    As :func:`scatterscan.detect.trail.detect_trail` builds ``trail_mask`` (its default
    ``trail_mask_width`` of 3 FWHMs, plus 1 px each side): from the trail's start to the
    first mask pixel on its extension.
    """
    from ..detect.trail import band_and_box, first_hit

    start = np.asarray(info.start, float)
    end = np.asarray(info.end, float)
    d = np.asarray(info.direction, float)
    width = float(info.width_px)
    hit = first_hit(mask, end, d)
    stop = end if hit is None else hit[1]
    normal = np.array([-d[1], d[0]])
    return band_and_box(mask.shape, start, stop, d, normal, 0.5 * width_fwhm * width + 1.0)[0]


def _beam_line(b: BeamReport | None):
    from ..geometry.lines import Line3D

    if b is None or b.line is None:
        return None
    d = np.asarray(b.line.direction, float)
    return Line3D(np.asarray(b.line.point, float), d / np.linalg.norm(d))


def _ray_segment(origin: np.ndarray, direction: np.ndarray, length: float) -> np.ndarray:
    return np.array([origin, origin + length * direction])


def _paper_camera(img: np.ndarray, cam, mask: np.ndarray, band: np.ndarray | None,
                  trail: TrailInfo) -> dict[str, Any] | None:
    """Candidates, scores and the winner's best rays of one camera (``--model paper``)."""
    from ..estimate.paper.candidates import candidate_pixels
    from ..estimate.paper.ratio import RatioSettings, paper_scores

    cand = candidate_pixels(trail.point, trail.direction, trail.end, mask)
    if len(cand) == 0:
        return None
    excl = mask | band if band is not None else mask
    res = paper_scores(img, cand, excl, RatioSettings())
    used = sorted((r for r in res.details if r.used), key=lambda r: r.error)[:PROFILE_RAYS]
    panels, rays = [], []
    for j, r in enumerate(used):
        colour = figures.RAY_COLOURS[j % len(figures.RAY_COLOURS)]
        panels.append({"k": r.k, "measured": r.intensity, "model": r.fitted(), "colour": colour,
                       "label": f"ψ {math.degrees(r.angle_rad):.1f}°, Err {r.error:.3g}"})
        rays.append((np.array([r.points[0] - r.k[0] * np.array([math.cos(r.angle_rad),
                                                                 math.sin(r.angle_rad)]),
                               r.points[-1]]), colour))
    return {"candidates": cand, "scores": res.scores, "best": res.best,
            "best_uv": cand[res.best] if res.best >= 0 else None, "panels": panels, "rays": rays}


def _fit_screens(est, scan, masks: dict[str, np.ndarray], mask_info: dict[str, Any], box) -> Any:
    """The occluders the fit used (visual-hull faces), when some camera's spot was hidden."""
    from ..estimate.screens import screens_from_masks

    hidden = est.spot_hidden
    cams = [c for c in scan.cameras() if c.name in hidden and c.name in masks]
    if len(cams) < 2 or not any(hidden.get(c.name) for c in cams):
        return None
    surf, _ = screens_from_masks(cams, [masks[c.name] for c in cams], [bool(hidden[c.name]) for c in cams],
                                 box, margins_px=[int(mask_info[c.name].margin_px) if c.name in mask_info else 0
                                                  for c in cams])
    return surf


def _fit_camera(img: np.ndarray, cam, excluded: np.ndarray, point: np.ndarray, m: np.ndarray,
                medium, box, surfaces, n_nodes: int,
                base_angle: float) -> tuple[list[dict[str, Any]], list[tuple[np.ndarray, str]], str | None]:
    """Measured vs model radiance along :data:`PROFILE_RAYS` rays from the spot (``fit``).

    The rays start at the projected spot, one along the trail's extension and the
    others evenly around it, out to the image border (the fit itself uses the pixels
    within ``FitSettings.radius_mm`` of the beam); a sample is the pixel the ray
    crosses (as the fit takes whole pixels), left out where the fit left it out (mask,
    trail bands). The model is ``G(P) . m + c`` with the
    fit's kernel (:func:`scatterscan.physics.halo.halo_basis`); ``c`` is the median
    residual of the samples. Each panel's ``|res|`` is the median absolute residual of
    its ray relative to the median radiance of all the camera's samples.
    """
    from ..geometry.primitives import box_intervals, empty_surfaces
    from ..physics.halo import halo_basis

    H, W = img.shape
    uv0 = np.asarray(cam.project(point), float)
    if not np.all(np.isfinite(uv0)):
        return [], [], "the point does not project into the image"
    r_px = float(np.hypot(H, W))  # to the border: the model holds over the whole image
    step = max(1.0, r_px / 300.0)
    k = np.arange(2.0, r_px + 1e-9, step)
    rays = []
    for j in range(PROFILE_RAYS):
        a = base_angle + 2.0 * math.pi * j / PROFILE_RAYS
        d = np.array([math.cos(a), math.sin(a)])
        pts = uv0 + k[:, None] * d
        col, row = np.rint(pts[:, 0]).astype(np.int64), np.rint(pts[:, 1]).astype(np.int64)
        ok = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        ok[ok] &= ~excluded[row[ok], col[ok]]
        # a pixel once per ray
        key = row * W + col
        _, first = np.unique(np.where(ok, key, -1), return_index=True)
        sel = np.zeros(k.size, bool)
        sel[first] = True
        ok &= sel
        if ok.sum() >= 5:
            rays.append((a, d, k[ok], col[ok], row[ok]))
    if not rays:
        return [], [], "no unmasked pixel around the spot"
    cols = np.concatenate([r[3] for r in rays])
    rows = np.concatenate([r[4] for r in rays])
    o, dr = cam.rays(np.stack([cols, rows], -1).astype(np.float64))
    sn, sf = box_intervals(o, dr, *box)
    sf = np.maximum(sf, sn)
    G = halo_basis(o, dr, sn, sf, point, medium, surfaces if surfaces is not None else empty_surfaces(),
                   clamp=m, n_nodes=n_nodes)
    model = G @ m
    y = img[rows, cols]
    c = float(np.median(y - model))
    model = model + c
    panels, segs, i = [], [], 0
    level = max(float(np.median(np.abs(y))), 1e-300)  # the camera's typical halo radiance
    for j, (a, d, kk, _, _) in enumerate(rays):
        n = kk.size
        colour = figures.RAY_COLOURS[j % len(figures.RAY_COLOURS)]
        ym, mm = y[i : i + n], model[i : i + n]
        i += n
        rel = float(np.median(np.abs(ym - mm))) / level
        panels.append({"k": kk, "measured": ym, "model": mm, "colour": colour,
                       "label": f"{math.degrees(a - base_angle):.0f}° from the beam, "
                                f"|res| {100 * rel:.1f} %"})
        segs.append((_ray_segment(uv0, d, float(kk[-1])), colour))
    return panels, segs, None


# --------------------------------------------------------------------------- shot section


def _shot_heading(s: ShotReport, note: str = "") -> list[str]:
    """A shot's heading (with its status) and the reason it failed, if it did."""
    h = [f"<h2 id='shot-{escape(s.shot)}'>Shot {escape(s.shot)}{escape(note)}: "
         f"<span class='{'ok' if s.status == 'ok' else 'fail'}'>{escape(s.status)}</span></h2>"]
    if s.reason:
        h.append(f"<p class='fail'>{escape(s.reason)}</p>")
    return h


def _multibeam_section(s: ShotReport, scan, masks, point_rows, truth_rows, figs: _Figures) -> str:
    """A shot with several beams: a table of its beams and its images."""
    sid = s.shot
    h = _shot_heading(s, f" ({s.n_beams} beams)")
    how = s.matching
    if how is not None:
        text = how.by if how.assignments is None else f"{how.by} (best of {how.assignments} pairings)"
        if how.lead is not None:
            text += f"; its lead over the closest rival: {how.lead:.1f} noise units"
            text += f" (it needs {how.lead_needed:g})" if how.lead_needed is not None else ""
        h.append(f"<p>trails matched by: {escape(text)}</p>")
    h.append("<table><thead><tr><th>beam</th><th class='l'>status</th><th>x</th><th>y</th>"
             "<th>z</th><th>3D error (mm)</th><th>reduced χ²</th><th>σ (mm)</th></tr></thead><tbody>")
    for b in s.beams:
        k = b.beam
        row = point_rows.get(f"{sid}:{k}")
        tr = truth_rows.get(f"{sid}:{k}")
        xyz = row.xyz if row is not None and row.xyz is not None else None
        err = (float(np.linalg.norm(np.subtract(xyz, tr.xyz)))
               if xyz is not None and tr is not None else None)
        cells = [_f(v, 2) for v in (xyz or (None, None, None))]
        est = b.estimate
        chi2 = getattr(est, "reduced_chi2", None)
        sigma = getattr(est, "sigma_mm", None)
        h.append(f"<tr><td>{k}</td><td class='l'>{escape(b.status)}</td>"
                 + "".join(f"<td>{c}</td>" for c in cells)
                 + f"<td>{_f(err)}</td><td>{_f(chi2)}</td><td>{_f(sigma)}</td></tr>")
    h.append("</tbody></table>")
    h += [f"<p class='fail'>beam {b.beam}: {escape(b.reason)}</p>" for b in s.beams
          if b.status != "ok" and b.reason]
    images, notes = _shot_images(scan, sid)
    for n in notes:
        h.append(f"<p class='note'>image not shown: {escape(n)}</p>")
    figs_html = []
    for cam in scan.cameras():
        if cam.name not in images:
            continue
        first = (s.trails.get(cam.name) or [None])[0]
        figs_html.append(figs.img(figures.image_figure(
            images[cam.name], title=f"{sid} / {cam.name}", mask=masks.get(cam.name),
            trail=None if first is None else first.model_dump()), f"{sid}_{cam.name}_image",
            f"shot {sid} camera {cam.name}"))
    h.append("<div class='figs'>" + "\n".join(x for x in figs_html if x) + "</div>")
    return "\n".join(h)


def _sigma_info(b: BeamReport) -> list[str]:
    """The point's 1σ and its parts, and whether its image's regions agree about it."""
    out = []
    sig = b.sigma
    if sig is not None:
        parts = [f"statistical {_f(sig.stat_mm)}", f"model {_f(sig.model_mm)}"]
        if sig.calibration_mm is not None:
            parts.append(f"calibration {_f(sig.calibration_mm)} (RMS)")
        out.append(f"σ along the beam: {_f(sig.total_mm)} mm ({', '.join(parts)}); "
                   f"across it, the beam&#x27;s: {_f(sig.beam_mm)} mm")
    rg = getattr(b.estimate, "regions", None)
    if rg is not None:
        out.append(f"regions&#x27; agreement: Q {_f(rg.q, 1)} on {rg.dof} degrees of freedom, p = {rg.p_value:.1e}, "
                   f"spread {_f(rg.tau_mm)} mm (a pixel: {_f(rg.pixel_mm)} mm)")
    return out


def _shot_info(s: ShotReport, b: BeamReport, xyz, rejected: bool, tr) -> list[str]:
    """The one-line facts of a one-beam shot: point, truth, error, chi-square, times."""
    est = b.estimate
    info = []
    if xyz is not None:
        info.append(f"{'rejected point' if rejected else 'point'} (mm): " + ", ".join(_f(v, 2) for v in xyz))
    if tr is not None:
        info.append("truth (mm): " + ", ".join(_f(v, 2) for v in tr.xyz))
        if xyz is not None:
            info.append(f"3D error: {_f(np.linalg.norm(xyz - np.asarray(tr.xyz)))} mm")
    if est is not None and est.model == "fit":
        info.append(f"reduced χ²: {_f(est.reduced_chi2)}")
    if est is not None and est.disagreement_mm is not None:
        info.append(f"camera disagreement: {_f(est.disagreement_mm)} mm")
    info += _sigma_info(b)
    if s.timings_s:
        info.append("time: " + ", ".join(f"{escape(k)} {_f(v, 2)} s" for k, v in s.timings_s.items()))
    return info


def _paper_table(est) -> str:
    h = ["<table><thead><tr><th class='l'>camera</th><th>u</th><th>v</th>"
         "<th>score</th><th>candidates</th></tr></thead><tbody>"]
    for c, v in est.per_camera.items():
        h.append(f"<tr><td class='l'>{escape(c)}</td><td>{_f(v.uv[0], 1)}</td>"
                 f"<td>{_f(v.uv[1], 1)}</td><td>{_f(v.score, 4)}</td>"
                 f"<td>{_f(v.n_candidates, 0)}</td></tr>")
    h.append("</tbody></table>")
    return "\n".join(h)


def _fit_context(s: ShotReport, est, scan, masks, mask_info, settings) -> dict[str, Any]:
    """The fit's model, shared by the cameras' profiles."""
    from ..physics.medium import Medium

    med = s.medium
    box = _tank_box(scan, ScanReport(scan="", settings={}, masks={}, shots=[s]))
    medium = Medium() if med is None else Medium(med.sigma_t, med.albedo, med.g)
    fs = settings.get("fit") or {}
    return {"medium": medium, "box": box, "m": np.asarray(est.m, float), "n_nodes": int(fs.get("n_nodes", 32)),
            "surfaces": _fit_screens(est, scan, masks, mask_info, box),
            "margin": int(settings.get("mask_margin_px", 2))}


def _fit_profiles(s: ShotReport, cam, img, mask, trail: TrailInfo | None, xyz, fit_ctx, figs: _Figures,
                  tag: str) -> tuple[str | None, list, str | None]:
    """Measured vs model radiance along rays from the spot, as a figure."""
    m = mask.astype(np.uint8)
    if fit_ctx["margin"] > 0:
        kk = 2 * fit_ctx["margin"] + 1
        m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kk, kk)))
    excluded = m.astype(bool)
    for t_info in ([trail] if trail is not None else []) + _other_trails(s, cam.name):
        excluded |= _trail_band(t_info, mask)
    base = 0.0 if trail is None else math.atan2(float(trail.direction[1]), float(trail.direction[0]))
    panels, rays, note = _fit_camera(img, cam, excluded, xyz, fit_ctx["m"], fit_ctx["medium"], fit_ctx["box"],
                                     fit_ctx["surfaces"], fit_ctx["n_nodes"], base)
    if not panels:
        return None, rays, note
    html = figs.img(figures.profiles_figure(
        panels, title=f"{tag}: measured vs model radiance along rays from the spot",
        model_label="model G·m + c", xlabel="distance from the spot (px)", ylabel="radiance"),
        f"{s.shot}_{cam.name}_profiles", f"shot {s.shot} camera {cam.name} profiles")
    return html, rays, note


@dataclass
class _OneBeamShot:
    """What a one-beam shot's figures share: its report, point, truth, beam and the fit's model."""

    s: ShotReport
    b: BeamReport
    xyz: np.ndarray | None
    rejected: bool
    truth: Any
    beam: Any
    fit_ctx: dict[str, Any] | None
    figs: _Figures
    paper_series: dict[str, tuple] = field(default_factory=dict)
    paper_best: dict[str, float] = field(default_factory=dict)

    @property
    def est(self) -> Any:
        return self.b.estimate

    @property
    def model(self) -> str | None:
        return None if self.est is None else self.est.model

    def camera(self, cam, img: np.ndarray, mask: np.ndarray | None) -> list[str]:
        """One camera's heading and figures: the image, the candidates, the profiles."""
        sid, tag = self.s.shot, f"{self.s.shot} / {cam.name}"
        trail = _beam_trail(self.s, 0, cam.name)
        band = _trail_band(trail, mask) if trail is not None and mask is not None else None
        uv = cam.project(self.xyz) if self.xyz is not None else None
        tuv = None
        if self.truth is not None:
            tuv = self.truth.uv.get(cam.name) or tuple(cam.project(np.asarray(self.truth.xyz, float)))
        h: list[str] = []
        cand_html, prof_html, rays, prof_note = None, None, [], None
        if self.model == "paper" and trail is not None and mask is not None:
            cand_html, prof_html, rays, note = self._paper(cam, img, mask, band, trail, tuv)
            h += note
        elif self.model == "fit" and self.beam is not None and self.est.t_grid and self.est.chi2_grid:
            cand_html = self._fit_candidates(cam, img, mask, uv, tuv)
            if self.fit_ctx is not None and mask is not None:
                prof_html, rays, prof_note = _fit_profiles(self.s, cam, img, mask, trail, self.xyz, self.fit_ctx,
                                                           self.figs, tag)
        img_html = self.figs.img(figures.image_figure(
            img, title=tag, mask=mask, trail=None if trail is None else trail.model_dump(), point_uv=uv,
            truth_uv=tuv, rejected=self.rejected, trail_mask=band, rays=rays), f"{sid}_{cam.name}_image",
            f"shot {sid} camera {cam.name}")
        h.append(f"<h3>{escape(sid)} / {escape(cam.name)}</h3>")
        if prof_note:
            h.append(f"<p class='note'>profiles not shown: {escape(prof_note)}</p>")
        h.append("<div class='figs'>" + "\n".join(x for x in (img_html, cand_html, prof_html) if x) + "</div>")
        return h

    def _paper(self, cam, img, mask, band, trail, tuv):
        from ..geometry.lines import ray_line_closest

        sid, tag = self.s.shot, f"{self.s.shot} / {cam.name}"
        pc = _paper_camera(img, cam, mask, band, trail)
        if pc is None:
            return None, None, [], []
        note = []
        stored = self.est.per_camera.get(cam.name)
        if stored is not None and pc["best_uv"] is not None and \
                float(np.linalg.norm(np.asarray(stored.uv) - pc["best_uv"])) > 1e-6:
            note.append(f"<p class='note'>{escape(cam.name)}: the recomputed winner differs "
                        "from report.json's (other settings?)</p>")
        cand = self.figs.img(figures.candidates_figure(
            img, pc["candidates"], pc["scores"], title=f"{tag}: candidates by score", best_uv=pc["best_uv"],
            truth_uv=tuv, mask=mask, score_label="Err(pc), eq. 12 (lower wins)"),
            f"{sid}_{cam.name}_candidates", f"shot {sid} camera {cam.name} candidates")
        prof = self.figs.img(figures.profiles_figure(
            pc["panels"], title=f"{tag}: intensity along the winner's best rays"),
            f"{sid}_{cam.name}_profiles", f"shot {sid} camera {cam.name} profiles")
        if self.beam is not None:
            X, _ = ray_line_closest(self.beam, cam, pc["candidates"])
            self.paper_series[cam.name] = (self.beam.param(X), pc["scores"])
            if pc["best"] >= 0:
                self.paper_best[cam.name] = float(self.beam.param(X[pc["best"]]))
        return cand, prof, pc["rays"], note

    def _fit_candidates(self, cam, img, mask, uv, tuv) -> str | None:
        sid, tag = self.s.shot, f"{self.s.shot} / {cam.name}"
        cuv = cam.project(self.beam.at(np.asarray(self.est.t_grid, float)))
        inside = np.all(np.isfinite(cuv), axis=1) & (cuv[:, 0] >= -0.5) & (cuv[:, 0] <= cam.width - 0.5) \
            & (cuv[:, 1] >= -0.5) & (cuv[:, 1] <= cam.height - 0.5)
        if not inside.any():
            return None
        chi = np.asarray([np.nan if v is None else v for v in self.est.chi2_grid], float)
        return self.figs.img(figures.candidates_figure(
            img, cuv[inside], chi[inside], title=f"{tag}: candidates on the beam by χ²", best_uv=uv,
            truth_uv=tuv, mask=mask, score_label="χ² (lower wins)"),
            f"{sid}_{cam.name}_candidates", f"shot {sid} camera {cam.name} candidates")

    def along_beam(self) -> list[str]:
        """The score along the beam: the fit's χ² curve or the paper's per-camera scores."""
        sid = self.s.shot
        t_truth = None
        if self.truth is not None and self.beam is not None:
            t_truth = float(self.beam.param(np.asarray(self.truth.xyz, float)))
        html = None
        if self.model == "fit" and self.est.t_grid and self.est.chi2_grid:
            b64 = figures.chi2_figure(self.est.t_grid, self.est.chi2_grid, title=f"{sid}: χ² along the beam",
                                      t_best=self.est.t_mm, per_camera=self.est.per_camera_t_mm,
                                      candidates=self.b.candidates_t_mm, t_truth=t_truth)
            html = self.figs.img(b64, f"{sid}_chi2", f"shot {sid} chi2 along the beam")
        elif self.paper_series:
            b64 = figures.score_figure(self.paper_series, title=f"{sid}: score along the beam",
                                       best=self.paper_best, t_truth=t_truth)
            html = self.figs.img(b64, f"{sid}_score", f"shot {sid} score along the beam")
        return [f"<h3>{escape(sid)}: along the beam</h3><div class='figs'>{html}</div>"] if html else []


def _shot_section(s: ShotReport, scan, masks, point_rows, truth_rows, figs: _Figures,
                  mask_info: dict[str, Any], settings: dict[str, Any]) -> str:
    if s.n_beams > 1:
        return _multibeam_section(s, scan, masks, point_rows, truth_rows, figs)
    sid = s.shot
    h = _shot_heading(s)
    b = s.beam(1) or BeamReport(beam=1, status=s.status)
    row = point_rows.get(sid) or point_rows.get(f"{sid}:1")
    xyz, rejected = None, False
    if row is not None and row.xyz is not None:
        xyz = np.asarray(row.xyz, float)
    elif b.point_rejected is not None:
        xyz, rejected = np.asarray(b.point_rejected, float), True
    tr = truth_rows.get(sid) or truth_rows.get(f"{sid}:1")
    info = _shot_info(s, b, xyz, rejected, tr)
    if info:
        h.append("<p>" + " &middot; ".join(info) + "</p>")
    view = _OneBeamShot(s, b, xyz, rejected, tr, _beam_line(b), None, figs)
    if view.model == "paper" and view.est.per_camera:
        h.append(_paper_table(view.est))
    images, notes = _shot_images(scan, sid)
    h += [f"<p class='note'>image not shown: {escape(n)}</p>" for n in notes]
    if view.model == "fit" and xyz is not None and images:
        view.fit_ctx = _fit_context(s, view.est, scan, masks, mask_info, settings)
        if view.est.glossy:
            h.append("<p class='note'>the fit added glossy lobes; the profiles show its Lambertian part only</p>")
    for cam in scan.cameras():
        if cam.name in images:
            h += view.camera(cam, images[cam.name], masks.get(cam.name))
    h += view.along_beam()
    return "\n".join(h)


# --------------------------------------------------------------------------- the page


def _points_section(scan, rep: ScanReport, pts, truth_rows, ev, figs: _Figures | None) -> str:
    """The interactive 3D view (and, for ``--png``, its static twin)."""
    from ..geometry.primitives import box_intervals
    from . import interactive

    box = _tank_box(scan, rep)
    errs = {e.shot: e.error_3d_mm for e in (ev.shots if ev is not None else [])}
    ok_rows = [r for r in pts.rows if r.ok and r.xyz is not None]
    ok_pts = np.array([r.xyz for r in ok_rows], float).reshape(-1, 3)
    labels = [f"shot {r.key}" + (f", error {_f(errs.get(r.key))} mm" if r.key in errs else "")
              for r in ok_rows]
    rej = [(s.shot if s.n_beams == 1 else f"{s.shot}:{b.beam}", b.point_rejected)
           for s in rep.shots for b in s.beams if b.point_rejected is not None]
    rej_pts = np.array([p for _, p in rej], float).reshape(-1, 3)
    tpts = np.array([r.xyz for r in truth_rows.values()], float).reshape(-1, 3) if truth_rows else None
    beams = []
    by_key = {r.key: r for r in pts.rows}
    for s in rep.shots:
        for b in s.beams:
            line = _beam_line(b)
            if line is None:
                continue
            o = line.point - 1e5 * line.direction
            t0, t1 = box_intervals(o, line.direction, *box)
            if not float(t1) > float(t0):
                continue
            a, end = o + float(t0) * line.direction, o + float(t1) * line.direction
            r = by_key.get(s.shot if s.n_beams == 1 else f"{s.shot}:{b.beam}") or by_key.get(f"{s.shot}:1")
            if r is not None and r.ok and r.xyz is not None:
                end = np.asarray(r.xyz, float)
            beams.append(np.array([a, end]))
    fig = interactive.points_figure(
        ok_pts, box=box, labels=labels, truth=tpts,
        truth_labels=[f"truth {k}" for k in truth_rows] if truth_rows else None,
        rejected=rej_pts if rej else None, rejected_labels=[f"shot {k} (rejected)" for k, _ in rej],
        cameras=list(scan.cameras()), beams=beams,
        title=f"{len(ok_pts)} reconstructed points" + (" and the truth" if tpts is not None else ""))
    h = ["<h2 id='points'>Points in the tank</h2>",
         "<p class='note'>drag to rotate, scroll to zoom; click a legend entry to show or hide it "
         "(the beams are hidden at first)</p>",
         interactive.figure_div(fig)]
    if figs is not None:
        figs.items.append(("points3d.png", figures.scatter3d_figure(
            ok_pts, box=box, truth=tpts,
            title="reconstructed points" + (" and truth" if tpts is not None else ""))))
    return "\n".join(h)


def _build(results: str | os.PathLike[str], truth: str | os.PathLike[str] | None,
           progress: Progress | None, static_3d: bool) -> tuple[str, _Figures]:
    from ..detect.mask import scan_masks
    from ..evaluation import evaluate
    from ..io.results import read_points_csv, read_truth_csv
    from ..io.scan import load_scan

    res = Path(results)
    rep = _load_report(res)
    pts = read_points_csv(res / "points.csv")
    scan = load_scan(rep.scan)
    object_masks = scan_masks(scan)
    masks = object_masks.masks
    mask_info = rep.masks or object_masks.info
    ev, truth_rows = None, {}
    if truth is not None:
        tt = read_truth_csv(truth)
        truth_rows = {r.key: r for r in tt.rows}
        ev = evaluate(pts, tt)
        ev = ev.model_copy(update={"truth": os.fspath(truth)})
    point_rows = {r.key: r for r in pts.rows}
    figs = _Figures()

    parts = [_summary(rep, scan, res)]
    shots = rep.shots
    parts.append("<nav><b>shots:</b> <a href='#points'>3D view</a>"
                 + "".join(f"<a href='#shot-{escape(s.shot)}'>{escape(s.shot)}</a>" for s in shots) + "</nav>")
    if ev is not None:
        parts.append(_error_table(ev))
    parts.append(_points_section(scan, rep, pts, truth_rows, ev, figs if static_3d else None))
    for i, s in enumerate(shots):
        t0 = time.perf_counter()
        parts.append(_shot_section(s, scan, masks, point_rows, truth_rows, figs, mask_info, rep.settings))
        log.debug("report: shot %s in %.2f s", s.shot, time.perf_counter() - t0)
        if progress is not None:
            progress(i + 1, len(shots))
    name = escape(str(scan.name or Path(rep.scan).name))
    text = ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>scatterscan report: {name}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
    return text, figs


def render_report_html(results: str | os.PathLike[str],
                       truth: str | os.PathLike[str] | None = None, *,
                       progress: Progress | None = None) -> str:
    """The report page of a results folder, as an HTML string (see :func:`write_report`)."""
    return _build(results, truth, progress, static_3d=False)[0]


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`write_report` wrote.

    Attributes
    ----------
    html : Path
        ``RESULTS/report.html``.
    pngs : list of Path
        The figures as PNG files (empty without ``png_dir``).
    """

    html: Path
    pngs: list[Path] = field(default_factory=list)


def write_report(results: str | os.PathLike[str], truth: str | os.PathLike[str] | None = None, *,
                 png_dir: str | os.PathLike[str] | None = None,
                 progress: Progress | None = None) -> ReportFiles:
    """Write ``RESULTS/report.html`` (self-contained) and optionally every figure as PNG.

    Parameters
    ----------
    results : path-like
        A results folder of ``scatterscan reconstruct`` (``report.json``, ``points.csv``).
    truth : path-like, optional
        ``NAME.truth.csv``: adds the error table and the true points.
    png_dir : path-like, optional
        Also write the figures there as PNG files (matplotlib, for papers):
        ``SHOT_CAMERA_image.png``, ``SHOT_CAMERA_candidates.png``,
        ``SHOT_CAMERA_profiles.png``, ``SHOT_chi2.png`` (``fit``) or ``SHOT_score.png``
        (``paper``) and ``points3d.png`` (a static view of the 3D points).
    progress : callable, optional
        ``progress(done, total)`` after every shot.

    Returns
    -------
    ReportFiles

    Raises
    ------
    OSError
        The folder or ``report.json`` is missing or unreadable, or a file cannot be written.
    ValueError
        ``report.json``, ``points.csv``, the truth file or the scan is invalid
        (one line naming the file).
    """
    t0 = time.perf_counter()
    text, figs = _build(results, truth, progress, static_3d=png_dir is not None)
    html_path = atomic_write_text(Path(results) / "report.html", text)
    pngs = []
    if png_dir is not None:
        d = Path(png_dir)
        d.mkdir(parents=True, exist_ok=True)
        for name, b64 in figs.items:
            pngs.append(atomic_write_bytes(d / name, base64.b64decode(b64)))
    log.info("wrote %s (%d bytes, %d figures) in %.1f s", html_path, html_path.stat().st_size,
             len(figs.items), time.perf_counter() - t0)
    return ReportFiles(html_path, pngs)


def write_report_html(results: str | os.PathLike[str],
                      truth: str | os.PathLike[str] | None = None, *,
                      png_dir: str | os.PathLike[str] | None = None,
                      progress: Progress | None = None) -> Path:
    """Write ``RESULTS/report.html`` (self-contained) and return its path.

    Parameters
    ----------
    results : path-like
        A results folder of ``scatterscan reconstruct`` (``report.json``, ``points.csv``).
    truth : path-like, optional
        ``NAME.truth.csv``: adds the error table and the true points.
    png_dir : path-like, optional
        Also write every figure there as a PNG file (see :func:`write_report`).
    progress : callable, optional
        ``progress(done, total)`` after every shot.

    Raises
    ------
    OSError
        The folder or ``report.json`` is missing or unreadable.
    ValueError
        ``report.json``, ``points.csv``, the truth file or the scan is invalid
        (one line naming the file).
    """
    return write_report(results, truth, png_dir=png_dir, progress=progress).html
