"""Simulate a scene and write it as a scan folder (``scatterscan-scan/1``) with its truth.

Everything is rendered into a temporary sibling folder and renamed into place at
the end, so an interrupted or failed run leaves nothing half-written.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..fileutil import atomic_write_text
from ..geometry.mesh import write_mesh_ply
from ..io.imageio import write_float_tiff, write_png, write_uint_tiff
from ..io.scan import write_manifest
from .render import RenderSettings, check_scene, object_masks, render_camera, room_light, trace_shot
from .scene import Scene, SceneError
from .sensor import auto_gain, expose_bracket, expose_float
from .surface import target_triangles

__all__ = ["SimulationResult", "simulate_scan", "truth_path_for", "surface_path_for"]


@dataclass
class SimulationResult:
    """What :func:`simulate_scan` wrote."""

    scan_dir: Path
    truth_csv: Path
    truth: list[dict] = field(default_factory=list)
    surface_ply: Path | None = None


def truth_path_for(scan_dir: str | Path) -> Path:
    """``NAME.truth.csv`` beside the folder ``NAME/``."""
    p = Path(scan_dir)
    return p.parent / f"{p.name}.truth.csv"


def surface_path_for(scan_dir: str | Path) -> Path:
    """``NAME.surface.ply`` beside the folder ``NAME/``: the targets' true surface."""
    p = Path(scan_dir)
    return p.parent / f"{p.name}.surface.ply"


def _camera_entry(cam, files: dict, nonlinear: bool) -> dict:
    d = cam.to_dict()
    d["channel"] = "mean"
    if nonlinear:
        d["response"] = "nonlinear"
    d.update(files)
    return d


