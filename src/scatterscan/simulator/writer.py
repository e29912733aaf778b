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
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..fileutil import atomic_write_text
from ..geometry.mesh import write_mesh_ply
from ..io.imageio import write_float_tiff, write_png, write_uint_tiff
from ..io.scan import write_manifest
from .lens import through_lens
from .render import RenderSettings, check_scene, object_masks, render_camera, room_light, trace_shot
from .scene import Scene, SceneError
from .sensor import auto_gain, expose_bracket, expose_float
from .surface import target_triangles

if TYPE_CHECKING:  # pragma: no cover
    from .mitsuba.renderer import MitsubaSettings

__all__ = ["RENDERERS", "SimulationResult", "simulate_scan", "truth_path_for", "surface_path_for"]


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


class _OwnRenderer:
    """Our simulator behind the renderer interface of :func:`simulate_scan` (``mask``,
    ``room``, ``shot``; :class:`scatterscan.simulator.mitsuba.MitsubaRenderer` is the other)."""

    def __init__(self, scene: Scene, surfaces, prim_body, medium, settings: RenderSettings):
        self.scene, self.surfaces, self.prim_body = scene, surfaces, prim_body
        self.medium, self.settings = medium, settings

    def mask(self, cam) -> np.ndarray:
        return object_masks(self.scene, cam, self.surfaces, self.prim_body, roles=("target",))

    def room(self, cam, with_objects: bool) -> np.ndarray:
        return room_light(self.scene, cam, self.surfaces, self.prim_body, with_objects)

    def shot(self, cam, geos) -> np.ndarray:
        # the beams' light adds up (single scattering is linear in the sources)
        rad = render_camera(self.scene, cam, geos[0], self.surfaces, self.medium, self.settings)
        for geo in geos[1:]:
            rad += render_camera(self.scene, cam, geo, self.surfaces, self.medium, self.settings)
        return rad


#: ``simulate_scan(renderer=...)``: our simulator, or Mitsuba 3 (extra ``[validation]``)
RENDERERS = ("own", "mitsuba")


def _renderer(name: str, scene: Scene, settings: RenderSettings, mitsuba: MitsubaSettings | None):
    """The checked scene's geometry, its cameras, and the renderer ``name``."""
    if name not in RENDERERS:
        raise ValueError(f"renderer must be one of {', '.join(RENDERERS)}, got {name!r}")
    surfaces, prim_body, medium, cams = check_scene(scene, own_materials=name == "own")
    if name == "own":
        return surfaces, prim_body, medium, cams, _OwnRenderer(scene, surfaces, prim_body, medium,
                                                               settings)
    from .mitsuba.renderer import MitsubaRenderer

    return surfaces, prim_body, medium, cams, MitsubaRenderer(scene, cams, mitsuba)


def simulate_scan(scene: Scene, out: str | Path, *, noise: bool = True, bracket: bool = False,
                  seed: int = 0, force: bool = False, known_beam: bool = False,
                  settings: RenderSettings | None = None,
                  progress: Callable[[str, int, int], None] | None = None,
                  renderer: str = "own", mitsuba: MitsubaSettings | None = None
                  ) -> SimulationResult:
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
    renderer : {"own", "mitsuba"}
        Who renders the images: our simulator (``settings``), or Mitsuba 3 with its own
        light transport (``mitsuba``: a
        :class:`scatterscan.simulator.mitsuba.MitsubaSettings`; see
        ``docs/mitsuba-renderer.md``). The sensor model, the files and the truth are the
        same.

    Raises
    ------
    SceneError
        Invalid geometry, or ``out`` exists without ``force``, or a material or body the
        renderer does not render.
    MitsubaUnavailable
        ``renderer="mitsuba"`` where Mitsuba cannot be imported or does not run.
    """
    settings = RenderSettings() if settings is None else settings
    out = Path(out)
    truth_csv = truth_path_for(out)
    if out.exists() and not out.is_dir():
        raise SceneError(f"{out}: exists and is not a folder")
    if out.exists() and not force:
        raise SceneError(f"{out}: output folder exists (use --force to replace it)")
    surfaces, prim_body, medium, cams, backend = _renderer(renderer, scene, settings, mitsuba)
    job = _Job(scene, cams, backend, (surfaces, prim_body, medium), np.random.default_rng(seed), noise,
               bracket)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _private_sibling(out)
    try:
        cam_files, masks = _write_rooms(job, tmp)
        shots_out, truth = _write_shots(job, tmp, masks, known_beam, progress)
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
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
        atomic_write_text(truth_csv, _truth_text(truth, cams))
        surface_ply = _write_surface(scene, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SimulationResult(out, truth_csv, truth, surface_ply)


@dataclass
class _Job:
    """What every step of one :func:`simulate_scan` shares; ``rng`` is drawn from in a fixed
    order (the rooms camera by camera, then the shots), so a seed gives the same files."""

    scene: Scene
    cams: list
    backend: object
    geometry: tuple  # (surfaces, prim_body, medium) of check_scene, for trace_shot
    rng: np.random.Generator
    noise: bool
    bracket: bool

    @property
    def lens(self) -> dict:
        """Each camera's lens PSF (``[[cameras]] psf`` of the scene) or None."""
        return {c.name: c.psf for c in self.scene.cameras}


