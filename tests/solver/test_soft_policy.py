"""solver.soft_policy: the soft Bellman fixed point, the exact likelihood gradient, the fit of a
soft reward to counts drawn from a known soft policy, and the action deviance's cells."""

from __future__ import annotations

import numpy as np
import pytest

from solver.mdp import policy_iteration
from solver.soft_policy import (
    action_deviance,
    action_rewards,
    fit_soft_reward,
    fit_temperature,
    individual_rewards,
    likelihood_gradient,
    log_likelihood,
    policy_jacobian,
    soft_values,
)

N_STATES, N_ACTIONS, GAMMA = 7, 4, 0.9


def _mdp(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random P (m, n, n) (each row on 3 next states), R (n,), shared costs c (m,), c_0 = 0."""
    m, n = N_ACTIONS, N_STATES
    P = np.zeros((m, n, n))
    for a in range(m):
        for s in range(n):
            nxt = rng.choice(n, size=3, replace=False)
            P[a, s, nxt] = rng.dirichlet(np.ones(3))
    R = rng.normal(size=n)
    c = np.r_[0.0, rng.uniform(0.2, 1.5, size=m - 1)]
    return P, R, c


def _draw(rng: np.random.Generator, pi: np.ndarray, samples: int, dwell: np.ndarray) -> np.ndarray:
    """Counts (n, m) of ``samples`` draws: states by ``dwell``, actions by pi."""
    cells = rng.multinomial(samples, (dwell[:, None] * pi).ravel())
    return cells.reshape(pi.shape).astype(np.float64)


def test_soft_values_are_the_soft_bellman_fixed_point(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    Q, V, pi = soft_values(P, R, c, GAMMA)
    assert np.allclose(Q, R[:, None] - c + GAMMA * np.einsum("asj,j->sa", P, V), atol=1e-9)
    assert np.allclose(V, np.log(np.exp(Q).sum(axis=1)), atol=1e-12)
    assert np.allclose(pi.sum(axis=1), 1.0) and np.all(pi > 0)
    # plain log-sum-exp sweeps reach the same point
    W = np.zeros(N_STATES)
    for _ in range(400):
        W = np.log(np.exp(R[:, None] - c + GAMMA * np.einsum("asj,j->sa", P, W)).sum(axis=1))
    assert np.allclose(V, W, atol=1e-9)


def test_soft_values_at_gamma_zero_are_a_softmax_of_the_reward(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    _, V, pi = soft_values(P, R, c, 0.0)
    e = np.exp(-c)
    assert np.allclose(pi, np.broadcast_to(e / e.sum(), pi.shape))
    assert np.allclose(V, R + np.log(e.sum()))


def test_a_cold_soft_policy_is_the_optimal_policy_and_large_rewards_do_not_overflow(
    rng: np.random.Generator,
) -> None:
    P, R, c = _mdp(rng)
    pi_star, _ = policy_iteration(P, R, 0.99, action_costs=c)
    _, V, pi = soft_values(P, 1e4 * R, 1e4 * c, 0.99)
    assert np.all(np.isfinite(V)) and np.all(np.isfinite(pi))
    assert np.array_equal(pi.argmax(axis=1), pi_star)
    assert np.all(pi[np.arange(N_STATES), pi_star] > 0.99)


def test_the_soft_policy_is_invariant_under_the_gauges(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    pi = soft_values(P, R, c, GAMMA)[2]
    assert np.allclose(soft_values(P, R + 3.0, c, GAMMA)[2], pi)  # a constant on R
    assert np.allclose(soft_values(P, R + 2.0, c + 2.0, GAMMA)[2], pi)  # R and every cost
    per_state = np.tile(c, (N_STATES, 1)) + np.arange(N_STATES)[:, None]
    assert np.allclose(soft_values(P, R + np.arange(N_STATES), per_state, GAMMA)[2], pi)


def test_the_likelihood_gradient_is_exact(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    counts = rng.integers(0, 30, size=(N_STATES, N_ACTIONS)).astype(np.float64)
    counts[2] = 0.0  # an unvisited state
    r = action_rewards(R, c, N_ACTIONS)
    ll, grad, _ = likelihood_gradient(P, counts, r, GAMMA)
    assert ll == pytest.approx(log_likelihood(counts, soft_values(P, R, c, GAMMA)[2]))
    h, fd = 1e-6, np.zeros_like(r)
    for s in range(N_STATES):
        for a in range(N_ACTIONS):
            e = np.zeros_like(r)
            e[s, a] = h
            up, down = (likelihood_gradient(P, counts, r + x, GAMMA)[0] for x in (e, -e))
            fd[s, a] = (up - down) / (2 * h)
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(grad).max())
    assert np.abs(grad[2]).max() > 1e-3  # an unvisited state's reward still moves the others


def test_the_fit_recovers_a_known_soft_policy(rng: np.random.Generator) -> None:
    """Counts drawn from the soft policy of a known (R, c): the fit's log-likelihood is within
    sampling noise of the true policy's, its policy close to the true one, and on fresh draws
    it predicts as well as the truth."""
    P, R, c = _mdp(rng)
    pi = soft_values(P, R, c, GAMMA)[2]
    dwell = rng.dirichlet(np.full(N_STATES, 5.0))
    counts = _draw(rng, pi, 40_000, dwell)
    fit = fit_soft_reward(P, counts, GAMMA, null_action=0)
    true_ll = log_likelihood(counts, pi) / counts.sum()
    assert fit.converged
    assert true_ll - 1e-4 < fit.log_likelihood < true_ll + 2e-3
    assert np.abs(fit.policy - pi).max() < 0.03
    fresh = _draw(rng, pi, 40_000, dwell)
    assert (
        log_likelihood(fresh, fit.policy) / fresh.sum()
        > log_likelihood(fresh, pi) / fresh.sum() - 2e-3
    )
    # the costs themselves: the gauge c_0 = 0 is the truth's
    assert np.allclose(fit.action_costs, c, atol=0.1)


def test_the_fit_fixes_the_gauge_and_keeps_unvisited_states_at_r_init(
    rng: np.random.Generator,
) -> None:
    P, R, c = _mdp(rng)
    pi = soft_values(P, R, c, GAMMA)[2]
    dwell = np.r_[0.0, 0.0, rng.dirichlet(np.ones(N_STATES - 2))]  # states 0, 1 unvisited
    counts = _draw(rng, pi, 5_000, dwell)
    r_init, c_init = rng.normal(size=N_STATES), np.r_[0.0, rng.uniform(size=N_ACTIONS - 1)]
    fit = fit_soft_reward(P, counts, GAMMA, r_init, c_init, null_action=0)
    beta = fit.init_scale
    assert beta > 0 and fit.action_costs[0] == 0.0
    d = counts.sum(axis=1) / counts.sum()
    assert d @ fit.r0 == pytest.approx(d @ (beta * r_init), abs=1e-9)
    off = fit.r0[:2] - beta * r_init[:2]  # one common offset on the unvisited states
    assert off[0] == pytest.approx(off[1], abs=1e-9)
    assert np.all(np.abs(fit.r0[2:]) > 1e-6)
    # the fit beats the scaled initial reward it started from
    start = soft_values(P, beta * r_init, beta * c_init, GAMMA)[2]
    assert fit.log_likelihood > log_likelihood(counts, start) / counts.sum()


def test_the_fit_is_a_stationary_point_of_its_penalised_likelihood(
    rng: np.random.Generator,
) -> None:
    """First-order conditions of L - l2 / 2 (|R - r_init|^2 + |c - c_init|^2) under the gauge
    d . R = d . r_init, c_0 = 0: a strong pull (l2 = 30) makes every term count."""
    P, R, c = _mdp(rng)
    dwell = np.r_[0.0, 0.0, rng.dirichlet(np.ones(N_STATES - 2))]
    counts = _draw(rng, soft_values(P, R, c, GAMMA)[2], 2_000, dwell)
    r_init, c_init = rng.normal(size=N_STATES), np.r_[0.0, rng.uniform(size=N_ACTIONS - 1)]
    l2 = 30.0
    fit = fit_soft_reward(P, counts, GAMMA, r_init, c_init, null_action=0, l2=l2)
    z, dc = fit.r0 - fit.init_scale * r_init, fit.action_costs - fit.init_scale * c_init
    _, g, _ = likelihood_gradient(P, counts, action_rewards(fit.r0, fit.action_costs, 4), GAMMA)
    tol = 1e-3 * np.abs(g).max()
    assert np.allclose(g.sum(axis=0)[1:], -l2 * dc[1:], atol=tol)  # free costs
    gR = g.sum(axis=1) - l2 * z
    assert abs(gR[:2].sum()) < tol  # the unvisited states' common offset
    d = counts.sum(axis=1)[2:] / counts.sum()
    assert np.allclose(gR[2:], d * gR[2:].sum(), atol=tol)  # a multiple of d: the gauge's
    assert np.abs(z).max() > 0.05  # the pull did not hold the reward at r_init


def test_costs_per_state_reproduce_the_empirical_policy(rng: np.random.Generator) -> None:
    """With a cost per state and action the reward can express any policy: the fit's
    log-likelihood is the empirical policy's, whatever P."""
    P, _, _ = _mdp(rng)
    counts = rng.integers(1, 60, size=(N_STATES, N_ACTIONS)).astype(np.float64)
    counts[3] = 0.0
    fit = fit_soft_reward(P, counts, GAMMA, cost_groups=np.arange(N_STATES), l2=1e-6)
    emp = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
    assert fit.log_likelihood == pytest.approx(log_likelihood(counts, emp) / counts.sum(), abs=1e-5)
    assert fit.action_costs.shape == (N_STATES, N_ACTIONS) and fit.costs().shape == emp.shape


def test_fit_temperature_recovers_the_scale_of_a_reward(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    pi = soft_values(P, 2.5 * R, 2.5 * c, GAMMA)[2]
    counts = _draw(rng, pi, 50_000, np.full(N_STATES, 1.0 / N_STATES))
    assert fit_temperature(P, counts, GAMMA, R, c) == pytest.approx(2.5, rel=0.05)
    assert fit_temperature(P, counts, GAMMA, np.zeros(N_STATES), np.zeros(N_ACTIONS)) == 0.0


def test_the_cells_of_the_action_deviance_sum_to_the_g_test(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    pi0 = soft_values(P, R, c, GAMMA)[2]
    Qi = rng.integers(0, 12, size=(N_STATES, N_ACTIONS)).astype(np.float64)
    Qi[1] = 0.0
    cells = action_deviance(Qi, pi0)
    expected = Qi.sum(axis=1, keepdims=True) * pi0
    seen = Qi > 0
    g = 2.0 * np.sum(Qi[seen] * np.log(Qi[seen] / expected[seen]))
    assert cells.total == pytest.approx(g) and cells.deviance.sum() == pytest.approx(g)
    assert np.all(cells.deviance.sum(axis=1) >= -1e-12)  # each state's part is a G statistic
    assert cells.share.sum() == pytest.approx(1.0) and np.all(cells.driver_policy[1] == 0)
    assert np.allclose(cells.driver_policy[seen.any(axis=1)].sum(axis=1), 1.0)
    # a driver that acts exactly as pi0 has no deviance
    assert action_deviance(pi0 * 10.0, pi0).total == pytest.approx(0.0, abs=1e-10)
    bad = pi0.copy()
    bad[0] = 0.0
    with pytest.raises(ValueError, match="pi0"):
        action_deviance(Qi, bad)


def test_the_policy_jacobian_is_the_derivative_of_log_pi(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    _, _, pi = soft_values(P, R, c, GAMMA)
    A = policy_jacobian(P, pi, GAMMA)
    for k in range(N_STATES):
        step = np.zeros(N_STATES)
        step[k] = 1e-6
        _, _, pi2 = soft_values(P, R + step, c, GAMMA)
        assert np.allclose((np.log(pi2) - np.log(pi)) / 1e-6, A[:, :, k], atol=1e-4)


def test_an_agents_reward_departs_from_r0_where_its_own_reward_does(
    rng: np.random.Generator,
) -> None:
    """Drivers acting by R_0's soft policy get a departure near 0 and a small score; a driver
    acting by R_0 + 2 on one state gets its largest departure there, positive, and a score far
    above theirs."""
    P, R, c = _mdp(rng)
    _, _, pi = soft_values(P, R, c, GAMMA)
    dwell = np.full(N_STATES, 1.0 / N_STATES)
    majority = fit_soft_reward(P, _draw(rng, pi, 20000, dwell), GAMMA)
    bump = np.zeros(N_STATES)
    bump[3] = 2.0
    _, _, pi_other = soft_values(P, R + bump, c, GAMMA)
    drivers = [_draw(rng, pi, 2000, dwell) for _ in range(6)]
    Q = np.stack([*drivers, _draw(rng, pi_other, 2000, dwell)])
    ind = individual_rewards(P, Q, GAMMA, majority, lam=1.0)
    assert ind.R.shape == (7, N_STATES)
    np.testing.assert_allclose(ind.R, majority.r0[None, :] + ind.departure)
    dep = ind.departure - ind.departure.mean(axis=1, keepdims=True)  # R is free up to a constant
    assert int(np.argmax(dep[6])) == 3 and dep[6, 3] > 0.5
    assert np.abs(dep[:6]).max() < 0.5
    assert ind.score[6] > 5 * ind.score[:6].max()


def test_bad_input_is_named(rng: np.random.Generator) -> None:
    P, R, c = _mdp(rng)
    with pytest.raises(ValueError, match="gamma"):
        soft_values(P, R, c, 1.0)
    with pytest.raises(ValueError, match="R and c"):
        soft_values(P, R, c[:-1], GAMMA)
    with pytest.raises(ValueError, match="counts"):
        fit_soft_reward(P, np.zeros((N_STATES, N_ACTIONS)), GAMMA)
    with pytest.raises(ValueError, match="counts"):
        fit_soft_reward(P, -np.ones((N_STATES, N_ACTIONS)), GAMMA)
    with pytest.raises(ValueError, match="null_action"):
        fit_soft_reward(P, np.ones((N_STATES, N_ACTIONS)), GAMMA, null_action=N_ACTIONS)
