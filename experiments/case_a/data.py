"""Case study A's model and data: the paper's 4-state, 4-action highway MDP (section IV-A).

States, in the paper's order: s1 = (slow, slow), s2 = (slow, fast), s3 = (fast, slow),
s4 = (fast, fast), written (ego speed, leader speed). Actions: a1 = (keep, keep),
a2 = (keep, change), a3 = (change, keep), a4 = (change, change), written (speed, lane).
``P[a, s, s2]`` has shape (m, n, n) = (4, 4, 4): row s of the paper's matrix P^{a}.

Test data (the paper's "Test data" paragraph; what it leaves open is fixed here and documented in
docs/case-a.md): N = 100 agents of which exactly ``n_normal`` are normal. A normal agent's true
reward is ``NORMAL_MEAN + sigma * N(0, I_4)`` (no clipping, so the mean is exactly the paper's;
the optimal policy does not care about the scale or offset of a reward). An anomalous agent's
reward is uniform in [0, 1]^4. Agents are shuffled so that the index carries no label. Each
agent's policy is the optimal policy of its true reward, by the solver's policy iteration.

The equivalence-class experiment (Fig. 3) solves hundreds of thousands of 4-state MDPs, so it
uses ``batched_policy_iteration`` here: the same algorithm and tie rule as
``solver.policy_iteration`` (checked against it in the tests), vectorised over rewards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from solver.mdp import TIE_RTOL, greedy_policy

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

STATE_LABELS: tuple[str, ...] = ("slow,slow", "slow,fast", "fast,slow", "fast,fast")
ACTION_LABELS: tuple[str, ...] = ("keep,keep", "keep,change", "change,keep", "change,change")
NORMAL_MEAN: tuple[float, ...] = (0.1, 0.0, 0.2, 1.0)
N_AGENTS = 100
N_NORMAL_SETTINGS: tuple[int, ...] = (90, 80, 70, 60)  # |M^c|

# The paper's four matrices, in the order P^{a1}, ..., P^{a4}; rows and columns s1..s4.
_PAPER_MATRICES: tuple[tuple[tuple[float, ...], ...], ...] = (
    # fmt: off
    (
        (0.99, 0.01, 0, 0),
        (0.01, 0.98, 0, 0.01),
        (0.01, 0, 0.98, 0.01),
        (0, 0, 0.01, 0.99),
    ),  # P^{a1}
    ((0.5, 0.5, 0, 0), (0.01, 0.99, 0, 0), (0, 0, 0.5, 0.5), (0, 0, 0.5, 0.5)),  # P^{a2}
    (
        (0.01, 0, 0.98, 0.01),
        (0, 0.01, 0.01, 0.98),
        (0.98, 0.01, 0.01, 0),
        (0.01, 0.98, 0, 0.01),
    ),  # P^{a3}
    ((0, 0, 0.5, 0.5), (0, 0, 0.5, 0.5), (0.5, 0.5, 0, 0), (0.01, 0.99, 0, 0)),  # P^{a4}
    # fmt: on
)


def paper_mdp() -> FloatArray:
    """The paper's transition model, P[a, s, s2]. Shape (4, 4, 4); every row sums to 1."""
    return np.array(_PAPER_MATRICES, dtype=np.float64)


@dataclass(frozen=True)
class AgentData:
    """One randomised data set of case study A.

    rewards_true: (N, n) true rewards; anomalous: (N,) bool ground truth (True = in M);
    policies: (N, n) int64 optimal policy of each true reward.
    """

    rewards_true: FloatArray
    anomalous: BoolArray
    policies: IntArray

    @property
    def n_agents(self) -> int:
        return int(self.anomalous.shape[0])


def sample_rewards(
    n_normal: int, rng: np.random.Generator, *, sigma: float, n_agents: int = N_AGENTS
) -> tuple[FloatArray, BoolArray]:
    """True rewards (N, n) and anomaly mask (N,).

    Normal: NORMAL_MEAN + sigma N(0, I); anomalous: U[0, 1]^n; the order is shuffled.
    """
    if not 0 < n_normal <= n_agents:
        raise ValueError(f"n_normal must be in 1..{n_agents}, got {n_normal}")
    if sigma < 0:
        raise ValueError(f"sigma must be >= 0, got {sigma}")
    mean = np.asarray(NORMAL_MEAN)
    normal = mean + sigma * rng.standard_normal((n_normal, mean.size))
    anomalous = rng.uniform(0.0, 1.0, size=(n_agents - n_normal, mean.size))
    rewards = np.vstack([normal, anomalous])
    mask = np.arange(n_agents) >= n_normal
    order = rng.permutation(n_agents)
    return rewards[order], mask[order]


