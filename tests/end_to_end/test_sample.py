"""The reconstruction on the Mitsuba 3 sample scan (rendered by other software).

The sample checks us against physics we did not write (multiple scattering, Monte
Carlo noise); nothing is tuned to it. The bounds are the white-plate figures of the
reconstruction issue.
"""

from __future__ import annotations

import pytest

from scatterscan.evaluation import evaluate
from scatterscan.run.batch import reconstruct_scan

from ..conftest import SHARED

SAMPLE = SHARED / "samples" / "mitsuba-plate"
pytestmark = pytest.mark.skipif(not SAMPLE.exists(), reason="shared/samples not present")


def test_mitsuba_sample_default_estimator(tmp_path):
    res = reconstruct_scan(SAMPLE, tmp_path / "out")
    assert [r.status for r in res.rows] == ["ok"] * 4
    ev = evaluate(tmp_path / "out" / "points.csv", SAMPLE.parent / "mitsuba-plate.truth.csv")
    s = ev.summary
    assert s.median_3d_mm <= 0.2
    assert s.max_3d_mm <= 0.6
    for v in s.median_2d_px.values():
        assert v <= 0.5
    # the manifest has no [tank]: the paper's tank is assumed, and said so
    assert res.report.shots[0].tank.source == "paper default"
