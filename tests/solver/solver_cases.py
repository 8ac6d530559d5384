"""Shared test data: the paper's case study A MDP and agents drawn as in its Section IV-A."""

from __future__ import annotations

import numpy as np

from experiments.case_a.data import paper_mdp
from solver import policy_iteration

# P[a, s, s2], states (slow,slow), (slow,fast), (fast,slow), (fast,fast); the paper's four matrices
CASE_A_P = paper_mdp()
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


def random_model(rng: np.random.Generator, m: int, n: int, k: int = 3) -> np.ndarray:
    """A random P (m, n, n) whose every row reaches k random next states."""
    P = np.zeros((m, n, n))
    for a in range(m):
        for s in range(n):
            P[a, s, rng.choice(n, size=k, replace=False)] = rng.random(k) + 0.1
    return P / P.sum(axis=2, keepdims=True)


def partial_agents(
    rng: np.random.Generator,
    P: np.ndarray,
    n_agents: int,
    *,
    n_anomalous: int,
    visit_prob: float = 0.5,
    gamma: float = 0.9,
    spread: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """(policies (N, n) with -1 at unvisited states, labels (N,)): normal rewards around one
    random base reward, anomalous rewards uniform; each agent visits a random subset."""
    n = P.shape[1]
    base = rng.random(n)
    n_normal = n_agents - n_anomalous
    normal = np.clip(base + spread * rng.standard_normal((n_normal, n)), 0.0, 1.0)
    rewards = np.vstack([normal, rng.random((n_anomalous, n))])
    pis = np.array([policy_iteration(P, r, gamma)[0] for r in rewards])
    visited = rng.random((n_agents, n)) < visit_prob
    visited[np.arange(n_agents), rng.integers(0, n, n_agents)] = True
    labels = np.r_[np.zeros(n_normal), np.ones(n_anomalous)].astype(np.int64)
    return np.where(visited, pis, -1), labels


def policy_counts(policies: np.ndarray, occupancy: np.ndarray, m: int) -> np.ndarray:
    """Action counts (N, n, m) of agents that take their policy's action in every sample:
    ``occupancy`` (N, n) samples in each state, all of them at ``policies`` (N, n)."""
    pis = np.asarray(policies)
    occ = np.asarray(occupancy)
    N, n = pis.shape
    Q = np.zeros((N, n, m), dtype=np.int64)
    i, s = np.nonzero(pis >= 0)
    Q[i, s, pis[i, s]] = np.rint(occ[i, s]).astype(np.int64)
    return Q
