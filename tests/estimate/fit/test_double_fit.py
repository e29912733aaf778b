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


def test_auto_double_scattering_follows_the_medium(tmp_path) -> None:
    """By default both the simulator and the fit add light scattered twice where it is at
    least 3 % of the halo (``constants.REL_FLOOR``): at 8x the paper's density (about
    10-14 % here) both do, and the simulator's images are those of
    ``double_scattering=True``; at the paper's density (1.3-1.7 %) neither does, and
    the images are those of ``False``."""
    from scatterscan.constants import REL_FLOOR
    from scatterscan.io.imageio import read_image

    def scene(factor):
        d = white_plate(256, 192)
        d["shots"] = [d["shots"][5]]
        d["medium"] = dict(d["medium"], sigma_t=factor * 1.23e-4)
        return scene_from_dict(d)

    for factor, forced in ((8, True), (1, False)):
        auto = simulate_scan(scene(factor), tmp_path / f"auto{factor}", seed=0)
        same = simulate_scan(scene(factor), tmp_path / f"forced{factor}", seed=0,
                             settings=RenderSettings(double_scattering=forced))
        for cam in ("front", "side"):
            a = read_image(tmp_path / f"auto{factor}" / cam / "p06.tif")
            b = read_image(tmp_path / f"forced{factor}" / cam / "p06.tif")
            np.testing.assert_array_equal(a.data, b.data)
        out = tmp_path / f"out{factor}"
        res = reconstruct_scan(tmp_path / f"auto{factor}", out)
        est = res.report.shots[0].beams[0].estimate
        assert est.double is forced
        assert (est.double_fraction >= REL_FLOOR) is forced
        ev = evaluate(out / "points.csv", auto.truth_csv if factor == 8 else same.truth_csv)
        assert ev.summary.n_ok == 1
        assert ev.shots[0].error_3d_mm < 0.3
