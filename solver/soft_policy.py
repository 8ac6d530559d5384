"""The soft-optimal (maximum-causal-entropy) policy of a reward, the reward whose soft policy
best explains a group's action counts, and a driver's action deviance against that policy.

The reward of action a in state s is r(s, a) = R(s) - c(s, a): a state reward R (n,) and action
costs c, shared by every state (m,) or per state (n, m) (costs shared within groups of states are
expanded to (n, m) by ``group_costs``). The soft Bellman equations, at temperature 1 (nats):

    Q(s, a) = r(s, a) + gamma (P^a V)(s),  V(s) = log sum_a exp Q(s, a),  pi(a|s) = exp(Q - V).

pi maximises the expected discounted reward plus the causal entropy of its actions (the maximum
causal entropy model of Ziebart et al.), and fitting R to counts by the likelihood of pi is that
model's inverse problem; a reward scaled by beta is the same model at temperature 1 / beta.
Adding a constant to R changes no policy (V moves by constant / (1 - gamma)), nor does adding a
constant to R and to every cost of a group of states: both are gauges that ``fit_soft_reward``
fixes (see there). Conventions of ``solver.mdp``: P (m, n, n), ``P[a, s, s2]``; counts (n, m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from solver.mdp import check_transition_model

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _check(P: FloatArray, gamma: float) -> FloatArray:
    P = np.asarray(P, dtype=np.float64)
    check_transition_model(P)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma: must be in [0, 1), got {gamma}")
    return P


def action_rewards(R: FloatArray, c: FloatArray, n_actions: int) -> FloatArray:
    """r(s, a) = R(s) - c(s, a) (n, m) from R (n,) and costs c (m,) shared or (n, m) per state."""
    R = np.asarray(R, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    n = R.size
    if R.shape != (n,) or c.shape not in ((n_actions,), (n, n_actions)):
        raise ValueError(
            f"R and c: expected shapes ({n},) and ({n_actions},) or ({n}, {n_actions}), "
            f"got {R.shape} and {c.shape}"
        )
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(c))):
        raise ValueError("R and c: must be finite")
    return np.asarray(R[:, None] - np.broadcast_to(c, (n, n_actions)), dtype=np.float64)


def _logsumexp_rows(Q: FloatArray) -> FloatArray:
    """log sum_a exp Q(s, a) (n,) of Q (n, m), the row maximum taken out (no overflow)."""
    top = Q.max(axis=1)
    return np.asarray(top + np.log(np.exp(Q - top[:, None]).sum(axis=1)), dtype=np.float64)


def soft_fixed_point(
    P: FloatArray,
    r: FloatArray,
    gamma: float,
    *,
    tol: float = 1e-10,
    max_iter: int = 200,
    V0: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """The soft Bellman fixed point of r (n, m): (Q (n, m), V (n,), pi (n, m), iterations).

    Each iteration is a log-sum-exp sweep T V = log sum_a exp(r + gamma P^a V), then the exact
    value of the sweep's policy pi (soft policy iteration, Newton's method on V = T V:
    V <- V + (I - gamma P_pi)^-1 (T V - V)), which converges from any V0 (default 0) in a few
    iterations where plain sweeps need about log(tol) / log(gamma). It stops when the bound
    |T V - V|_inf / (1 - gamma) on the distance to the fixed point is below ``tol`` (relative
    to |V|_inf when that exceeds 1, as round-off is); raises RuntimeError after ``max_iter``
    iterations.
    """
    n, m = r.shape
    PT = gamma * P.transpose(1, 0, 2).reshape(n * m, n)  # row s * m + a: gamma P[a, s, :]
    V = np.zeros(n) if V0 is None else np.array(V0, dtype=np.float64)
    for k in range(1, max_iter + 1):
        Q = r + (PT @ V).reshape(n, m)
        TV = _logsumexp_rows(Q)
        pi = np.exp(Q - TV[:, None])
        if float(np.max(np.abs(TV - V))) <= tol * (1.0 - gamma) * max(
            1.0, float(np.max(np.abs(TV)))
        ):
            return Q, TV, pi, k
        P_pi = np.einsum("sa,saj->sj", pi, PT.reshape(n, m, n))  # gamma P_pi
        V = V + np.linalg.solve(np.eye(n) - P_pi, TV - V)
    raise RuntimeError(f"soft policy iteration: no convergence in {max_iter} iterations")


def soft_values(
    P: FloatArray, R: FloatArray, c: FloatArray, gamma: float, *, tol: float = 1e-10
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The soft-optimal (Q (n, m), V (n,), pi (n, m)) of the reward R(s) - c(s, a).

    P (m, n, n); R (n,); c (m,) shared costs or (n, m) per state; 0 <= gamma < 1; ``tol`` bounds
    the sup-norm error of V.
    """
    P = _check(P, gamma)
    Q, V, pi, _ = soft_fixed_point(P, action_rewards(R, c, P.shape[0]), gamma, tol=tol)
    return Q, V, pi


