"""Case study B: metrics, selections, aggregation, baselines, and a tiny real quick run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from detection.tracks import AgentTrack
from experiments.baselines import (
    _larger_is_normal,
    isolation_forest,
    raw_series,
    summary_statistics,
)
from experiments.case_b.data import Bank, draw_selection
from experiments.case_b.report import Outcome, aggregate, markdown_table


def track(
    agent: str, gap: float, n: int, rng: np.random.Generator, lane_changes: int = 0
) -> AgentTrack:
    t = np.arange(n, dtype=np.float64)
    lane = np.zeros(n, dtype=np.int64)
    lane[n // 2 : n // 2 + lane_changes] = 1
    speed = 28.0 + rng.normal(0, 0.3, n)
    return AgentTrack(
        agent,
        t,
        speed,
        np.full(n, np.nan),
        lane,
        speed + rng.normal(0, 0.2, n),
        gap + rng.normal(0, 2.0, n),
    )


def test_selection_has_exact_anomaly_count_and_no_repeats(rng: np.random.Generator) -> None:
    labels = np.array([False] * 60 + [True] * 25)
    bank = Bank([track(f"a{i}", 50, 5, rng) for i in range(85)], labels)
    for rate in (0.1, 0.2, 0.3, 0.4):
        sel = draw_selection(bank, 50, rate, 0, rng)
        assert sel.index.size == np.unique(sel.index).size == 50
        assert int(sel.y.sum()) == round(50 * rate)
        np.testing.assert_array_equal(labels[sel.index].astype(int), sel.y)
    with pytest.raises(ValueError, match="needs 20 and 30|needs 30 and 20"):
        draw_selection(Bank(bank.tracks[:70], labels[:70]), 50, 0.4, 0, rng)


def test_aggregate_average_is_the_mean_of_rate_means() -> None:
    outs = [
        Outcome("cautious", "m", 0.1, 0, 1.0, 0.5),
        Outcome("cautious", "m", 0.1, 1, 0.0, 0.1),
        Outcome("cautious", "m", 0.2, 0, 0.5, 0.9),
    ]
    rows = {(r["method"], r["anomaly_rate"]): r for r in aggregate(outs)}
    assert rows[("m", 0.1)]["accuracy"] == 0.5 and rows[("m", 0.1)]["f1"] == 0.3
    assert rows[("m", None)]["accuracy"] == 0.5 and rows[("m", None)]["f1"] == 0.6
    table = markdown_table(aggregate(outs), "cautious", ["m", "absent"], [0.1, 0.2])
    assert (
        "| r_a = 0.1 | (0.50, 0.30) | - |" in table and "| avg. rates | (0.50, 0.60) | - |" in table
    )


def test_models_carry_the_training_dwelling_unless_the_variant_opts_out(
    rng: np.random.Generator,
) -> None:
    from dataclasses import replace

    from experiments.case_b.evaluate import models_for
    from experiments.case_b.variants import REFERENCE_NAME, TERM_NAME, variants

    train = [track(f"t{k}", 40.0 if k < 6 else 80.0, 60, rng) for k in range(8)]
    by_name = {v.name: v for v in variants()}
    term, ref = by_name[TERM_NAME], by_name[REFERENCE_NAME]
    assert term.detector == ref.detector and not term.reference and ref.reference
    models = models_for([term, ref, replace(ref, name="x", reference=False)], train)
    assert models[TERM_NAME].dwelling is None and models["x"].dwelling is None
    d = models[REFERENCE_NAME].dwelling
    assert d is not None and d.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(models[TERM_NAME].D, models[REFERENCE_NAME].D)


def test_only_keeps_the_matching_rungs_and_the_default() -> None:
    from experiments.case_b.reproduce import select_variants
    from experiments.case_b.variants import (
        DEFAULT_NAME,
        REFERENCE_NAME,
        TERM_NAME,
        WEIGHT_NAME,
        variants,
    )

    vs = variants()
    assert select_variants(vs, None) == vs and select_variants(vs, " , ") == vs
    names = [v.name for v in select_variants(vs, "dwelling, as printed")]
    regret = "+ regret score (dwelling and actions)"
    assert names == ["as printed", regret, TERM_NAME, REFERENCE_NAME, WEIGHT_NAME, DEFAULT_NAME]
    assert [v.name for v in select_variants(vs, "no such rung")] == [DEFAULT_NAME]


def test_larger_cluster_is_normal() -> None:
    assert _larger_is_normal(np.array([1, 1, 0, 1])).tolist() == [0, 0, 1, 0]
    assert _larger_is_normal(np.array([0, 1, 0])).tolist() == [0, 1, 0]


def test_summary_statistics_and_isolation_forest_find_an_obvious_outlier(
    rng: np.random.Generator,
) -> None:
    tracks = [track(f"n{i}", 60.0, 120, rng) for i in range(30)]
    tracks.append(track("odd", 15.0, 120, rng, lane_changes=9))
    X = summary_statistics(tracks)
    assert X.shape == (31, 4)
    assert X[-1, 0] == pytest.approx(15.0, abs=2.0) and X[-1, 2] == pytest.approx(2 / (119 / 60))
    assert isolation_forest(tracks, seed=0)[-1] == 1
    S = raw_series(tracks, length=16)
    assert S.shape == (31, 16, 4) and np.all(np.isfinite(S))


@pytest.mark.sumo
@pytest.mark.slow
def test_quick_case_b_writes_table_results_and_figure(tmp_path: Path) -> None:
    from experiments.case_b import reproduce as case_b

    args = argparse.Namespace(
        runs=1, seed=3, out=str(tmp_path), quick=True, anomaly_profile="cautious", jobs=2
    )
    assert case_b.main(args) == 0
    table = (tmp_path / "table.md").read_text()
    for rate in ("r_a = 0.1", "r_a = 0.2", "r_a = 0.3", "r_a = 0.4", "avg. rates"):
        assert rate in table
    assert "## cautious: automatic threshold, one change at a time" in table
    rows = json.loads((tmp_path / "results.json").read_text())
    assert all({"method", "anomaly_rate", "accuracy", "f1"} <= set(r) for r in rows)
    by = {(r["method"], r["anomaly_rate"]): r for r in rows}
    for rate in (0.1, 0.2, 0.3, 0.4):  # the zero-rule detectors have closed forms
        assert by[("NC1", rate)]["accuracy"] == pytest.approx(1 - rate)
        assert by[("NC1", rate)]["f1"] == 0.0
        assert by[("NC2", rate)]["accuracy"] == pytest.approx(rate)
    assert by[("NC1", None)]["accuracy"] == pytest.approx(0.75)
    methods = {r["method"] for r in rows}
    assert {"k-Shape", "KKM", "IsolationForest", "as printed", "as printed, eps=0.1"} <= methods
    png = (tmp_path / "fig5_cautious.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
