"""The per-agent dwelling term (``agent_dwell_weight``): every agent's own reward R_i makes the
states it dwells in its best reachable ones, so the paper's distance d(R_0, R_i) sees where an
agent settles.

Uses the "status quo" chain of test_action_costs and the two groups of test_dwelling_term that
share one policy and settle in different states.
"""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import partial_agents, random_model
from test_action_costs import KEEP
from test_dwelling_term import same_policy_two_places

from solver import JointIRLDetector
from solver.highs import HighsSession, map_basis
from solver.mdp import optimal_value
from solver.program import ProgramOptions, build_program

# the case-B detector (detection.defaults) with the paper's distance as the measure
DIST = {
    "beta": 0.01,
    "action_cost": True,
    "score": "distance",
    "unvisited": "all",
    "dwell_weight": 300.0,
}
# objectives and sizes of the program before the term existed (commit d25d6ac, HiGHS simplex)
OBJ_CHAIN, ROWS_COLS_CHAIN = -84.40300369567981, (37, 29)
OBJ_REGRET, ROWS_COLS_REGRET = -1.0042840489227796, (2644, 958)
OBJ_PLAIN, ROWS_COLS_PLAIN = 0.018887398787183894, (2110, 942)


def random_pool(
    rng: np.random.Generator, n_agents: int = 50
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = random_model(rng, m=4, n=12)
    pis, _ = partial_agents(rng, P, n_agents, n_anomalous=n_agents // 5, visit_prob=0.6)
    occ = np.where(pis >= 0, rng.integers(1, 30, size=pis.shape), 0).astype(float)
    return P, pis, occ


def test_the_distance_sees_where_agents_settle_only_with_the_term() -> None:
    P, pis, occ, truth = same_policy_two_places()
    plain = JointIRLDetector(**DIST).fit(P, pis, occupancy=occ)
    assert plain.solve_.blocks == 1  # one policy: one block, whatever the occupancy
    assert np.ptp(plain.distances_) < 1e-9 and plain.labels_.sum() == 0
    det = JointIRLDetector(**DIST, agent_dwell_weight=10.0).fit(P, pis, occupancy=occ)
    assert det.solve_.blocks == 2  # the groups dwell differently: two blocks
    assert int(np.argmax(det.r0_)) == 3  # the majority's place
    assert det.distances_[truth == 1].min() > det.distances_[truth == 0].max() + 0.1
    assert np.array_equal(det.labels_, truth)


def test_w_bounds_each_agents_optimal_value_and_meets_it_where_it_dwells(
    rng: np.random.Generator,
) -> None:
    P, pis, occ = random_pool(rng, 30)
    occ[0, np.flatnonzero(pis[0] < 0)[0]] = 5.0  # dwelling where R_0 stands for R_0's reward
    det = JointIRLDetector(**DIST, agent_dwell_weight=10.0, solver="simplex")
    det.fit(P, pis, occupancy=occ)
    assert det.solve_.status == "optimal" and det.agent_values_ is not None
    assert det.own_regret_ is not None
    for i in range(pis.shape[0]):
        V = optimal_value(P, det.rewards_[i], det.gamma, det.action_costs_)  # R_0 off S_i
        W = det.agent_values_[i]
        assert np.all(W >= V - 1e-7)
        assert W[occ[i] > 0] == pytest.approx(V[occ[i] > 0], abs=1e-6)
        d = occ[i] / occ[i].sum()
        regret = d @ ((1 - det.gamma) * V - det.rewards_[i]) / det.score_scale_
        assert det.own_regret_[i] == pytest.approx(regret, abs=1e-6)


def test_the_clipped_term_prices_the_positive_part_of_each_agents_regret(
    rng: np.random.Generator,
) -> None:
    P, pis, occ = random_pool(rng, 30)
    kw = {**DIST, "agent_dwell_weight": 10.0, "solver": "simplex"}
    det = JointIRLDetector(**kw, agent_dwell_clip=True).fit(P, pis, occupancy=occ)
    assert det.solve_.status == "optimal" and det.own_regret_ is not None
    assert det.agent_values_ is not None
    lin = JointIRLDetector(**kw).fit(P, pis, occupancy=occ)
    n_dwell = int((occ > 0).sum())
    assert det.solve_.rows == lin.solve_.rows + n_dwell
    assert det.solve_.cols == lin.solve_.cols + n_dwell
    for i in range(pis.shape[0]):
        V = optimal_value(P, det.rewards_[i], det.gamma, det.action_costs_)
        assert np.all(det.agent_values_[i] >= V - 1e-7)
        d = occ[i] / occ[i].sum()
        pos = np.maximum((1 - det.gamma) * V - det.rewards_[i], 0.0)
        assert det.own_regret_[i] == pytest.approx(d @ pos / det.score_scale_, abs=1e-6)


def test_program_shape_and_the_blocks_shares() -> None:
    P, pis, occ, _ = same_policy_two_places()
    opts = ProgramOptions(
        beta=0.01, form="partial", distance="linf", unvisited="all", action_cost=True,
        null_action=KEEP, dwell_weight=300.0, agent_dwell_weight=10.0,
    )  # fmt: skip
    shares = np.stack([occ[0] / occ[0].sum(), occ[-1] / occ[-1].sum()])
    base = ProgramOptions(**{**opts.__dict__, "agent_dwell_weight": 0.0})
    lp0 = build_program(P, pis[[0, -1]], np.array([14.0, 6.0]), base, shares[0])
    lp = build_program(P, pis[[0, -1]], np.array([14.0, 6.0]), opts, shares[0], shares)
    n, m = 5, 3
    assert lp.A.shape == (lp0.A.shape[0] + 2 * n * m, lp0.A.shape[1] + 2 * n)
    assert lp.rows.slice("agent_dwelling").stop - lp.rows.slice("agent_dwelling").start == 30
    assert lp.block_keys[0] != lp.block_keys[1]  # the shares are part of the key
    # the program without the term is the first part of the one with it, unchanged
    k0 = lp0.A.shape[1]
    np.testing.assert_array_equal(lp.A[: lp0.A.shape[0], :k0].toarray(), lp0.A.toarray())
    assert np.count_nonzero(lp.A[: lp0.A.shape[0], k0:].toarray()) == 0
    W = lp.layout.slice("Wk")
    lam_n = opts.lam / 20.0
    expect = np.concatenate([14 * shares[0], 6 * shares[1]]) * 10.0 * lam_n * (1 - opts.gamma)
    np.testing.assert_allclose(lp.c[W], expect)
    with pytest.raises(ValueError, match="agent_dwelling: required"):
        build_program(P, pis[[0, -1]], np.array([14.0, 6.0]), opts, shares[0])
    with pytest.raises(ValueError, match="agent_dwelling: expected shape"):
        build_program(P, pis[[0, -1]], np.array([14.0, 6.0]), opts, shares[0], shares[:1])


def test_zero_weight_is_todays_program_exactly(rng: np.random.Generator) -> None:
    P, pis, occ, _ = same_policy_two_places()
    kw = {**DIST, "score": "regret", "solver": "simplex"}
    for weight in ({}, {"agent_dwell_weight": 0.0}):
        det = JointIRLDetector(**kw, **weight).fit(P, pis, occupancy=occ)
        assert det.solve_.objective == pytest.approx(OBJ_CHAIN, rel=1e-9)
        assert (det.solve_.rows, det.solve_.cols) == ROWS_COLS_CHAIN
        assert det.agent_values_ is None and det.own_regret_ is None
    P, pis, occ = random_pool(rng, 40)
    det = JointIRLDetector(**kw, agent_dwell_weight=0.0).fit(P, pis, occupancy=occ)
    assert det.solve_.objective == pytest.approx(OBJ_REGRET, rel=1e-9)
    assert (det.solve_.rows, det.solve_.cols) == ROWS_COLS_REGRET
    plain = JointIRLDetector(solver="simplex", agent_dwell_weight=0.0).fit(P, pis)
    assert plain.solve_.objective == pytest.approx(OBJ_PLAIN, rel=1e-9)
    assert (plain.solve_.rows, plain.solve_.cols) == ROWS_COLS_PLAIN


def test_merged_blocks_equal_unmerged_agents(rng: np.random.Generator) -> None:
    P, pis, occ = random_pool(rng, 20)
    pis = np.vstack([pis, pis[:6]])  # six exact copies, policy and occupancy
    occ = np.vstack([occ, 3.0 * occ[:6]])  # (scaled: the same shares)
    occ[-1, np.flatnonzero(pis[-1] >= 0)[0]] += 7.0  # ... but the last one dwells differently
    kw = {**DIST, "agent_dwell_weight": 10.0, "solver": "simplex"}
    merged = JointIRLDetector(**kw).fit(P, pis, occupancy=occ)
    unmerged = JointIRLDetector(**kw, merge_identical=False).fit(P, pis, occupancy=occ)
    assert merged.solve_.blocks == 21 and unmerged.solve_.blocks == 26
    assert merged.block_of_[20] == merged.block_of_[0]
    assert merged.block_of_[25] != merged.block_of_[5]
    assert merged.solve_.objective == pytest.approx(unmerged.solve_.objective, rel=1e-7)
    np.testing.assert_allclose(merged.scores_, unmerged.scores_, atol=1e-6)


def test_warm_start_with_the_term_reaches_the_cold_objective(rng: np.random.Generator) -> None:
    P, pis, occ = random_pool(rng, 50)
    kw = {**DIST, "agent_dwell_weight": 10.0, "solver": "simplex"}
    second, occ2 = np.vstack([pis[3:45], pis[45:48]]), np.vstack([occ[3:45], occ[45:48]])
    cold = JointIRLDetector(**kw).fit(P, second, occupancy=occ2)
    det = JointIRLDetector(**kw, warm_start=True)
    det.fit(P, pis[:45], occupancy=occ[:45])
    det.fit(P, second, occupancy=occ2)
    assert det.solve_.status == "optimal" and det.solve_.warm_start is True
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)
    assert det.solve_.iterations < cold.solve_.iterations
    np.testing.assert_allclose(det.scores_, cold.scores_, atol=1e-5)
    # switching the term on in a warm session: the old basis carries what it has
    det = JointIRLDetector(**{**kw, "agent_dwell_weight": 0.0}, warm_start=True)
    det.fit(P, pis[:45], occupancy=occ[:45])
    det.agent_dwell_weight = 10.0
    det.fit(P, second, occupancy=occ2)
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)


