"""The score baselines (IsolationForest, occupancy distance, PySAD Half-Space Trees) on synthetic
tracks: an obvious outlier ranks first, seeds reproduce, shapes, and the labels kept."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from detection.tracks import AgentTrack
from experiments.baselines import (
    STREAM_GAP_CAP_M,
    _feed,
    isolation_forest,
    isolation_forest_scores,
    occupancy,
    occupancy_distance_scores,
    sample_features,
    streaming_scores,
    summary_statistics,
)

Score = Callable[[list[AgentTrack], int], NDArray[np.float64]]
SCORES: dict[str, Score] = {
    "isolation_forest": isolation_forest_scores,
    "occupancy": occupancy_distance_scores,
    "streaming": streaming_scores,
}


def track(
    agent: str, gap_m: float, n: int, rng: np.random.Generator, t0: float = 0.0
) -> AgentTrack:
    """``n`` samples at 1 Hz near 28 m/s behind a leader of about the same speed at ``gap_m``."""
    t = t0 + np.arange(n, dtype=np.float64)
    speed = 28.0 + rng.normal(0, 0.3, n)
    return AgentTrack(
        agent,
        t,
        speed,
        np.full(n, np.nan),
        np.zeros(n, dtype=np.int64),
        speed + rng.normal(0, 0.2, n),
        gap_m + rng.normal(0, 2.0, n),
    )


def empty(agent: str) -> AgentTrack:
    z = np.zeros(0)
    return AgentTrack(agent, z, z, z, np.zeros(0, dtype=np.int64), z, z)


@pytest.fixture
def tracks(rng: np.random.Generator) -> list[AgentTrack]:
    """30 drivers keeping 30 m gaps, then one keeping 150 m (index 30)."""
    return [track(f"n{i}", 30.0, 80, rng) for i in range(30)] + [track("odd", 150.0, 80, rng)]


@pytest.mark.parametrize("name", SCORES)
def test_the_obvious_outlier_ranks_first(name: str, tracks: list[AgentTrack]) -> None:
    s = SCORES[name](tracks, 0)
    assert s.shape == (31,) and s.dtype == np.float64 and np.all(np.isfinite(s))
    assert int(np.argmax(s)) == 30
    assert s[30] > np.max(s[:30])


@pytest.mark.parametrize("name", SCORES)
def test_same_seed_same_scores(name: str, tracks: list[AgentTrack]) -> None:
    assert np.array_equal(SCORES[name](tracks, 7), SCORES[name](tracks, 7))


@pytest.mark.parametrize("name", ["isolation_forest", "streaming"])
def test_the_seed_matters_where_there_is_randomness(name: str, tracks: list[AgentTrack]) -> None:
    assert not np.array_equal(SCORES[name](tracks, 1), SCORES[name](tracks, 2))


@pytest.mark.parametrize("name", SCORES)
def test_empty_tracks_are_scored_not_ranked_first(
    name: str, tracks: list[AgentTrack], rng: np.random.Generator
) -> None:
    mixed = [empty("e0"), *tracks[:10], track("late", 30.0, 40, rng, t0=80.0), empty("e1")]
    s = SCORES[name](mixed, 0)
    assert s.shape == (13,) and np.all(np.isfinite(s))
    if name != "isolation_forest":  # the forest isolates the all-default statistics row
        assert s[0] <= np.min(s[1:12]) and s[12] <= np.min(s[1:12])
    assert SCORES[name]([], 0).shape == (0,)


def test_isolation_forest_labels_are_the_old_ones_and_the_top_scores(
    tracks: list[AgentTrack], rng: np.random.Generator
) -> None:
    from sklearn.ensemble import IsolationForest

    spread = [track(f"s{i}", float(g), 60, rng) for i, g in enumerate(rng.uniform(20, 160, 25))]
    for case, seed in ((tracks, 0), (tracks, 5), (spread, 3)):
        old = IsolationForest(random_state=seed).fit_predict(summary_statistics(case)) == -1
        labels = isolation_forest(case, seed)
        assert np.array_equal(labels, old.astype(np.int64))
        s = isolation_forest_scores(case, seed)
        assert np.array_equal(labels == 1, s > 0.5)  # the "auto" offset
        if labels.any() and not labels.all():
            assert s[labels == 1].min() > s[labels == 0].max()
    assert isolation_forest(tracks, 0)[30] == 1


def test_occupancy_shares_and_the_median_distance(tracks: list[AgentTrack]) -> None:
    H = occupancy([*tracks, empty("e")])
    assert H.shape == (32, 27)
    assert np.allclose(H[:31].sum(axis=1), 1.0) and not H[31].any()
    # every normal sample is in state v27..31|dv-4..4|gap<50 (9 + 3 + 0), the odd one's gap>=100
    assert np.all(H[:30, 12] == 1.0) and H[30, 14] == 1.0
    s = occupancy_distance_scores([*tracks, empty("e")], seed=0)
    assert np.array_equal(s, np.r_[np.zeros(30), 2.0, 0.0])


def test_sample_features_and_the_live_feed_order(rng: np.random.Generator) -> None:
    a = track("a", 30.0, 4, rng)
    gap = a.gap_m.copy()
    gap[1] = np.nan
    lead = a.leader_speed_mps.copy()
    lead[1] = np.nan
    gap[3] = 900.0
    accel = np.array([0.5, np.nan, 0.0, 0.0])
    a = AgentTrack("a", a.t_s, a.speed_mps, accel, np.array([0, 0, 1, 1]), lead, gap)
    F = sample_features(a)
    assert F.shape == (4, 6)
    assert F[1, 2] == STREAM_GAP_CAP_M and F[1, 3] == 1.0 and F[1, 4] == 0.0  # no leader
    assert F[3, 2] == STREAM_GAP_CAP_M and F[3, 3] == 0.0  # clipped, with a leader
    assert F[:, 5].tolist() == [0.0, 0.0, 1.0, 0.0]  # the change from lane 0 to 1
    assert F[0, 1] == 0.5 and F[1, 1] == pytest.approx(a.speed_mps[1] - a.speed_mps[0])
    b = track("b", 40.0, 3, rng, t0=1.0)
    X, owner = _feed([a, b])
    assert owner.tolist() == [0, 0, 1, 0, 1, 0, 1]  # by time, ties in track order
    assert np.array_equal(X[owner == 1], sample_features(b))


def test_streaming_every_kth_sample(tracks: list[AgentTrack]) -> None:
    s = streaming_scores(tracks, 0, every=3)
    assert s.shape == (31,) and int(np.argmax(s)) == 30
