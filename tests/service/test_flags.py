"""service.solving.flags: averaged scores and threshold with hysteresis keep flags steady."""

from __future__ import annotations

import numpy as np
import pytest

from service.solving.flags import FlagTracker


def _upd(tr: FlagTracker, scores: dict[str, float], thr: float, t: float):
    ids = list(scores)
    raw = np.array([scores[a] for a in ids])
    return tr.update(ids, raw, thr, t, np.zeros(len(ids)))


def test_first_solve_flags_exactly_what_the_solve_flags() -> None:
    tr = FlagTracker()
    f = _upd(tr, {"a": 0.5, "b": 0.05, "c": 0.2}, 0.1, 10.0)
    assert f.flagged.tolist() == [True, False, True]
    assert f.threshold == pytest.approx(0.1)
    assert f.scores.tolist() == [0.5, 0.05, 0.2]


def test_one_jumpy_threshold_does_not_unflag_a_steady_agent() -> None:
    tr = FlagTracker()
    _upd(tr, {"a": 0.3, "b": 0.05}, 0.2, 10.0)
    # the next solve's threshold jumps above a's score: one solve's rule moved, not the evidence
    f = _upd(tr, {"a": 0.3, "b": 0.05}, 0.35, 15.0)
    assert f.flagged.tolist() == [True, False]
    # a raw rule would have dropped a here
    assert not 0.3 > 0.35


def test_hysteresis_keeps_a_flag_just_below_the_threshold() -> None:
    tr = FlagTracker(tau_s=0.0, band=0.25)  # no averaging: the band alone
    _upd(tr, {"a": 0.3}, 0.25, 1.0)
    assert _upd(tr, {"a": 0.22}, 0.25, 2.0).flagged.tolist() == [True]  # above 0.75 x 0.25
    assert _upd(tr, {"a": 0.15}, 0.25, 3.0).flagged.tolist() == [False]
    # back up to 0.22 is not enough to be flagged again (needs the full threshold)
    assert _upd(tr, {"a": 0.22}, 0.25, 4.0).flagged.tolist() == [False]


def test_evidence_accumulates_and_history_is_kept() -> None:
    tr = FlagTracker(tau_s=1.0 / np.log(2.0), band=0.0)  # 1 s apart: weight 0.5
    _upd(tr, {"a": 0.0}, 0.1, 1.0)
    f = _upd(tr, {"a": 0.4}, 0.1, 2.0)  # average 0.2 > 0.1
    assert f.scores[0] == pytest.approx(0.2)
    assert f.flagged[0] and f.flagged_since[0] == 2.0
    assert f.history[0] == ((1.0, 0.0), (2.0, 0.4))


def test_agents_that_leave_are_forgotten_and_delays_are_measured() -> None:
    tr = FlagTracker(tau_s=0.0)
    ids = ["a", "b"]
    tr.update(ids, np.array([0.5, 0.0]), 0.1, 30.0, np.array([5.0, 0.0]))
    assert tr.delays({"a": True, "b": True}) == [25.0]
    tr.update(["b"], np.array([0.0]), 0.1, 35.0, np.array([0.0]))
    assert tr.delays({"a": True, "b": True}) == []
    f = tr.update(["a"], np.array([0.0]), 0.1, 40.0, np.array([12.0]))
    assert f.history[0] == ((40.0, 0.0),)  # a new agent: no memory of its earlier flag


def test_the_memory_is_in_traffic_time_not_in_solves() -> None:
    """Solves twice as often weigh each solve less: after the same traffic time the averaged
    score is the same."""
    rare, often = FlagTracker(band=0.0), FlagTracker(band=0.0)
    _upd(rare, {"a": 0.0}, 0.1, 0.0)
    _upd(often, {"a": 0.0}, 0.1, 0.0)
    a = _upd(rare, {"a": 1.0}, 0.1, 50.0).scores[0]
    _upd(often, {"a": 1.0}, 0.1, 25.0)
    b = _upd(often, {"a": 1.0}, 0.1, 50.0).scores[0]
    assert a == pytest.approx(b) and a == pytest.approx(0.3, abs=0.005)  # TAU_S: 0.3 per 50 s
    # a solve on the same window end adds no evidence; time going back starts afresh
    assert _upd(rare, {"a": 0.0}, 0.1, 50.0).scores[0] == pytest.approx(a)
    assert _upd(rare, {"a": 0.7}, 0.1, 10.0).scores[0] == pytest.approx(0.7)


@pytest.mark.parametrize("tau, band", [(-1.0, 0.1), (np.inf, 0.1), (140.0, 1.0), (140.0, -0.1)])
def test_bad_parameters_are_refused(tau: float, band: float) -> None:
    with pytest.raises(ValueError):
        FlagTracker(tau_s=tau, band=band)