def test_map_basis_carries_the_agents_w_with_their_block(rng: np.random.Generator) -> None:
    P, pis, occ = random_pool(rng, 12)
    opts = ProgramOptions(
        beta=0.01, form="partial", distance="linf", unvisited="all", action_cost=True,
        null_action=0, agent_dwell_weight=10.0,
    )  # fmt: skip
    shares = occ / occ.sum(axis=1, keepdims=True)
    old = build_program(P, pis, np.ones(12), opts, None, shares)
    session = HighsSession(warm=True)
    values, _ = session.solve(old, solver="simplex", time_limit_s=30, agents=12)
    assert values is not None and session._basis is not None
    cols, rows = session._basis
    new = build_program(P, pis[::-1], np.ones(12), opts, None, shares[::-1])  # blocks reversed
    nc, nr = map_basis(old, (cols, rows), new)
    n, m = 12, 4
    for k in range(12):
        j = 11 - k
        o, w = old.layout.start("Wk") + k * n, new.layout.start("Wk") + j * n
        np.testing.assert_array_equal(nc[w : w + n], cols[o : o + n])
        ro = old.rows.starts["agent_dwelling"][k]
        rn = new.rows.starts["agent_dwelling"][j]
        np.testing.assert_array_equal(nr[rn : rn + n * m], rows[ro : ro + n * m])


def test_agent_dwell_weight_is_validated() -> None:
    P, pis, occ, _ = same_policy_two_places()
    with pytest.raises(ValueError, match="agent_dwell_weight"):
        JointIRLDetector(agent_dwell_weight=-1.0).fit(P, pis, occupancy=occ)
    with pytest.raises(ValueError, match="occupancy: required"):
        JointIRLDetector(agent_dwell_weight=1.0).fit(P, pis)
