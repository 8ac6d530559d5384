"""Case study B output: table.md (the paper's Table II layout), results.json, Fig. 5-like PNGs."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Outcome:
    """One method on one selection."""

    profile: str
    method: str
    rate: float
    run: int
    accuracy: float
    f1: float


@dataclass(frozen=True)
class ScoreTrace:
    """Detection measures of one selection (pool order: normal agents first), for the figure."""

    profile: str
    rate: float
    run: int
    scores: NDArray[np.float64]  # (pool,)
    y: NDArray[np.int64]  # (pool,)
    threshold: float


def aggregate(outcomes: list[Outcome]) -> list[dict[str, Any]]:
    """results.json rows: mean accuracy / F1 per (profile, method, rate), and the rate average.

    The average row (``anomaly_rate`` null) is the mean of the per-rate means, as in Table II.
    """
    groups: dict[tuple[str, str, float], list[Outcome]] = defaultdict(list)
    for o in outcomes:
        groups[(o.profile, o.method, o.rate)].append(o)
    rows: list[dict[str, Any]] = []
    per_method: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for (profile, method, rate), os_ in groups.items():
        row = {
            "profile": profile,
            "method": method,
            "anomaly_rate": rate,
            "accuracy": round(float(np.mean([o.accuracy for o in os_])), 4),
            "f1": round(float(np.mean([o.f1 for o in os_])), 4),
            "f1_std": round(float(np.std([o.f1 for o in os_])), 4),
            "runs": len(os_),
        }
        rows.append(row)
        per_method[(profile, method)].append(row)
    for (profile, method), rs in per_method.items():
        rows.append(
            {
                "profile": profile,
                "method": method,
                "anomaly_rate": None,
                "accuracy": round(float(np.mean([r["accuracy"] for r in rs])), 4),
                "f1": round(float(np.mean([r["f1"] for r in rs])), 4),
                "runs": int(sum(r["runs"] for r in rs)),
            }
        )
    return rows


def _cell(rows: dict[tuple[str, float | None], dict[str, Any]], m: str, r: float | None) -> str:
    row = rows.get((m, r))
    return "-" if row is None else f"({row['accuracy']:.2f}, {row['f1']:.2f})"


def markdown_table(
    rows: list[dict[str, Any]], profile: str, methods: list[str], rates: list[float]
) -> str:
    """Rows r_a and the average, one column per method, cells (accuracy, F1)."""
    index = {(r["method"], r["anomaly_rate"]): r for r in rows if r["profile"] == profile}
    head = "| (accuracy, F1) | " + " | ".join(methods) + " |"
    sep = "|---|" + "---|" * len(methods)
    lines = [head, sep]
    for rate in [*rates, None]:
        name = "avg. rates" if rate is None else f"r_a = {rate:g}"
        lines.append(f"| {name} | " + " | ".join(_cell(index, m, rate) for m in methods) + " |")
    return "\n".join(lines)


def write_outputs(
    out: Path, rows: list[dict[str, Any]], tables: dict[str, str], header: str
) -> None:
    """table.md (one section per profile) and results.json."""
    out.mkdir(parents=True, exist_ok=True)
    parts = [header]
    for title, table in tables.items():
        parts += [f"## {title}", "", table, ""]
    (out / "table.md").write_text("\n".join(parts), encoding="utf-8")
    (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")


def figure(traces: list[ScoreTrace], path: Path, title: str) -> None:
    """Fig. 5-like: detection measure of every agent per rate, normal blue, anomalous red.

    Each dot is one agent of one selection (x = position in the pool, normal agents first);
    the large dots are the means over the selections at that position; the dashed line is the
    mean automatic threshold.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = sorted({t.rate for t in traces})
    fig, axes = plt.subplots(
        1, max(len(rates), 1), figsize=(4.0 * max(len(rates), 1), 3.4), sharey=True, squeeze=False
    )
    for ax, rate in zip(axes[0], rates, strict=False):
        ts = [t for t in traces if t.rate == rate]
        S = np.stack([t.scores for t in ts])  # (runs, pool)
        y = ts[0].y
        x = np.arange(S.shape[1])
        for cls, colour in ((0, "tab:blue"), (1, "tab:red")):
            cols = np.flatnonzero(y == cls)
            ax.scatter(
                np.repeat(x[cols][None], S.shape[0], 0).ravel(),
                S[:, cols].ravel(),
                s=6,
                c=colour,
                alpha=0.35,
                linewidths=0,
            )
            ax.scatter(
                x[cols],
                np.nanmean(S[:, cols], axis=0),
                s=22,
                c=colour,
                edgecolors="k",
                linewidths=0.4,
            )
        ax.axhline(float(np.mean([t.threshold for t in ts])), color="k", ls="--", lw=0.8)
        ax.set_title(f"r_a = {rate:g}")
        ax.set_xlabel("agent index in the pool")
    axes[0][0].set_ylabel("detection measure (the default's: regret)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
