"""JointIRLDetector on the paper's case study A MDP: the estimator contract and basic detection."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import CASE_A_P, case_a_agents

from solver import JointIRLDetector, SolveInfo, policy_iteration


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
