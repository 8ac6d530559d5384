"""The four ways the printed formulation fails on data (solver.formulation's docstring), each
with a test that fails when its handling is switched off."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from solver_cases import CASE_A_P, case_a_agents, partial_agents, random_model

from solver import JointIRLDetector, SolveFailedError
from solver.formulation import Formulation

# the margin of the program as printed: a decision variable beta >= 0
PRINTED_MARGIN = Formulation(beta_mode="variable", beta_floor=0.0)
# case-A policies that a reward in [0, 1] makes optimal by a margin of at least 0.05
EXPLAINABLE = np.array([[0, 3, 2, 1], [2, 3, 0, 1], [3, 2, 1, 0], [0, 2, 2, 0], [1, 2, 3, 0]])
# case-A policy that no reward makes strictly optimal (the paper's Example III.1 situation)
UNEXPLAINABLE = np.array([1, 0, 3, 2])


@pytest.mark.parametrize("form", ["full", "partial"])
def test_variable_beta_needs_a_floor(rng: np.random.Generator, form: str) -> None:
    if form == "full":
        P = CASE_A_P
        pis, _ = case_a_agents(rng, n_normal=70)
    else:
        P = random_model(rng, m=4, n=12)
        pis, _ = partial_agents(rng, P, 40, n_anomalous=8)
    union = (pis >= 0).any(axis=0)
    printed = JointIRLDetector.paper(formulation=PRINTED_MARGIN).fit(P, pis)
    # the printed problem: beta = 0 and a constant R_0; nobody is flagged
    assert np.ptp(printed.r0_[union]) < 1e-9 and np.all(printed.beta_ < 1e-9)
    assert printed.labels_.sum() == 0
    fixed = JointIRLDetector.paper(formulation=Formulation(beta_mode="variable")).fit(P, pis)
    assert np.all(fixed.beta_[union] >= fixed.beta - 1e-12)
    assert np.ptp(fixed.r0_[union]) > 1e-4
    assert fixed.labels_.sum() > 0


def test_one_unexplainable_agent_does_not_take_the_answer_away(rng: np.random.Generator) -> None:
    pis = EXPLAINABLE[rng.choice(5, size=30, p=[0.8, 0.05, 0.05, 0.05, 0.05])]
    with_bad = np.vstack([pis, UNEXPLAINABLE])
    with pytest.raises(SolveFailedError) as err:
        JointIRLDetector.paper(formulation=Formulation(elastic=False)).fit(CASE_A_P, with_bad)
    assert err.value.solve.status in ("infeasible", "infeasible_or_unbounded")
    det = JointIRLDetector.paper().fit(CASE_A_P, with_bad)
    # no bounded reward gives it the margin beta: the slack is what the best reward misses by,
    # the same as when it is fitted alone
    alone_bad = JointIRLDetector.paper().fit(CASE_A_P, np.atleast_2d(UNEXPLAINABLE))
    assert det.slack_[-1] > 0.5 * det.beta
    assert det.slack_[-1] == pytest.approx(alone_bad.slack_[0], rel=1e-4)
    np.testing.assert_allclose(det.slack_[:-1], 0.0, atol=1e-12)
    # everybody else gets the answer they get without the unexplainable agent
    alone = JointIRLDetector.paper().fit(CASE_A_P, pis)
    np.testing.assert_allclose(det.r0_, alone.r0_, atol=1e-7)
    np.testing.assert_allclose(det.scores_[:-1], alone.scores_, atol=1e-6)


def duplicated_row_model() -> np.ndarray:
    """Case A with action 1 in state 0 moved onto action 0's transition row."""
    P = CASE_A_P.copy()
    P[1, 0] = P[0, 0]
    return P


def test_uninformative_rows_are_dropped() -> None:
    P = duplicated_row_model()
    pis = np.repeat(EXPLAINABLE[:3], [20, 5, 5], axis=0)  # all start with action 0, 2 or 3
    det = JointIRLDetector.paper().fit(P, pis)
    assert det.solve_.dropped_rows > 0
    np.testing.assert_allclose(det.slack_, 0.0, atol=1e-12)
    kept = JointIRLDetector.paper(formulation=Formulation(drop_uninformative=False)).fit(P, pis)
    uses_zero = pis[:, 0] == 0  # their row "0 >= beta_0" can only be met by slack
    assert np.all(kept.slack_[uses_zero] >= kept.beta - 1e-9)
    with pytest.raises(SolveFailedError):
        JointIRLDetector.paper(
            formulation=Formulation(drop_uninformative=False, elastic=False)
        ).fit(P, pis)


def test_uninformative_rows_collapse_a_variable_margin() -> None:
    P = duplicated_row_model()
    pis = np.repeat(EXPLAINABLE[:1], 10, axis=0)
    hard = replace(PRINTED_MARGIN, elastic=False)
    kept = JointIRLDetector.paper(formulation=replace(hard, drop_uninformative=False)).fit(P, pis)
    assert kept.beta_[0] == pytest.approx(0.0, abs=1e-12)
    dropped = JointIRLDetector.paper(formulation=hard).fit(P, pis)
    assert dropped.beta_[0] > 1e-6


def test_normalised_distances_do_not_move_with_beta(rng: np.random.Generator) -> None:
    pis = EXPLAINABLE[rng.choice(5, size=30, p=[0.8, 0.05, 0.05, 0.05, 0.05])]
    norm = [JointIRLDetector.paper(beta=b).fit(CASE_A_P, pis) for b in (0.001, 0.004)]
    raw = [
        JointIRLDetector.paper(beta=b, formulation=Formulation(normalize=False)).fit(CASE_A_P, pis)
        for b in (0.001, 0.004)
    ]
    assert norm[0].scores_.max() > 0.1
    np.testing.assert_allclose(norm[0].scores_, norm[1].scores_, atol=1e-6)
    np.testing.assert_array_equal(norm[0].predict(0.2), norm[1].predict(0.2))
    # the raw distance scales with the margin, so one eps flags different agents
    np.testing.assert_allclose(raw[1].scores_, 4 * raw[0].scores_, rtol=1e-5, atol=1e-9)
    assert raw[0].predict(0.01).sum() != raw[1].predict(0.01).sum()


@pytest.mark.parametrize("beta", [0.001, 0.01])
def test_milp_flags_rather_than_explains_by_slack(rng: np.random.Generator, beta: float) -> None:
    # Slack is priced in units of the margin: a penalty per absolute unit let the exact MILP
    # set x_i = 0 for every anomaly and pay a margin's worth of slack instead (flagging nobody).
    pis, _ = case_a_agents(rng, n_normal=24, n_agents=30)
    mip = JointIRLDetector.paper(milp=True, beta=beta, time_limit_s=30.0).fit(CASE_A_P, pis)
    values, counts = np.unique(pis, axis=0, return_counts=True)
    majority = np.all(pis == values[np.argmax(counts)], axis=1)
    assert np.all(mip.x_[~majority] > 0.5)  # every agent off the normal policy is flagged
    assert np.all(mip.x_[majority] < 0.5)
    assert np.all(mip.slack_[majority] == 0.0)