def _check_counts(counts: FloatArray | NDArray[np.integer], n: int, m: int) -> FloatArray:
    N = np.asarray(counts, dtype=np.float64)
    if N.shape != (n, m):
        raise ValueError(f"counts: expected shape ({n}, {m}), got {N.shape}")
    if not np.all(np.isfinite(N)) or np.any(N < 0):
        raise ValueError("counts: must be finite and >= 0")
    return N


def log_likelihood(counts: FloatArray | NDArray[np.integer], pi: FloatArray) -> float:
    """sum_{s, a} counts[s, a] log pi(a|s); counts and pi (n, m). Cells without counts add 0."""
    N = np.asarray(counts, dtype=np.float64)
    seen = N > 0
    if np.any(pi[seen] <= 0):
        return float("-inf")
    return float(np.sum(N[seen] * np.log(pi[seen])))


def likelihood_gradient(
    P: FloatArray,
    counts: FloatArray,
    r: FloatArray,
    gamma: float,
    *,
    V0: FloatArray | None = None,
    tol: float = 1e-10,
) -> tuple[float, FloatArray, FloatArray]:
    """The log-likelihood L = sum counts log pi of the soft policy of r (n, m) and its exact
    gradient dL/dr (n, m); also V (n,) (a warm start for the next call).

    Implicit differentiation of the fixed point: dQ = dr + gamma P dV and dV = E_pi[dQ], so
    dV = (I - gamma P_pi)^-1 E_pi[dr] with P_pi(s, s2) = sum_a pi(a|s) P[a, s, s2]. With
    n(s) = sum_a counts[s, a], dL = <counts, dr> + <w, dV>, w(s2) = gamma sum_{s, a}
    counts[s, a] P[a, s, s2] - n(s2); one solve (I - gamma P_pi)^T u = w gives
    dL/dr(s, a) = counts[s, a] + u(s) pi(a|s).
    """
    Q, V, pi, _ = soft_fixed_point(P, r, gamma, tol=tol, V0=V0)
    n = r.shape[0]
    P_pi = np.einsum("sa,asj->sj", pi, P)
    w = gamma * np.einsum("sa,asj->j", counts, P) - counts.sum(axis=1)
    u = np.linalg.solve((np.eye(n) - gamma * P_pi).T, w)
    grad = counts + u[:, None] * pi
    return log_likelihood(counts, pi), np.asarray(grad, dtype=np.float64), V