def _private_sibling(out: Path) -> Path:
    """A temporary folder beside ``out`` with the permissions a new folder gets here
    (``mkdtemp`` makes it private, 0o700; the scan folder it becomes should not be)."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    umask = os.umask(0o022)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)
    return tmp


def _write_rooms(job: _Job, tmp: Path) -> tuple[dict[str, dict], dict[str, np.ndarray]]:
    """Each camera's background and foreground images and its mask file; the files per
    camera for the manifest, and the target masks (the mask file's, the bracket's gain)."""
    scene = job.scene
    cam_files: dict[str, dict] = {c.name: {} for c in job.cams}
    masks = {}
    for cam in job.cams:
        (tmp / cam.name).mkdir()
        if scene.occlusion == "mask" or job.bracket:
            masks[cam.name] = job.backend.mask(cam)
        bg = job.backend.room(cam, with_objects=False)
        fg = job.backend.room(cam, with_objects=True)
        room_gain = 2.0**14 / scene.room_light
        for name, img in (("background", bg), ("foreground", fg)):
            img = expose_float(through_lens(img, job.lens[cam.name]), scene.sensor, job.rng, job.noise,
                               gain=room_gain / scene.sensor.exposure)
            write_float_tiff(tmp / cam.name / f"{name}.tif", img)
            cam_files[cam.name][name] = f"{cam.name}/{name}.tif"
        if scene.occlusion == "mask":
            m = masks[cam.name].astype(np.uint8)
            if scene.mask_dilate_px:
                k = 2 * scene.mask_dilate_px + 1
                m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
            write_png(tmp / cam.name / "mask.png", m * 255)
            cam_files[cam.name]["mask"] = f"{cam.name}/mask.png"
    return cam_files, masks


def _write_shots(job: _Job, tmp: Path, masks: dict[str, np.ndarray], known_beam: bool,
                 progress: Callable[[str, int, int], None] | None) -> tuple[list[dict], list[dict]]:
    """Render and write every shot: the manifest's ``[[shots]]`` entries and the truth rows."""
    scene, shots_out, truth = job.scene, [], []
    total, done = len(scene.shots) * len(job.cams), 0
    gain: list[float] = []  # the bracket's gain, set by the first camera's first shot
    multi = any(s.beams is not None for s in scene.shots)
    for shot in scene.shots:
        geos = [trace_shot(scene, shot, *job.geometry, b) for b in range(len(shot.beam_list()))]
        rows = [{"shot": shot.id, "x": g.spot[0], "y": g.spot[1], "z": g.spot[2]}
                | ({"beam": b + 1} if multi else {}) for b, g in enumerate(geos)]
        entry: dict = {"id": shot.id}
        images, exposures = {}, []
        for cam in job.cams:
            rad = through_lens(job.backend.shot(cam, geos), job.lens[cam.name])
            for row, geo in zip(rows, geos, strict=True):
                uv = cam.project(geo.spot)
                row[f"u_{cam.name}"], row[f"v_{cam.name}"] = float(uv[0]), float(uv[1])
            if job.bracket:
                exposures += _write_bracket(job, tmp, cam, shot.id, rad, masks, gain)
            else:
                f = f"{cam.name}/{shot.id}.tif"
                write_float_tiff(tmp / f, expose_float(rad, scene.sensor, job.rng, job.noise))
                images[cam.name] = f
            done += 1
            if progress:
                progress("render", done, total)
        entry.update({"exposures": exposures} if job.bracket else {"images": images})
        entry.update(_beams_entry(geos, known_beam))
        shots_out.append(entry)
        truth.extend(rows)
    return shots_out, truth


def _write_bracket(job: _Job, tmp: Path, cam, shot_id: str, rad: np.ndarray,
                   masks: dict[str, np.ndarray], gain: list[float]) -> list[dict]:
    """One camera's exposure bracket of a shot as integer TIFFs; ``gain`` (one value for the
    whole scan) is set from the first image's brightest light outside the target."""
    sensor = job.scene.sensor
    if not gain:
        gain.append(auto_gain(float(np.percentile(rad[~masks[cam.name]], 99.95)), sensor))
    exposures = []
    for t, q in expose_bracket(rad, sensor, job.rng, gain[0], job.noise):
        f = f"{cam.name}/{shot_id}_{t:g}s.tif"
        write_uint_tiff(tmp / f, q, sensor.bits)
        exposures.append({"camera": cam.name, "file": f, "time": t})
    return exposures


def _beams_entry(geos: list, known_beam: bool) -> dict:
    """A shot's ``beams`` count (several beams) and, with ``known_beam``, its ``laser`` or
    ``lasers``."""
    entry: dict = {"beams": len(geos)} if len(geos) > 1 else {}
    if known_beam and len(geos) == 1:
        entry["laser"] = {"origin": geos[0].origin.tolist(), "direction": geos[0].direction.tolist()}
    elif known_beam:
        entry["lasers"] = [{"origin": g.origin.tolist(), "direction": g.direction.tolist()} for g in geos]
    return entry


def _truth_text(truth: list[dict], cams: list) -> str:
    """``NAME.truth.csv``: the spots and their projections, 6 decimals."""
    buf = io.StringIO()
    cols = ["shot", "x", "y", "z"] + [f"{a}_{c.name}" for c in cams for a in ("u", "v")]
    if any("beam" in r for r in truth):
        cols.append("beam")
    w = csv.DictWriter(buf, cols, lineterminator="\n")
    w.writeheader()
    for r in truth:
        w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _write_surface(scene: Scene, out: Path) -> Path | None:
    """The targets' true surface beside the folder (none without triangles: a stale one is
    removed)."""
    tris = target_triangles(scene)
    if len(tris):
        return write_mesh_ply(surface_path_for(out), tris)
    if surface_path_for(out).exists():
        surface_path_for(out).unlink()
    return None
