"""The supervised ceiling of the families benchmark: per-driver quantities and the CV AUC."""

from __future__ import annotations

import numpy as np
import pytest

from detection.tracks import AgentTrack
from experiments.families.ceiling import FEATURES, ceiling, features

pytest.importorskip("sklearn")


def _track(gap_m: float, speed_mps: float, n: int = 60, seed: int = 0) -> AgentTrack:
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)
    speed = speed_mps + 0.1 * rng.standard_normal(n)
    gap = np.full(n, gap_m)
    gap[:10] = np.nan  # no leader for the first 10 s
    return AgentTrack(
        agent_id=f"a{seed}",
        t_s=t,
        speed_mps=speed,
        accel_mps2=np.full(n, np.nan),
        lane=np.zeros(n, dtype=np.int64),
        leader_speed_mps=np.where(np.isnan(gap), np.nan, speed),
        gap_m=gap,
    )


def test_features_read_headway_while_following() -> None:
    f = dict(zip(FEATURES, features(_track(gap_m=60.0, speed_mps=30.0)), strict=True))
    assert f["share following"] == pytest.approx(50 / 60)
    assert f["headway median"] == pytest.approx(2.0, rel=0.02)
    assert f["gap median"] == pytest.approx(60.0)
    assert f["lane changes"] == 0.0
    never = dict(zip(FEATURES, features(_track(gap_m=400.0, speed_mps=30.0)), strict=True))
    assert never["share following"] == 0.0 and never["headway q10"] == 10.0


def test_ceiling_separates_what_is_separable_and_not_noise() -> None:
    rng = np.random.default_rng(3)
    y = np.r_[np.zeros(80), np.ones(20)].astype(np.int64)
    X = rng.standard_normal((100, 3))
    assert 0.3 < ceiling(X, y, seed=0) < 0.7  # nothing to learn
    X[:, 1] += 3.0 * y  # one quantity carries the label
    assert ceiling(X, y, seed=0) > 0.95
