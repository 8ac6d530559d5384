"""Detection metrics and the naive baselines of the paper's Table I (section IV-A, "Discussion").

Labels are 0/1 arrays with 1 = anomalous (the positive class). Accuracy is the fraction of agents
classified correctly. F1 = 2 / (1/precision + 1/recall), precision = TP / predicted anomalies,
recall = TP / actual anomalies; F1 is 0 when nothing is flagged (precision undefined) or when no
flag is right (TP = 0), the usual convention and the one that gives NC1 its 0 in Table I. Both
are ``detection.metrics``'s; this module checks the labels first (a case-A label is 0 or 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detection import metrics

IntArray = NDArray[np.int64]


def _as_labels(y: ArrayLike, name: str) -> NDArray[np.bool_]:
    arr = np.asarray(y)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-d label array, got shape {arr.shape}")
    if not np.isin(arr, (0, 1)).all():
        raise ValueError(f"{name}: labels must be 0 (normal) or 1 (anomalous)")
    return arr.astype(bool)


def _pair(y_true: ArrayLike, y_pred: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    t, p = _as_labels(y_true, "y_true"), _as_labels(y_pred, "y_pred")
    if t.shape != p.shape:
        raise ValueError(f"y_pred: shape {p.shape} differs from y_true's {t.shape}")
    if t.size == 0:
        raise ValueError("y_true: no agents")
    return t, p


def accuracy(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """Fraction of agents whose predicted label equals the true one."""
    return metrics.accuracy_f1(*_pair(y_true, y_pred))[0]


def f1_score(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """F1 of the anomalous class; 0 when nothing is flagged or no flag is correct."""
    return metrics.f1(*_pair(y_true, y_pred))


@dataclass(frozen=True)
class Score:
    """Accuracy and F1 of one method on one data set (or averaged)."""

    accuracy: float
    f1: float


def score(y_true: ArrayLike, y_pred: ArrayLike) -> Score:
    acc, f1 = metrics.accuracy_f1(*_pair(y_true, y_pred))
    return Score(accuracy=acc, f1=f1)


def nc1(n_agents: int) -> IntArray:
    """Zero-rule detector NC1: everybody is normal."""
    return np.zeros(n_agents, dtype=np.int64)


def nc2(n_agents: int) -> IntArray:
    """Zero-rule detector NC2: everybody is anomalous."""
    return np.ones(n_agents, dtype=np.int64)


def oracle_policy_labels(policies: NDArray[np.int64], y_true: ArrayLike) -> IntArray:
    """Flag an agent exactly when no normal agent has its policy. policies (N, n) -> labels (N,).

    A detector that sees only policies gives agents with equal policies equal labels, so it can
    flag an anomaly that copies a normal policy only together with every normal agent of that
    policy; when the normal agents share one policy (sigma <= 0.1 in case A) this oracle is the
    best such a detector can do. Uses the ground truth: a ceiling, not a method."""
    t = _as_labels(y_true, "y_true")
    normal = {tuple(row) for row in np.asarray(policies)[~t]}
    return np.array([tuple(row) not in normal for row in policies], dtype=np.int64)
