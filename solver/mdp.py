"""MDP tools: the transition model, policy evaluation and iteration, policies from action counts.

Conventions (shared with ``solver.discretize``): ``P`` has shape ``(m, n, n)`` with
``P[a, s, s2] = P(s2 | s, a)``; a deterministic policy ``pi`` is an ``(n,)`` int array of action
indices; rewards ``R`` and values ``V`` are ``(n,)`` float arrays; ``0 <= gamma < 1``.

Transition counts come as ``D[s, a, s2]`` (shape ``(n, m, n)``, the layout of
``discretize.count_transitions``) and action counts as ``Q[s, a]`` (shape ``(n, m)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

Prior = Literal["uniform", "stay", "state-pooled"]
PRIORS: tuple[str, ...] = ("uniform", "stay", "state-pooled")

TIE_RTOL = 1e-12


@dataclass(frozen=True)
class MDPModel:
    """A transition model with the labels of its states and actions.

    ``P``: (m, n, n), ``P[a, s, s2]``; ``state_labels``: n labels; ``action_labels``: m labels.
    """

    P: FloatArray
    state_labels: tuple[str, ...]
    action_labels: tuple[str, ...]

    def __post_init__(self) -> None:
        check_transition_model(self.P)
        m, n, _ = self.P.shape
        if len(self.state_labels) != n:
            raise ValueError(f"state_labels: {len(self.state_labels)} labels for {n} states")
        if len(self.action_labels) != m:
            raise ValueError(f"action_labels: {len(self.action_labels)} labels for {m} actions")

    @property
    def n_states(self) -> int:
        return int(self.P.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.P.shape[0])


def check_transition_model(P: FloatArray, *, atol: float = 1e-9) -> None:
    """Raise ValueError unless ``P`` (m, n, n) is finite, non-negative and row-stochastic."""
    P = np.asarray(P)
    if P.ndim != 3 or P.shape[1] != P.shape[2]:
        raise ValueError(f"P: expected shape (m, n, n), got {P.shape}")
    if P.shape[0] < 1 or P.shape[1] < 1:
        raise ValueError(f"P: needs at least one action and one state, got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("P: contains NaN or infinity")
    if np.any(P < -atol):
        raise ValueError("P: contains negative probabilities")
    sums = P.sum(axis=2)
    bad = np.argwhere(np.abs(sums - 1.0) > 1e-6)
    if bad.size:
        a, s = bad[0]
        raise ValueError(f"P: row (a={a}, s={s}) sums to {sums[a, s]:.6g}, not 1")


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma: must be in [0, 1), got {gamma}")


def policy_matrix(P: FloatArray, pi: IntArray) -> FloatArray:
    """P^pi: the (n, n) matrix whose row s is P[pi[s], s, :]."""
    n = P.shape[1]
    return np.asarray(P[pi, np.arange(n), :], dtype=np.float64)


def policy_evaluation(P: FloatArray, pi: IntArray, R: FloatArray, gamma: float) -> FloatArray:
    """V^pi solving V = R + gamma P^pi V exactly. P (m, n, n), pi (n,) int, R (n,); returns (n,)."""
    _check_gamma(gamma)
    P = np.asarray(P, dtype=np.float64)
    m, n, _ = P.shape
    pi = np.asarray(pi, dtype=np.int64)
    R = np.asarray(R, dtype=np.float64)
    if pi.shape != (n,) or R.shape != (n,):
        raise ValueError(f"pi and R: expected shape ({n},), got {pi.shape} and {R.shape}")
    if np.any((pi < 0) | (pi >= m)):
        raise ValueError(f"pi: action indices must lie in [0, {m})")
    A = np.eye(n) - gamma * policy_matrix(P, pi)
    return np.asarray(np.linalg.solve(A, R), dtype=np.float64)


def _action_values(
    P: FloatArray, V: FloatArray, costs: FloatArray | None, gamma: float
) -> FloatArray:
    """Q(s, a) - R(s) up to a positive factor: (P^a V)(s), or gamma (P^a V)(s) - c_a with
    action costs. V (..., n) -> (..., n, m)."""
    q: FloatArray = np.einsum("asj,...j->...sa", P, V)
    if costs is not None:
        q = gamma * q - costs
    return q


def greedy_policy(
    P: FloatArray,
    V: FloatArray,
    *,
    rtol: float = TIE_RTOL,
    action_costs: FloatArray | None = None,
    gamma: float = 1.0,
) -> IntArray:
    """argmax_a Q(s, a) per state; ties within ``rtol`` (relative) go to the lowest index.

    V (n,) -> pi (n,), or a batch V (B, n) -> pi (B, n). The reward term R(s) is the same for
    every action in state s, so it does not change the argmax and is left out; with
    ``action_costs`` (m,) the argmax is of gamma (P^a V)(s) - c_a.
    """
    q = _action_values(P, V, action_costs, gamma)
    best = q.max(axis=-1, keepdims=True)
    tol = rtol * np.maximum(1.0, np.abs(best))
    pi: IntArray = np.argmax(q >= best - tol, axis=-1).astype(np.int64)
    return pi


def policy_iteration(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    *,
    action_costs: FloatArray | None = None,
    max_iter: int = 1000,
) -> tuple[IntArray, FloatArray]:
    """An optimal deterministic policy and its value: (pi (n,) int64, V (n,)).

    Howard's policy iteration from pi = 0, for the reward R(s) - c_a (``action_costs`` (m,),
    default none). Ties between actions (equal Q-values within 1e-12 relative) go to the
    lowest action index, and the current action is kept only when it is that lowest tied
    action, so the result is a deterministic function of (P, R, gamma, costs).
    Raises RuntimeError when ``max_iter`` improvement steps do not converge.
    """
    _check_gamma(gamma)
    P = np.asarray(P, dtype=np.float64)
    check_transition_model(P)
    m, n, _ = P.shape
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (n,):
        raise ValueError(f"R: expected shape ({n},), got {R.shape}")
    c = None if action_costs is None else np.asarray(action_costs, dtype=np.float64)
    if c is not None and c.shape != (m,):
        raise ValueError(f"action_costs: expected shape ({m},), got {c.shape}")
    pi = np.zeros(n, dtype=np.int64)
    for _ in range(max_iter):
        V = policy_evaluation(P, pi, R if c is None else R - c[pi], gamma)
        new = greedy_policy(P, V, action_costs=c, gamma=gamma)
        # keep the current action when it is (within tolerance) as good as the best one, so
        # round-off cannot make the iteration cycle between tied actions
        q = _action_values(P, V, c, gamma)
        best = q[np.arange(n), new]
        cur = q[np.arange(n), pi]
        keep = cur >= best - TIE_RTOL * np.maximum(1.0, np.abs(best))
        new = np.where(keep, pi, new)
        if np.array_equal(new, pi):
            # canonical answer: the lowest tied action everywhere; switching between actions tied
            # at the optimum keeps V optimal, so V is also the value of this policy
            return greedy_policy(P, V, action_costs=c, gamma=gamma), V
        pi = new
    raise RuntimeError(f"policy_iteration: no convergence in {max_iter} iterations")


def optimal_value(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    action_costs: FloatArray | None = None,
    *,
    max_iter: int = 1000,
) -> FloatArray:
    """V* (n,) of the reward R(s) - c_a (c = ``action_costs`` (m,), default 0):
    ``policy_iteration``'s value, V* = max_a R - c_a + gamma P^a V*."""
    return policy_iteration(P, R, gamma, action_costs=action_costs, max_iter=max_iter)[1]


