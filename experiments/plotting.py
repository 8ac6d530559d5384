"""Figures of the reproductions (matplotlib, Agg backend, PNG files).

Every function takes plain arrays, writes one PNG and returns its path; matplotlib is imported
inside so that importing the experiments package stays light.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _class_colors(k: int) -> list[Any]:
    """k distinguishable colours (tab20, then tab20b)."""
    plt = _pyplot()
    palette = list(plt.get_cmap("tab20").colors) + list(plt.get_cmap("tab20b").colors)
    return [palette[i % len(palette)] for i in range(k)]


def plot_equivalence_classes(
    rewards: FloatArray,
    codes: NDArray[np.int64],
    labels: dict[int, str],
    path: Path,
    *,
    slices: tuple[float, ...] = (0.0, 0.5, 1.0),
    title: str = "",
) -> Path:
    """Fig. 3: rewards (B, 4) coloured by optimal-policy class, sliced at R(s1) in ``slices``.

    ``codes`` (B,) is each reward's policy code; ``labels`` names a code (e.g. 'a1 a1 a3 a1').
    Each panel shows the rewards whose R(s1) equals the slice value, in (R(s2), R(s3), R(s4)).
    """
    plt = _pyplot()
    distinct = sorted(labels)
    colors = dict(zip(distinct, _class_colors(len(distinct)), strict=True))
    fig = plt.figure(figsize=(5.2 * len(slices) + 3.0, 5.2))
    for k, value in enumerate(slices):
        ax = fig.add_subplot(1, len(slices), k + 1, projection="3d")
        on = np.isclose(rewards[:, 0], value)
        for code in distinct:
            sel = on & (codes == code)
            if sel.any():
                r = rewards[sel]
                ax.scatter(r[:, 1], r[:, 2], r[:, 3], s=4, color=colors[code], depthshade=False)
        ax.set_xlabel("R(slow,fast)")
        ax.set_ylabel("R(fast,slow)")
        ax.set_zlabel("R(fast,fast)")
        ax.set_title(f"R(slow,slow) = {value:g}")
    handles = [
        plt.Line2D([], [], marker="o", linestyle="", color=colors[c], label=labels[c])
        for c in distinct
    ]
    fig.legend(handles=handles, loc="center right", fontsize=7, title="optimal policy")
    fig.suptitle(title)
    fig.subplots_adjust(right=0.86)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _projection_panel(
    ax: Any,
    rewards: FloatArray,
    flagged: NDArray[np.bool_],
    anomalous: NDArray[np.bool_],
    axes: tuple[int, int, int],
    star: FloatArray,
    star_label: str,
) -> None:
    """One 3-d panel: points by detected label (colour) and truth (marker), a star."""
    names = ("R(slow,slow)", "R(slow,fast)", "R(fast,slow)", "R(fast,fast)")
    for det, color in ((False, "tab:blue"), (True, "tab:red")):
        for truth, marker in ((False, "o"), (True, "^")):
            sel = (flagged == det) & (anomalous == truth)
            if not sel.any():
                continue
            pts, count = np.unique(np.round(rewards[sel], 6), axis=0, return_counts=True)
            label = f"{'flagged' if det else 'normal'}, true {'anomalous' if truth else 'normal'}"
            ax.scatter(
                *(pts[:, j] for j in axes),
                s=14 + 4 * count,
                color=color,
                marker=marker,
                alpha=0.7,
                depthshade=False,
                label=label,
            )
    ax.scatter(*(star[j] for j in axes), s=260, color="black", marker="*", label=star_label)
    ax.set_xlabel(names[axes[0]])
    ax.set_ylabel(names[axes[1]])
    ax.set_zlabel(names[axes[2]])


def plot_learned_rewards(
    rewards: FloatArray,
    r0: FloatArray,
    flagged: NDArray[np.bool_],
    anomalous: NDArray[np.bool_],
    path: Path,
    *,
    true_rewards: FloatArray | None = None,
    true_center: FloatArray | None = None,
    title: str = "",
) -> Path:
    """Fig. 4: rewards (N, 4) projected on (s2, s3, s1) and (s1, s3, s4).

    Bottom row (or the only row): the learned rewards with R_0 (black star); top row, when
    ``true_rewards`` is given: the true rewards with ``true_center`` as the star (the paper's
    Fig. 4 shows the true rewards). Colour: detected label (red flagged, blue normal); marker:
    ground truth (o normal, ^ anomalous); marker area grows with the agents at the same point.
    """
    plt = _pyplot()
    rows = [] if true_rewards is None else [(true_rewards, true_center, "normal mean", "true")]
    rows.append((rewards, r0, "R_0", "learned"))
    fig = plt.figure(figsize=(12, 5.5 * len(rows)))
    for i, (R, star, star_label, what) in enumerate(rows):
        for k, axes in enumerate(((1, 2, 0), (0, 2, 3))):
            ax = fig.add_subplot(len(rows), 2, 2 * i + k + 1, projection="3d")
            centre = np.zeros(4) if star is None else np.asarray(star, dtype=np.float64)
            _projection_panel(ax, R, flagged, anomalous, axes, centre, star_label)
            ax.set_title(f"{what} rewards")
            if k == 0:
                ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_score_histogram(
    scores: FloatArray,
    anomalous: NDArray[np.bool_],
    thresholds: dict[str, float],
    path: Path,
    *,
    xlabel: str = "normalised distance d(R_0, R_i)",
    title: str = "",
) -> Path:
    """Distances of normal and anomalous agents (pooled over runs) with threshold lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    hi = float(max(scores.max(), max(thresholds.values(), default=0.0))) * 1.05 + 1e-12
    lo = min(1e-3, 0.5 * hi)  # distances below this count as 0 (shared with R_0)
    bins = np.concatenate([[0.0], np.geomspace(lo, hi, 40)])  # 0 gets its own bin
    ax.hist(scores[~anomalous], bins=bins, alpha=0.6, color="tab:blue", label="true normal")
    ax.hist(scores[anomalous], bins=bins, alpha=0.6, color="tab:red", label="true anomalous")
    for (name, value), style in zip(thresholds.items(), ("--", ":", "-.", "-"), strict=False):
        ax.axvline(value, color="black", linestyle=style, label=name)
    ax.set_yscale("log")
    ax.set_xscale("symlog", linthresh=lo)
    ax.set_xlim(0.0, hi)
    ax.set_xlabel(xlabel + " (symlog)")
    ax.set_ylabel("agents")
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
