"""Properties of fitted detectors: learned rewards explain the policies, merging is exact,
the MILP agrees with its relaxation where that is integral."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import CASE_A_P, case_a_agents, partial_agents, random_model

from solver import JointIRLDetector, policy_iteration
from solver.formulation import Formulation

UNMERGED = Formulation(merge_identical=False)


def assert_rewards_reproduce_policies(det: JointIRLDetector, P: np.ndarray, pis: np.ndarray) -> int:
    """Policy iteration on each zero-slack agent's learned reward gives back its policy on
    its visited states; returns how many agents were checked."""
    checked = 0
    for i in np.flatnonzero(det.slack_ <= 1e-9):
        vis = pis[i] >= 0
        pi, _ = policy_iteration(P, det.extended_rewards_[i], det.gamma)
        np.testing.assert_array_equal(pi[vis], pis[i, vis], err_msg=f"agent {i}")
        checked += 1
    return checked


def test_full_form_rewards_reproduce_policies(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=70)
    det = JointIRLDetector.paper().fit(CASE_A_P, pis)
    assert det.problem_ == "full"
    np.testing.assert_allclose(det.extended_rewards_, det.rewards_, atol=1e-7)
    assert assert_rewards_reproduce_policies(det, CASE_A_P, pis) >= 95
    assert np.ptp(det.r0_) > 1e-4  # R_0 is not constant


def test_partial_form_rewards_reproduce_policies(rng: np.random.Generator) -> None:
    P = random_model(rng, m=4, n=12)
    pis, _ = partial_agents(rng, P, 40, n_anomalous=8)
    det = JointIRLDetector.paper().fit(P, pis)
    assert det.problem_ == "partial" and det.distance_ == "linf"
    vis = pis >= 0
    # on visited states the extension is the learned reward; off them rewards_ is R_0
    np.testing.assert_allclose(det.extended_rewards_[vis], det.rewards_[vis], atol=1e-7)
    np.testing.assert_allclose(
        det.rewards_[~vis], np.broadcast_to(det.r0_, pis.shape)[~vis], atol=0
    )
    assert assert_rewards_reproduce_policies(det, P, pis) == 40
    union = vis.any(axis=0)
    assert np.ptp(det.r0_[union]) > 1e-4  # R_0 is not constant on the visited states
    np.testing.assert_allclose(det.r0_[~union], 0.0)


@pytest.mark.parametrize("milp", [False, True])
def test_merged_blocks_equal_unmerged(rng: np.random.Generator, milp: bool) -> None:
    n_agents = 30 if milp else 100
    pis, _ = case_a_agents(rng, n_normal=int(0.8 * n_agents), n_agents=n_agents)
    merged = JointIRLDetector.paper(milp=milp).fit(CASE_A_P, pis)
    plain = JointIRLDetector.paper(milp=milp, formulation=UNMERGED).fit(CASE_A_P, pis)
    assert merged.solve_.blocks < plain.solve_.blocks == n_agents
    assert merged.solve_.objective == pytest.approx(plain.solve_.objective, rel=1e-6, abs=1e-9)
    # identical agents get identical answers
    for key in np.unique(pis, axis=0):
        same = np.all(pis == key, axis=1)
        assert np.ptp(merged.scores_[same]) == 0.0


def test_sample_weight_equals_repetition(rng: np.random.Generator) -> None:
    P = random_model(rng, m=3, n=6)
    pis, _ = partial_agents(rng, P, 12, n_anomalous=3)
    reps = rng.integers(1, 4, size=12)
    weighted = JointIRLDetector.paper(formulation=UNMERGED).fit(P, pis, sample_weight=reps)
    repeated = JointIRLDetector.paper(formulation=UNMERGED).fit(P, np.repeat(pis, reps, axis=0))
    assert weighted.solve_.objective == pytest.approx(repeated.solve_.objective, rel=1e-6)


def test_milp_agrees_with_integral_relaxation(rng: np.random.Generator) -> None:
    # all agents share one policy: the relaxation's x is 0, hence integral
    pis = np.repeat(case_a_agents(rng, n_normal=1, n_agents=1)[0], 8, axis=0)
    lp = JointIRLDetector.paper().fit(CASE_A_P, pis)
    assert np.all(lp.x_ == 0.0)
    mip = JointIRLDetector.paper(milp=True).fit(CASE_A_P, pis)
    assert mip.solve_.method == "milp"
    assert mip.solve_.objective == pytest.approx(lp.solve_.objective, rel=1e-7, abs=1e-12)
    np.testing.assert_allclose(mip.r0_, lp.r0_, atol=1e-7)


def test_milp_is_bounded_by_relaxation(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=12, n_agents=16)
    lp = JointIRLDetector.paper().fit(CASE_A_P, pis)
    mip = JointIRLDetector.paper(milp=True).fit(CASE_A_P, pis)
    assert mip.solve_.status == "optimal"
    assert mip.solve_.objective >= lp.solve_.objective - 1e-9
    assert np.all(np.isclose(mip.x_, 0.0) | np.isclose(mip.x_, 1.0))
    # an agent the MILP calls normal (x = 0) has exactly R_0's reward
    normal = np.isclose(mip.x_, 0.0)
    np.testing.assert_allclose(
        mip.rewards_[normal], np.broadcast_to(mip.r0_, (16, 4))[normal], atol=1e-6
    )
