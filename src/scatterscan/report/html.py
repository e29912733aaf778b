"""``RESULTS/report.html``: a self-contained page of a reconstruction.

One HTML file with no external references: inline CSS, figures as base64 PNG.
It holds a summary (scan, shots ok / failed with reasons, settings), the error
table against the truth when given, a 3D scatter of the points in the tank, and
per shot and camera the input on a log scale with the object mask, the detected
trail and its extension and the reconstructed point, plus χ² along the beam.
"""

from __future__ import annotations

import json
import os
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from ..fileutil import atomic_write_text
from . import figures

__all__ = ["write_report_html", "render_report_html"]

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


def _load_report(results: Path) -> dict[str, Any]:
    rj = results / "report.json"
    if not results.is_dir():
        raise FileNotFoundError(f"{results}: no such results folder")
    try:
        text = rj.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{rj}: file not found (run `scatterscan reconstruct` "
                                "first)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise OSError(f"{rj}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    try:
        rep = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{rj}:{e.lineno}: not valid JSON: {e.msg}") from None
    if not isinstance(rep, dict) or not isinstance(rep.get("shots"), list) \
            or not isinstance(rep.get("scan"), str):
        raise ValueError(f"{rj}: not a scatterscan report (needs `scan` and `shots`)")
    return rep


def _tank_box(scan, rep: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    from ..pipeline import DEFAULT_TANK

    if scan.tank is not None:
        return np.asarray(scan.tank.min, float), np.asarray(scan.tank.max, float)
    for s in rep["shots"]:
        t = s.get("tank")
        if isinstance(t, dict) and "min" in t and "max" in t:
            return np.asarray(t["min"], float), np.asarray(t["max"], float)
    return DEFAULT_TANK


def _summary(rep: dict[str, Any], scan, results: Path) -> str:
    shots = rep["shots"]
    ok = [s for s in shots if s.get("status") == "ok"]
    bad = [s for s in shots if s.get("status") != "ok"]
    name = scan.name or Path(rep["scan"]).name
    h = [f"<h1>scatterscan report: {escape(str(name))}</h1>",
         '<table><tbody>',
         f'<tr><th class="l">scan</th><td class="l">{escape(rep["scan"])}</td></tr>',
         f'<tr><th class="l">results</th><td class="l">{escape(str(results))}</td></tr>',
         f'<tr><th class="l">cameras</th><td class="l">{escape(", ".join(scan.camera_names))}'
         '</td></tr>',
         f'<tr><th class="l">model</th><td class="l">'
         f'{escape(str(rep.get("settings", {}).get("model", "?")))}</td></tr>',
         f'<tr><th class="l">shots</th><td class="l">{len(shots)}: '
         f'<span class="ok">{len(ok)} ok</span>, '
         f'<span class="{"fail" if bad else "ok"}">{len(bad)} failed</span></td></tr>',
         "</tbody></table>"]
    if bad:
        h.append("<h3>Failed shots</h3><table><thead><tr><th class='l'>shot</th>"
                 "<th class='l'>status</th><th class='l'>reason</th></tr></thead><tbody>")
        for s in bad:
            h.append(f"<tr class='bad'><td class='l'>{escape(str(s.get('shot')))}</td>"
                     f"<td class='l'>{escape(str(s.get('status')))}</td>"
                     f"<td class='l'>{escape(str(s.get('reason', '')))}</td></tr>")
        h.append("</tbody></table>")
    h.append("<h3>Settings</h3><pre>"
             + escape(json.dumps(rep.get("settings", {}), indent=2)) + "</pre>")
    if rep.get("masks"):
        h.append("<h3>Object masks</h3><pre>"
                 + escape(json.dumps(rep["masks"], indent=2)) + "</pre>")
    return "\n".join(h)


def _error_table(ev: dict[str, Any]) -> str:
    cams = ev["cameras"]
    s = ev["summary"]
    h = ["<h2>Errors against the ground truth</h2>",
         f"<p class='note'>truth: {escape(str(ev['truth']))}; {s['n_ok']}/{s['n']} shots ok"
         + (f"; missing from points: {escape(', '.join(ev['missing_in_points']))}"
            if ev["missing_in_points"] else "")
         + (f"; not in truth: {escape(', '.join(ev['missing_in_truth']))}"
            if ev["missing_in_truth"] else "") + "</p>",
         "<table class='errors'><thead><tr><th class='l'>shot</th><th class='l'>status</th>"
         "<th>3D error (mm)</th>"
         + "".join(f"<th>2D {escape(c)} (px)</th>" for c in cams) + "</tr></thead><tbody>"]
    for e in ev["shots"]:
        cls = "" if e["status"] == "ok" and e["in_truth"] else " class='bad'"
        st = e["status"] if e["in_truth"] else f"{e['status']} (no truth)"
        h.append(f"<tr{cls}><td class='l'>{escape(e['shot'])}</td><td class='l'>{escape(st)}"
                 f"</td><td>{_f(e['error_3d_mm'])}</td>"
                 + "".join(f"<td>{_f(e['error_2d_px'].get(c))}</td>" for c in cams) + "</tr>")
    for label, key in (("median", "median"), ("mean", "mean"), ("max", "max")):
        h.append(f"<tr class='sum'><td class='l'>{label}</td><td></td>"
                 f"<td>{_f(s[f'{key}_3d_mm'])}</td>"
                 + "".join(f"<td>{_f(s[f'{key}_2d_px'].get(c))}</td>" for c in cams) + "</tr>")
    h.append("</tbody></table>")
    return "\n".join(h)


def _shot_images(scan, shot_id: str) -> tuple[dict[str, np.ndarray], list[str]]:
    from ..hdr import HDRError
    from ..imageio import ImageError
    from ..pipeline import camera_radiance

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


def _shot_section(s: dict[str, Any], scan, masks, point_rows, truth_rows) -> str:
    sid = str(s.get("shot"))
    status = str(s.get("status"))
    h = [f"<h2 id='shot-{escape(sid)}'>Shot {escape(sid)}: "
         f"<span class='{'ok' if status == 'ok' else 'fail'}'>{escape(status)}</span></h2>"]
    if s.get("reason"):
        h.append(f"<p class='fail'>{escape(str(s['reason']))}</p>")
    est = s.get("estimate") or {}
    row = point_rows.get(sid)
    xyz = None
    rejected = False
    if row is not None and row.xyz is not None:
        xyz = np.asarray(row.xyz, float)
    elif s.get("point_rejected") is not None:
        xyz, rejected = np.asarray(s["point_rejected"], float), True
    tr = truth_rows.get(sid)
    info = []
    if xyz is not None:
        info.append(f"{'rejected point' if rejected else 'point'} (mm): "
                    + ", ".join(_f(v, 2) for v in xyz))
    if tr is not None:
        info.append("truth (mm): " + ", ".join(_f(v, 2) for v in tr.xyz))
        if xyz is not None:
            info.append(f"3D error: {_f(np.linalg.norm(xyz - np.asarray(tr.xyz)))} mm")
    if est.get("model") == "fit":
        info.append(f"reduced χ²: {_f(est.get('reduced_chi2'))}")
    if est.get("disagreement_mm") is not None:
        info.append(f"camera disagreement: {_f(est.get('disagreement_mm'))} mm")
    if s.get("timings_s"):
        info.append("time: " + ", ".join(f"{escape(k)} {_f(v, 2)} s"
                                         for k, v in s["timings_s"].items()))
    if info:
        h.append("<p>" + " &middot; ".join(info) + "</p>")
    if est.get("model") == "paper" and est.get("per_camera"):
        h.append("<table><thead><tr><th class='l'>camera</th><th>u</th><th>v</th>"
                 "<th>score</th></tr></thead><tbody>")
        for c, v in est["per_camera"].items():
            uv = v.get("uv", [None, None])
            h.append(f"<tr><td class='l'>{escape(c)}</td><td>{_f(uv[0], 1)}</td>"
                     f"<td>{_f(uv[1], 1)}</td><td>{_f(v.get('score'))}</td></tr>")
        h.append("</tbody></table>")

    images, notes = _shot_images(scan, sid)
    for n in notes:
        h.append(f"<p class='note'>image not shown: {escape(n)}</p>")
    figs = []
    trails = s.get("trails") or {}
    for cam in scan.cameras():
        if cam.name not in images:
            continue
        uv = cam.project(xyz) if xyz is not None else None
        tuv = None
        if tr is not None:
            tuv = tr.uv.get(cam.name) or tuple(cam.project(np.asarray(tr.xyz, float)))
        b64 = figures.image_figure(images[cam.name], title=f"{sid} / {cam.name}",
                                   mask=masks.get(cam.name), trail=trails.get(cam.name),
                                   point_uv=uv, truth_uv=tuv, rejected=rejected)
        figs.append(_img(b64, f"shot {sid} camera {cam.name}"))
    if est.get("t_grid") and est.get("chi2_grid"):
        t_truth = None
        beam = s.get("beam") or {}
        if tr is not None and "point" in beam and "direction" in beam:
            d = np.asarray(beam["direction"], float)
            t_truth = float(np.dot(np.asarray(tr.xyz, float) - np.asarray(beam["point"]), d)
                            / np.dot(d, d))
        b64 = figures.chi2_figure(est["t_grid"], est["chi2_grid"], title=f"{sid}: χ² along "
                                  "the beam", t_best=est.get("t_mm"),
                                  per_camera=est.get("per_camera_t_mm"),
                                  candidates=s.get("candidates_t_mm"), t_truth=t_truth)
        figs.append(_img(b64, f"shot {sid} chi2 along the beam"))
    if figs:
        h.append("<div class='figs'>" + "\n".join(figs) + "</div>")
    return "\n".join(h)


def render_report_html(results: str | os.PathLike[str],
                       truth: str | os.PathLike[str] | None = None) -> str:
    """The report page of a results folder, as an HTML string (see :func:`write_report_html`)."""
    from ..evaluate import evaluate
    from ..pipeline import camera_masks
    from ..results import read_points_csv, read_truth_csv
    from ..scan import load_scan

    res = Path(results)
    rep = _load_report(res)
    pts = read_points_csv(res / "points.csv")
    scan = load_scan(rep["scan"])
    masks, _ = camera_masks(scan)
    ev, truth_rows = None, {}
    if truth is not None:
        tt = read_truth_csv(truth)
        truth_rows = {r.shot: r for r in tt.rows}
        ev = evaluate(res / "points.csv", truth)
    point_rows = {r.shot: r for r in pts.rows}

    parts = [_summary(rep, scan, res)]
    if ev is not None:
        parts.append(_error_table(ev))
    ok_pts = np.array([r.xyz for r in pts.rows if r.ok and r.xyz is not None], float)
    tpts = np.array([r.xyz for r in truth_rows.values()], float) if truth_rows else None
    parts.append("<h2>Points in the tank</h2><div class='figs'>" + _img(
        figures.scatter3d_figure(ok_pts, box=_tank_box(scan, rep), truth=tpts,
                                 title="reconstructed points" + (" and truth" if tpts is not None
                                                                 else "")),
        "3D scatter of the points") + "</div>")
    for s in rep["shots"]:
        parts.append(_shot_section(s, scan, masks, point_rows, truth_rows))
    name = escape(str(scan.name or Path(rep["scan"]).name))
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>scatterscan report: {name}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")


def write_report_html(results: str | os.PathLike[str],
                      truth: str | os.PathLike[str] | None = None) -> Path:
    """Write ``RESULTS/report.html`` (self-contained) and return its path.

    Parameters
    ----------
    results : path-like
        A results folder of ``scatterscan reconstruct`` (``report.json``, ``points.csv``).
    truth : path-like, optional
        ``NAME.truth.csv``: adds the error table and the true points.

    Raises
    ------
    OSError
        The folder or ``report.json`` is missing or unreadable.
    ValueError
        ``report.json``, ``points.csv``, the truth file or the scan is invalid
        (one line naming the file).
    """
    text = render_report_html(results, truth)
    return atomic_write_text(Path(results) / "report.html", text)
