"""JointIRLDetector on the paper's case study A MDP: the estimator contract and basic detection."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import CASE_A_P, case_a_agents, partial_agents, random_model

from solver import JointIRLDetector, SolveFailedError, SolveInfo, policy_iteration


def test_fit_sets_fitted_attributes(rng: np.random.Generator) -> None:
    pis, y = case_a_agents(rng, n_normal=80)
    det = JointIRLDetector()
    assert det.fit(CASE_A_P, pis) is det
    N, n = pis.shape
    assert det.r0_.shape == (n,) and det.rewards_.shape == (N, n)
    assert det.scores_.shape == (N,) and det.labels_.shape == (N,) and det.slack_.shape == (N,)
    assert isinstance(det.solve_, SolveInfo) and det.solve_.status == "optimal"
    assert det.solve_.method == "lp" and det.solve_.agents == N
    solve = det.solve_.to_dict()
    for key in ("status", "seconds", "iterations", "warm_start", "method", "agents"):
        assert key in solve
    np.testing.assert_array_equal(det.labels_, (det.scores_ > det.threshold_).astype(int))


def test_detects_case_a_anomalies(rng: np.random.Generator) -> None:
    pis, y = case_a_agents(rng, n_normal=70)
    det = JointIRLDetector().fit(CASE_A_P, pis)
    # anomalies whose random reward yields the majority's policy are indistinguishable
    normal_pi = policy_iteration(CASE_A_P, np.array([0.1, 0.0, 0.2, 1.0]), 0.9)[0]
    distinguishable = ~np.all(pis == normal_pi, axis=1) | (y == 0)
    assert np.mean(det.labels_[distinguishable] == y[distinguishable]) >= 0.95


def test_predict_rethresholds(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=80)
    det = JointIRLDetector().fit(CASE_A_P, pis)
    assert det.predict(eps=np.inf).sum() == 0
    np.testing.assert_array_equal(det.predict(eps=0.0), (det.scores_ > 0).astype(int))
    with pytest.raises(RuntimeError, match="fit"):
        JointIRLDetector().predict()


def test_time_limited_lp_without_a_point_raises(rng: np.random.Generator) -> None:
    P = random_model(rng, m=6, n=27, k=4)
    pis, _ = partial_agents(rng, P, 100, n_anomalous=20)
    with pytest.raises(SolveFailedError) as err:
        JointIRLDetector(solver="simplex", time_limit_s=0.005).fit(P, pis)
    assert err.value.solve.status == "time_limit" and err.value.solve.objective is None


def test_time_limited_milp_with_a_point_is_usable(rng: np.random.Generator) -> None:
    # 100 unmerged case-A agents: HiGHS finds a point in well under a second, but does not
    # close the gap in minutes (measured)
    pis, _ = case_a_agents(rng, n_normal=60)
    det = JointIRLDetector(milp=True, time_limit_s=1.0, merge_identical=False).fit(CASE_A_P, pis)
    assert det.solve_.status == "time_limit" and det.solve_.method == "milp"
    assert det.solve_.mip_gap is not None and det.solve_.mip_gap > 0
    assert det.labels_.shape == (100,) and np.all(np.isfinite(det.scores_))
    assert np.all(np.isclose(det.x_, 0.0) | np.isclose(det.x_, 1.0))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gamma": 1.0}, "gamma"),
        ({"lam": 0.0}, "lam"),
        ({"beta": -1.0}, "beta"),
        ({"beta_mode": "free"}, "beta_mode"),
        ({"problem": "half"}, "problem"),
        ({"distance": "l2"}, "distance"),
        ({"threshold": "eps"}, "eps"),
        ({"threshold": "contamination"}, "contamination"),
        ({"solver": "pdlp"}, "solver"),
        ({"time_limit_s": -1.0}, "time_limit_s"),
    ],
)
def test_bad_hyperparameters_name_the_field(kwargs: dict[str, object], field: str) -> None:
    pis = np.zeros((2, 4), dtype=np.int64)
    with pytest.raises(ValueError, match=field):
        JointIRLDetector(**kwargs).fit(CASE_A_P, pis)  # type: ignore[arg-type]


def test_bad_inputs_name_the_field() -> None:
    good = np.zeros((3, 4), dtype=np.int64)
    with pytest.raises(ValueError, match="policies"):
        JointIRLDetector().fit(CASE_A_P, np.zeros((3, 5), dtype=np.int64))
    with pytest.raises(ValueError, match="policies: agent 1 state 2"):
        bad = good.copy()
        bad[1, 2] = 4
        JointIRLDetector().fit(CASE_A_P, bad)
    with pytest.raises(ValueError, match="policies"):
        JointIRLDetector().fit(CASE_A_P, good.astype(float))
    with pytest.raises(ValueError, match="visited"):
        JointIRLDetector().fit(CASE_A_P, good, visited=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="sample_weight"):
        JointIRLDetector().fit(CASE_A_P, good, sample_weight=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="P"):
        JointIRLDetector().fit(CASE_A_P[:, :, :3], good)
    partial = good.copy()
    partial[0, 0] = -1
    with pytest.raises(ValueError, match="problem"):
        JointIRLDetector(problem="full").fit(CASE_A_P, partial)
    with pytest.raises(ValueError, match="no agent"):
        JointIRLDetector().fit(CASE_A_P, np.full((2, 4), -1))


def test_agents_without_visits_get_r0_and_score_zero(rng: np.random.Generator) -> None:
    P = random_model(rng, m=3, n=6)
    pis, _ = partial_agents(rng, P, 10, n_anomalous=2)
    pis[4] = -1
    det = JointIRLDetector().fit(P, pis)
    assert det.scores_[4] == 0.0 and det.labels_[4] == 0 and det.slack_[4] == 0.0
    np.testing.assert_array_equal(det.rewards_[4], det.r0_)


def test_visited_mask_overrides_policy_entries(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=8, n_agents=10)
    visited = np.ones_like(pis, dtype=bool)
    visited[:, 3] = False
    a = JointIRLDetector().fit(CASE_A_P, pis, visited=visited)
    b = JointIRLDetector().fit(CASE_A_P, np.where(visited, pis, -1))
    assert a.problem_ == "partial"
    assert a.solve_.objective == pytest.approx(b.solve_.objective, rel=1e-9)


def test_threshold_options(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=80)
    eps = JointIRLDetector(threshold="eps", eps=0.3).fit(CASE_A_P, pis)
    assert eps.threshold_ == 0.3
    cont = JointIRLDetector(threshold="contamination", contamination=0.1).fit(CASE_A_P, pis)
    assert cont.labels_.sum() <= 10


def test_solving_prints_nothing_on_stdout(
    rng: np.random.Generator, capfd: pytest.CaptureFixture[str]
) -> None:
    # `tas detect --json` must print only JSON: HiGHS' banner and log stay off stdout
    pis, _ = case_a_agents(rng, n_normal=16, n_agents=20)
    JointIRLDetector().fit(CASE_A_P, pis)
    JointIRLDetector(milp=True, time_limit_s=2.0).fit(CASE_A_P, pis)
    JointIRLDetector(warm_start=True, solver="simplex").fit(CASE_A_P, pis).fit(CASE_A_P, pis[2:])
    out, _ = capfd.readouterr()
    assert out == ""