def simulate_scan(scene: Scene, out: str | Path, *, noise: bool = True, bracket: bool = False,
                  seed: int = 0, force: bool = False, known_beam: bool = False,
                  settings: RenderSettings | None = None,
                  progress: Callable[[str, int, int], None] | None = None) -> SimulationResult:
    """Render every shot of ``scene`` in every camera and write the scan folder.

    Parameters
    ----------
    scene : Scene
        The scene (validated).
    out : path
        Scan folder to create; its truth goes to ``out.truth.csv`` beside it, and
        the targets' true surface to ``out.surface.ply``.
    noise : bool
        Photon and read noise (seeded by ``seed``).
    bracket : bool
        Write each shot as an exposure bracket of 8/16-bit files instead of float TIFF.
    force : bool
        Replace an existing folder.
    known_beam : bool
        Also write each shot's beam as ``laser`` (for single-camera reconstruction).
    progress : callable, optional
        ``progress(stage, done, total)``.

    Raises
    ------
    SceneError
        Invalid geometry, or ``out`` exists without ``force``.
    """
    settings = RenderSettings() if settings is None else settings
    out = Path(out)
    truth_csv = truth_path_for(out)
    if out.exists() and not out.is_dir():
        raise SceneError(f"{out}: exists and is not a folder")
    if out.exists() and not force:
        raise SceneError(f"{out}: output folder exists (use --force to replace it)")
    surfaces, prim_body, medium, cams = check_scene(scene)
    rng = np.random.default_rng(seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        # mkdtemp makes the folder private (0o700); the scan folder it becomes gets the
        # permissions of any folder created here (0o777 less the umask)
        umask = os.umask(0o022)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)
        cam_files: dict[str, dict] = {c.name: {} for c in cams}
        masks = {}
        for cam in cams:
            (tmp / cam.name).mkdir()
            if scene.occlusion == "mask" or bracket:  # the mask file, the bracket's gain
                masks[cam.name] = object_masks(scene, cam, surfaces, prim_body, roles=("target",))
            bg = room_light(scene, cam, surfaces, prim_body, with_objects=False)
            fg = room_light(scene, cam, surfaces, prim_body, with_objects=True)
            room_gain = 2.0**14 / scene.room_light
            for name, img in (("background", bg), ("foreground", fg)):
                img = expose_float(img, scene.sensor, rng, noise, gain=room_gain
                                   / scene.sensor.exposure)
                write_float_tiff(tmp / cam.name / f"{name}.tif", img)
                cam_files[cam.name][name] = f"{cam.name}/{name}.tif"
            if scene.occlusion == "mask":
                m = masks[cam.name].astype(np.uint8)
                if scene.mask_dilate_px:
                    k = 2 * scene.mask_dilate_px + 1
                    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
                write_png(tmp / cam.name / "mask.png", m * 255)
                cam_files[cam.name]["mask"] = f"{cam.name}/mask.png"
        shots_out = []
        truth = []
        total = len(scene.shots) * len(cams)
        done = 0
        gain = None
        multi = any(s.beams is not None for s in scene.shots)
        for shot in scene.shots:
            geos = [trace_shot(scene, shot, surfaces, prim_body, medium, b)
                    for b in range(len(shot.beam_list()))]
            entry: dict = {"id": shot.id}
            images, exposures = {}, []
            rows = []
            for b, geo in enumerate(geos):
                rows.append({"shot": shot.id, "x": geo.spot[0], "y": geo.spot[1],
                             "z": geo.spot[2]})
                if multi:
                    rows[-1]["beam"] = b + 1
            for cam in cams:
                # the beams' light adds up (single scattering is linear in the sources)
                rad = render_camera(scene, cam, geos[0], surfaces, medium, settings)
                for geo in geos[1:]:
                    rad += render_camera(scene, cam, geo, surfaces, medium, settings)
                for row, geo in zip(rows, geos, strict=True):
                    uv = cam.project(geo.spot)
                    row[f"u_{cam.name}"], row[f"v_{cam.name}"] = float(uv[0]), float(uv[1])
                if bracket:
                    if gain is None:
                        outside = rad[~masks[cam.name]]
                        gain = auto_gain(float(np.percentile(outside, 99.95)), scene.sensor)
                    for t, q in expose_bracket(rad, scene.sensor, rng, gain, noise):
                        f = f"{cam.name}/{shot.id}_{t:g}s.tif"
                        write_uint_tiff(tmp / f, q, scene.sensor.bits)
                        exposures.append({"camera": cam.name, "file": f, "time": t})
                else:
                    img = expose_float(rad, scene.sensor, rng, noise)
                    f = f"{cam.name}/{shot.id}.tif"
                    write_float_tiff(tmp / f, img)
                    images[cam.name] = f
                done += 1
                if progress:
                    progress("render", done, total)
            if bracket:
                entry["exposures"] = exposures
            else:
                entry["images"] = images
            if len(geos) > 1:
                entry["beams"] = len(geos)
            if known_beam and len(geos) == 1:
                entry["laser"] = {"origin": geos[0].origin.tolist(),
                                  "direction": geos[0].direction.tolist()}
            elif known_beam:
                entry["lasers"] = [{"origin": g.origin.tolist(), "direction": g.direction.tolist()}
                                   for g in geos]
            shots_out.append(entry)
            truth.extend(rows)
        manifest = {
            "format": "scatterscan-scan/1",
            "name": scene.name,
            "medium": {"sigma_t": medium.sigma_t, "albedo": medium.albedo, "g": medium.g},
            "tank": scene.tank.model_dump(),
            "cameras": [_camera_entry(c, cam_files[c.name],
                                     bracket and scene.sensor.response != "linear") for c in cams],
            "shots": shots_out,
        }
        write_manifest(tmp / "scan.toml", manifest)
        buf = io.StringIO()
        cols = ["shot", "x", "y", "z"] + [f"{a}_{c.name}" for c in cams for a in ("u", "v")]
        if multi:
            cols.append("beam")
        w = csv.DictWriter(buf, cols, lineterminator="\n")
        w.writeheader()
        for r in truth:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
        atomic_write_text(truth_csv, buf.getvalue())
        surface_ply = None
        tris = target_triangles(scene)
        if len(tris):
            surface_ply = write_mesh_ply(surface_path_for(out), tris)
        elif surface_path_for(out).exists():
            surface_path_for(out).unlink()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SimulationResult(out, truth_csv, truth, surface_ply)
