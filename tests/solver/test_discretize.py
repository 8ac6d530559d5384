"""Discretisation: boundary values land in the documented (left-closed) bins; missing leaders."""

from __future__ import annotations

import numpy as np
import pytest

from solver.discretize import Discretization, count_actions, count_transitions


def state_parts(d: Discretization, s: int) -> tuple[int, int, int]:
    """(i_v, i_dv, i_gap) of a state index, by the documented mixed-radix layout."""
    return s // 9, (s // 3) % 3, s % 3


@pytest.mark.parametrize(
    ("speed", "i_v"), [(0.0, 0), (26.999, 0), (27.0, 1), (30.999, 1), (31.0, 2), (45.0, 2)]
)
def test_speed_boundaries_are_left_closed(speed: float, i_v: int) -> None:
    d = Discretization()
    s = d.states(np.array([speed]), np.array([speed]), np.array([75.0]))
    assert state_parts(d, int(s[0])) == (i_v, 1, 1)


@pytest.mark.parametrize(("dv", "i_dv"), [(-4.001, 0), (-4.0, 1), (0.0, 1), (3.999, 1), (4.0, 2)])
def test_relative_speed_boundaries(dv: float, i_dv: int) -> None:
    d = Discretization()
    s = d.states(np.array([20.0]), np.array([20.0 + dv]), np.array([10.0]))
    assert state_parts(d, int(s[0])) == (0, i_dv, 0)


@pytest.mark.parametrize(
    ("gap", "i_gap"), [(0.0, 0), (49.99, 0), (50.0, 1), (99.99, 1), (100.0, 2)]
)
def test_gap_boundaries(gap: float, i_gap: int) -> None:
    d = Discretization()
    s = d.states(np.array([35.0]), np.array([35.0]), np.array([gap]))
    assert state_parts(d, int(s[0])) == (2, 1, i_gap)


def test_missing_leader_is_middle_dv_top_gap() -> None:
    d = Discretization()
    s = d.states(np.array([20.0, 28.0, 33.0]), np.full(3, np.nan), np.full(3, np.nan))
    assert [state_parts(d, int(x)) for x in s] == [(0, 1, 2), (1, 1, 2), (2, 1, 2)]
    labels = d.state_labels()
    assert labels[int(s[1])] == "v27..31|dv-4..4|gap>=100"


def test_missing_leader_ignores_a_stale_value_in_the_other_column() -> None:
    d = Discretization()
    # gap known but leader speed missing still counts as "no leader"
    s = d.states(np.array([20.0]), np.array([np.nan]), np.array([5.0]))
    assert state_parts(d, int(s[0])) == (0, 1, 2)


@pytest.mark.parametrize(("acc", "i_a"), [(-0.501, 0), (-0.5, 1), (0.0, 1), (0.499, 1), (0.5, 2)])
def test_accel_boundaries_and_lane_change(acc: float, i_a: int) -> None:
    d = Discretization()
    a = d.actions(np.array([acc, acc]), np.array([False, True]))
    assert a.tolist() == [i_a, 3 + i_a]
    assert d.action_labels()[3 + i_a].startswith("change/")


def test_transitions_split_at_holes_and_derive_accel() -> None:
    d = Discretization(max_step_s=2.0)
    t = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    speed = np.array([30.0, 31.0, 31.0, 20.0, 20.0])
    accel = np.array([np.nan, np.nan, 0.0, np.nan, np.nan])
    lane = np.array([0, 0, 1, 1, 1])
    lead = np.full(5, np.nan)
    gap = np.full(5, np.nan)
    s, a, s2 = d.transitions(t, speed, accel, lane, lead, gap)
    # 4 steps, the 8 s one is a hole: 3 transitions
    assert s.size == 3
    # step 0: accel derived (31-30)/1 = 1 >= 0.5 -> accel; lane kept
    # step 1: accel 0 derived -> keep; lane changes 0 -> 1 -> change/keep
    # step 3 (after hole): 0 -> keep
    assert a.tolist() == [2, 4, 1]
    assert s[0] == d.states(np.array([30.0]), np.array([np.nan]), np.array([np.nan]))[0]
    assert s2[0] == d.states(np.array([31.0]), np.array([np.nan]), np.array([np.nan]))[0]


def test_transitions_reject_time_going_back() -> None:
    d = Discretization()
    z = np.zeros(3)
    with pytest.raises(ValueError, match="strictly increasing"):
        d.transitions(np.array([0.0, 1.0, 1.0]), z, z, np.zeros(3, dtype=np.int64), z, z)


def test_labels_are_unique_and_cover_all_states() -> None:
    d = Discretization()
    labels = d.state_labels()
    assert len(labels) == len(set(labels)) == d.n_states == 27
    assert labels[0] == "v<27|dv<-4|gap<50"
    assert labels[26] == "v>=31|dv>=4|gap>=100"
    assert d.action_labels() == [
        "keep/decel",
        "keep/keep",
        "keep/accel",
        "change/decel",
        "change/keep",
        "change/accel",
    ]


def test_invalid_thresholds_are_rejected() -> None:
    with pytest.raises(ValueError, match="gap_cuts_m"):
        Discretization(gap_cuts_m=(100.0, 50.0))
    with pytest.raises(ValueError, match="max_step_s"):
        Discretization(max_step_s=0.0)


def test_counts_match_a_direct_tally(rng: np.random.Generator) -> None:
    n, m = 27, 6
    s = rng.integers(0, n, 500)
    a = rng.integers(0, m, 500)
    s2 = rng.integers(0, n, 500)
    D = count_transitions(s, a, s2, n, m)
    Q = count_actions(s, a, n, m)
    assert D.sum() == 500 and D.shape == (n, m, n)
    k = 17
    assert D[s[k], a[k], s2[k]] == np.sum((s == s[k]) & (a == a[k]) & (s2 == s2[k]))
    np.testing.assert_array_equal(Q, D.sum(axis=2))


@pytest.mark.parametrize(
    ("gap", "speed", "i_thw"), [(10.0, 20.0, 0), (21.9, 20.0, 0), (22.0, 20.0, 1), (38.0, 20.0, 2)]
)
def test_headway_mode_bins_gap_over_speed(gap: float, speed: float, i_thw: int) -> None:
    d = Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9))
    s = d.states(np.array([speed]), np.array([speed]), np.array([gap]))
    assert state_parts(d, int(s[0])) == (0, 1, i_thw)
    assert d.n_states == 27
    assert d.state_labels()[int(s[0])].endswith(["thw<1.1", "thw1.1..1.9", "thw>=1.9"][i_thw])


def test_headway_mode_no_leader_and_standstill() -> None:
    d = Discretization(gap_mode="headway", headway_cuts_s=(1.0, 2.0, 3.0))
    s = d.states(np.array([0.0, 20.0]), np.array([0.0, np.nan]), np.array([5.0, np.nan]))
    assert d.n_states == 36
    assert [int(x) % 4 for x in s] == [3, 3]  # 5 m at 0 m/s: floored speed, top bin; no leader


def test_default_gap_mode_is_the_papers_distance() -> None:
    d = Discretization()
    assert d.gap_mode == "distance" and d.n_states == 27
    assert d.state_labels()[0] == "v<27|dv<-4|gap<50"
    with pytest.raises(ValueError):
        Discretization(gap_mode="time")
