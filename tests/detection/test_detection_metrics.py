"""detection.metrics against the values of the hand-written metrics it replaces.

The expected numbers below are what those functions returned on the same arrays (the best F1,
ROC AUC and accuracy/F1 of experiments' baselines, the F1 and best F1 of case B's diagnosis, the
F1 of case A, the counts of ``tas detect --labels``), so a change of convention fails here.
"""

from __future__ import annotations

import numpy as np
import pytest

from detection.metrics import (
    accuracy_f1,
    best_f1,
    f1,
    f1_columns,
    precision_recall_f1,
    roc_auc,
)

INF, NAN = np.inf, np.nan
Y = [1, 0, 1, 1, 0, 0]


@pytest.mark.parametrize(
    ("scores", "best", "auc"),
    [
        # two anomalous agents tied with a normal one at 0.7 (ties count half in the AUC)
        ([0.9, 0.8, 0.7, 0.7, 0.7, 0.1], 0.75, 2 / 3),
        ([3, 1, 2, 2, 2, 0], 6 / 7, 8 / 9),
        # -inf and +inf rank below and above every number; the two -inf are tied
        ([-INF, 0.2, INF, 0.5, 0.5, -INF], 2 / 3, 2 / 3),
        # every score tied: one cut (everybody), AUC one half
        ([0.5] * 6, 2 / 3, 0.5),
    ],
)
def test_best_f1_and_auc_keep_the_old_values(scores: list[float], best: float, auc: float) -> None:
    assert best_f1(Y, scores) == pytest.approx(best, abs=1e-15)
    assert roc_auc(Y, scores) == pytest.approx(auc, abs=1e-15)


def test_auc_is_nan_with_one_class_or_a_nan_score() -> None:
    assert np.isnan(roc_auc([1, 1], [0.1, 0.2]))
    assert np.isnan(roc_auc([0, 0], [0.1, 0.2]))
    assert np.isnan(roc_auc([], []))
    assert np.isnan(roc_auc(Y, [0.4, NAN, 0.9, NAN, 0.1, 0.3]))
    assert roc_auc([1, 0, 0, 1], [0.9, 0.1, 0.5, 0.5]) == 0.875
    assert roc_auc([0, 1], [1.0, 0.0]) == 0.0


def test_best_f1_cuts_the_ranking_and_keeps_ties_together() -> None:
    # cuts after 1, 2, 3, 4 agents: F1 2/3, 1/2, 4/5, 2/3
    assert best_f1([1, 0, 1, 0], [0.9, 0.8, 0.7, 0.1]) == pytest.approx(0.8)
    # the two tied agents are flagged together or not at all: 2/3, not 1
    assert best_f1([1, 0, 0], [0.5, 0.5, 0.1]) == pytest.approx(2 / 3)
    assert best_f1([0, 0], [0.3, 0.1]) == 0.0  # no anomaly
    assert best_f1([], []) == 0.0


def test_best_f1_ranks_nan_lowest_one_at_a_time_in_the_order_given() -> None:
    assert best_f1(Y, [0.4, NAN, 0.9, NAN, 0.1, 0.3]) == pytest.approx(0.8)
    # the first NaN is cut before the second: flagging {0, 1} gives 2/3; {0, 1, 2} 1/2
    assert best_f1([0, 1, 0], [1.0, NAN, NAN]) == pytest.approx(2 / 3)
    assert best_f1([0, 0, 1], [1.0, NAN, NAN]) == pytest.approx(1 / 2)


@pytest.mark.parametrize(
    ("flags", "acc", "f"),
    [
        ([1, 0, 1, 0, 0, 0], 5 / 6, 0.8),
        ([0] * 6, 0.5, 0.0),  # nothing flagged
        ([0, 1, 0, 0, 1, 1], 0.0, 0.0),  # flags, none right
        ([1] * 6, 0.5, 2 / 3),
        ([1, 1, 1, 1, 0, 0], 5 / 6, 6 / 7),
    ],
)
def test_accuracy_and_f1_keep_the_old_values(flags: list[int], acc: float, f: float) -> None:
    assert accuracy_f1(Y, flags) == (pytest.approx(acc, abs=1e-15), pytest.approx(f, abs=1e-15))
    assert f1(Y, flags) == pytest.approx(f, abs=1e-15)


def test_f1_is_2_tp_over_true_plus_predicted_rounded_once() -> None:
    # case A's 2 / (1/precision + 1/recall) rounded four times: 0.8571428571428572 here
    assert f1(Y, [1, 1, 1, 1, 0, 0]) == 6 / 7


def test_f1_conventions_without_positives_or_agents() -> None:
    assert f1([0, 0, 0], [0, 0, 0]) == 0.0
    assert accuracy_f1([0, 0, 0], [0, 0, 0]) == (1.0, 0.0)
    assert accuracy_f1([], []) == (0.0, 0.0)


def test_f1_columns_equals_f1_of_each_column(rng: np.random.Generator) -> None:
    y = rng.random(40) < 0.3
    flags = rng.random((40, 6)) < 0.4
    flags[:, 0] = False  # nothing flagged in one column
    got = f1_columns(y, flags)
    assert got.shape == (6,) and got[0] == 0.0
    assert got.tolist() == [f1(y, flags[:, j]) for j in range(6)]
    assert f1_columns(y, flags[:, 1:2]).tolist() == [f1(y, flags[:, 1])]


@pytest.mark.parametrize(
    ("y", "flags", "expected"),
    [
        ([1, 0, 1, 0], [1, 1, 0, 0], (0.5, 0.5, 0.5)),
        ([0, 1], [0, 0], (None, 0.0, 0.0)),  # nothing flagged: no precision
        ([0, 0], [1, 0], (0.0, None, 0.0)),  # no anomalous agent: no recall
        ([0, 0], [0, 0], (None, None, None)),  # neither: no F1 either
        ([], [], (None, None, None)),
    ],
)
def test_precision_recall_f1_is_none_where_undefined(
    y: list[int], flags: list[int], expected: tuple[float | None, ...]
) -> None:
    assert precision_recall_f1(y, flags) == expected


def test_label_scores_counts_the_labelled_agents_only() -> None:
    from types import SimpleNamespace
    from typing import Any

    from detection.result import label_scores

    detector = SimpleNamespace(scores_=[0.9, 0.1, 0.8, 0.7, 0.2], threshold_=0.5)
    det: Any = SimpleNamespace(detector=detector, agent_ids=["a", "b", "c", "d", "e"])
    got = label_scores(det, {"a": True, "b": True, "c": False, "e": False})  # d: no label
    assert got == {
        "labelled": 4,
        "anomalous": 2,
        "true_positives": 1,
        "false_positives": 1,
        "false_negatives": 1,
        "precision": 0.5,
        "recall": 0.5,
        "f1": 0.5,
        "auc": 0.5,  # a over c and e, b over neither
    }
    none = label_scores(det, {})
    assert none["labelled"] == 0 and none["precision"] is None and none["f1"] is None
    assert none["auc"] is None
