"""Shared test data: the paper's case study A MDP and agents drawn as in its Section IV-A."""

from __future__ import annotations

import numpy as np

from solver import policy_iteration

# P[a, s, s2], states (slow,slow), (slow,fast), (fast,slow), (fast,fast); the paper's four matrices
CASE_A_P = np.array(
    [
        [[0.99, 0.01, 0, 0], [0.01, 0.98, 0, 0.01], [0.01, 0, 0.98, 0.01], [0, 0, 0.01, 0.99]],
        [[0.5, 0.5, 0, 0], [0.01, 0.99, 0, 0], [0, 0, 0.5, 0.5], [0, 0, 0.5, 0.5]],
        [
            [0.01, 0, 0.98, 0.01],
            [0, 0.01, 0.01, 0.98],
            [0.98, 0.01, 0.01, 0],
            [0.01, 0.98, 0, 0.01],
        ],
        [[0, 0, 0.5, 0.5], [0, 0, 0.5, 0.5], [0.5, 0.5, 0, 0], [0.01, 0.99, 0, 0]],
    ]
)
NORMAL_MEAN = np.array([0.1, 0.0, 0.2, 1.0])


def case_a_agents(
    rng: np.random.Generator,
    n_normal: int,
    n_agents: int = 100,
    spread: float = 0.05,
    gamma: float = 0.9,
) -> tuple[np.ndarray, np.ndarray]:
    """(policies (N, 4), labels (N,) 1 = anomalous): normal rewards around NORMAL_MEAN, anomalous
    ones uniform in [0, 1]^4, policies by policy iteration."""
    normal = np.clip(NORMAL_MEAN + spread * rng.standard_normal((n_normal, 4)), 0.0, 1.0)
    rewards = np.vstack([normal, rng.random((n_agents - n_normal, 4))])
    pis = np.array([policy_iteration(CASE_A_P, r, gamma)[0] for r in rewards])
    labels = np.r_[np.zeros(n_normal), np.ones(n_agents - n_normal)].astype(np.int64)
    return pis, labels