def dwelling_regret(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    occupancy: FloatArray,
    action_costs: FloatArray | None = None,
) -> FloatArray:
    """Per agent, the reward per step it forgoes, under R, by dwelling where it dwells.

    regret_i = sum_s d_i(s) ((1 - gamma) V*(s) - R(s)) with d_i = occupancy_i / sum(occupancy_i)
    (the share of agent i's samples in each state) and V* the optimal value of R (minus the
    action costs). (1 - gamma) V*(s) is the best discounted average reward reachable from s,
    R(s) what staying in s earns: a state where R peaks among the reachable ones costs
    nothing, a state the reward says to leave costs the difference. It can be negative where
    P says a state cannot be held that the agent holds. occupancy (N, n) >= 0 -> (N,);
    agents without samples get 0.
    """
    V = optimal_value(P, R, gamma, action_costs)
    gap = (1.0 - gamma) * V - np.asarray(R, dtype=np.float64)  # (n,)
    occ = np.asarray(occupancy, dtype=np.float64)
    if occ.ndim != 2 or occ.shape[1] != gap.size:
        raise ValueError(f"occupancy: expected shape (N, {gap.size}), got {occ.shape}")
    if not np.all(np.isfinite(occ)) or np.any(occ < 0):
        raise ValueError("occupancy: must be finite and >= 0")
    tot = occ.sum(axis=1)
    out: FloatArray = np.where(tot > 0, occ @ gap / np.maximum(tot, 1e-300), 0.0)
    return out


