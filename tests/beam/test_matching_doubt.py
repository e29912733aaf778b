"""The model's choice of a pairing of trails is only as good as its lead: beams that a
close rival pairs differently are in doubt (``beam.pairing.doubted_pairs``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from scatterscan.beam import pairing
from scatterscan.beam.pairing import MATCH_EVIDENCE, Ranking, doubted_pairs
from scatterscan.geometry.lines import Line3D

FOUR = [[(0, 0), (1, 1), (2, 2), (3, 3)],   # the chosen one
        [(0, 1), (1, 0), (2, 2), (3, 3)],   # swaps beams 0 and 1
        [(0, 0), (1, 1), (2, 3), (3, 2)]]   # swaps beams 2 and 3


def test_lead_is_in_noise_units_of_the_worse_of_the_model_and_the_noise():
    # reduced chi-square 0.1: the noise model's units
    r = Ranking(best=0, losses=[100.0, 104.0, 130.0], fitted=[0, 1, 2], dof=1000)
    assert [r.lead(k) for k in range(3)] == [0.0, 4.0, 30.0]
    # reduced chi-square 5: the residuals are 5x wider than the noise model, and so is
    # the spread of every loss difference
    r = Ranking(best=0, losses=[100.0, 104.0, 130.0], fitted=[0, 1, 2], dof=20)
    assert [r.lead(k) for k in range(3)] == [0.0, 0.8, 6.0]


def test_only_the_pairs_a_close_rival_changes_are_in_doubt():
    r = Ranking(best=0, losses=[100.0, 105.0, 100.0 + MATCH_EVIDENCE], fitted=[0, 1, 2], dof=1000)
    assert doubted_pairs(FOUR, r) == {(0, 0): (1, 5.0), (1, 1): (1, 5.0)}
    # both rivals close: each doubted pair names the closest rival that changes it
    r = Ranking(best=0, losses=[100.0, 107.0, 102.0], fitted=[0, 1, 2], dof=1000)
    assert doubted_pairs(FOUR, r) == {(0, 0): (1, 7.0), (1, 1): (1, 7.0), (2, 2): (2, 2.0), (3, 3): (2, 2.0)}
    # a rival that was not fitted with the others (its loss is another fit's) is no rival
    r = Ranking(best=0, losses=[100.0, 1.0, 200.0], fitted=[0, 2], dof=1000)
    assert doubted_pairs(FOUR, r) == {}
    # a lead of exactly MATCH_EVIDENCE holds
    r = Ranking(best=0, losses=[100.0, 100.0 + MATCH_EVIDENCE, 300.0], fitted=[0, 1, 2], dof=1000)
    assert doubted_pairs(FOUR, r) == {}


@given(st.lists(st.floats(0.0, 1e6), min_size=3, max_size=3), st.integers(1, 10_000),
       st.floats(1.0, 1e3))
def test_doubt_properties(losses, dof, c):
    best = int(np.argmin(losses))
    r = Ranking(best=best, losses=losses, fitted=[0, 1, 2], dof=dof)
    assert r.lead(best) == 0.0 and all(r.lead(k) >= 0.0 for k in range(3))
    doubt = doubted_pairs(FOUR, r)
    assert set(doubt) <= set(FOUR[best])
    for p, (k, lead) in doubt.items():
        assert k != best and p not in FOUR[k] and lead < MATCH_EVIDENCE
    if all(r.lead(k) >= MATCH_EVIDENCE for k in range(3) if k != best):
        assert doubt == {}
    # where the fit's reduced chi-square is above 1, the leads do not change when the
    # residuals' scale does (every loss times c)
    if losses[best] > dof:
        scaled = Ranking(best=best, losses=[c * x for x in losses], fitted=[0, 1, 2], dof=dof)
        assert [scaled.lead(k) for k in range(3)] == pytest.approx([r.lead(k) for k in range(3)], rel=1e-9,
                                                                     abs=1e-9)


def _tied_two_beams(monkeypatch):
    """Two unknown beams whose both pairings of trails fit the geometry alike."""
    line = Line3D(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    monkeypatch.setattr(pairing, "beam_from_trails", lambda *a: SimpleNamespace(line=line))
    monkeypatch.setattr(pairing, "ray_line_closest", lambda ln, cam, uv: (np.zeros(3), 0.0))
    monkeypatch.setattr(pairing, "replace", lambda beam, **kw: beam)
    trails = [SimpleNamespace(end=np.zeros(2)) for _ in range(2)]
    return {"front": trails, "side": trails}


@pytest.mark.parametrize(("losses", "lead", "doubted"), [
    ([100.0, 103.0], 3.0, [0, 1]),
    ([100.0, 150.0], 50.0, []),
])
def test_the_matching_reports_its_lead_and_the_beams_in_doubt(monkeypatch, losses, lead, doubted):
    found = _tied_two_beams(monkeypatch)
    seen = []

    def rank(lines, ranges, assignments):
        seen.append(assignments)
        return Ranking(best=0, losses=losses, fitted=[0, 1], dof=1000), "start"

    matched, info, start = pairing.match_two_views({"front": None, "side": None}, found, 2, "m01", 1.0,
                                                   lambda beam: (0.0, 1.0), rank)
    assert seen == [[[0, 3], [1, 2]]] and start == "start" and len(matched) == 2
    assert (info.by, info.assignments, info.chosen, info.fitted) == ("model fit", 2, 1, [1, 2])
    assert info.lead == lead and info.lead_needed == MATCH_EVIDENCE
    assert sorted(info.doubted) == doubted
    for n in doubted:
        assert info.doubted[n] == (
            "the trails' pairing is in doubt: pairing 2 of the 2 that the model fitted pairs this beam's "
            "trails differently and explains the images nearly as well (its loss is 3.0 noise units above "
            "the chosen one's, under 10); give the shot's `lasers`")
