"""Action costs (``action_cost=True``) and the dwelling-regret score (``score="regret"``).

The "status quo" chain: states 0..n-1 in a row, action 0 keeps the state (with a little
noise), action 1 moves one state up, action 2 one state down. A driver that keeps in every
state it visits is explained by no state-only reward (keeping must beat moving up in s and
moving down in s + 1, i.e. V(s) > V(s + 1) > V(s)); with a cost on moving it is.
"""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import policy_counts

from solver import JointIRLDetector
from solver.formulation import Formulation
from solver.mdp import (
    dwelling_regret,
    optimal_value,
    policy_iteration,
    regret,
    regret_contributions,
)

KEEP, UP, DOWN = 0, 1, 2


def chain(n: int = 5, noise: float = 0.1) -> np.ndarray:
    """P (3, n, n): keep / up / down, each reaching its target with 1 - noise."""
    P = np.zeros((3, n, n))
    for s in range(n):
        for a, t in ((KEEP, s), (UP, min(s + 1, n - 1)), (DOWN, max(s - 1, 0))):
            P[a, s, t] += 1.0 - noise
            P[a, s, :] += noise / n
    return P


def q_values(P: np.ndarray, R: np.ndarray, c: np.ndarray, gamma: float) -> np.ndarray:
    V = optimal_value(P, R, gamma, c)
    return R[:, None] - c[None, :] + gamma * np.einsum("asn,n->sa", P, V)


def keepers(n_agents: int, n: int, width: int = 2) -> np.ndarray:
    """Agents that keep in `width` neighbouring states each (-1 elsewhere)."""
    pis = np.full((n_agents, n), -1)
    for i in range(n_agents):
        lo = i % (n - width + 1)
        pis[i, lo : lo + width] = KEEP
    return pis


def test_optimal_value_matches_policy_iteration_without_costs(rng: np.random.Generator) -> None:
    P = rng.random((3, 6, 6))
    P /= P.sum(axis=2, keepdims=True)
    R = rng.random(6)
    assert np.allclose(optimal_value(P, R, 0.9), policy_iteration(P, R, 0.9)[1])


def test_optimal_value_satisfies_the_bellman_equation_with_costs(
    rng: np.random.Generator,
) -> None:
    P = rng.random((4, 7, 7))
    P /= P.sum(axis=2, keepdims=True)
    R, c = rng.random(7), np.array([0.0, 0.3, 0.1, 2.0])
    V = optimal_value(P, R, 0.8, c)
    q = R[:, None] - c[None, :] + 0.8 * np.einsum("asn,n->sa", P, V)
    assert np.allclose(V, q.max(axis=1))


def test_keeping_everywhere_needs_slack_without_costs_and_none_with_them() -> None:
    P = chain()
    pis = keepers(12, 5)
    plain = JointIRLDetector.paper(beta=0.01).fit(P, pis)
    assert np.all(plain.slack_ > 0)  # no state reward explains any of them
    costly = JointIRLDetector.paper(beta=0.01, action_cost=True).fit(P, pis)
    assert np.all(costly.slack_ < 1e-9)
    c = costly.action_costs_
    assert c[KEEP] == 0.0 and c[UP] > 0 and c[DOWN] > 0
    # with its costs, each agent's completed reward makes keeping optimal where it keeps
    for i in range(pis.shape[0]):
        q = q_values(P, costly.extended_rewards_[i], c, costly.gamma)
        vis = pis[i] >= 0
        best = q.max(axis=1)
        assert np.all(q[vis, KEEP] >= best[vis] - 1e-7)
        others = np.delete(q[vis], KEEP, axis=1)
        assert np.all(q[vis, KEEP] - others.max(axis=1) >= costly.gamma * 0.01 - 1e-7)


def test_null_action_defaults_to_the_most_common_policy_action() -> None:
    P = chain()
    pis = keepers(6, 5)
    pis[pis == KEEP] = DOWN  # everybody "moves down" where they act: DOWN is the null action
    det = JointIRLDetector.paper(beta=0.01, action_cost=True).fit(P, pis)
    assert det.action_costs_[DOWN] == 0.0
    with pytest.raises(ValueError, match="null_action"):
        JointIRLDetector.paper(action_cost=True, formulation=Formulation(null_action=3)).fit(P, pis)


