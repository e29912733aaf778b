"""The beam from two views of a simulated scan (scatterscan.calibrate.beam)."""

from __future__ import annotations

import numpy as np
import pytest

from scatterscan.calibrate.beam import beam_from_scan
from scatterscan.calibrate.errors import CalibrationError
from scatterscan.calibrate.galvo import beam_angle_deg, line_gap_mm
from scatterscan.geometry.lines import Line3D
from scatterscan.io.scan import load_scan


def _true_beam(scan):
    las = scan.shot("p01").laser
    return Line3D(np.asarray(las.origin, float), np.asarray(las.direction, float))


def test_beam_from_two_views(sim_scan):
    scan = load_scan(sim_scan)
    m = beam_from_scan(sim_scan, "p01")
    true = _true_beam(scan)
    assert m.line.direction @ true.direction > 0  # oriented along the travel
    assert beam_angle_deg(m.line, true) < 0.1  # observed 0.007 deg at 320 x 240
    assert line_gap_mm(m.line, true) < 0.5
    assert true.distance(m.line.point) < 0.5  # observed 0.005 mm
    assert set(m.trails) == {"front", "side"}
    assert min(b - a for a, b in m.spans_mm.values()) > 50


def test_beam_errors(sim_scan):
    with pytest.raises(CalibrationError, match="no shot 'nope'"):
        beam_from_scan(sim_scan, "nope")
