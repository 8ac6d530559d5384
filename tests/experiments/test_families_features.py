"""The feature screen of the families benchmark: its columns read from a driver's counts, and
its threshold rules flag drivers who stand apart."""

from __future__ import annotations

import numpy as np
import pytest

from detection.defaults import DEFAULT_PIPELINE
from experiments.families.features import CANDIDATES, COLUMNS, columns, score

pytest.importorskip("sklearn")
DISC = DEFAULT_PIPELINE.disc


def _counts(gap_bin: int, accel: tuple[int, int, int], free: tuple[int, int, int]) -> np.ndarray:
    """One driver's counts (n, m): ``accel`` samples (braking, holding, accelerating) while
    following in headway bin ``gap_bin`` at relative speed 0, and ``free`` in the free bin."""
    n_v, n_dv, n_g = DISC.shape
    Q = np.zeros((DISC.n_states, DISC.n_actions))
    follow, free_state = n_g + gap_bin, n_g + n_g - 1  # the middle relative-speed row
    Q[follow, : DISC.n_accel_bins] = accel
    Q[free_state, : DISC.n_accel_bins] = free
    return Q


def test_columns_read_accelerating_braking_and_where() -> None:
    Q = np.stack([_counts(3, (10, 60, 10), (0, 10, 10)), _counts(1, (0, 80, 0), (0, 20, 0))])
    X = dict(zip(COLUMNS, columns(Q, DISC).T, strict=True))
    assert X["accelerating"] == pytest.approx([20 / 100, 0.0])
    assert X["braking"] == pytest.approx([10 / 100, 0.0])
    assert X["accelerating or braking"] == pytest.approx([30 / 100, 0.0])
    assert X["accelerating or braking while following"] == pytest.approx([20 / 80, 0.0])
    assert X["accelerating or braking while free"] == pytest.approx([10 / 20, 0.0])
    assert X["lane change"] == pytest.approx([0.0, 0.0])
    assert X["headway q10"][1] < X["headway q10"][0]  # closer following


@pytest.mark.parametrize("rule", sorted({r for _, r in CANDIDATES.values()}))
def test_every_threshold_rule_flags_drivers_far_from_the_majority(rule: str) -> None:
    rng = np.random.default_rng(0)
    X = rng.normal([1.5, 0.2], [0.1, 0.03], size=(60, 2))
    X[:12] = rng.normal([0.8, 0.45], [0.05, 0.02], size=(12, 2))  # 20 % tailgating and jerky
    d2, thr = score(X, rule)
    flagged = d2 > thr
    assert flagged[:12].all() and flagged[12:].sum() <= 6, (rule, int(flagged[12:].sum()))
