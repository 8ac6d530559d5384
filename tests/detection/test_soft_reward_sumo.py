"""The soft reward fitted from the LP's R_0 (``solver.soft_policy.fit_soft_reward``) on the
default ring (160 vehicles, 600 s, 20 % cautious): a value on every state the majority visits,
and a soft policy that predicts held-out normal drivers' actions within 0.05 nats per sample of
the pooled policy of the drivers it was fitted on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sumo_runs import simulate

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks
from solver.soft_policy import fit_soft_reward, log_likelihood

ALPHA = 0.5  # the pooled policy's Dirichlet prior per action


def _per_sample(counts: np.ndarray, pi: np.ndarray) -> float:
    return log_likelihood(counts, pi) / float(counts.sum())


@pytest.mark.sumo
@pytest.mark.slow
def test_the_soft_reward_predicts_held_out_majority_drivers_as_well_as_their_pool(
    tmp_path: Path,
) -> None:
    obs, labels = simulate(tmp_path, "cautious", 160, 600, seed=5)
    tracks = read_tracks(obs)
    cfg = DEFAULT_PIPELINE
    det = detect_tracks(tracks, fit_model(tracks, cfg), cfg)
    d = det.detector
    normal = det.counts[[not labels[a] for a in det.agent_ids]].astype(np.float64)
    order = np.random.default_rng(0).permutation(len(normal))
    half = len(order) // 2
    A, B = normal[order[:half]].sum(axis=0), normal[order[half:]].sum(axis=0)
    m = A.shape[1]
    for fit, held_out in ((A, B), (B, A)):
        sr = fit_soft_reward(det.P, fit, float(d.gamma), d.r0_, d.action_costs_)
        visited = fit.sum(axis=1) > 0
        assert np.all(np.abs(sr.r0[visited]) > 1e-6), sr.r0
        pooled = (fit + ALPHA) / (fit.sum(axis=1, keepdims=True) + m * ALPHA)
        gap = _per_sample(held_out, pooled) - _per_sample(held_out, sr.policy)
        assert gap < 0.05, f"soft reward {gap:.3f} nats per sample below the pooled policy"
