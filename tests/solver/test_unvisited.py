"""The Bellman inequality off the visited states (``unvisited``, beyond the paper)."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import partial_agents, random_model

from detection.metrics import f1
from solver import JointIRLDetector


def violation(det: JointIRLDetector, P: np.ndarray, pis: np.ndarray, mode: str) -> float:
    """Largest violation of V_i(s) >= R_0(s) + gamma (P^a V_i)(s) at unvisited states, for
    every action ("all") or the actions' average row ("mean")."""
    Pm = P if mode == "all" else P.mean(axis=0, keepdims=True)
    backup = det.r0_[None, :, None] + det.gamma * np.einsum("asn,in->isa", Pm, det.values_)
    gap = backup.max(axis=2) - det.values_  # (N, n)
    return float(np.max(np.where(pis < 0, gap, -np.inf)))


@pytest.mark.parametrize("mode", ["mean", "all"])
def test_rows_hold_and_matter(rng: np.random.Generator, mode: str) -> None:
    P = random_model(rng, m=6, n=27, k=4)
    pis, y = partial_agents(rng, P, 40, n_anomalous=10, visit_prob=0.4)
    paper = JointIRLDetector.paper(unvisited="free").fit(P, pis)
    coupled = JointIRLDetector.paper(unvisited=mode).fit(P, pis)
    assert violation(coupled, P, pis, mode) <= 1e-7
    assert violation(paper, P, pis, mode) > 1e-3  # the printed P_relax leaves V free off S_i
    # anomalies can no longer hide behind worthless unvisited alternatives
    assert np.mean(coupled.scores_[y == 1] > 0.05) > np.mean(paper.scores_[y == 1] > 0.05) + 0.2
    assert f1(y, coupled.labels_) > f1(y, paper.labels_)
    np.testing.assert_allclose(coupled.slack_, 0.0, atol=1e-12)  # nobody becomes unexplainable


def test_all_actions_imply_the_mean_row(rng: np.random.Generator) -> None:
    P = random_model(rng, m=4, n=10)
    pis, _ = partial_agents(rng, P, 12, n_anomalous=3)
    det = JointIRLDetector.paper(unvisited="all").fit(P, pis)
    assert violation(det, P, pis, "mean") <= 1e-7
