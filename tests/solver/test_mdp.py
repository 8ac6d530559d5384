"""MDP tools: evaluation, iteration, model estimation, policies from counts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from solver.mdp import (
    MDPModel,
    estimate_transition_model,
    policy_evaluation,
    policy_from_counts,
    policy_iteration,
)


def random_mdp(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    P = rng.random((m, n, n)) ** 3
    return P / P.sum(axis=2, keepdims=True)


def test_policy_evaluation_solves_bellman(rng: np.random.Generator) -> None:
    P = random_mdp(rng, 3, 5)
    pi = rng.integers(0, 3, size=5)
    R = rng.random(5)
    V = policy_evaluation(P, pi, R, 0.9)
    Ppi = P[pi, np.arange(5)]
    np.testing.assert_allclose(V, R + 0.9 * Ppi @ V, atol=1e-12)


def test_policy_evaluation_hand_solved() -> None:
    # one state, one action, self-loop: V = R / (1 - gamma)
    P = np.ones((1, 1, 1))
    V = policy_evaluation(P, np.array([0]), np.array([2.0]), 0.5)
    assert V[0] == pytest.approx(4.0)


def test_policy_iteration_matches_brute_force(rng: np.random.Generator) -> None:
    m, n, gamma = 3, 4, 0.85
    for _ in range(10):
        P = random_mdp(rng, m, n)
        R = rng.random(n)
        pi, V = policy_iteration(P, R, gamma)
        assert pi.dtype == np.int64
        best = np.full(n, -np.inf)
        for cand in itertools.product(range(m), repeat=n):
            best = np.maximum(best, policy_evaluation(P, np.array(cand), R, gamma))
        np.testing.assert_allclose(V, best, atol=1e-10)
        np.testing.assert_allclose(V, policy_evaluation(P, pi, R, gamma), atol=1e-10)


def test_policy_iteration_ties_go_to_lowest_index() -> None:
    # every action has the same transition row: all actions tie everywhere
    n, m = 3, 4
    P = np.full((m, n, n), 1.0 / n)
    pi, _ = policy_iteration(P, np.array([0.1, 0.5, 0.9]), 0.9)
    np.testing.assert_array_equal(pi, np.zeros(n, dtype=np.int64))
    # actions 1 and 3 both lead to the good state 1; 1 is chosen
    P = np.zeros((m, 2, 2))
    P[:, :, 0] = 1.0
    for a in (1, 3):
        P[a, :, :] = [0.0, 1.0]
    pi, _ = policy_iteration(P, np.array([0.0, 1.0]), 0.9)
    np.testing.assert_array_equal(pi, [1, 1])


def test_policy_iteration_rejects_bad_input() -> None:
    P = np.full((2, 2, 2), 0.5)
    with pytest.raises(ValueError, match="gamma"):
        policy_iteration(P, np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="R"):
        policy_iteration(P, np.zeros(3), 0.9)
    bad = P.copy()
    bad[1, 0] = [0.7, 0.7]
    with pytest.raises(ValueError, match=r"row \(a=1, s=0\)"):
        policy_iteration(bad, np.zeros(2), 0.9)


def test_estimate_seen_pairs_are_relative_frequencies() -> None:
    n, m = 3, 2
    D = np.zeros((n, m, n), dtype=np.int64)
    D[0, 1] = [1, 3, 0]
    P = estimate_transition_model(D)
    assert P.shape == (m, n, n)
    np.testing.assert_allclose(P[1, 0], [0.25, 0.75, 0.0])
    Ps = estimate_transition_model(D, alpha=1.0)
    np.testing.assert_allclose(Ps[1, 0], [2 / 7, 4 / 7, 1 / 7])
    np.testing.assert_allclose(P.sum(axis=2), 1.0)


@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_estimate_unseen_pairs_follow_prior(alpha: float) -> None:
    n, m = 3, 3
    D = np.zeros((n, m, n), dtype=np.int64)
    D[0, 0] = [0, 4, 0]
    D[0, 2] = [0, 0, 4]
    # state 0 seen with actions 0 and 2; action 1 unseen; states 1, 2 never seen
    uni = estimate_transition_model(D, prior="uniform", alpha=alpha)
    np.testing.assert_allclose(uni[1, 0], [1 / 3] * 3)
    np.testing.assert_allclose(uni[0, 2], [1 / 3] * 3)
    stay = estimate_transition_model(D, prior="stay", alpha=alpha)
    np.testing.assert_allclose(stay[1, 0], [1, 0, 0])
    np.testing.assert_allclose(stay[2, 1], [0, 1, 0])
    pooled = estimate_transition_model(D, prior="state-pooled", alpha=alpha)
    expect = (np.array([0, 4, 4]) + alpha) / (8 + 3 * alpha)
    np.testing.assert_allclose(pooled[1, 0], expect)
    np.testing.assert_allclose(pooled[0, 1], [1 / 3] * 3)  # state 1 never seen
    for P in (uni, stay, pooled):
        np.testing.assert_allclose(P.sum(axis=2), 1.0)
        # seen pairs are the same whatever the prior
        np.testing.assert_allclose(P[0, 0], uni[0, 0])


def test_estimate_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="D"):
        estimate_transition_model(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="D"):
        estimate_transition_model(-np.ones((2, 1, 2)))
    with pytest.raises(ValueError, match="prior"):
        estimate_transition_model(np.ones((2, 1, 2)), prior="nope")  # type: ignore[arg-type]


def test_policy_from_counts() -> None:
    Q = np.array([[0, 3, 3], [0, 0, 0], [5, 1, 0], [0, 0, 2]])
    pi, visited = policy_from_counts(Q)
    np.testing.assert_array_equal(pi, [1, -1, 0, 2])
    np.testing.assert_array_equal(visited, [True, False, True, True])
    assert pi.dtype == np.int64 and visited.dtype == np.bool_


def test_mdp_model_checks_labels() -> None:
    P = np.full((2, 3, 3), 1 / 3)
    model = MDPModel(P, ("a", "b", "c"), ("x", "y"))
    assert model.n_states == 3 and model.n_actions == 2
    with pytest.raises(ValueError, match="state_labels"):
        MDPModel(P, ("a",), ("x", "y"))