def fit_temperature(
    P: FloatArray,
    counts: FloatArray | NDArray[np.integer],
    gamma: float,
    R: FloatArray,
    c: FloatArray,
) -> float:
    """The scale beta >= 0 whose soft policy of beta (R(s) - c(s, a)) gives the counts (n, m)
    their highest log-likelihood: the inverse temperature of a reward with no scale of its own
    (an LP's). R (n,), c (m,) or (n, m); 0 when the reward is constant."""
    P = _check(P, gamma)
    m, n, _ = P.shape
    N = _check_counts(counts, n, m)
    r = action_rewards(R, c, m)
    if np.ptp(r) == 0 or N.sum() == 0:
        return 0.0
    scale = 1.0 / float(np.ptp(r))  # optimise in units where r spans 1 nat
    total = float(N.sum())
    state: dict[str, FloatArray | None] = {"V": None}

    def f(x: FloatArray) -> tuple[float, FloatArray]:
        ll, g, state["V"] = likelihood_gradient(P, N, x[0] * scale * r, gamma, V0=state["V"])
        return -ll / total, np.array([-float(np.sum(g * r)) * scale / total])

    res = minimize(f, np.array([1.0]), jac=True, method="L-BFGS-B", bounds=[(0.0, 1e4)])
    return float(res.x[0]) * scale


def group_costs(costs: FloatArray, cost_groups: IntArray | None) -> FloatArray:
    """Per-state costs (n, m) from costs (G, m) shared within the groups ``cost_groups`` (n,)
    (group index of every state), or the shared costs (m,) themselves without groups."""
    if cost_groups is None:
        return np.asarray(costs, dtype=np.float64).reshape(-1)
    return np.asarray(costs, dtype=np.float64)[np.asarray(cost_groups, dtype=np.int64)]


@dataclass(frozen=True)
class SoftReward:
    """A reward fitted by ``fit_soft_reward`` and its soft policy, in nats (temperature 1).

    ``r0`` (n,) the state reward; ``action_costs`` (m,) shared, or (G, m) per cost group with
    ``cost_groups`` (n,) the group of every state (None: shared); ``policy`` (n, m) the soft
    policy pi(a|s) of R(s) - c(s, a); ``log_likelihood`` per sample of the counts fitted;
    ``iterations`` and ``converged`` of L-BFGS-B; ``init_scale`` the inverse temperature that
    ``fit_temperature`` gave (r_init, c_init) before the fit started from it (r_init / scale
    is on the scale of the reward given).
    """

    r0: FloatArray
    action_costs: FloatArray
    cost_groups: IntArray | None
    policy: FloatArray
    log_likelihood: float
    iterations: int
    converged: bool
    init_scale: float

    def costs(self) -> FloatArray:
        """c(s, a) per state (n, m)."""
        return np.broadcast_to(group_costs(self.action_costs, self.cost_groups), self.policy.shape)