def regret_contributions(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    counts: FloatArray | NDArray[np.integer],
    action_costs: FloatArray | None = None,
) -> FloatArray:
    """Per agent and state, the reward per step the agent forgoes under R there: where it
    dwells and what it does there. counts (N, n, m) >= 0, samples per agent, state and action
    -> (N, n); a row sums to the agent's regret (``regret``).

    With q_i(s, a) the agent's share of its samples taken in s with action a, V* the optimal
    value of R(s) - c_a and Q*(s, a) = R(s) - c_a + gamma (P^a V*)(s):

        c_i(s) = sum_a q_i(s, a) [((1 - gamma) V*(s) - R(s)) + (1 - gamma) (V*(s) - Q*(s, a))]

    The first part is the dwelling regret (``dwelling_regret``: what staying in s forgoes
    against the best reachable discounted average), the second the action regret (what action
    a forgoes against the best action, per step). The argmax policy keeps neither how long an
    agent stays where nor how often it takes each action; this keeps both. Agents without
    samples get 0 everywhere.
    """
    R = np.asarray(R, dtype=np.float64)
    q = np.asarray(counts, dtype=np.float64)
    m, n = P.shape[0], R.size
    if q.ndim != 3 or q.shape[1:] != (n, m):
        raise ValueError(f"counts: expected shape (N, {n}, {m}), got {q.shape}")
    if not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError("counts: must be finite and >= 0")
    c = np.zeros(m) if action_costs is None else np.asarray(action_costs, dtype=np.float64)
    V = optimal_value(P, R, gamma, c)
    Qstar = R[:, None] - c[None, :] + gamma * np.einsum("asj,j->sa", P, V)  # (n, m)
    per_sample = ((1.0 - gamma) * V - R)[:, None] + (1.0 - gamma) * (V[:, None] - Qstar)
    tot = q.sum(axis=(1, 2))
    share = q / np.maximum(tot, 1e-300)[:, None, None]
    out: FloatArray = np.einsum("isa,sa->is", share, per_sample)
    return out


def regret(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    counts: FloatArray | NDArray[np.integer],
    action_costs: FloatArray | None = None,
) -> FloatArray:
    """Per agent (N,), the reward per step it forgoes under R by where it dwells and what it
    does there: the sum of ``regret_contributions`` over the states."""
    out: FloatArray = regret_contributions(P, R, gamma, counts, action_costs).sum(axis=1)
    return out


def estimate_transition_model(
    D: NDArray[np.integer] | FloatArray, *, prior: Prior = "uniform", alpha: float = 0.0
) -> FloatArray:
    """Estimate P (m, n, n) from transition counts D (n, m, n), ``D[s, a, s2]``.

    For a pair (s, a) seen in the data the estimate is the paper's (section III-B)
    ``P[a, s, s2] = (D[s, a, s2] + alpha) / (sum_s2 D[s, a, s2] + n * alpha)``;
    ``alpha >= 0`` is additive (Laplace) smoothing, 0 gives the paper's relative frequencies.
    The paper requires every (s, a) to be seen; real data leave pairs unseen, and their rows are
    set by ``prior``:

    - ``"uniform"``: 1/n to every next state (nothing is known);
    - ``"stay"``: a self-loop, P[a, s, s] = 1 (the action is assumed to change nothing);
    - ``"state-pooled"``: the state's next-state distribution pooled over the actions seen in
      s, i.e. (sum_a D[s, a, :] + alpha) / (sum_{a, s2} D[s, a, s2] + n * alpha); uniform if
      the state itself was never seen.

    With ``alpha > 0`` every pair is "seen" in the smoothed sense only if it has counts; unseen
    pairs still take the prior, so the prior choice keeps its meaning under smoothing.
    """
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 3 or D.shape[0] != D.shape[2]:
        raise ValueError(f"D: expected shape (n, m, n), got {D.shape}")
    if not np.all(np.isfinite(D)) or np.any(D < 0):
        raise ValueError("D: counts must be finite and non-negative")
    if not (np.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha: must be >= 0, got {alpha}")
    if prior not in PRIORS:
        raise ValueError(f"prior: must be one of {PRIORS}, got {prior!r}")
    n, m, _ = D.shape
    totals = D.sum(axis=2)  # (n, m)
    seen = totals > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        est = (D + alpha) / (totals[:, :, None] + n * alpha)  # (n, m, n)
    if prior == "uniform":
        fill = np.full((n, m, n), 1.0 / n)
    elif prior == "stay":
        fill = np.broadcast_to(np.eye(n)[:, None, :], (n, m, n)).copy()
    else:
        pooled = D.sum(axis=1)  # (n, n)
        ptot = pooled.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            pooled_p = np.where(ptot > 0, (pooled + alpha) / (ptot + n * alpha), 1.0 / n)
        fill = np.broadcast_to(pooled_p[:, None, :], (n, m, n)).copy()
    P_snm = np.where(seen[:, :, None], est, fill)
    return np.ascontiguousarray(P_snm.transpose(1, 0, 2))


def policy_from_counts(Q: NDArray[np.integer] | FloatArray) -> tuple[IntArray, BoolArray]:
    """The paper's eq. (3): pi(s) = argmax_a Q[s, a], and the visited states. Q (n, m) counts.

    Ties go to the lowest action index. Returns ``(pi (n,) int64, visited (n,) bool)`` with
    ``pi[s] = -1`` where the state was never visited (``Q[s].sum() == 0``).
    """
    Q = np.asarray(Q)
    if Q.ndim != 2:
        raise ValueError(f"Q: expected shape (n, m), got {Q.shape}")
    if not np.all(np.isfinite(Q)) or np.any(Q < 0):
        raise ValueError("Q: counts must be finite and non-negative")
    visited = Q.sum(axis=1) > 0
    pi = np.where(visited, np.argmax(Q, axis=1), -1).astype(np.int64)
    return pi, visited.astype(np.bool_)
