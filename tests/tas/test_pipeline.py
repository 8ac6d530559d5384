"""Pipeline: the optional entry window (policy from the first samples of each stay in a state)."""

from __future__ import annotations

import numpy as np
import pytest

from detection.pipeline import PipelineConfig, agent_counts, stay_position, transition_counts
from detection.tracks import AgentTrack
from solver.discretize import Discretization


def test_stay_position_restarts_on_state_change_and_holes() -> None:
    s = np.array([1, 1, 1, 2, 2, 1, 1])
    s2 = np.array([1, 1, 2, 2, 1, 1, 1])
    assert stay_position(s, s2).tolist() == [0, 1, 2, 0, 1, 0, 1]
    # transition 1 ends in state 3 but transition 2 starts in 1: a time hole, a new stay
    assert stay_position(np.array([1, 1, 1, 1]), np.array([1, 3, 1, 1])).tolist() == [0, 1, 0, 1]
    assert stay_position(np.zeros(0, int), np.zeros(0, int)).size == 0


def _track() -> AgentTrack:
    # 10 s in one state: decelerate for 2 s on entry, then keep for 8 s
    t = np.arange(11.0)
    acc = np.array([-1.0, -1.0] + [0.0] * 9)
    v = np.full(11, 20.0)
    return AgentTrack("a", t, v, acc, np.zeros(11, dtype=np.int64), v.copy(), np.full(11, 30.0))


def test_entry_window_keeps_the_reaction_and_not_the_dwell() -> None:
    disc = Discretization()
    tr = _track()
    every = agent_counts([tr], PipelineConfig(disc=disc)).Q[0]
    entry = agent_counts([tr], PipelineConfig(disc=disc, entry_window=3)).Q[0]
    s = int(disc.states(tr.speed_mps[:1], tr.leader_speed_mps[:1], tr.gap_m[:1])[0])
    assert every[s].tolist()[:3] == [2, 8, 0] and every[s].argmax() == 1
    assert entry[s].tolist()[:3] == [2, 1, 0] and entry[s].argmax() == 0
    # the transition model is unchanged
    d1, _ = transition_counts([tr], PipelineConfig(disc=disc))
    d2, _ = transition_counts([tr], PipelineConfig(disc=disc, entry_window=3))
    assert (d1 == d2).all()


def test_entry_window_must_be_positive() -> None:
    with pytest.raises(ValueError):
        PipelineConfig(entry_window=0)
