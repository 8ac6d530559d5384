"""The assembled joint program: hand-solved cases, a second solver, the paper's closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from solver_cases import CASE_A_P, case_a_agents, partial_agents, random_model

from solver import JointIRLDetector, SolveFailedError, policy_evaluation, policy_iteration
from solver.formulation import Formulation
from solver.highs import HighsSession
from solver.program import LinearProgram, ProgramOptions, build_program

# Example III.1: two states, actions stay (identity) and switch (swap)
STAY_SWITCH = np.array([np.eye(2), np.eye(2)[::-1]])


def linprog_objective(lp: LinearProgram) -> float:
    """Solve ``lp`` with scipy's linprog (row bounds split into A_ub / A_eq)."""
    A = lp.A.tocsr()
    eq = lp.row_lower == lp.row_upper
    lo = ~eq & np.isfinite(lp.row_lower)
    up = ~eq & np.isfinite(lp.row_upper)
    from scipy import sparse

    A_ub = sparse.vstack([A[up], -A[lo]]).tocsc()
    b_ub = np.concatenate([lp.row_upper[up], -lp.row_lower[lo]])
    bounds = list(
        zip(
            np.where(np.isinf(lp.col_lower), None, lp.col_lower),
            np.where(np.isinf(lp.col_upper), None, lp.col_upper),
            strict=True,
        )
    )
    res = linprog(
        lp.c,
        A_ub=A_ub,
        b_ub=b_ub,
        A_eq=A[eq],
        b_eq=lp.row_lower[eq],
        bounds=bounds,
        method="highs",
        integrality=lp.integrality,
    )
    assert res.status == 0, res.message
    return float(res.fun)


def highs_objective(lp: LinearProgram, solver: str = "simplex") -> float:
    values, info = HighsSession().solve(lp, solver=solver, agents=int(lp.weights.sum()))
    assert info.status == "optimal" and values is not None
    assert lp.c @ values == pytest.approx(info.objective, rel=1e-9, abs=1e-12)
    return float(info.objective)  # type: ignore[arg-type]


