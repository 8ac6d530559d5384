"""Thresholds: fixed eps, contamination quantile, the automatic rule."""

from __future__ import annotations

import numpy as np
import pytest

from solver.thresholds import threshold_auto, threshold_contamination, threshold_eps


def test_eps_is_returned_and_checked() -> None:
    assert threshold_eps(np.array([0.1, 0.3]), 0.2) == 0.2
    with pytest.raises(ValueError, match="eps"):
        threshold_eps(np.array([0.1]), -1.0)
    with pytest.raises(ValueError, match="scores"):
        threshold_eps(np.array([np.nan]), 0.1)


@pytest.mark.parametrize("contamination", [0.0, 0.1, 0.25, 0.5])
def test_contamination_flags_that_fraction(rng: np.random.Generator, contamination: float) -> None:
    scores = rng.random(40)
    thr = threshold_contamination(scores, contamination)
    assert int((scores > thr).sum()) == int(np.ceil(contamination * 40))


def test_contamination_rejects_out_of_range() -> None:
    with pytest.raises(ValueError, match="contamination"):
        threshold_contamination(np.zeros(3), 0.7)


def test_auto_flags_nobody_when_scores_are_equal_or_tiny(rng: np.random.Generator) -> None:
    for scores in (np.zeros(50), np.full(50, 0.3), 1e-3 * rng.random(50)):
        thr = threshold_auto(scores)
        assert not np.any(scores > thr)


def test_auto_separates_a_bimodal_set(rng: np.random.Generator) -> None:
    normal = np.abs(0.02 * rng.standard_normal(80))
    anomalous = 0.3 + 0.7 * rng.random(20)
    scores = np.concatenate([normal, anomalous])
    flagged = scores > threshold_auto(scores)
    np.testing.assert_array_equal(flagged, np.r_[np.zeros(80, bool), np.ones(20, bool)])


def test_auto_flags_few_of_a_unimodal_set(rng: np.random.Generator) -> None:
    scores = np.abs(0.1 + 0.03 * rng.standard_normal(200))
    assert (scores > threshold_auto(scores)).mean() <= 0.02


def test_auto_flags_every_cluster_outside_the_majority(rng: np.random.Generator) -> None:
    # case-A-like: the majority shares R_0 exactly, anomalies form a near and a far cluster
    scores = np.concatenate([np.zeros(70), 0.37 + 0.05 * rng.random(10), 16 + rng.random(20)])
    flagged = scores > threshold_auto(scores)
    np.testing.assert_array_equal(flagged, scores > 0)


def test_auto_does_not_split_the_majority(rng: np.random.Generator) -> None:
    normal = np.abs(0.05 + 0.02 * rng.standard_normal(60))
    anomalous = 0.6 + 0.2 * rng.random(40)  # 40 %: still a minority
    scores = np.concatenate([normal, anomalous])
    assert (scores > threshold_auto(scores)).sum() == 40


def test_threshold_choice_names_one_rule() -> None:
    from solver.thresholds import Contamination, threshold_choice

    assert threshold_choice(None, None) == "auto"
    assert threshold_choice(0.1, None) == 0.1
    assert threshold_choice(None, 0.2) == Contamination(0.2)
    with pytest.raises(ValueError, match="at most one"):
        threshold_choice(0.1, 0.2)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), "eps", True, None, [0.1]])
def test_check_threshold_names_the_argument(bad: object) -> None:
    from solver.thresholds import check_threshold

    with pytest.raises(ValueError, match="threshold"):
        check_threshold(bad)


def test_check_threshold_accepts_the_three_forms() -> None:
    from solver.thresholds import Contamination, check_threshold

    for good in ("auto", 0, 0.3, float("inf"), Contamination(0.0), Contamination(0.5)):
        check_threshold(good)
    for share in (-0.1, 0.6, float("nan")):
        with pytest.raises(ValueError, match="contamination"):
            Contamination(share)


def test_threshold_regret_splits_the_regrets_and_keeps_small_ones_unflagged(
    rng: np.random.Generator,
) -> None:
    from solver.thresholds import REGRET_FLOOR, threshold_regret

    normal = rng.normal(0.0, 0.01, 35)
    odd = rng.normal(0.08, 0.01, 15)
    t = threshold_regret(np.r_[normal, odd])
    assert normal.max() < t < odd.min()
    assert threshold_regret(rng.normal(0.0, 0.002, 50)) == REGRET_FLOOR  # nothing above 1 %
    # a first split whose lower side is no majority: the part above it is split again
    # (a clump of zero regrets and a spread normal group, 45 % far above them)
    zeros, spread, far = np.zeros(25), rng.uniform(0.01, 0.03, 30), rng.uniform(0.1, 0.2, 45)
    t = threshold_regret(np.r_[zeros, spread, far])
    assert spread.max() < t < far.min()
    # until the cluster below holds the majority, however many splits that takes
    lifted = np.r_[np.zeros(20), np.full(30, 0.05) + rng.normal(0, 0.001, 30)]
    assert np.count_nonzero(lifted > threshold_regret(lifted)) < 25
    # equal values above the first cut cannot be split: none of them is flagged
    assert threshold_regret(np.r_[np.zeros(20), np.full(30, 0.05)]) > 0.05 - 0.01
    assert threshold_regret(np.array([0.5, 0.6])) >= 0.5  # too few to split: the fence
    with pytest.raises(ValueError, match="scores"):
        threshold_regret(np.array([0.1, np.nan, 0.2]))


def test_auto_without_a_separation_test_stops_when_nothing_splits() -> None:
    import signal

    def _hang(*_: object) -> None:
        raise TimeoutError("threshold_auto did not return")

    old = signal.signal(signal.SIGALRM, _hang)
    signal.alarm(10)
    try:  # equal lower values: Otsu returns the whole sample as its lower cluster
        thr = threshold_auto(np.r_[np.zeros(40), np.full(10, 1.0)], separation=0.0)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert 0.0 < thr < 1.0