@dataclass(frozen=True)
class _Gauge:
    """The fit's parameters theta = (y, k, dc) and the reward they stand for.

    R = R_base + z with z = y - (d . y) on the visited states (d: their share of the samples)
    and z = k on every unvisited state; c = c_base + dc on the free costs (every action but the
    null one, per group). (d . z = 0 fixes the level of R; c_null = 0 the trade between R and
    the costs of a group.)
    """

    R_base: FloatArray  # (n,)
    c_base: FloatArray  # (G, m)
    visited: NDArray[np.bool_]  # (n,)
    d: FloatArray  # (n_visited,), sums to 1
    free: NDArray[np.bool_]  # (G, m)
    groups: IntArray  # (n,)

    @property
    def size(self) -> int:
        return int(self.visited.sum()) + int((~self.visited).any()) + int(self.free.sum())

    def unpack(self, theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(z (n,), dc (G, m), r (n, m)) of theta."""
        nv = int(self.visited.sum())
        y = theta[:nv]
        z = np.zeros(self.R_base.size)
        z[self.visited] = y - self.d @ y
        if (~self.visited).any():
            z[~self.visited] = theta[nv]
        dc = np.zeros_like(self.c_base)
        dc[self.free] = theta[theta.size - int(self.free.sum()) :]
        r = (self.R_base + z)[:, None] - (self.c_base + dc)[self.groups]
        return z, dc, r

    def pullback(self, gz: FloatArray, gc: FloatArray) -> FloatArray:
        """d f / d theta from d f / d z (n,) and d f / d c (G, m)."""
        gv = gz[self.visited]
        parts = [gv - self.d * gv.sum()]
        if (~self.visited).any():
            parts.append(np.array([gz[~self.visited].sum()]))
        parts.append(gc[self.free])
        return np.concatenate(parts)


def _gauge(
    counts: FloatArray,
    R_base: FloatArray,
    c_base: FloatArray,
    groups: IntArray,
    null_action: int,
) -> _Gauge:
    G, m = int(groups.max()) + 1, c_base.size
    n_s = counts.sum(axis=1)
    visited = n_s > 0
    free = np.ones((G, m), dtype=bool)
    free[:, null_action] = False
    return _Gauge(
        R_base=R_base - c_base[null_action],  # an exact gauge: c_null becomes 0
        c_base=np.tile(c_base - c_base[null_action], (G, 1)),
        visited=visited,
        d=n_s[visited] / n_s.sum(),
        free=free,
        groups=groups,
    )


def fit_soft_reward(
    P: FloatArray,
    counts: FloatArray | NDArray[np.integer],
    gamma: float,
    r_init: FloatArray | None = None,
    c_init: FloatArray | None = None,
    *,
    cost_groups: IntArray | None = None,
    null_action: int | None = None,
    l2: float = 1e-2,
    max_iter: int = 2000,
) -> SoftReward:
    """The reward R(s) - c(s, a) whose soft policy maximises the conditional log-likelihood
    sum_{s, a} counts[s, a] log pi(a|s) of a reference group's pooled counts (n, m).

    P (m, n, n); r_init (n,) and c_init (m,) (e.g. the LP's R_0 and action costs; default 0)
    are first scaled by ``fit_temperature`` (an LP's reward has no scale in nats), and the fit
    starts from them. L-BFGS-B minimises the negative log-likelihood plus the pull
    l2 / 2 (|R - r_init|^2 + |c - c_init|^2), a Gaussian prior of standard deviation
    1 / sqrt(l2) nats on every value (10 by default: it keeps the cost of an action the group
    never takes finite and fades as samples accrue), with the exact gradient
    (``likelihood_gradient``). Costs are shared by all states, or by the groups ``cost_groups``
    (n,) (e.g. a relative-speed bin; ``np.arange(n)``: a reward per state and action).

    Gauge: ``null_action``'s cost is 0 in every group (default: the most common action of the
    counts), and the dwelling-weighted mean of R over the visited states is that of the scaled
    r_init (less c_init's null cost, the shift that makes that cost 0). Both are exact (no
    policy changes), and the level is the one the counts weigh: R is on r_init's level where
    the group drives. Unvisited states (no counts) have no likelihood: there R keeps r_init's
    values up to one common offset, fitted (the level of the states the group does not enter,
    as seen through P from those it does).
    """
    P = _check(P, gamma)
    m, n, _ = P.shape
    N = _check_counts(counts, n, m)
    if N.sum() == 0:
        raise ValueError("counts: no sample to fit")
    R0 = np.zeros(n) if r_init is None else np.asarray(r_init, dtype=np.float64)
    c0 = np.zeros(m) if c_init is None else np.asarray(c_init, dtype=np.float64)
    action_rewards(R0, c0, m)  # checks the shapes
    groups = np.zeros(n, dtype=np.int64) if cost_groups is None else np.asarray(cost_groups)
    if groups.shape != (n,) or groups.min() < 0:
        raise ValueError(f"cost_groups: expected ({n},) group indices >= 0, got {groups.shape}")
    null = int(N.sum(axis=0).argmax()) if null_action is None else int(null_action)
    if not 0 <= null < m:
        raise ValueError(f"null_action: must lie in [0, {m}), got {null}")
    beta = fit_temperature(P, N, gamma, R0, c0)
    g = _gauge(N, beta * R0, beta * c0, groups.astype(np.int64), null)
    total = float(N.sum())
    warm: dict[str, FloatArray | None] = {"V": None}

    def f(theta: FloatArray) -> tuple[float, FloatArray]:
        z, dc, r = g.unpack(theta)
        ll, grad_r, warm["V"] = likelihood_gradient(P, N, r, gamma, V0=warm["V"])
        gc = np.zeros_like(dc)
        np.add.at(gc, g.groups, grad_r / total)  # r = R - c: d(-L)/dc = +dL/dr
        gz = (l2 * z - grad_r.sum(axis=1)) / total
        pen = 0.5 * l2 * (float(z @ z) + float(np.sum(dc * dc)))
        return (pen - ll) / total, g.pullback(gz, gc + l2 * dc / total)

    opts = {"maxiter": max_iter, "ftol": 1e-10, "gtol": 1e-7}
    # L-BFGS-B's products are tiny; a threaded BLAS only adds contention (10x slower on a
    # loaded machine), so the fit runs it on one thread
    with threadpool_limits(1, user_api="blas"):
        res = minimize(f, np.zeros(g.size), jac=True, method="L-BFGS-B", options=opts)
    z, dc, r = g.unpack(np.asarray(res.x, dtype=np.float64))
    _, _, pi, _ = soft_fixed_point(P, r, gamma)
    c = g.c_base + dc
    return SoftReward(
        r0=g.R_base + z,
        action_costs=c[0] if cost_groups is None else c,
        cost_groups=None if cost_groups is None else groups.astype(np.int64),
        policy=pi,
        log_likelihood=log_likelihood(N, pi) / total,
        iterations=int(res.nit),
        converged=bool(res.success),
        init_scale=beta,
    )


@dataclass(frozen=True)
class ActionDeviance:
    """One driver's actions against a reference policy, cell by cell (all (n, m)).

    ``share``: the driver's share of its samples in (s, a), Q_i(s, a) / sum Q_i;
    ``driver_policy``: its own frequency of a in s, Q_i(s, a) / n_i(s) (0 where n_i(s) = 0);
    ``reference``: the reference policy pi_0(a|s); ``deviance``: the cell's part
    2 Q_i(s, a) log(Q_i(s, a) / (n_i(s) pi_0(a|s))) (0 where Q_i(s, a) = 0). A part is negative
    where the driver takes a less often than pi_0 does; the parts of a state sum to its G-test
    statistic (>= 0), and all of them to ``total``, the driver's action deviance.
    """

    share: FloatArray
    driver_policy: FloatArray
    reference: FloatArray
    deviance: FloatArray
    total: float


def action_deviance(counts: FloatArray | NDArray[np.integer], pi0: FloatArray) -> ActionDeviance:
    """The action deviance of a driver's counts Q_i (n, m) against the policy pi0 (n, m) (rows
    of the states the driver visits positive and summing to 1, e.g. ``SoftReward.policy``),
    cell by cell (``ActionDeviance``)."""
    pi0 = np.asarray(pi0, dtype=np.float64)
    if pi0.ndim != 2:
        raise ValueError(f"pi0: expected shape (n, m), got {pi0.shape}")
    Qi = _check_counts(counts, *pi0.shape)
    n_s = Qi.sum(axis=1)
    vis = n_s > 0
    if np.any(np.abs(pi0[vis].sum(axis=1) - 1.0) > 1e-9):
        raise ValueError("pi0: a row of a state the driver visits does not sum to 1")
    seen = Qi > 0
    if np.any(pi0[seen] <= 0):
        raise ValueError("pi0: zero probability of an action the driver takes")
    own = np.divide(Qi, n_s[:, None], out=np.zeros_like(Qi), where=vis[:, None])
    dev = np.zeros_like(Qi)
    dev[seen] = 2.0 * Qi[seen] * np.log(own[seen] / pi0[seen])
    total = float(Qi.sum())
    share = Qi / total if total > 0 else np.zeros_like(Qi)
    return ActionDeviance(share, own, pi0, dev, float(dev.sum()))


@dataclass(frozen=True)
class IndividualRewards:
    """Every driver's reward as a departure from the majority's soft reward.

    ``R`` (N, n): R_i = R_0 + ``departure``; ``departure`` (N, n) the state values driver i puts
    above (> 0) or below R_0's, in nats; ``score`` (N,) the score statistic
    g_i^T (F_i + lam I)^-1 g_i of "driver i's actions follow R_0's soft policy"; ``lam`` the
    pull toward R_0 they were made with.
    """

    R: FloatArray
    departure: FloatArray
    score: FloatArray
    lam: float


def policy_jacobian(P: FloatArray, pi: FloatArray, gamma: float) -> FloatArray:
    """A (n, m, n): d log pi(a|s) / d R(s2) at the soft policy pi (n, m), costs held.

    A change dR of the state reward moves V by dV = (I - gamma P_pi)^-1 dR and Q(s, a) by
    dR(s) + gamma (P^a dV)(s); the first part is common to every action of s and cancels in
    log pi = Q - log sum exp Q, so A(s, a) = gamma (P[a, s] - P_pi[s]) (I - gamma P_pi)^-1.
    """
    m, n, _ = P.shape
    P_pi = np.einsum("sa,asj->sj", pi, P)  # (n, n)
    M = np.linalg.inv(np.eye(n) - gamma * P_pi)
    D = P.transpose(1, 0, 2) - P_pi[:, None, :]  # (n, m, n): P[a, s, :] - P_pi[s, :]
    return np.asarray(gamma * D @ M, dtype=np.float64)


def individual_rewards(
    P: FloatArray,
    counts: FloatArray | NDArray[np.integer],
    gamma: float,
    majority: SoftReward,
    lam: float = 1.0,
) -> IndividualRewards:
    """Each driver's state reward R_i = R_0 + delta_i near the majority's soft reward R_0.

    counts (N, n, m) every driver's action counts; ``majority`` the soft reward of the
    majority (``fit_soft_reward``), whose action costs every driver shares. delta_i is one
    Newton step from R_0 on the driver's penalised log-likelihood
    sum_{s, a} Q_i(s, a) log pi_{R_0 + delta}(a|s) - lam / 2 |delta|^2: with A of
    ``policy_jacobian``, the gradient g_i = sum_{s, a} Q_i(s, a) A(s, a) (n,) and the Fisher
    information F_i = sum_s n_i(s) sum_a pi(a|s) A(s, a) A(s, a)^T (n, n), delta_i =
    (F_i + lam I)^-1 g_i. This is the paper's R_i with its distance to R_0 weighted by lam
    (a Gaussian prior of 1 / sqrt(lam) nats on each state's departure), solved for every driver
    at once; g_i^T delta_i, the score statistic, is about chi-square for a driver of the
    majority. A driver that acts as R_0's policy does has delta_i near 0.
    """
    P = _check(P, gamma)
    m, n, _ = P.shape
    Q = np.asarray(counts, dtype=np.float64)
    if Q.ndim != 3 or Q.shape[1:] != (n, m):
        raise ValueError(f"counts: expected shape (N, {n}, {m}), got {Q.shape}")
    if not (np.isfinite(lam) and lam > 0):
        raise ValueError(f"lam: must be a finite number > 0, got {lam}")
    pi = majority.policy
    N = Q.shape[0]
    # small products, many of them: one BLAS thread (threads only add contention here)
    with threadpool_limits(1, user_api="blas"):
        A = policy_jacobian(P, pi, gamma)  # (n, m, n)
        g = Q.reshape(N, n * m) @ A.reshape(n * m, n)  # (N, n)
        K = np.einsum("sa,saj,sak->sjk", pi, A, A)  # (n, n, n) per-state Fisher
        F = (Q.sum(axis=2) @ K.reshape(n, n * n)).reshape(N, n, n) + lam * np.eye(n)[None]
        delta = np.linalg.solve(F, g[:, :, None])[:, :, 0] if N else np.zeros((0, n))
    score = np.maximum(np.einsum("ik,ik->i", g, delta), 0.0)
    R = majority.r0[None, :] + delta
    return IndividualRewards(np.asarray(R), np.asarray(delta), np.asarray(score), float(lam))
