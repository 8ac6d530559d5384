"""Case study A: the paper's MDP, data generation, equivalence classes, metrics, and `--quick`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from experiments.case_a.data import (
    NORMAL_MEAN,
    all_policies,
    batched_policy_iteration,
    equivalence_classes,
    generate_agents,
    paper_mdp,
    policy_codes,
    policy_label,
    reward_grid,
    sample_rewards,
)
from experiments.case_a.metrics import accuracy, f1_score, nc1, nc2, oracle_policy_labels
from experiments.case_a.report import average, sweep_threshold
from experiments.case_a.runs import RunResult, RunTask
from solver import policy_iteration


def test_paper_matrices_are_stochastic_and_as_printed() -> None:
    P = paper_mdp()
    assert P.shape == (4, 4, 4)
    assert np.all(P >= 0)
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    # spot checks against the printed matrices: P^{a3} row s1, P^{a4} row s4, P^{a2} row s2
    np.testing.assert_array_equal(P[2, 0], [0.01, 0.0, 0.98, 0.01])
    np.testing.assert_array_equal(P[3, 3], [0.01, 0.99, 0.0, 0.0])
    np.testing.assert_array_equal(P[1, 1], [0.01, 0.99, 0.0, 0.0])
    # no two actions share a transition row anywhere: every optimality row is informative
    for s in range(4):
        rows = {tuple(P[a, s]) for a in range(4)}
        assert len(rows) == 4


def test_batched_policy_iteration_matches_the_solver(rng: np.random.Generator) -> None:
    P = paper_mdp()
    grid = reward_grid(6)
    rewards = np.vstack([rng.uniform(size=(60, 4)), grid[rng.choice(grid.shape[0], 60)]])
    for gamma in (0.5, 0.9):
        pi, V = batched_policy_iteration(P, rewards, gamma)
        for k, R in enumerate(rewards):
            pi_ref, V_ref = policy_iteration(P, R, gamma)
            np.testing.assert_array_equal(pi[k], pi_ref)
            np.testing.assert_allclose(V[k], V_ref, rtol=1e-9, atol=1e-12)


def test_known_optimal_policy_for_a_hand_reward() -> None:
    # only (fast, fast) pays: in s4 keep everything (a1 stays with 0.99); in s2 change speed
    # (a3 reaches s4 with 0.98); in s3 change lane (a2 reaches s4 with 0.5)
    pi, _ = batched_policy_iteration(paper_mdp(), np.array([[0.0, 0.0, 0.0, 1.0]]), 0.9)
    assert pi[0, 3] == 0 and pi[0, 1] == 2 and pi[0, 2] == 1


def test_policy_codes_round_trip() -> None:
    every = all_policies(4, 4)
    np.testing.assert_array_equal(policy_codes(every, 4), np.arange(256))
    assert policy_label(int(policy_codes(np.array([[0, 0, 2, 0]]), 4)[0])) == "a1 a1 a3 a1"


def test_equivalence_classes_on_a_coarse_grid_are_deterministic_and_sensible() -> None:
    grid = reward_grid(6)
    assert grid.shape == (6**4 - 6, 4)  # the 6 constant rewards are trivial and left out
    first, second = equivalence_classes(grid, 0.9), equivalence_classes(grid, 0.9)
    np.testing.assert_array_equal(first.codes, second.codes)
    # few of the 256 policies are optimal for some non-trivial reward (the paper's point)
    assert 2 <= first.n_classes_untied <= first.n_classes <= first.n_classes_with_ties < 256
    # every returned policy is among the policies optimal for some reward
    assert first.optimal_any[np.unique(first.codes)].all()
    # the grid holds ties (e.g. R(s1) = R(s2)), so counting every tied optimum adds policies
    assert first.tied.any() and first.n_classes_with_ties > first.n_classes


def test_sample_rewards_counts_and_mean(rng: np.random.Generator) -> None:
    rewards, mask = sample_rewards(70, rng, sigma=0.05)
    assert rewards.shape == (100, 4) and mask.sum() == 30
    assert mask[:70].sum() < 30  # shuffled: the anomalies are not all at the end
    np.testing.assert_allclose(rewards[~mask].mean(axis=0), NORMAL_MEAN, atol=0.03)
    assert np.all((rewards[mask] >= 0) & (rewards[mask] <= 1))
    with pytest.raises(ValueError, match="n_normal"):
        sample_rewards(0, rng, sigma=0.05)
    with pytest.raises(ValueError, match="sigma"):
        sample_rewards(50, rng, sigma=-1.0)


def test_generated_policies_are_optimal_for_the_true_rewards(rng: np.random.Generator) -> None:
    data = generate_agents(80, rng, gamma=0.9, sigma=0.05)
    pi, _ = batched_policy_iteration(paper_mdp(), data.rewards_true, 0.9)
    np.testing.assert_array_equal(data.policies, pi)
    # normal agents mostly share one policy; anomalous ones spread over several
    _, counts = np.unique(data.policies[~data.anomalous], axis=0, return_counts=True)
    assert counts.max() >= 0.5 * (~data.anomalous).sum()


def test_metrics_on_hand_cases() -> None:
    y = np.array([1, 1, 0, 0])
    assert accuracy(y, [1, 0, 1, 0]) == 0.5
    assert f1_score(y, [1, 0, 1, 0]) == pytest.approx(0.5)
    assert f1_score(y, [1, 1, 0, 0]) == 1.0
    assert f1_score(y, [1, 0, 0, 0]) == pytest.approx(2 / 3)  # precision 1, recall 1/2
    assert f1_score(y, nc1(4)) == 0.0  # nothing flagged
    assert f1_score(y, [0, 0, 1, 1]) == 0.0  # flags, none right
    # NC2 on 25 % anomalies: precision 0.25, recall 1 -> F1 = 0.4; accuracy 0.25
    y4 = np.array([1] + [0] * 3)
    assert f1_score(y4, nc2(4)) == pytest.approx(0.4) and accuracy(y4, nc2(4)) == 0.25
    with pytest.raises(ValueError, match="y_pred"):
        accuracy(y, [1, 0])
    with pytest.raises(ValueError, match="y_true"):
        f1_score([2, 0], [1, 0])


def test_oracle_ceiling_flags_only_policies_no_normal_agent_has() -> None:
    policies = np.array([[0, 0, 1, 0], [0, 0, 1, 0], [3, 3, 3, 3], [0, 0, 1, 0]])
    y = np.array([0, 0, 1, 1])  # the last anomaly copies the normal policy: undetectable
    np.testing.assert_array_equal(oracle_policy_labels(policies, y), [0, 0, 1, 0])


def _result(n_normal: int, run: int, acc: float, f1: float, raw: list[float]) -> RunResult:
    task = RunTask("main", 0, n_normal, run, 0.9, 0.05, 10.0, (0.1,))
    truth = np.array([d > 0.3 for d in raw])
    return RunResult(task, {"m": (acc, f1)}, np.array(raw), np.array(raw), truth)


def test_average_is_over_runs_then_settings_and_sweep_finds_the_separating_eps() -> None:
    results = [
        _result(90, 0, 1.0, 1.0, [0.0, 0.5]),
        _result(90, 1, 0.0, 0.0, [0.0, 0.5]),
        _result(60, 0, 1.0, 0.5, [0.2, 0.9]),
    ]
    avg = average(results, "m")
    assert avg.per_setting == {90: (0.5, 0.5), 60: (1.0, 0.5)}
    assert (avg.accuracy, avg.f1) == (0.75, 0.5) and avg.runs == 3
    lo, hi, best = sweep_threshold(results, np.array([0.0, 0.1, 0.25, 0.3, 0.6]), use="raw")
    assert (lo, hi) == (0.25, 0.3) and best.f1 == 1.0 and best.accuracy == 1.0


@pytest.mark.slow
def test_quick_reproduction_writes_valid_outputs(tmp_path: Path) -> None:
    from experiments.case_a import reproduce as case_a

    args = argparse.Namespace(
        runs=None, seed=0, out=str(tmp_path), quick=True, anomaly_profile="all", jobs=1
    )
    assert case_a.main(args) == 0
    table = (tmp_path / "table.md").read_text()
    for needle in (
        "| accuracy |",
        "| F1 |",
        "NC1",
        "NC2",
        "eps=0.1",
        "auto",
        "MILP",
        "Sensitivity",
        "Ablation",
        "Equivalence classes",
    ):
        assert needle in table
    rows = json.loads((tmp_path / "results.json").read_text())
    assert isinstance(rows, list) and rows
    methods = {r["method"] for r in rows}
    assert {"NC1", "NC2", "eps=0.01", "eps=0.1", "eps=0.5", "auto", "MILP"} <= methods
    for r in rows:
        assert 0.0 <= r["accuracy"] <= 1.0 and 0.0 <= r["f1"] <= 1.0
    nc = {r["method"]: r for r in rows if r["table"] == "table_i"}
    # the baselines follow from the anomaly rates 10..40 %: (0.75, 0) and (0.25, ~0.387)
    assert nc["NC1"]["accuracy"] == pytest.approx(0.75) and nc["NC1"]["f1"] == 0.0
    assert nc["NC2"]["accuracy"] == pytest.approx(0.25)
    assert nc["NC2"]["f1"] == pytest.approx(
        np.mean([2 * r / (1 + r) for r in (0.1, 0.2, 0.3, 0.4)])
    )
    # the detector must do far better than the baselines and never beat the policy-only oracle
    auto, ceiling = nc["auto"], nc["oracle ceiling"]
    assert auto["accuracy"] >= 0.9 and auto["f1"] >= 0.8
    milp = nc["MILP"]  # slack priced per margin: the exact MILP flags instead of paying slack
    assert milp["accuracy"] >= 0.9 and milp["f1"] >= 0.8
    assert auto["accuracy"] <= ceiling["accuracy"] + 1e-9 and auto["f1"] <= ceiling["f1"] + 1e-9
    for name in (
        "fig3_equivalence_classes.png",
        "fig4_learned_rewards.png",
        "scores_l1.png",
        "scores_normalised.png",
    ):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reproduce_rejects_a_non_positive_run_count(tmp_path: Path) -> None:
    from experiments.case_a import reproduce as case_a

    args = argparse.Namespace(
        runs=0, seed=0, out=str(tmp_path), quick=True, anomaly_profile="all", jobs=1
    )
    assert case_a.main(args) == 2
    assert not (tmp_path / "table.md").exists()
