"""Case study A's report: averages as in the paper, the markdown tables, results.json rows.

Averaging (the paper's Table I): a method's accuracy and F1 are averaged over the runs of each
|M^c| setting, then over the four settings.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from detection import metrics
from experiments.case_a.metrics import nc1, nc2, score
from experiments.case_a.runs import RunResult

# Table I of the paper (accuracy, F1), for side-by-side reading.
PAPER_TABLE_I: dict[str, tuple[float, float]] = {
    "NC1": (0.75, 0.0),
    "NC2": (0.25, 0.39),
    "eps=0.01": (0.84, 0.82),
    "eps=0.1": (0.95, 0.90),
    "eps=0.5": (0.93, 0.87),
}
TARGET = (0.95, 0.90)  # the paper's eps = 0.1 row: accuracy, F1


@dataclass(frozen=True)
class Averaged:
    """A method's paper-style average, and its per-setting means (|M^c| -> (accuracy, F1))."""

    method: str
    accuracy: float
    f1: float
    per_setting: dict[int, tuple[float, float]]
    runs: int


def average(results: Iterable[RunResult], method: str) -> Averaged:
    """Mean over runs per |M^c|, then mean over the settings."""
    by_setting: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for r in results:
        if method in r.metrics:
            by_setting[r.task.n_normal].append(r.metrics[method])
    if not by_setting:
        raise KeyError(f"no run has method {method!r}")
    per = {
        k: (float(np.mean([a for a, _ in v])), float(np.mean([f for _, f in v])))
        for k, v in sorted(by_setting.items(), reverse=True)
    }
    return Averaged(
        method=method,
        accuracy=float(np.mean([a for a, _ in per.values()])),
        f1=float(np.mean([f for _, f in per.values()])),
        per_setting=per,
        runs=sum(len(v) for v in by_setting.values()),
    )


def baselines(results: Sequence[RunResult]) -> list[Averaged]:
    """NC1 and NC2 scored on the same runs' ground truth."""
    out = []
    for name, rule in (("NC1", nc1), ("NC2", nc2)):
        fake = []
        for r in results:
            s = score(r.anomalous.astype(np.int64), rule(r.anomalous.size))
            fake.append(_with_metric(r, name, (s.accuracy, s.f1)))
        out.append(average(fake, name))
    return out


def _with_metric(r: RunResult, name: str, value: tuple[float, float]) -> RunResult:
    from dataclasses import replace

    return replace(r, metrics={**r.metrics, name: value})


def sweep_threshold(
    results: Sequence[RunResult], values: np.ndarray, *, use: str
) -> tuple[float, float, Averaged]:
    """The eps values (over ``values``) with the best paper-average F1, ties broken by accuracy,
    applied to d_paper (use="raw") or to the normalised scores (use="scores"): returns the
    smallest and largest such eps and the score. This looks at the ground truth: it is a
    ceiling for the fixed-eps rules, not a method."""
    scored_by_eps: list[tuple[tuple[float, float], float, Averaged]] = []
    runs = [(r, r.d_paper if use == "raw" else r.scores) for r in results]
    # every eps of a run in one call: (accuracy, F1) arrays over ``values``
    swept = [(r, _at_every_eps(r.anomalous, d, values)) for r, d in runs if d.size]
    for k, eps in enumerate(values):
        scored = [_with_metric(r, "sweep", (float(a[k]), float(f[k]))) for r, (a, f) in swept]
        avg = average(scored, "sweep")
        scored_by_eps.append(((round(avg.f1, 12), round(avg.accuracy, 12)), float(eps), avg))
    best_key = max(k for k, _, _ in scored_by_eps)
    best = [(e, a) for k, e, a in scored_by_eps if k == best_key]
    return best[0][0], best[-1][0], best[0][1]


