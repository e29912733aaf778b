"""Unknown beams with too many ways to pair the cameras' trails are refused with a
message that names the shot and says what to give (``beam.pairing``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from scatterscan.beam import pairing
from scatterscan.errors import ShotError
from scatterscan.geometry.lines import Line3D


def _never(*args):
    raise AssertionError("not reached")


def test_more_assignments_than_can_be_enumerated_are_refused_at_once():
    found = {"front": [None] * 9, "side": [None] * 9}  # 9! = 362880 assignments
    with pytest.raises(ShotError, match=r"shot m01: 9 unknown beams give 3\.63e\+05 ways to pair the trails "
                                        r"of front and side \(at most 40320 are tried\); give the shot's "
                                        r"`lasers`") as e:
        pairing.match_two_views({}, found, 9, "m01", 1.0, _never, _never)
    assert e.value.status == "unsupported"


def test_more_ties_than_the_model_can_rank_are_refused(monkeypatch):
    """Six beams whose every pair of trails is a consistent line: 720 assignments tie on
    the geometry, more than ``MAX_RANKED``; the model is never asked."""
    line = Line3D(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    monkeypatch.setattr(pairing, "beam_from_trails", lambda *a: SimpleNamespace(line=line))
    monkeypatch.setattr(pairing, "ray_line_closest", lambda ln, cam, uv: (np.zeros(3), 0.0))
    monkeypatch.setattr(pairing, "replace", lambda beam, **kw: beam)
    trails = [SimpleNamespace(end=np.zeros(2)) for _ in range(6)]
    found = {"front": trails, "side": trails}
    with pytest.raises(ShotError, match=r"shot m02: 720 ways to pair the trails of front and side fit the "
                                        r"geometry alike \(at most 120 are ranked by the model\)") as e:
        pairing.match_two_views({"front": None, "side": None}, found, 6, "m02", 1.0,
                                lambda beam: (0.0, 1.0), _never)
    assert e.value.status == "unsupported"
    assert pairing.MAX_RANKED < 720 <= pairing.MAX_ASSIGNMENTS