def test_dwelling_regret_hand_solved() -> None:
    # two states, "stay" and "go" deterministic, R = (1, 0): staying in 0 is optimal,
    # dwelling in 1 forgoes (1 - gamma) V*(1) - R(1) = (1 - gamma) gamma / (1 - gamma) = gamma
    P = np.zeros((2, 2, 2))
    P[0] = np.eye(2)
    P[1] = np.array([[0.0, 1.0], [1.0, 0.0]])
    g = 0.9
    occ = np.array([[10.0, 0.0], [0.0, 4.0], [1.0, 1.0], [0.0, 0.0]])
    reg = dwelling_regret(P, np.array([1.0, 0.0]), g, occ)
    assert reg == pytest.approx([0.0, g, g / 2, 0.0])
    # a cost on "go" lowers what state 1 can reach: (1 - gamma)(gamma / (1 - gamma) - c)
    reg_c = dwelling_regret(P, np.array([1.0, 0.0]), g, occ[:2], np.array([0.0, 0.5]))
    assert reg_c == pytest.approx([0.0, g - (1 - g) * 0.5])
    with pytest.raises(ValueError, match="occupancy"):
        dwelling_regret(P, np.array([1.0, 0.0]), g, -occ)


def test_regret_adds_what_the_actions_forgo_hand_solved() -> None:
    # the chain above: V* = (10, 9), Q*(0, .) = (10, 9.1), Q*(1, .) = (8.1, 9); an action
    # forgoes (1 - gamma)(V* - Q*) per step: 0.09 for "go" in 0 and for "stay" in 1
    P = np.zeros((2, 2, 2))
    P[0] = np.eye(2)
    P[1] = np.array([[0.0, 1.0], [1.0, 0.0]])
    g, R = 0.9, np.array([1.0, 0.0])
    Q = np.zeros((4, 2, 2))
    Q[0, 0, 0] = 10  # stays in the best state
    Q[1, 1, 0] = 4  # stays where the reward says to leave, and does not leave
    Q[2, 0, 1] = Q[2, 1, 1] = 2  # shuttles: leaves the best state, leaves the other one
    c = regret_contributions(P, R, g, Q)
    assert c == pytest.approx(np.array([[0, 0], [0, 0.99], [0.045, 0.45], [0, 0]]))
    assert regret(P, R, g, Q) == pytest.approx([0.0, 0.99, 0.495, 0.0])
    # the dwelling part alone is dwelling_regret of the same samples
    dwell = dwelling_regret(P, R, g, Q.sum(axis=2))
    assert dwell == pytest.approx([0.0, 0.9, 0.45, 0.0])
    with pytest.raises(ValueError, match="counts: expected shape"):
        regret(P, R, g, Q[:, :, :1])
    with pytest.raises(ValueError, match="counts: must be finite"):
        regret(P, R, g, -Q)


def test_regret_score_flags_agents_that_settle_where_the_majority_would_not() -> None:
    # everyone keeps in the states they visit; the majority settles in states 3-4 (and
    # passes through 2), the anomalous agents settle in 0-1. Same actions, different places:
    # the distance cannot tell them apart, the dwelling regret under R_0 can.
    n = 5
    P = chain(n)
    normal = np.full((16, n), -1)
    normal[:, 2:] = KEEP
    normal[:, 2] = UP  # passing through state 2 upwards
    odd = np.full((4, n), -1)
    odd[:, :2] = KEEP
    pis = np.vstack([normal, odd])
    occ = np.zeros((20, n))
    occ[:16, 2], occ[:16, 3:] = 2.0, 20.0
    occ[16:, :2] = 20.0
    det = JointIRLDetector.paper(beta=0.01, action_cost=True, score="regret")
    det.fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))
    truth = np.r_[np.zeros(16), np.ones(4)].astype(int)
    assert np.array_equal(det.labels_, truth)
    assert np.allclose(det.scores_, np.maximum(det.regret_, 0.0))
    assert det.distances_.shape == (20,)
    by_distance = JointIRLDetector.paper(beta=0.01, action_cost=True).fit(
        P, pis, counts=policy_counts(pis, occ, P.shape[0])
    )
    assert by_distance.labels_.sum() == 0  # same actions where they act: same reward
    no_costs = JointIRLDetector.paper(beta=0.01, score="regret").fit(
        P, pis, counts=policy_counts(pis, occ, P.shape[0])
    )
    assert not np.array_equal(no_costs.labels_, truth)  # slack-ridden R_0 says little
    with pytest.raises(ValueError, match='counts: required when score="regret"'):
        JointIRLDetector.paper(score="regret").fit(P, pis)
    with pytest.raises(ValueError, match="counts: expected shape"):
        JointIRLDetector.paper().fit(P, pis, counts=np.ones((3, n, 3)))
