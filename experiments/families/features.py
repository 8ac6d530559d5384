"""Screen the chi-square score's features on kept recordings, without a solve.

``python3 -m experiments.families.features --cells DIR/cells.jsonl --recordings REC`` reads the
cells a ``tas reproduce families --recordings REC --out DIR`` run scored, counts every cell's
drivers on the default states (``detection.defaults.DEFAULT_PIPELINE``), scores each candidate
feature set with the robust chi-square of ``solver.occupancy`` and its automatic threshold, and
prints each family's mean ROC AUC / F1 per candidate beside the stored rows of the benchmark's
own methods, then which candidate leave one family out picks. The candidates are built from the
same counts the detector sees: the headway quantiles while following
(``solver.occupancy.headway_quantile``), the share of samples accelerating or braking (also
split into accelerating and braking, and into following and free driving), and the share
changing lane; the threshold rules beside the default's are in ``CANDIDATES``.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.metrics import f1, roc_auc
from solver.occupancy import (
    headway_quantile,
    log_headway,
    marginals,
    occupancy_features,
    robust_chi2,
)
from solver.thresholds import chi2_law, majority_cut, threshold_chi2

FloatArray = NDArray[np.float64]
COLUMNS = (
    "headway q10",
    "headway median",
    "accelerating or braking",
    "lane change",
    "accelerating",
    "braking",
    "accelerating or braking while following",
    "accelerating or braking while free",
)
# name -> (the COLUMNS it reads, the threshold rule: "default" is threshold_chi2 itself, the
# larger of the chi-square law's 95 % quantile (scaled to the drivers' median d2) and the
# majority's cut of d2^(1/3); "law Q" the law's quantile Q alone; "log cut" the majority's cut
# of log d2 with the law; "cut" the cut of d2^(1/3) alone; "mixture": where a two-component
# Gaussian mixture on d2^(1/3) puts the upper component first, with the law; "law at q25": the
# law's 95 % quantile scaled at the 25th percentile of d2 instead of the median, with the cut)
CANDIDATES: dict[str, tuple[tuple[int, ...], str]] = {
    "q10 + accel (default)": ((0, 2), "default"),
    "linear q10 + accel": ((0, 2), "default"),
    "q10 + accel, law 0.95": ((0, 2), "law 0.95"),
    "q10 + accel, law 0.975": ((0, 2), "law 0.975"),
    "q10 + accel, law 0.99": ((0, 2), "law 0.99"),
    "q10 + accel, log cut": ((0, 2), "log cut"),
    "q10 + accel, cut": ((0, 2), "cut"),
    "q10": ((0,), "default"),
    "accel": ((2,), "default"),
    "q10 + accel + lane": ((0, 2, 3), "default"),
    "q10 + median + accel": ((0, 1, 2), "default"),
    "q10 + accel, mixture": ((0, 2), "mixture"),
    "q10 + accel, law at q25": ((0, 2), "law at q25"),
    "q10 + accelerating + braking": ((0, 4, 5), "default"),
    "q10 + accel following + accel free": ((0, 6, 7), "default"),
}
LINEAR = "linear"  # a candidate named so compares the headway in seconds, not its logarithm
STORED = ("IRL default", "IRL regret", "IsolationForest")


def columns(counts: FloatArray, disc: Any) -> FloatArray:
    """(N, 4) the ``COLUMNS`` of every driver from counts (N, n, m) on ``disc``'s states: the
    default's two features (``occupancy_features``) and two more from the same marginals."""
    default = occupancy_features(counts, disc).X  # headway q10, accelerating or braking
    follow, acts = marginals(counts, disc)
    total = np.maximum(acts.sum(axis=(1, 2)), 1.0)
    lane = acts[:, 1].sum(axis=1) / total
    q50 = headway_quantile(follow, disc.gap_cuts, 0.5)
    by_accel = acts.sum(axis=1)  # (N, acceleration bins)
    mid = disc.n_accel_bins // 2
    braking, accelerating = by_accel[:, :mid].sum(axis=1), by_accel[:, mid + 1 :].sum(axis=1)
    n_v, n_dv, n_g = disc.shape
    Q = np.asarray(counts, dtype=np.float64).reshape(counts.shape[0], n_v * n_dv, n_g, -1)
    by_gap = Q.sum(axis=1).reshape(counts.shape[0], n_g, 2, disc.n_accel_bins).sum(axis=2)

    def changing(part: FloatArray) -> FloatArray:  # (N, acceleration bins) -> share off the middle
        n = part.sum(axis=1)
        share = 1.0 - part[:, mid] / np.maximum(n, 1.0)
        return np.where(n > 0, share, np.median(share[n > 0]) if (n > 0).any() else 0.0)

    return np.column_stack(
        [
            default[:, 0],
            q50,
            default[:, 1],
            lane,
            accelerating / total,
            braking / total,
            changing(by_gap[:, :-1].sum(axis=1)),
            changing(by_gap[:, -1]),
        ]
    )


def cell_columns(key: str, recordings: Path) -> tuple[list[str], FloatArray]:
    """The drivers (as the benchmark scores them) and their ``columns``, from the kept recording."""
    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import agent_counts
    from detection.tracks import tracks_from_observations
    from experiments.families.benchmark import MIN_SAMPLES, Cell, recorded
    from experiments.families.data import all_families, quick_families

    fam, seed, rate = key.split("|")
    family = next(f for f in all_families() + quick_families() if f.name == fam)
    obs, _ = recorded(Cell(family, int(seed), float(rate)), recordings)
    tracks = [t for t in tracks_from_observations(obs) if len(t) >= MIN_SAMPLES]
    data = agent_counts(tracks, DEFAULT_PIPELINE)
    pos = {a: k for k, a in enumerate(data.agent_ids)}
    cols = columns(data.Q.astype(np.float64), DEFAULT_PIPELINE.disc)
    rows = [pos.get(t.agent_id, -1) for t in tracks]  # -1: not scored, reads as the median
    X = np.array([cols[r] if r >= 0 else np.median(cols, axis=0) for r in rows])
    return [t.agent_id for t in tracks], X


