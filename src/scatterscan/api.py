"""The Python API: simulate a scan, reconstruct it in memory, write and evaluate the results.

The command line (:mod:`scatterscan.cli`) is a thin layer over these functions;
``docs/python.md`` has worked examples (run as doctests by the test suite).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from .evaluation import Evaluation
from .evaluation import evaluate as _evaluate_points
from .io.results import PointsTable, TruthTable
from .io.scan import Scan, load_scan
from .run.batch import RunSettings, ScanResult, collect, run_shots
from .shot.settings import ReconstructSettings
from .simulator.render import RenderSettings
from .simulator.scene import Scene
from .simulator.writer import simulate_scan

__all__ = ["evaluate", "load_scan", "reconstruct", "simulate", "write_results"]


def simulate(scene: Scene, out_dir: str | os.PathLike[str], *, noise: bool = True, seed: int = 0,
             bracket: bool = False, force: bool = False, render: RenderSettings | None = None) -> Scan:
    """Render ``scene`` into the scan folder ``out_dir`` and load it.

    The truth goes to ``out_dir.truth.csv`` beside the folder, the targets' true surface
    to ``out_dir.surface.ply``.

    Parameters
    ----------
    scene : Scene
        E.g. :func:`scatterscan.builtin_scene` or :func:`scatterscan.load_scene`.
    out_dir : path-like
        The scan folder to write.
    noise : bool
        Photon and read noise (seeded by ``seed``).
    seed : int
    bracket : bool
        Write each shot as an exposure bracket of 16-bit files instead of float TIFF.
    force : bool
        Replace an existing folder.
    render : RenderSettings, optional
        The renderer's settings (e.g. double scattering).

    Returns
    -------
    Scan
        The written scan, loaded.

    Raises
    ------
    scatterscan.simulator.scene.SceneError
        Invalid geometry, or ``out_dir`` exists without ``force``.

    """
    res = simulate_scan(scene, out_dir, noise=noise, bracket=bracket, seed=seed, force=force, settings=render)
    return load_scan(res.scan_dir)


def reconstruct(scan: Scan | str | os.PathLike[str], settings: ReconstructSettings | None = None,
                run: RunSettings | None = None,
                progress: Callable[[int, int], None] | None = None) -> ScanResult:
    """Find the reflecting point of every shot of ``scan``, in memory.

    Parameters
    ----------
    scan : Scan or path-like
        A loaded scan or its folder.
    settings : ReconstructSettings, optional
        Default: the model fit with its default settings.
    run : RunSettings, optional
        Serially (default), on local Dask workers or on a cluster.
    progress : callable, optional
        ``progress(done, total)`` after every shot.

    Returns
    -------
    ScanResult
        ``rows`` (``points.csv``'s, a failed shot's with its status) and ``report``
        (``report.json``'s); nothing is written (:func:`write_results` does).

    Raises
    ------
    scatterscan.io.scan.ScanError
        A camera's mask or room-light image is unreadable. A bad shot does not raise:
        its rows carry the status.
    """
    from .detect.mask import scan_masks

    scan = scan if isinstance(scan, Scan) else load_scan(scan)
    settings = settings or ReconstructSettings()
    masks = scan_masks(scan)
    done = {}
    for res in run_shots(scan, scan.shot_ids, masks, settings, run or RunSettings()):
        done[res.report.shot] = res
        if progress:
            progress(len(done), len(scan.shot_ids))
    return collect(scan, settings, masks, [done[s] for s in scan.shot_ids])


def write_results(result: ScanResult, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write ``points.csv``, ``points.ply`` and ``report.json`` into ``out_dir`` (created).

    Returns
    -------
    dict
        ``points_csv``, ``points_ply``, ``report_json``: the paths written.
    """
    return result.write(out_dir)


def evaluate(result: ScanResult | PointsTable | str | os.PathLike[str],
             truth: TruthTable | str | os.PathLike[str],
             surface: str | os.PathLike[str] | None = None) -> Evaluation:
    """The errors of a reconstruction against the ground truth.

    Parameters
    ----------
    result : ScanResult, PointsTable or path-like
        A reconstruction (in memory, or its ``points.csv``).
    truth : TruthTable or path-like
        ``NAME.truth.csv``.
    surface : path-like, optional
        A mesh of the true surface; default ``NAME.surface.ply`` beside the truth.

    Returns
    -------
    Evaluation
        Per shot and in ``summary``: 3D errors (mm), 2D errors (px), the 1-sigma
        coverage and, with a surface, the cloud's distance to it.
    """
    if isinstance(result, ScanResult):
        result = PointsTable(result.cameras, result.rows, result.extra_columns)
    return _evaluate_points(result, truth, surface=surface)
