"""The R_0 that is reported on the default ring (160 vehicles, 600 s, 20 % cautious): the
detector's ``majority_reward_``, the soft reward of the drivers it does not flag, has a value on
every state they visit, and its soft policy predicts held-out normal drivers' actions within
0.05 nats per sample of the pooled policy of the same unflagged drivers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sumo_runs import simulate

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import agent_counts, fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks
from solver.soft_policy import log_likelihood

ALPHA = 0.5  # the pooled policy's Dirichlet prior per action


def _per_sample(counts: np.ndarray, pi: np.ndarray) -> float:
    return log_likelihood(counts, pi) / float(counts.sum())


@pytest.mark.sumo
@pytest.mark.slow
def test_the_reported_r0_predicts_held_out_majority_drivers_as_well_as_their_pool(
    tmp_path: Path,
) -> None:
    obs, labels = simulate(tmp_path, "cautious", 160, 600, seed=5)
    tracks = read_tracks(obs)
    order = np.random.default_rng(0).permutation(len(tracks))
    halves = [
        [tracks[k] for k in order[: len(order) // 2]],
        [tracks[k] for k in order[len(order) // 2 :]],
    ]
    cfg = DEFAULT_PIPELINE
    for part, other in ((halves[0], halves[1]), (halves[1], halves[0])):
        det = detect_tracks(part, fit_model(part, cfg), cfg)
        d = det.detector
        soft = d.majority_reward_
        assert soft is not None and np.array_equal(d.reported_r0_, soft.r0)
        majority = det.counts[d.labels_ == 0].sum(axis=0).astype(np.float64)  # (n, m)
        visited = majority.sum(axis=1) > 0
        assert np.all(np.abs(d.reported_r0_[visited]) > 1e-6), d.reported_r0_
        normal = [t for t in other if not labels[t.agent_id]]
        held_out = agent_counts(normal, cfg).Q.sum(axis=0).astype(np.float64)
        m = majority.shape[1]
        pooled = (majority + ALPHA) / (majority.sum(axis=1, keepdims=True) + m * ALPHA)
        gap = _per_sample(held_out, pooled) - _per_sample(held_out, soft.policy)
        assert gap < 0.05, f"R_0's soft policy {gap:.3f} nats per sample below the pooled policy"