def generate_agents(
    n_normal: int, rng: np.random.Generator, *, gamma: float, sigma: float, n_agents: int = N_AGENTS
) -> AgentData:
    """A data set: true rewards, ground truth, each agent's optimal policy (policy iteration)."""
    from solver import policy_iteration

    P = paper_mdp()
    rewards, mask = sample_rewards(n_normal, rng, sigma=sigma, n_agents=n_agents)
    policies = np.empty(rewards.shape, dtype=np.int64)
    for i, R in enumerate(rewards):
        pi, _ = policy_iteration(P, R, gamma)
        policies[i] = pi
    return AgentData(rewards_true=rewards, anomalous=mask, policies=policies)


def _action_values(P: FloatArray, V: FloatArray) -> FloatArray:
    """(P[a] V)(s) for every reward b: V (B, n) -> (B, m, n). R(s) and gamma are common to all
    actions of a state, so this is what decides the greedy action (the solver compares the same)."""
    Q: FloatArray = np.einsum("asj,bj->bas", P, V)
    return Q


def batched_policy_iteration(
    P: FloatArray, R: FloatArray, gamma: float, *, max_iter: int = 1000
) -> tuple[IntArray, FloatArray]:
    """Optimal policies of many rewards: P (m, n, n), R (B, n) -> (pi (B, n) int64, V (B, n)).

    Howard's policy iteration from the all-a1 policy; a state switches action only on a strict
    improvement (beyond TIE_RTOL), so it terminates; the returned policy is then the greedy one
    with respect to the optimal V, ties broken to the lowest action index.
    """
    n = P.shape[1]
    pi = np.zeros(R.shape, dtype=np.int64)
    eye = np.eye(n)
    states = np.arange(n)
    for _ in range(max_iter):
        P_pi = P[pi, states[None, :], :]  # (B, n, n)
        V = np.asarray(np.linalg.solve(eye - gamma * P_pi, R[:, :, None])[:, :, 0], np.float64)
        Q = _action_values(P, V)
        current = np.take_along_axis(Q, pi[:, None, :], axis=1)[:, 0, :]
        best = Q.max(axis=1)
        improve = best > current + TIE_RTOL * np.maximum(1.0, np.abs(current))
        if not improve.any():
            return greedy_policy(P, V), V
        pi = np.where(improve, np.argmax(Q, axis=1), pi)
    raise RuntimeError(f"policy iteration did not converge in {max_iter} iterations")


def optimal_action_sets(P: FloatArray, V: FloatArray) -> BoolArray:
    """opt[b, a, s] (B, m, n): a is optimal in s (within TIE_RTOL) given optimal values V (B, n)."""
    Q = _action_values(P, V)
    best = Q.max(axis=1, keepdims=True)
    opt: BoolArray = Q >= best - TIE_RTOL * np.maximum(1.0, np.abs(best))
    return opt


