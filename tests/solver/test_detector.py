"""JointIRLDetector on the paper's case study A MDP: the estimator contract and basic detection."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import CASE_A_P, case_a_agents, partial_agents, random_model

from solver import PAPER, JointIRLDetector, SolveFailedError, SolveInfo, policy_iteration
from solver.formulation import Formulation
from solver.thresholds import Contamination, threshold_auto


def test_fit_sets_fitted_attributes(rng: np.random.Generator) -> None:
    pis, y = case_a_agents(rng, n_normal=80)
    det = JointIRLDetector.paper()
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
    det = JointIRLDetector.paper().fit(CASE_A_P, pis)
    # anomalies whose random reward yields the majority's policy are indistinguishable
    normal_pi = policy_iteration(CASE_A_P, np.array([0.1, 0.0, 0.2, 1.0]), 0.9)[0]
    distinguishable = ~np.all(pis == normal_pi, axis=1) | (y == 0)
    assert np.mean(det.labels_[distinguishable] == y[distinguishable]) >= 0.95


def test_predict_rethresholds(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=80)
    det = JointIRLDetector.paper().fit(CASE_A_P, pis)
    assert det.predict(eps=np.inf).sum() == 0
    np.testing.assert_array_equal(det.predict(eps=0.0), (det.scores_ > 0).astype(int))
    with pytest.raises(RuntimeError, match="fit"):
        JointIRLDetector.paper().predict()


def test_time_limited_lp_without_a_point_raises(rng: np.random.Generator) -> None:
    P = random_model(rng, m=6, n=27, k=4)
    pis, _ = partial_agents(rng, P, 100, n_anomalous=20)
    with pytest.raises(SolveFailedError) as err:
        JointIRLDetector.paper(solver="simplex", time_limit_s=0.005).fit(P, pis)
    assert err.value.solve.status == "time_limit" and err.value.solve.objective is None


def test_time_limited_milp_with_a_point_is_usable(rng: np.random.Generator) -> None:
    # 100 unmerged case-A agents: HiGHS finds a point in well under a second, but does not
    # close the gap in minutes (measured)
    pis, _ = case_a_agents(rng, n_normal=60)
    det = JointIRLDetector.paper(
        milp=True, time_limit_s=1.0, formulation=Formulation(merge_identical=False)
    ).fit(CASE_A_P, pis)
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
        ({"dwell_weight": -1.0}, "dwell_weight"),
        ({"score": "auc"}, "score"),
        ({"unvisited": "some"}, "unvisited"),
        ({"problem": "half"}, "problem"),
        ({"threshold": "eps"}, "threshold"),
        ({"threshold": -0.1}, "threshold"),
        ({"solver": "pdlp"}, "solver"),
        ({"time_limit_s": -1.0}, "time_limit_s"),
        ({"milp": "yes"}, "milp"),
        ({"action_cost": 1}, "action_cost"),
        ({"warm_start": None}, "warm_start"),
        ({"placement": "ray"}, "placement"),
        ({"formulation": {"elastic": False}}, "formulation"),
        ({"formulation": Formulation(beta_mode="free")}, "formulation.beta_mode"),
        ({"formulation": Formulation(beta_floor=-1.0)}, "formulation.beta_floor"),
        ({"formulation": Formulation(slack_penalty=0.0)}, "formulation.slack_penalty"),
        ({"formulation": Formulation(null_action=-1)}, "formulation.null_action"),
        ({"formulation": Formulation(elastic=0)}, "formulation.elastic"),  # type: ignore[arg-type]
        ({"formulation": Formulation(normalize="no")}, "formulation.normalize"),  # type: ignore[arg-type]
    ],
)
def test_bad_hyperparameters_name_the_field(kwargs: dict[str, object], field: str) -> None:
    pis = np.zeros((2, 4), dtype=np.int64)
    with pytest.raises(ValueError, match=field):
        JointIRLDetector(**kwargs).fit(CASE_A_P, pis)  # type: ignore[arg-type]


def test_the_bare_class_is_the_project_default_and_paper_the_papers() -> None:
    det, paper = JointIRLDetector(), JointIRLDetector.paper()
    assert (det.score, det.action_cost, det.beta, det.unvisited, det.dwell_weight) == (
        "chi2",
        True,
        0.01,
        "all",
        1000.0,
    )
    assert det.threshold == "auto" and det.formulation == Formulation()
    assert dict(PAPER) == {
        "score": "distance",
        "action_cost": False,
        "beta": 0.001,
        "unvisited": "mean",
        "dwell_weight": 0.0,
    }
    assert all(getattr(paper, k) == v for k, v in PAPER.items())
    # the preset holds only what differs; everything else is the bare class's
    same = {k: v for k, v in vars(det).items() if k not in PAPER and not k.startswith("_")}
    assert same == {
        k: v for k, v in vars(paper).items() if k not in PAPER and not k.startswith("_")
    }
    assert JointIRLDetector.paper(beta=0.01).beta == 0.01  # a setting given overrides the preset


def test_bad_inputs_name_the_field() -> None:
    good = np.zeros((3, 4), dtype=np.int64)
    with pytest.raises(ValueError, match="policies"):
        JointIRLDetector.paper().fit(CASE_A_P, np.zeros((3, 5), dtype=np.int64))
    with pytest.raises(ValueError, match="policies: agent 1 state 2"):
        bad = good.copy()
        bad[1, 2] = 4
        JointIRLDetector.paper().fit(CASE_A_P, bad)
    with pytest.raises(ValueError, match="policies"):
        JointIRLDetector.paper().fit(CASE_A_P, good.astype(float))
    with pytest.raises(ValueError, match="visited"):
        JointIRLDetector.paper().fit(CASE_A_P, good, visited=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="sample_weight"):
        JointIRLDetector.paper().fit(CASE_A_P, good, sample_weight=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="P"):
        JointIRLDetector.paper().fit(CASE_A_P[:, :, :3], good)
    partial = good.copy()
    partial[0, 0] = -1
    with pytest.raises(ValueError, match="problem"):
        JointIRLDetector.paper(problem="full").fit(CASE_A_P, partial)
    with pytest.raises(ValueError, match="no agent"):
        JointIRLDetector.paper().fit(CASE_A_P, np.full((2, 4), -1))


def test_agents_without_visits_get_r0_and_score_zero(rng: np.random.Generator) -> None:
    P = random_model(rng, m=3, n=6)
    pis, _ = partial_agents(rng, P, 10, n_anomalous=2)
    pis[4] = -1
    det = JointIRLDetector.paper().fit(P, pis)
    assert det.scores_[4] == 0.0 and det.labels_[4] == 0 and det.slack_[4] == 0.0
    np.testing.assert_array_equal(det.rewards_[4], det.r0_)


def test_visited_mask_overrides_policy_entries(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=8, n_agents=10)
    visited = np.ones_like(pis, dtype=bool)
    visited[:, 3] = False
    a = JointIRLDetector.paper().fit(CASE_A_P, pis, visited=visited)
    b = JointIRLDetector.paper().fit(CASE_A_P, np.where(visited, pis, -1))
    assert a.problem_ == "partial"
    assert a.solve_.objective == pytest.approx(b.solve_.objective, rel=1e-9)


def test_threshold_options(rng: np.random.Generator) -> None:
    pis, _ = case_a_agents(rng, n_normal=80)
    eps = JointIRLDetector.paper(threshold=0.3).fit(CASE_A_P, pis)
    assert eps.threshold_ == 0.3
    np.testing.assert_array_equal(eps.labels_, (eps.scores_ > 0.3).astype(int))
    cont = JointIRLDetector.paper(threshold=Contamination(0.1)).fit(CASE_A_P, pis)
    assert 0 < cont.labels_.sum() <= 10
    auto = JointIRLDetector.paper().fit(CASE_A_P, pis)
    assert auto.threshold_ == threshold_auto(auto.scores_)


def test_solving_prints_nothing_on_stdout(
    rng: np.random.Generator, capfd: pytest.CaptureFixture[str]
) -> None:
    # `tas detect --json` must print only JSON: HiGHS' banner and log stay off stdout
    pis, _ = case_a_agents(rng, n_normal=16, n_agents=20)
    JointIRLDetector.paper().fit(CASE_A_P, pis)
    JointIRLDetector.paper(milp=True, time_limit_s=2.0).fit(CASE_A_P, pis)
    JointIRLDetector.paper(warm_start=True, solver="simplex").fit(CASE_A_P, pis).fit(
        CASE_A_P, pis[2:]
    )
    out, _ = capfd.readouterr()
    assert out == ""
