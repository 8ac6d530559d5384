"""The figure of a detection (`tas detect --plot FILE.png`): scores and R_0 over the state grid.

Top: every agent's score, sorted, flagged agents in red, the threshold drawn. Bottom: R_0 as a
heatmap, one panel per speed bin, relative speed x gap inside a panel; axis labels in m/s and m
(or s for the time headway) come from the ``Discretization`` cuts; states nobody visited are
hatched (R_0 there is only bounded by the program, not seen in data).

matplotlib is optional (the ``experiments`` extra) and imported only when a figure is drawn;
``require_matplotlib`` raises an ImportError that names the missing package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.fitting import Detection
from detection.words import bin_ranges
from solver.discretize import Discretization

FloatArray = NDArray[np.float64]
INSTALL_HINT = "pip install 'traffic-anomaly-service[experiments]'"
MAX_NAMED = 40  # agents named on the score axis at most; more get a plain rank axis


def require_matplotlib() -> Any:
    """matplotlib.pyplot on the Agg backend; ImportError naming the package when missing."""
    try:
        import matplotlib
    except ImportError:
        msg = f"the figure needs matplotlib, which is not installed ({INSTALL_HINT})"
        raise ImportError(msg) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _scores_panel(
    ax: Any,
    ids: list[str],
    scores: FloatArray,
    threshold: float,
    flagged: NDArray[np.bool_],
    metric: str,
) -> None:
    order = np.argsort(-scores, kind="stable")
    x = np.arange(scores.size)
    colors = np.where(flagged[order], "tab:red", "tab:gray")
    ax.bar(x, scores[order], color=colors, width=0.85)
    ax.axhline(threshold, color="black", linestyle="--", linewidth=1.0)
    ax.text(
        x[-1] if x.size else 0,
        threshold,
        f" threshold {threshold:.3g}",
        va="bottom",
        ha="right",
        fontsize=8,
    )
    n_flag = int(flagged.sum())
    ax.set_title(f"{metric}: {n_flag} of {scores.size} agents flagged (red)", fontsize=10)
    ax.set_ylabel(metric.replace("_", " "))
    if scores.size <= MAX_NAMED:
        ax.set_xticks(x, [ids[i] for i in order], rotation=90, fontsize=7)
    else:
        ax.set_xlabel("agents by decreasing score")
    ax.set_xlim(-0.6, max(scores.size, 1) - 0.4)


def _r0_panels(
    fig: Any, axes: list[Any], r0: FloatArray, disc: Discretization, seen: NDArray[np.bool_]
) -> None:
    headway = disc.gap_mode == "headway"
    v_bins = bin_ranges(disc.speed_cuts_mps, "m/s")
    dv_bins = bin_ranges(disc.dv_cuts_mps, "m/s")
    g_bins = bin_ranges(disc.gap_cuts, "s" if headway else "m")
    shape = (len(v_bins), len(dv_bins), len(g_bins))
    grid, vis = r0.reshape(shape), seen.reshape(shape)
    lo, hi = float(r0.min()), float(r0.max())
    image = None
    for k, ax in enumerate(axes):
        image = ax.imshow(
            grid[k],
            cmap="viridis",
            vmin=lo,
            vmax=hi if hi > lo else lo + 1e-9,
            origin="lower",
            aspect="auto",
        )
        for i in range(shape[1]):
            for j in range(shape[2]):
                if not vis[k, i, j]:
                    ax.add_patch(_hatch(j, i))
                ax.text(
                    j,
                    i,
                    f"{grid[k, i, j]:.2g}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if grid[k, i, j] < (lo + hi) / 2 else "black",
                )
        ax.set_xticks(range(shape[2]), [t for t, _, _ in g_bins], fontsize=7)
        ax.set_xlabel("time headway" if headway else "gap to the leader")
        ax.set_yticks(range(shape[1]), [t for t, _, _ in dv_bins], fontsize=7)
        if k == 0:
            ax.set_ylabel("leader speed - own speed")
        ax.set_title(f"R_0, speed {v_bins[k][0]}", fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.9, label="R_0 (hatched: visited by nobody)")


def _hatch(j: int, i: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle(
        (j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", edgecolor="white", linewidth=0
    )


def plot_detection(
    path: str | Path,
    *,
    agent_ids: list[str],
    scores: FloatArray,
    threshold: float,
    flagged: NDArray[np.bool_],
    metric: str,
    r0: FloatArray,
    disc: Discretization,
    seen: NDArray[np.bool_],
) -> Path:
    """Write the PNG; scores and flagged (N,), r0 and seen (n,) (seen: visited by any agent)."""
    plt = require_matplotlib()
    n_v = len(disc.speed_cuts_mps) + 1
    fig = plt.figure(figsize=(max(9.0, 3.2 * n_v), 8.0), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[1.0, 1.1])
    _scores_panel(
        top.subplots(),
        agent_ids,
        np.asarray(scores, dtype=np.float64),
        float(threshold),
        np.asarray(flagged, dtype=bool),
        metric,
    )
    axes = list(np.atleast_1d(bottom.subplots(1, n_v, sharey=True)))
    _r0_panels(bottom, axes, np.asarray(r0, dtype=np.float64), disc, np.asarray(seen, bool))
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_result(det: Detection, path: str | Path) -> Path:
    """The figure of a `tas detect` result."""
    d = det.detector
    scores = np.asarray(d.scores_, dtype=np.float64)
    return plot_detection(
        path,
        agent_ids=det.agent_ids,
        scores=scores,
        threshold=float(d.threshold_),
        flagged=scores > float(d.threshold_),
        metric=det.metric,
        r0=np.asarray(d.reported_r0_, dtype=np.float64),
        disc=det.disc,
        seen=np.asarray(det.visited.any(axis=0), dtype=bool),
    )
