"""Are the benchmark's anomalies in the data at all? A supervised ceiling per family.

``python3 -m experiments.families.ceiling --seed 0 --rate 0.2`` records one cell of every
quick family (and the dense and sparse ring) and prints, per cell:

- the 5-fold cross-validated ROC AUC of a logistic regression *trained on the labels* over
  per-driver car-following features (``features``): not a detector (it sees the labels), the
  ceiling of what a detector on these quantities could reach;
- the ROC AUC of each feature alone, two-sided (max(AUC, 1 - AUC): the direction is not
  known to an unsupervised method), which says *which* quantity carries the anomaly.

Where the ceiling is high and the label-free detectors are near 0.5, the information is in the
recording and the detector's states or measure throw it away (docs/families.md, "Why the
dwelling regret falls short").

``python3 -m experiments.families.ceiling --cells OUT/cells.jsonl --recordings DIR`` reads every
cell a ``tas reproduce families --recordings DIR --out OUT`` run scored instead, and prints per
family (means over its cells) the ceiling beside the default's ROC AUC and F1 as the run stored
them, with the distances to the targets: AUC within 0.05 of the ceiling (and >= 0.90 where
the ceiling is >= 0.95), F1 >= 0.75.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.baselines import accel_of
from experiments.families.data import Family

DEFAULT_ROW = "IRL default"  # the benchmark's row of the project's default detector
FOLLOW_GAP_M = 150.0  # a leader nearer than this counts as followed
FEATURES = (
    "speed mean",
    "speed std",
    "|accel| mean",
    "accel std",
    "share following",
    "headway q10",
    "headway median",
    "gap q10",
    "gap median",
    "lane changes",
)


def cells() -> list[Family]:
    """The quick families plus the dense (160) and sparse (60) ring at 150 s."""
    from experiments.families.data import KINDS, quick_families

    extra = [Family("ring", k, 150.0, {"n": n}) for n in (160, 60) for k in KINDS]
    return quick_families() + extra


def features(tr: Any) -> list[float]:
    """Per driver: the quantities of ``FEATURES`` (headway and gap while following; a driver
    that never follows gets the top of the range, 10 s and ``FOLLOW_GAP_M``)."""
    v, g = tr.speed_mps, tr.gap_m
    following = np.isfinite(g) & (g < FOLLOW_GAP_M)
    thw = g[following] / np.maximum(v[following], 1.0)
    gap = g[following]
    acc = accel_of(tr)  # the recorded acceleration where there is one, as the baselines
    lanes = np.asarray(tr.lane)

    def q(x: NDArray[np.float64], p: float, empty: float) -> float:
        return float(np.quantile(x, p)) if x.size else empty

    return [
        float(v.mean()),
        float(v.std()),
        float(np.abs(acc).mean()),
        float(acc.std()),
        float(following.mean()),
        q(thw, 0.1, 10.0),
        q(thw, 0.5, 10.0),
        q(gap, 0.1, FOLLOW_GAP_M),
        q(gap, 0.5, FOLLOW_GAP_M),
        float(np.mean(lanes[1:] != lanes[:-1])) if lanes.size > 1 else 0.0,
    ]


def record_cell(
    family: Family, seed: int, rate: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Features (N, len(FEATURES)) and labels (N,) of one recording (a worker's entry point)."""
    from experiments.families.data import record

    return tracks_cell(*record(family, seed, rate))


