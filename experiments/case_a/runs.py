"""One randomised run of case study A: data, the joint IRL detector, every threshold rule.

A run is a pure function of its ``RunTask`` (the seed is derived from the task's
(seed, |M^c|, run) so results do not depend on ``--jobs`` or on the order of execution). Tasks
run in worker processes, so they carry only plain values and return a ``RunResult``.

Distances. The paper fixes the scale of rewards "without loss of generality" to the unit
interval and thresholds ``d(R_0, R_i) = ||R_0 - R_i||_1`` with eps in {0.01, 0.1, 0.5}. The learned
rewards here come at the scale the margin beta sets (R_0 spans a few hundredths with beta =
0.01), so the paper's eps is applied to the distance of the rewards rescaled so that R_0 spans
exactly [0, 1]: ``d_paper = ||R_0 - R_i||_1 / (max R_0 - min R_0)`` ("eps=..." rows). That is
n times the detector's normalised score (``scores_`` averages the L1 distance over the n
states), so paper eps e equals normalised eps e / n. The rows "normalised eps=..." threshold
``scores_`` with the paper's numbers as they stand, and "unscaled eps=..." the learned rewards'
L1 distance without any rescaling, to show why a scale is needed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.case_a.data import AgentData, generate_agents, paper_mdp
from experiments.case_a.metrics import oracle_policy_labels, score

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RunTask:
    """What one worker computes. ``kind``: "main" (every rule, + MILP when milp_time_limit_s > 0),
    "sensitivity" or "ablation" (LP, auto threshold and the paper's eps only)."""

    kind: str
    seed: int
    n_normal: int
    run: int
    gamma: float
    sigma: float
    lam: float
    eps: tuple[float, ...]
    milp_time_limit_s: float = 0.0
    config: str = "default"
    detector_kwargs: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class RunResult:
    """Scores per method name (accuracy, F1) and what the report needs besides.

    d_paper, scores, anomalous: (N,) per agent (empty when the fit failed); solve: dict per fit.
    """

    task: RunTask
    metrics: dict[str, tuple[float, float]]
    d_paper: FloatArray
    scores: FloatArray
    anomalous: BoolArray
    thresholds: dict[str, float] = field(default_factory=dict)
    solve: dict[str, dict[str, Any]] = field(default_factory=dict)
    rewards: FloatArray | None = None
    rewards_true: FloatArray | None = None
    r0: FloatArray | None = None
    flagged_auto: BoolArray | None = None


def task_rng(task: RunTask) -> np.random.Generator:
    """The task's generator: depends on (seed, |M^c|, run) only, not on gamma, sigma or method."""
    return np.random.default_rng(np.random.SeedSequence([task.seed, task.n_normal, task.run]))


def _fit(task: RunTask, data: AgentData, **overrides: Any) -> Any:
    from solver import PAPER, JointIRLDetector

    kwargs: dict[str, Any] = {
        **PAPER,
        "gamma": task.gamma,
        "lam": task.lam,
        "problem": "full",
        "threshold": "auto",
    }
    kwargs.update(dict(task.detector_kwargs))
    kwargs.update(overrides)
    return JointIRLDetector(**kwargs).fit(paper_mdp(), data.policies)


def raw_l1_distance(det: Any) -> FloatArray:
    """||R_0 - R_i||_1 of a fitted detector's rewards as learned. Shape (N,)."""
    d: FloatArray = np.abs(np.asarray(det.rewards_) - np.asarray(det.r0_)[None, :]).sum(axis=1)
    return d


def paper_distance(det: Any) -> FloatArray:
    """||R_0 - R_i||_1 after rescaling every reward so that R_0 spans [0, 1]. Shape (N,).

    Independent of the detector's ``normalize`` flag; a constant R_0 (range 0) is not rescaled.
    """
    r0 = np.asarray(det.r0_)
    scale = float(np.ptp(r0))
    return raw_l1_distance(det) / (scale if scale > 1e-12 else 1.0)


def _solve_dict(det: Any, started: float) -> dict[str, Any]:
    info: dict[str, Any] = det.solve_.to_dict()
    info["wall_seconds"] = time.perf_counter() - started
    info["positive_slack"] = int(np.sum(np.asarray(det.slack_) > 1e-9))
    return info


def _failed(task: RunTask, data: AgentData, err: Exception) -> RunResult:
    """A fit without a usable solution: recorded, and scored as "nobody flagged" (NC1)."""
    solve = getattr(err, "solve", None)
    info = solve.to_dict() if solve is not None else {"status": "error"}
    info["error"] = f"{type(err).__name__}: {err}"
    nobody = np.zeros(data.n_agents, dtype=np.int64)
    s = score(data.anomalous.astype(np.int64), nobody)
    names = ["auto"] + [f"eps={e:g}" for e in task.eps]
    return RunResult(
        task=task,
        metrics={name: (s.accuracy, s.f1) for name in names},
        d_paper=np.empty(0),
        scores=np.empty(0),
        anomalous=data.anomalous,
        solve={"lp": info},
    )


def run_task(task: RunTask) -> RunResult:
    """Generate the task's data set, fit, and score every threshold rule of its kind."""
    from solver import SolveFailedError
    from solver.thresholds import threshold_contamination

    data = generate_agents(task.n_normal, task_rng(task), gamma=task.gamma, sigma=task.sigma)
    y = data.anomalous.astype(np.int64)
    started = time.perf_counter()
    try:
        det = _fit(task, data)
    except SolveFailedError as err:
        return _failed(task, data, err)
    solve = {"lp": _solve_dict(det, started)}
    slack = np.asarray(det.slack_) > 1e-9
    solve["lp"]["positive_slack_normal"] = int(np.sum(slack & ~data.anomalous))
    ceiling = oracle_policy_labels(data.policies, y)
    solve["lp"]["auto_at_ceiling"] = bool(np.array_equal(np.asarray(det.labels_), ceiling))
    raw = paper_distance(det)
    scores = np.asarray(det.scores_, dtype=np.float64)
    metrics: dict[str, tuple[float, float]] = {}

    def put(name: str, labels: Any) -> None:
        s = score(y, np.asarray(labels, dtype=np.int64))
        metrics[name] = (s.accuracy, s.f1)

    put("auto", det.labels_)
    # an agent that needs margin slack is one no bounded reward explains: flag it as well
    put("auto or slack", (np.asarray(det.labels_) == 1) | slack)
    for e in task.eps:
        put(f"eps={e:g}", raw > e)
    thresholds = {"auto": float(det.threshold_)}
    put("oracle ceiling", ceiling)
    if task.kind == "main":
        unscaled = raw_l1_distance(det)
        for e in task.eps:
            put(f"normalised eps={e:g}", det.predict(e))
            put(f"unscaled eps={e:g}", unscaled > e)
        rate = float(data.anomalous.mean())
        thresholds["contamination"] = float(threshold_contamination(scores, rate))
        put("contamination", scores > thresholds["contamination"])
        if task.milp_time_limit_s > 0:
            _run_milp(task, data, put, solve, ceiling)
    return RunResult(
        task=task,
        metrics=metrics,
        d_paper=raw,
        scores=scores,
        anomalous=data.anomalous,
        thresholds=thresholds,
        solve=solve,
        rewards=np.asarray(det.rewards_, dtype=np.float64),
        rewards_true=data.rewards_true,
        r0=np.asarray(det.r0_, dtype=np.float64),
        flagged_auto=np.asarray(det.labels_) == 1,
    )


def milp_slack_penalty(lam: float) -> float:
    """The slack price of the solver before slack was measured in units of beta: 1000 per
    absolute unit, i.e. ``slack_penalty = 1000 beta / lam`` in today's units (cost rho lam / N
    per margin's worth). Explaining an anomalous agent by R_0 needs a slack of the order of
    beta, so at that price the exact MILP prefers slack to flagging (x_i = 0): the row
    "MILP, slack per absolute unit" shows what pricing slack per margin bought."""
    from solver import PAPER

    return 1000.0 * float(PAPER["beta"]) / lam


def _run_milp(
    task: RunTask, data: AgentData, put: Any, solve: dict[str, Any], ceiling: Any
) -> None:
    """The exact mixed-integer program (time-limited), thresholded by the automatic rule, with
    the detector's default slack penalty ("MILP") and with ``milp_slack_penalty`` ("MILP,
    strong slack")."""
    from solver import Formulation, SolveFailedError

    variants: tuple[tuple[str, str, dict[str, Any]], ...] = (
        ("milp", "MILP", {}),
        (
            "milp_strong",
            "MILP, slack per absolute unit",
            {"formulation": Formulation(slack_penalty=milp_slack_penalty(task.lam))},
        ),
    )
    for key, name, extra in variants:
        started = time.perf_counter()
        try:
            det = _fit(task, data, milp=True, time_limit_s=task.milp_time_limit_s, **extra)
        except SolveFailedError as err:
            info = err.solve.to_dict()
            info["error"] = str(err)
            solve[key] = info
            put(name, np.zeros(data.n_agents))
            put(f"{name} x", np.zeros(data.n_agents))
            continue
        solve[key] = _solve_dict(det, started)
        x = np.asarray(det.x_) > 0.5
        labels = np.asarray(det.labels_)
        solve[key]["x_agrees_with_auto"] = bool(np.array_equal(x, labels == 1))
        solve[key]["auto_at_ceiling"] = bool(np.array_equal(labels, ceiling))
        put(name, labels)
        put(f"{name} x", x)
