"""Detection metrics on scikit-learn: F1, accuracy, the best F1 over thresholds, ROC AUC.

The anomalous class (1, True) is the positive class everywhere. Labels and flags are 1-d arrays of
one entry per agent; scores are larger for more anomalous agents. The conventions, kept by every
caller (the reproductions, the benchmarks, ``tas detect --labels``):

- F1 is 0 when nothing is flagged, when no flag is right and when there are no agents (the
  convention that gives the all-normal baseline its 0 in the paper's Table I);
- a score of -inf or +inf ranks below or above every number (the families benchmark scores a
  driver the detector did not see with -inf); tied scores are flagged together;
- ROC AUC is NaN when one class is absent or a score is NaN (it is undefined there);
- the best F1 ranks a NaN score below every number, and NaN scores are not tied with one
  another (NaN != NaN): they are taken one at a time, in the order given.

scikit-learn validates every call (about a millisecond each): loops over many thresholds call
``f1_columns`` once instead of ``f1`` once per threshold.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import rankdata
from sklearn.metrics import (
    f1_score,
    precision_recall_curve,
    precision_recall_fscore_support,
    roc_auc_score,
)

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


def _flags(y: ArrayLike) -> BoolArray:
    return np.asarray(y, dtype=bool).reshape(-1)


def f1(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """F1 of the anomalous class; 0 when nothing is flagged, no flag is right or no agent."""
    y, p = _flags(y_true), _flags(y_pred)
    if y.size == 0:
        return 0.0
    return float(f1_score(y, p, zero_division=0))


def f1_columns(y_true: ArrayLike, flags: ArrayLike) -> FloatArray:
    """F1 of each column of ``flags`` (N, k) against ``y_true`` (N,), or against the same
    column of ``y_true`` (N, k): k flag sets in one call."""
    F = np.asarray(flags, dtype=bool)
    F = F.reshape(F.shape[0], -1)  # (N, k)
    Y = np.asarray(y_true, dtype=bool).reshape(F.shape[0], -1)  # (N, 1) or (N, k)
    if F.shape[0] == 0:
        return np.zeros(F.shape[1])
    Y = np.broadcast_to(Y, F.shape)
    if F.shape[1] == 1:  # one column reads as a binary target, not as k labels
        return np.array([f1(Y[:, 0], F[:, 0])])
    out = f1_score(Y.astype(np.int64), F.astype(np.int64), average=None, zero_division=0)
    return np.asarray(out, dtype=np.float64)


def accuracy_f1(y_true: ArrayLike, y_pred: ArrayLike) -> tuple[float, float]:
    """Accuracy (the share of agents labelled right; 0 without agents) and F1 (``f1``)."""
    y, p = _flags(y_true), _flags(y_pred)
    acc = float(np.mean(y == p)) if y.size else 0.0
    return acc, f1(y, p)


def _ordered(scores: ArrayLike) -> FloatArray:
    """Finite scores in the same order, ties kept: ranks of the numbers (+-inf included), then
    the NaNs below them, the first one highest."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    nan = np.isnan(s)
    out = np.empty(s.size)
    out[~nan] = rankdata(s[~nan])  # 1, 2, ... (ties share their mean rank)
    out[nan] = -np.arange(1.0, nan.sum() + 1.0)
    return out


def best_f1(y_true: ArrayLike, scores: ArrayLike) -> float:
    """The largest F1 over every threshold on ``scores`` (flag the agents at or above it): what
    the best label-free threshold rule could reach with this ranking, a ceiling, not a result.
    0 without anomalies."""
    y = _flags(y_true)
    if not y.any():
        return 0.0
    precision, recall, _ = precision_recall_curve(y, _ordered(scores))
    both = precision + recall
    f = np.divide(2.0 * precision * recall, both, out=np.zeros_like(both), where=both > 0)
    return float(f.max())


def roc_auc(y_true: ArrayLike, scores: ArrayLike) -> float:
    """Area under the ROC curve: the probability that a random anomalous agent scores above a
    random normal one (ties count half); NaN when one class is absent or a score is NaN."""
    y = _flags(y_true)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if y.all() or not y.any() or np.isnan(s).any():
        return float("nan")
    return float(roc_auc_score(y, _ordered(s)))


def precision_recall_f1(
    y_true: ArrayLike, y_pred: ArrayLike
) -> tuple[float | None, float | None, float | None]:
    """Precision, recall and F1 of the anomalous class, each None where its denominator is 0
    (nothing flagged; no anomalous agent; neither)."""
    y, p = _flags(y_true), _flags(y_pred)
    if y.size == 0:
        return None, None, None
    out = precision_recall_fscore_support(y, p, average="binary", zero_division=np.nan)

    def value(x: float) -> float | None:
        return None if np.isnan(x) else float(x)

    return value(out[0]), value(out[1]), value(out[2])