@pytest.mark.parametrize("distance", ["l1", "linf"])
@pytest.mark.parametrize("beta_mode", ["fixed", "variable"])
def test_full_form_agrees_with_linprog(
    rng: np.random.Generator, distance: str, beta_mode: str
) -> None:
    pis, _ = case_a_agents(rng, n_normal=14, n_agents=20)
    opts = ProgramOptions(form="full", distance=distance, beta_mode=beta_mode)
    lp = build_program(CASE_A_P, pis, np.ones(len(pis)), opts)
    ref = linprog_objective(lp)
    for solver in ("simplex", "ipm"):
        assert highs_objective(lp, solver) == pytest.approx(ref, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("unvisited", ["free", "mean", "all"])
@pytest.mark.parametrize("distance", ["l1", "linf"])
def test_partial_form_agrees_with_linprog(
    rng: np.random.Generator, distance: str, unvisited: str
) -> None:
    P = random_model(rng, m=3, n=8)
    pis, _ = partial_agents(rng, P, 15, n_anomalous=4)
    opts = ProgramOptions(form="partial", distance=distance, unvisited=unvisited)
    lp = build_program(P, pis, np.ones(len(pis)), opts)
    assert highs_objective(lp) == pytest.approx(linprog_objective(lp), rel=1e-6, abs=1e-9)


def test_milp_agrees_with_linprog_milp(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=7, n_agents=10)
    lp = build_program(CASE_A_P, pis, np.ones(len(pis)), ProgramOptions(milp=True))
    values, info = HighsSession().solve(lp, agents=10)
    assert info.method == "milp" and info.status == "optimal" and values is not None
    assert info.mip_gap is not None and info.mip_gap <= 1e-4
    assert info.objective == pytest.approx(linprog_objective(lp), rel=1e-4, abs=1e-9)


def test_hand_solved_single_agent() -> None:
    # pi = (stay, switch): both states lead to s1. Minimising R_1 + R_2 subject to
    # V1 - V2 >= beta and 0 <= R = (I - gamma P^pi) V <= 1 gives V = (10, 9) beta at
    # gamma = 0.9, i.e. R = (beta, 0); the objective is 1/2 (R1 + R2) - beta = -beta / 2.
    beta = 0.02
    det = JointIRLDetector.paper(beta=beta, gamma=0.9).fit(STAY_SWITCH, np.array([[0, 1]]))
    np.testing.assert_allclose(det.rewards_[0], [beta, 0.0], atol=1e-9)
    np.testing.assert_allclose(det.r0_, [beta, 0.0], atol=1e-9)
    assert det.solve_.objective == pytest.approx(-beta / 2, abs=1e-9)
    assert det.scores_[0] == pytest.approx(0.0, abs=1e-9) and det.slack_[0] == 0.0


def test_lemma_iii_1_two_state_sign_class(rng: np.random.Generator) -> None:
    # Lemma III.1: every reward optimised by pi is alpha 1 - (I - gamma P^pi) [0, Delta]^T with
    # Delta = V(s1) - V(s2) of one sign; the learned reward must lie in the true reward's class.
    gamma, checked = 0.9, 0
    for _ in range(40):
        P = rng.random((3, 2, 2))
        P /= P.sum(axis=2, keepdims=True)
        R_true = rng.random(2)
        pi, V_true = policy_iteration(P, R_true, gamma)
        det = JointIRLDetector.paper(gamma=gamma, beta=0.001).fit(P, pi[None, :])
        if det.slack_[0] > 0:
            continue  # only trivial rewards make pi optimal here (the lemma's case 2)
        R = det.rewards_[0]
        V = policy_evaluation(P, pi, R, gamma)
        delta = V[0] - V[1]
        Ppi = P[pi, np.arange(2)]
        alpha = R + (np.eye(2) - gamma * Ppi) @ np.array([0.0, delta])
        assert alpha[0] == pytest.approx(alpha[1], abs=1e-9)  # the closed form
        assert np.sign(delta) == np.sign(V_true[0] - V_true[1]) != 0
        checked += 1
    assert checked >= 20


def test_example_iii_1_only_trivial_rewards() -> None:
    # policy "switch" in both states: the margins read V2 - V1 >= beta and V1 - V2 >= beta
    pis = np.array([[1, 1]])
    with pytest.raises(SolveFailedError) as err:
        JointIRLDetector.paper(formulation=Formulation(elastic=False)).fit(STAY_SWITCH, pis)
    assert err.value.solve.status in ("infeasible", "infeasible_or_unbounded")
    det = JointIRLDetector.paper(beta=0.05).fit(STAY_SWITCH, pis)
    assert det.slack_[0] == pytest.approx(0.05, rel=1e-6)  # V1 = V2 and the slack pays beta
    assert np.ptp(det.rewards_[0]) == pytest.approx(0.0, abs=1e-9)  # a trivial reward


def test_the_bellman_bound_rows_are_v_minus_gamma_p_v_on_the_nonzeros(
    rng: np.random.Generator,
) -> None:
    from scipy import sparse

    from solver.layout import Entries, VariableLayout
    from solver.program import _bellman_bound

    m, n, gamma = 3, 7, 0.9
    P = rng.random((m, n, n)) * (rng.random((m, n, n)) < 0.4)  # many exact zeros
    P[:, :, 0] += 1e-3  # every row sums to more than 0
    P /= P.sum(axis=2, keepdims=True)
    layout = VariableLayout(
        n=n,
        K=1,
        entries=Entries.from_visited(np.ones((1, n), bool)),
        z_per_entry=True,
        n_costs=0,
        n_dwell=n,
    )
    states, actions = rng.integers(0, n, 40), rng.integers(0, m, 40)
    W = layout.start("W")
    r, c, v = _bellman_bound(P, states, actions, lambda rows, s2: W + s2, layout, gamma)
    got = sparse.coo_array((v, (r, c)), shape=(40, layout.n_cols)).toarray()
    want = -gamma * P[actions, states, :]
    want[np.arange(40), states] += 1.0
    np.testing.assert_array_equal(got[:, W : W + n], want)
    np.testing.assert_array_equal(got[np.arange(40), layout.start("R0") + states], -1.0)
    assert np.count_nonzero(v) == v.size  # no stored zeros


@pytest.mark.parametrize(
    "opts",
    [
        ProgramOptions(form="partial", distance="linf", unvisited="all", action_cost=True),
        ProgramOptions(form="partial", distance="linf", unvisited="mean", action_cost=True),
        ProgramOptions(form="partial", distance="l1", unvisited="free"),
        ProgramOptions(form="partial", distance="linf", unvisited="mean", drop_uninformative=False),
        ProgramOptions(form="full", distance="l1", action_cost=True, dwell_weight=10.0),
    ],
    ids=["all-costs", "mean-costs", "l1-free", "mean-keep-all", "full-dwell"],
)
def test_the_row_frames_are_the_families_without_their_entries(
    rng: np.random.Generator, opts: ProgramOptions
) -> None:
    """The sizes, bounds, block offsets and number of entries a program knows before its
    entries are made (``row_frames``) are those of its families' entries."""
    from solver.program import row_frames

    P = random_model(rng, 4, 7)
    P[1, 2] = P[0, 2]  # a pair of equal transition rows: uninformative optimality rows
    P[2, 3, 3] = 0.0  # a state its action leaves for sure (V(s) an entry of its own)
    P[2, 3] /= P[2, 3].sum()
    visit = 1.1 if opts.form == "full" else 0.5
    pis, _ = partial_agents(rng, P, 12, n_anomalous=3, visit_prob=visit)
    d = np.full(7, 1 / 7) if opts.dwell_weight > 0 else None
    lp = build_program(P, pis, np.ones(len(pis)), opts, d)
    frames, dropped = row_frames(P, pis, lp.layout, opts, d is not None)
    assert list(frames) == list(lp.families) and dropped == lp.dropped_rows
    for name, make in lp.families.items():
        blk, fr = make(), frames[name]
        np.testing.assert_array_equal(blk.lower, fr.lower)
        np.testing.assert_array_equal(blk.upper, fr.upper)
        np.testing.assert_array_equal(blk.block_starts, fr.block_starts)
        assert blk.vals.size == fr.nonzeros, name
        rows, cols, vals = lp.family_entries(name)
        assert rows.min() >= lp.rows.slice(name).start and rows.max() < lp.rows.slice(name).stop
    assert lp.A.nnz == lp.size()["nonzeros"] == lp.entries[2].size  # no entry twice
    assert lp.A.shape == (lp.row_lower.size, lp.layout.n_cols)