def _at_every_eps(
    y: np.ndarray, d: np.ndarray, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy and F1 (each (len(values),)) of flagging ``d > eps`` for every eps."""
    flags = d[:, None] > values[None, :]  # (N, k)
    y = np.asarray(y, dtype=bool)
    return (flags == y[:, None]).mean(axis=0), metrics.f1_columns(y, flags)


def fmt(x: float) -> str:
    return f"{x:.3f}"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def table_i(columns: Sequence[Averaged], *, with_paper: bool = True) -> str:
    """The paper's Table I layout: one column per method, rows accuracy and F1 (+ the paper's)."""
    header = ["", *(c.method for c in columns)]
    rows: list[list[Any]] = [
        ["accuracy", *(fmt(c.accuracy) for c in columns)],
        ["F1", *(fmt(c.f1) for c in columns)],
    ]
    if with_paper:

        def paper(c: Averaged, k: int) -> str:
            v = PAPER_TABLE_I.get(c.method)
            return f"{v[k]:.2f}" if v else "-"

        rows.append(["paper accuracy", *(paper(c, 0) for c in columns)])
        rows.append(["paper F1", *(paper(c, 1) for c in columns)])
    return markdown_table(header, rows)


def per_setting_table(columns: Sequence[Averaged]) -> str:
    """Accuracy / F1 per |M^c| for each method."""
    settings = sorted(columns[0].per_setting, reverse=True)
    rows = []
    for k in settings:
        rows.append(
            [
                f"\\|M^c\\| = {k}",
                *(f"{fmt(c.per_setting[k][0])} / {fmt(c.per_setting[k][1])}" for c in columns),
            ]
        )
    return markdown_table(["accuracy / F1", *(c.method for c in columns)], rows)


def result_rows(columns: Sequence[Averaged], table: str, **extra: Any) -> list[dict[str, Any]]:
    """results.json rows: {"method", "accuracy", "f1"} plus the table's name and extras."""
    return [
        {
            "method": c.method,
            "accuracy": round(c.accuracy, 6),
            "f1": round(c.f1, 6),
            "table": table,
            "runs": c.runs,
            "per_setting": {
                str(k): {"accuracy": round(a, 6), "f1": round(f, 6)}
                for k, (a, f) in c.per_setting.items()
            },
            **extra,
        }
        for c in columns
    ]


def solve_summary(results: Sequence[RunResult], which: str) -> dict[str, Any]:
    """Statuses, time and MIP gaps of one kind of fit ("lp" or "milp") over the runs."""
    infos = [r.solve[which] for r in results if which in r.solve]
    if not infos:
        return {}
    statuses: dict[str, int] = defaultdict(int)
    for i in infos:
        statuses[str(i.get("status"))] += 1
    seconds = [float(i["wall_seconds"]) for i in infos if "wall_seconds" in i]
    gaps = [float(i["mip_gap"]) for i in infos if i.get("mip_gap") is not None]
    summary: dict[str, Any] = {
        "fits": len(infos),
        "statuses": dict(statuses),
        "mean_seconds": float(np.mean(seconds)) if seconds else None,
        "max_seconds": float(np.max(seconds)) if seconds else None,
        "max_mip_gap": float(np.max(gaps)) if gaps else None,
        "mean_mip_gap": float(np.mean(gaps)) if gaps else None,
        "positive_slack_agents": int(sum(int(i.get("positive_slack", 0)) for i in infos)),
        "positive_slack_normal_agents": int(
            sum(int(i.get("positive_slack_normal", 0)) for i in infos)
        ),
        "auto_at_ceiling_runs": int(sum(bool(i.get("auto_at_ceiling", False)) for i in infos)),
        "mean_blocks": float(np.mean([float(i.get("blocks", 0)) for i in infos])),
    }
    if any("x_agrees_with_auto" in i for i in infos):  # MILP fits only
        agree = sum(bool(i.get("x_agrees_with_auto", False)) for i in infos)
        summary["x_agrees_with_auto_runs"] = int(agree)
    return summary
