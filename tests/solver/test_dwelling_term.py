"""The majority-dwelling term (``dwell_weight``): R_0 makes the majority's dwelling states the
best reachable ones.

Uses the "status quo" chain of test_action_costs: keep / up / down with a little noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import partial_agents, policy_counts, random_model
from test_action_costs import KEEP, chain

from solver import JointIRLDetector
from solver.detector import majority_dwelling
from solver.highs import HighsSession
from solver.mdp import optimal_value
from solver.program import ProgramOptions, build_program

REGRET = {"beta": 0.01, "action_cost": True, "score": "regret", "unvisited": "all"}


def same_policy_two_places() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """20 agents keeping in states 1-3; 14 settle in state 3, 6 in state 1."""
    n = 5
    pis = np.full((20, n), -1)
    pis[:, 1:4] = KEEP
    occ = np.zeros((20, n))
    occ[:14] = [0, 2, 3, 30, 0]
    occ[14:] = [0, 30, 3, 2, 0]
    truth = np.r_[np.zeros(14), np.ones(6)].astype(int)
    return chain(n), pis, occ, truth


def test_the_term_decides_which_group_r0_follows_where_policies_cannot() -> None:
    # identical policies: one block, the program sees one agent; only where they dwell differs
    P, pis, occ, truth = same_policy_two_places()
    plain = JointIRLDetector.paper(**REGRET).fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))
    assert plain.labels_.sum() == 0  # a flat R_0 explains both: nobody forgoes anything
    det = JointIRLDetector.paper(**REGRET, dwell_weight=300.0).fit(
        P, pis, counts=policy_counts(pis, occ, P.shape[0])
    )
    assert int(np.argmax(det.r0_)) == 3  # the majority's place is R_0's peak
    assert np.array_equal(det.labels_, truth)
    assert det.regret_[truth == 1].min() > det.regret_[truth == 0].max()


def test_a_given_dwelling_decides_who_is_ordinary_even_against_the_pools_majority() -> None:
    # the pool of the test above with the groups' sizes swapped: 6 settle in state 3, 14 in 1
    P, pis, occ, _ = same_policy_two_places()
    occ = occ[:, ::-1].copy()  # mirror the chain: the 14 now settle in state 1, the 6 in 3
    truth = np.r_[np.zeros(14), np.ones(6)].astype(int)  # by the pool alone the 6 stand out
    kw = {**REGRET, "dwell_weight": 300.0}
    own = JointIRLDetector.paper(**kw).fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))
    assert int(np.argmax(own.r0_)) == 1  # estimated from the pool: the larger group's place
    ref = np.array([0.0, 0.0, 1.0, 8.0, 1.0])  # ordinary traffic dwells in state 3 (not normalised)
    det = JointIRLDetector.paper(**kw).fit(
        P, pis, counts=policy_counts(pis, occ, P.shape[0]), dwelling=ref
    )
    assert det.dwelling_ == pytest.approx(ref / ref.sum())
    assert int(np.argmax(det.r0_)) == 3
    # the 14 settled away from it forgo reward (labels: the automatic threshold still takes the
    # anomalous to be a minority of the pool, so it flags nobody here)
    assert det.regret_[truth == 0].min() > det.regret_[truth == 1].max() + 0.1
    # without counts the term needs the dwelling; the regret still needs the counts
    JointIRLDetector.paper(**{**kw, "score": "distance"}).fit(P, pis, dwelling=ref)
    with pytest.raises(ValueError, match="counts: required"):
        JointIRLDetector.paper(**kw).fit(P, pis, dwelling=ref)
    for bad in (ref[:4], -ref, np.zeros(5), np.r_[ref[:4], np.nan]):
        with pytest.raises(ValueError, match="dwelling: expected 5"):
            JointIRLDetector.paper(**kw).fit(
                P, pis, counts=policy_counts(pis, occ, P.shape[0]), dwelling=bad
            )


def test_majority_dwelling_is_the_larger_clusters_median_share() -> None:
    occ = np.zeros((9, 4))
    occ[:5, 0] = 10.0  # five agents settle in state 0 ...
    occ[5:8, 2] = 50.0  # ... three, with many more samples, in state 2
    d = majority_dwelling(occ)  # the ninth agent has no samples and is ignored
    assert d == pytest.approx([1.0, 0.0, 0.0, 0.0])
    occ[:5, 1] = 10.0  # the majority splits its time between states 0 and 1
    assert majority_dwelling(occ) == pytest.approx([0.5, 0.5, 0.0, 0.0])
    assert majority_dwelling(np.zeros((3, 4))) == pytest.approx(np.full(4, 0.25))


def test_majority_dwelling_resists_a_tight_minority_the_coordinate_median_follows() -> None:
    # six agents spread over states 0-2, four settled in state 1 (40 %, as in case B)
    spread = [
        [0.5, 0.1, 0.4],
        [0.45, 0.25, 0.3],
        [0.2, 0.3, 0.5],
        [0.4, 0.35, 0.25],
        [0.3, 0.15, 0.55],
        [0.25, 0.3, 0.45],
    ]
    tight = [[0.05, 0.7, 0.25], [0.05, 0.75, 0.2], [0.1, 0.7, 0.2], [0.05, 0.72, 0.23]]
    occ = 100.0 * np.array(spread + tight)
    assert int(np.argmax(np.median(occ, axis=0))) == 1  # the median weighs the minority's most
    d = majority_dwelling(occ)
    assert int(np.argmax(d)) == 2 and d[1] < d[0]
    assert d == pytest.approx(np.median(np.array(spread), axis=0) / np.median(spread, 0).sum())


def test_w_bounds_the_optimal_value_of_r0_and_meets_it_where_the_majority_dwells() -> None:
    P, pis, occ, _ = same_policy_two_places()
    opts = ProgramOptions(
        beta=0.01,
        form="partial",
        distance="linf",
        unvisited="all",
        action_cost=True,
        null_action=KEEP,
        dwell_weight=300.0,
    )
    d = majority_dwelling(occ)
    lp = build_program(P, pis[:1], np.array([20.0]), opts, d)
    assert lp.rows.slice("dwelling").stop - lp.rows.slice("dwelling").start == 5 * 3
    values, info = HighsSession(warm=False).solve(lp, solver="simplex", time_limit_s=30, agents=20)
    assert values is not None and info.status == "optimal"
    lay = lp.layout
    W, r0, c = values[lay.slice("W")], values[lay.slice("R0")], values[lay.slice("c")]
    V = optimal_value(P, r0, opts.gamma, c)
    assert np.all(W >= V - 1e-7)
    assert W[d > 0] == pytest.approx(V[d > 0], abs=1e-6)
    with pytest.raises(ValueError, match="dwelling: required"):
        build_program(P, pis[:1], np.array([20.0]), opts)


def test_warm_start_with_the_term_reaches_the_cold_objective(rng: np.random.Generator) -> None:
    P = random_model(rng, m=4, n=12)
    pis, _ = partial_agents(rng, P, 50, n_anomalous=10, visit_prob=0.6)
    occ = np.where(pis >= 0, rng.integers(1, 30, size=pis.shape), 0).astype(float)
    kw = {**REGRET, "dwell_weight": 300.0, "solver": "simplex"}
    second = np.vstack([pis[3:45], pis[45:48]])
    occ2 = np.vstack([occ[3:45], occ[45:48]])
    cold = JointIRLDetector.paper(**kw).fit(
        P, second, counts=policy_counts(second, occ2, P.shape[0])
    )
    det = JointIRLDetector.paper(**kw, warm_start=True)
    det.fit(P, pis[:45], counts=policy_counts(pis[:45], occ[:45], P.shape[0]))
    det.fit(P, second, counts=policy_counts(second, occ2, P.shape[0]))
    assert det.solve_.status == "optimal" and det.solve_.warm_start is True
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)
    np.testing.assert_allclose(det.scores_, cold.scores_, atol=1e-5)


def test_dwell_weight_is_validated() -> None:
    P, pis, occ, _ = same_policy_two_places()
    with pytest.raises(ValueError, match="dwell_weight"):
        JointIRLDetector.paper(dwell_weight=-1.0).fit(
            P, pis, counts=policy_counts(pis, occ, P.shape[0])
        )
    with pytest.raises(ValueError, match="counts: required"):
        JointIRLDetector.paper(dwell_weight=1.0).fit(P, pis)
