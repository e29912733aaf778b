"""Double scattering end to end: a dense white plate rendered with double scattering is
measured far better by the fit with the double term than by the single-scattering fit."""

import dataclasses

import numpy as np

from scatterscan.estimate.fit import FitSettings
from scatterscan.evaluation import evaluate
from scatterscan.run.batch import reconstruct_scan
from scatterscan.shot import ReconstructSettings
from scatterscan.simulator.render import RenderSettings
from scatterscan.simulator.scene import scene_from_dict
from scatterscan.simulator.scenes import white_plate
from scatterscan.simulator.writer import simulate_scan


def test_double_term_fixes_the_dense_plate(tmp_path) -> None:
    """256 x 192, one shot, sigma_t 8x the paper's (double scattering 10-20 % of the halo):
    the single-scattering model reads the extra light as a farther point (measured at
    512 x 384: 1.5 mm off, ``benchmarks/double.md``); with the double term the error
    drops several-fold."""
    d = white_plate(256, 192)
    d["shots"] = [d["shots"][5]]
    d["medium"] = dict(d["medium"], sigma_t=8 * 1.23e-4)
    sim = simulate_scan(scene_from_dict(d), tmp_path / "wp", seed=0,
                        settings=RenderSettings(double_scattering=True))
    err = {}
    for double in (False, True):
        out = tmp_path / f"out-{double}"
        fit = dataclasses.replace(FitSettings(), double_scattering=double)
        reconstruct_scan(tmp_path / "wp", out, settings=ReconstructSettings(fit=fit))
        ev = evaluate(out / "points.csv", sim.truth_csv)
        assert ev.summary.n_ok == 1
        err[double] = ev.shots[0].error_3d_mm
    print(err)
    assert err[False] > 0.5
    assert err[True] < 0.3 * err[False]
    assert np.isfinite(err[True])