LOG_COLUMNS = (0, 1)  # the headway quantiles, compared on a log scale as the default does


def score(X: FloatArray, rule: str, log_cols: tuple[int, ...] = ()) -> tuple[FloatArray, float]:
    """The robust chi-square of the rows of X (the columns ``log_cols`` of X on a log scale)
    and its threshold by ``rule`` (``CANDIDATES``)."""
    X = np.array(X, dtype=np.float64, copy=True)
    X[:, list(log_cols)] = log_headway(X[:, list(log_cols)])
    fit = robust_chi2(X)
    d2 = fit.d2
    if rule == "default" or fit.dof == 0:
        return d2, threshold_chi2(d2, fit.dof)
    r = np.cbrt(d2)
    if rule == "cut":
        return d2, float(majority_cut(r, r)) ** 3
    if rule == "law at q25":
        from scipy.stats import chi2

        scale = float(np.quantile(d2, 0.25)) / float(chi2.ppf(0.25, fit.dof))
        law = float(chi2.ppf(0.95, fit.dof)) * scale
        return d2, max(law, float(majority_cut(r, r)) ** 3)
    if rule == "mixture":
        return d2, max(chi2_law(d2, fit.dof, 0.95), _mixture_cut(r) ** 3)
    law = chi2_law(d2, fit.dof, 0.95 if rule == "log cut" else float(rule.split()[1]))
    if rule == "log cut":
        log_d2 = np.log(d2 + 1e-9)
        return d2, max(law, float(np.exp(majority_cut(log_d2, log_d2))))
    return d2, law


def _mixture_cut(r: FloatArray) -> float:
    """The smallest r above the lower component's mean where a two-component Gaussian mixture
    on r gives the upper component the larger posterior (inf where it never does)."""
    import warnings

    from sklearn.mixture import GaussianMixture

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a degenerate component on tied scores is reported
        g = GaussianMixture(2, random_state=0, n_init=3).fit(r.reshape(-1, 1))
    means = g.means_.ravel()
    hi = int(np.argmax(means))
    grid = np.linspace(float(r.min()), float(r.max()), 2000)
    upper = (g.predict_proba(grid.reshape(-1, 1))[:, hi] > 0.5) & (grid > means[1 - hi])
    return float(grid[upper][0]) if upper.any() else float("inf")


def screen(cells: Path, recordings: Path) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """candidate or stored method -> family -> [(AUC, F1) per cell]."""
    out: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    latest = {}
    for line in cells.read_text(encoding="utf-8").splitlines():
        r = json.loads(line)
        latest[r["key"]] = r
    for key, r in latest.items():
        rows = {x["method"]: x for x in r["rows"]}
        first = next(iter(rows.values()))
        y = np.asarray(first["y"], dtype=np.int64)
        if y.sum() in (0, y.size):
            continue
        fam = first["family"]
        _, X = cell_columns(key, recordings)
        for name, (cols, rule) in CANDIDATES.items():
            linear = name.startswith(LINEAR)
            logs = () if linear else tuple(k for k, c in enumerate(cols) if c in LOG_COLUMNS)
            d2, thr = score(X[:, list(cols)], rule, logs)
            out[name][fam].append((roc_auc(y, d2), f1(y, d2 > thr)))
        for m in STORED:
            if m in rows:
                out[m][fam].append((float(rows[m]["auc"] or 0.5), float(rows[m]["f1"])))
    return out


def report(res: dict[str, dict[str, list[tuple[float, float]]]]) -> str:
    """The per-family table (mean AUC / F1 over a family's cells) and leave one family out."""
    names = list(res)
    fams = sorted({f for d in res.values() for f in d})
    mean = {n: {f: np.mean(res[n][f], axis=0) for f in fams if res[n][f]} for n in names}
    lines = ["| family | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for f in fams:
        vals = [f"{mean[n][f][0]:.2f} / {mean[n][f][1]:.2f}" if f in mean[n] else "" for n in names]
        lines.append(f"| {f} | " + " | ".join(vals) + " |")
    means = [np.mean(list(mean[n].values()), axis=0) for n in names]
    lines.append("| mean | " + " | ".join(f"{m[0]:.2f} / {m[1]:.2f}" for m in means) + " |")
    lines.append("")
    lines.append(leave_one_family_out(mean, list(CANDIDATES), fams))
    return "\n".join(lines)


def leave_one_family_out(
    mean: dict[str, dict[str, Any]], candidates: list[str], fams: list[str]
) -> str:
    """Leave one family out on the mean (AUC, F1) per candidate and family: for each family the
    candidate with the best mean F1 over the others, its F1 there, and how often each is picked."""
    picks: dict[str, int] = defaultdict(int)
    held = []
    for f in fams:
        best = max(candidates, key=lambda n: np.mean([mean[n][g][1] for g in fams if g != f]))
        picks[best] += 1
        held.append(mean[best][f][1])
    return (
        f"leave one family out ({len(fams)} families): held-out F1 {np.mean(held):.2f}; "
        + ", ".join(f"{n} picked {k}x" for n, k in picks.items())
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python3 -m experiments.families.features", description=__doc__
    )
    p.add_argument("--cells", type=Path, required=True, help="a benchmark run's cells.jsonl")
    p.add_argument("--recordings", type=Path, required=True, help="its --recordings directory")
    args = p.parse_args(argv)
    print(report(screen(args.cells, args.recordings)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