def kept_run(cells_path: Path, recordings: Path, method: str = DEFAULT_ROW) -> str:
    """The per-family table of the module docstring for a kept benchmark run."""
    from experiments.families.benchmark import Cell, recorded
    from experiments.families.data import all_families, quick_families

    families = {f.name: f for f in all_families() + quick_families()}  # a --quick run too
    latest = {}
    for line in cells_path.read_text(encoding="utf-8").splitlines():
        r = json.loads(line)
        latest[r["key"]] = r
    per: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    for key, r in latest.items():
        rows = {x["method"]: x for x in r["rows"]}
        if method not in rows:
            continue
        fam, seed, rate = key.split("|")
        X, y = tracks_cell(*recorded(Cell(families[fam], int(seed), float(rate)), recordings))
        if y.sum() in (0, y.size):
            continue
        row = rows[method]
        per[fam].append((ceiling(X, y, int(seed)), float(row["auc"] or 0.5), float(row["f1"])))
    lines = [
        f"| family | cells | ceiling AUC | {method} AUC | AUC target | to go | F1 | to go (0.75) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    totals = []
    for fam in sorted(per):
        top, auc, f1 = np.mean(per[fam], axis=0)
        target = top - 0.05  # within 0.05 of the ceiling, so >= 0.90 wherever it is >= 0.95
        totals.append((top, auc, f1, max(target - auc, 0.0), max(0.75 - f1, 0.0)))
        lines.append(
            f"| {fam} | {len(per[fam])} | {top:.2f} | {auc:.2f} | {target:.2f} "
            f"| {max(target - auc, 0.0):.2f} | {f1:.2f} | {max(0.75 - f1, 0.0):.2f} |"
        )
    top, auc, f1, gap_auc, gap_f1 = np.mean(totals, axis=0)
    met = sum(1 for t in totals if t[3] == 0.0), sum(1 for t in totals if t[4] == 0.0)
    lines.append(f"| mean | | {top:.2f} | {auc:.2f} | | {gap_auc:.2f} | {f1:.2f} | {gap_f1:.2f} |")
    lines.append("")
    lines.append(f"AUC target met on {met[0]} of {len(totals)} families, F1 >= 0.75 on {met[1]}.")
    return "\n".join(lines)


def tracks_cell(
    obs: list[Any], labels: dict[str, bool]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Features (N, len(FEATURES)) and labels (N,) of the drivers the benchmark scores."""
    from detection.tracks import tracks_from_observations
    from experiments.families.benchmark import MIN_SAMPLES

    tracks = [t for t in tracks_from_observations(obs) if len(t) >= MIN_SAMPLES]
    X = np.array([features(t) for t in tracks], dtype=np.float64)
    y = np.array([int(labels.get(t.agent_id, False)) for t in tracks], dtype=np.int64)
    return X, y


def ceiling(X: NDArray[np.float64], y: NDArray[np.int64], seed: int) -> float:
    """5-fold cross-validated ROC AUC of a standardised logistic regression on the labels
    (fewer folds where the smaller class has fewer than 5 drivers)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import StratifiedKFold, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from detection.metrics import roc_auc

    clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    folds = StratifiedKFold(
        max(2, min(5, int(np.bincount(y).min()))), shuffle=True, random_state=seed
    )
    p = cross_val_predict(clf, X, y, cv=folds, method="predict_proba")[:, 1]
    return roc_auc(y, p)


def main(argv: list[str] | None = None) -> int:
    from detection.metrics import roc_auc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cells", type=Path, help="a kept run's cells.jsonl (with --recordings)")
    ap.add_argument("--recordings", type=Path, help="that run's --recordings directory")
    args = ap.parse_args(argv)
    if (args.cells is None) != (args.recordings is None):
        ap.error("--cells and --recordings go together")
    if args.cells is not None:
        print(kept_run(args.cells, args.recordings))
        return 0
    fams = cells()
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(args.jobs, mp_context=ctx, max_tasks_per_child=1) as ex:
        results = list(ex.map(record_cell, fams, [args.seed] * len(fams), [args.rate] * len(fams)))
    head = " | ".join(FEATURES)
    print(f"| family | drivers | ceiling (supervised) | {head} |")
    print("|---" * (3 + len(FEATURES)) + "|")
    for fam, (X, y) in zip(fams, results, strict=True):
        uni = [roc_auc(y, X[:, j]) for j in range(X.shape[1])]
        two = " | ".join(f"{max(a, 1 - a):.2f}" for a in uni)
        top = ceiling(X, y, args.seed)
        print(f"| {fam.name} | {y.size} ({int(y.sum())}) | {top:.2f} | {two} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
