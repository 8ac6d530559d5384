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
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing as mp
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.baselines import accel_of
from experiments.families.data import Family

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
    from detection.tracks import tracks_from_observations
    from experiments.families.benchmark import MIN_SAMPLES
    from experiments.families.data import record

    obs, labels = record(family, seed, rate)
    tracks = [t for t in tracks_from_observations(obs) if len(t) >= MIN_SAMPLES]
    X = np.array([features(t) for t in tracks], dtype=np.float64)
    y = np.array([int(labels.get(t.agent_id, False)) for t in tracks], dtype=np.int64)
    return X, y


def ceiling(X: NDArray[np.float64], y: NDArray[np.int64], seed: int) -> float:
    """5-fold cross-validated ROC AUC of a standardised logistic regression on the labels."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import StratifiedKFold, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from detection.metrics import roc_auc

    clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    folds = StratifiedKFold(5, shuffle=True, random_state=seed)
    p = cross_val_predict(clf, X, y, cv=folds, method="predict_proba")[:, 1]
    return roc_auc(y, p)


def main(argv: list[str] | None = None) -> int:
    from detection.metrics import roc_auc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.2)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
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