def all_policies(m: int, n: int) -> IntArray:
    """Every deterministic policy, row k = the policy with code k. Shape (m^n, n)."""
    codes = np.arange(m**n, dtype=np.int64)
    return np.stack([(codes // m ** (n - 1 - s)) % m for s in range(n)], axis=1)


def reward_grid(points: int) -> FloatArray:
    """Non-trivial rewards on the grid {0, 1/(points-1), ..., 1}^4. Shape (points^4 - points, 4)."""
    axis = np.linspace(0.0, 1.0, points)
    grid = np.stack(np.meshgrid(axis, axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 4)
    trivial = np.all(grid == grid[:, :1], axis=1)  # a constant reward: every policy is optimal
    kept: FloatArray = grid[~trivial]
    return kept


def policy_codes(policies: IntArray, m: int) -> IntArray:
    """Each policy (B, n) as one integer in [0, m^n): sum_s pi[s] m^(n-1-s). Shape (B,)."""
    n = policies.shape[1]
    weights = m ** np.arange(n - 1, -1, -1, dtype=np.int64)
    codes: IntArray = (policies * weights).sum(axis=1)
    return codes


def policy_label(code: int, m: int = 4, n: int = 4) -> str:
    """A policy code as its actions 'a?' per state, e.g. 'a1 a1 a3 a1'."""
    digits = [(code // m ** (n - 1 - s)) % m for s in range(n)]
    return " ".join(f"a{d + 1}" for d in digits)


@dataclass(frozen=True)
class EquivalenceClasses:
    """Result of the equivalence-class experiment on one reward sample.

    rewards: (B, n); codes: (B,) code of the policy that policy iteration returns (lowest-index
    ties); tied: (B,) True where some state has several optimal actions; optimal_any: (m^n,) True
    for every policy that is optimal (ties included) for at least one of the rewards.
    """

    rewards: FloatArray
    codes: IntArray
    tied: BoolArray
    optimal_any: BoolArray
    gamma: float

    @property
    def n_classes(self) -> int:
        """Distinct policies returned by policy iteration (the paper's count)."""
        return int(np.unique(self.codes).size)

    @property
    def n_classes_untied(self) -> int:
        """Distinct optimal policies among rewards whose optimal policy is unique."""
        return int(np.unique(self.codes[~self.tied]).size)

    @property
    def n_classes_with_ties(self) -> int:
        """Policies optimal for at least one reward when every tied choice counts."""
        return int(self.optimal_any.sum())


def equivalence_classes(
    rewards: FloatArray, gamma: float, *, batch: int = 10000
) -> EquivalenceClasses:
    """Optimal policies of every reward (B, n) under the paper's MDP; see EquivalenceClasses."""
    P = paper_mdp()
    m, n, _ = P.shape
    every = all_policies(m, n)  # (m^n, n)
    codes = np.empty(rewards.shape[0], dtype=np.int64)
    tied = np.empty(rewards.shape[0], dtype=np.bool_)
    optimal_any = np.zeros(every.shape[0], dtype=np.bool_)
    for start in range(0, rewards.shape[0], batch):
        pi, V = batched_policy_iteration(P, rewards[start : start + batch], gamma)
        opt = optimal_action_sets(P, V)  # (b, m, n)
        codes[start : start + batch] = policy_codes(pi, m)
        tied[start : start + batch] = (opt.sum(axis=1) > 1).any(axis=1)
        # policy k is optimal for reward b when every one of its actions is optimal there
        fits = opt[:, every, np.arange(n)[None, :]].all(axis=2)  # (b, m^n)
        optimal_any |= fits.any(axis=0)
    return EquivalenceClasses(
        rewards=rewards, codes=codes, tied=tied, optimal_any=optimal_any, gamma=gamma
    )


@dataclass(frozen=True)
class MajorityPolicyOdds:
    """How separable the two reward distributions are by policy alone (no detector involved).

    p_anomalous: probability that a uniform reward's optimal policy is the policy of NORMAL_MEAN;
    q_normal: probability that a normal reward's optimal policy is that policy too.
    """

    gamma: float
    sigma: float
    p_anomalous: float
    q_normal: float

    def expected_score(self, n_normal: int, n_agents: int = N_AGENTS) -> tuple[float, float]:
        """(accuracy, F1) in expectation of the rule "flag who does not follow NORMAL_MEAN's
        policy"; with q_normal = 1 it is the ceiling of any detector that sees policies only."""
        m = n_agents - n_normal
        tp, fn = (1 - self.p_anomalous) * m, self.p_anomalous * m
        fp = (1 - self.q_normal) * n_normal
        acc = (n_agents - fn - fp) / n_agents
        f1 = 2 * tp / (2 * tp + fp + fn) if tp > 0 else 0.0
        return acc, f1


def majority_policy_odds(
    gamma: float, sigma: float, rng: np.random.Generator, *, samples: int = 50000
) -> MajorityPolicyOdds:
    """Monte Carlo estimate (``samples`` draws of each distribution) of MajorityPolicyOdds."""
    P = paper_mdp()
    target, _ = batched_policy_iteration(P, np.asarray([NORMAL_MEAN]), gamma)
    uniform, _ = batched_policy_iteration(P, rng.uniform(0.0, 1.0, (samples, 4)), gamma)
    normal_r = np.asarray(NORMAL_MEAN) + sigma * rng.standard_normal((samples, 4))
    normal, _ = batched_policy_iteration(P, normal_r, gamma)
    return MajorityPolicyOdds(
        gamma=gamma,
        sigma=sigma,
        p_anomalous=float(np.mean((uniform == target[0]).all(axis=1))),
        q_normal=float(np.mean((normal == target[0]).all(axis=1))),
    )


def ceiling_replications(
    gamma: float,
    sigma: float,
    rng: np.random.Generator,
    *,
    replications: int,
    runs: int,
    settings: tuple[int, ...] = N_NORMAL_SETTINGS,
) -> FloatArray:
    """Paper-style averages of the policy-only ceiling over many replications of the design.

    Each replication draws ``runs`` data sets per |M^c| in ``settings`` and scores the oracle
    that flags exactly the agents whose policy no normal agent has (the ceiling of any detector
    that sees policies). Returns (replications, 2): averaged (accuracy, F1) per replication.
    """
    from detection.metrics import f1_columns
    from experiments.case_a.metrics import oracle_policy_labels

    P = paper_mdp()
    out = np.empty((replications, 2))
    for k in range(replications):
        draws = [sample_rewards(n, rng, sigma=sigma) for n in settings for _ in range(runs)]
        pi, _ = batched_policy_iteration(P, np.vstack([r for r, _ in draws]), gamma)
        pi = pi.reshape(len(draws), N_AGENTS, -1)
        Y = np.stack([mask for _, mask in draws], axis=1)  # (N_AGENTS, draws)
        F = np.stack(
            [oracle_policy_labels(p, mask) for (_, mask), p in zip(draws, pi, strict=True)],
            axis=1,
        ).astype(bool)
        # equal runs per setting: the mean over runs then settings is the overall mean
        scores = np.column_stack([(Y == F).mean(axis=0), f1_columns(Y, F)])  # (draws, 2)
        out[k] = scores.mean(axis=0)
    return out
