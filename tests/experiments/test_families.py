"""The families benchmark: a real cell is scored by every method, the report's aggregation and
leave-one-source-out choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from detection.metrics import accuracy_f1, roc_auc
from experiments.families.benchmark import DEFAULT, REGRET, Cell, methods, score_cell
from experiments.families.data import Family, all_families, quick_families
from experiments.families.report import leave_one_out, markdown, per_family, per_rate
from solver.thresholds import threshold_regret


def test_the_family_lists() -> None:
    fams = all_families()
    assert len(fams) == 27 and len({f.name for f in fams}) == 27
    assert {f.source for f in fams} == {"ring", "open-road", "highway-env"}
    assert {f.kind for f in quick_families()} == {"cautious", "aggressive", "erratic"}


@pytest.mark.sumo
@pytest.mark.slow
def test_a_dense_ring_cell_finds_the_cautious_drivers() -> None:
    # 160 vehicles, 20 % cautious, 150 s: the benchmark's family where detection works
    rows = score_cell(Cell(Family("ring", "cautious", 150.0, {"n": 160}), 3, 0.2))
    by = {r["method"]: r for r in rows}
    assert set(by) == set(methods())
    assert all(r["agents"] == 160 and r["anomalous"] == 32 for r in rows)
    assert by[DEFAULT]["auc"] >= 0.8 and by[DEFAULT]["f1"] >= 0.6
    # every row keeps its per-driver labels and ranking (a new threshold rule is measured on
    # them without re-solving): they give back the row's AUC, and the stored threshold gives
    # back the row's own flags; the regret row's signed regret gives back its flags under the
    # regret's rule
    for r in rows:
        s = np.array([-np.inf if v is None else v for v in r["score"]])
        assert len(r["y"]) == s.size == 160
        assert roc_auc(np.array(r["y"]), s) == pytest.approx(r["auc"])
    d = by[DEFAULT]
    s = np.array([-np.inf if v is None else v for v in d["score"]])
    _, f1 = accuracy_f1(np.array(d["y"]), (s > d["threshold"]).astype(np.int64))
    assert f1 == pytest.approx(d["f1"])
    reg = np.array([np.nan if v is None else v for v in by[REGRET]["regret"]])
    flags = reg > threshold_regret(reg[np.isfinite(reg)])
    _, f1 = accuracy_f1(np.array(by[REGRET]["y"]), flags.astype(np.int64))
    assert f1 == pytest.approx(by[REGRET]["f1"])


def _row(family: str, source: str, method: str, rate: float, f1: float) -> dict[str, object]:
    return {
        "family": family,
        "source": source,
        "kind": "cautious",
        "method": method,
        "anomaly_rate": rate,
        "auc": f1,
        "accuracy": f1,
        "f1": f1,
        "agents": 10,
    }


def test_leave_one_source_out_chooses_on_the_other_sources() -> None:
    rows = []
    for rate in (0.1, 0.3):
        # A wins on ring and open-road, B on highway-env: held-out highway-env gets A
        rows += [_row("r/c", "ring", "IRL A", rate, 0.8), _row("r/c", "ring", "IRL B", rate, 0.2)]
        rows += [
            _row("o/c", "open-road", "IRL A", rate, 0.6),
            _row("o/c", "open-road", "IRL B", rate, 0.4),
        ]
        rows += [
            _row("h/c", "highway-env", "IRL A", rate, 0.1),
            _row("h/c", "highway-env", "IRL B", rate, 0.9),
        ]
    rr = per_rate(rows)
    assert per_family(rr)[("r/c", "IRL A")]["f1"] == pytest.approx(0.8)
    out = {r["held_out"]: r for r in leave_one_out(rr, ["IRL A", "IRL B"])}
    assert out["highway-env"]["chosen"] == "IRL A" and out["highway-env"]["f1"] == pytest.approx(
        0.1
    )
    assert out["ring"]["chosen"] == "IRL B"  # B averages 0.65 on open-road and highway-env
    assert out["ring"]["f1"] == pytest.approx(0.2)
    text = markdown(rr, "cmd", 1.0)
    assert "| **all families** |" in text and "Leave one source out" in text
    # by rate: ring at 10 % is A 0.8 (AUC 0.8), B 0.2; all families at 30 %: A 0.5, B 0.5
    assert "| ring | 10% | 0.80 (0.80) | 0.20 (0.20) |" in text
    assert "| all families | 30% | 0.50 (0.50) | 0.50 (0.50) |" in text


def test_the_printed_command_reruns_the_same_cells() -> None:
    import argparse

    from experiments.families.benchmark import _command

    args = argparse.Namespace(seed=2, quick=False, runs=None, sources="ring")
    assert _command(args) == "tas reproduce families --seed 2 --sources ring"
    args = argparse.Namespace(seed=0, quick=True, runs=1, sources=None)
    assert _command(args) == "tas reproduce families --seed 0 --quick --runs 1"


def test_threshold_rules_are_measured_on_recorded_cells(tmp_path: Path) -> None:
    import json

    from experiments.families.thresholds import RULES, f1_of, load_cells, min_error_split

    rng = np.random.default_rng(0)
    y = np.r_[np.zeros(90, int), np.ones(10, int)]
    regret = np.r_[rng.normal(0.02, 0.01, 90), rng.normal(0.3, 0.05, 10)]
    row = {
        "family": "ring-105/cautious/150s",
        "method": DEFAULT,
        "anomaly_rate": 0.1,
        "y": y.tolist(),
        "regret": [*regret[:-1].tolist(), None],
        "f1_best": 1.0,
    }
    (tmp_path / "cells.jsonl").write_text(json.dumps({"key": "k", "rows": [row]}) + "\n")
    (got,) = load_cells([tmp_path])
    # two groups 14 standard deviations apart: Otsu's cut and the minimum-error cut both find
    # the 9 scored anomalous drivers (the tenth has no regret: never flagged)
    assert f1_of(got, RULES["otsu (the default)"]) == pytest.approx(2 * 9 / 19)
    assert 0.06 < min_error_split(regret) < 0.2
    # Otsu assumes equal spreads: a small, wide anomalous group draws its cut into that group,
    # the minimum-error cut stays in the valley
    wide = np.r_[rng.normal(0.0, 0.01, 90), rng.uniform(0.1, 1.0, 10)]
    assert 0.02 < min_error_split(wide) < 0.1 < threshold_regret(wide)


def test_leave_one_family_out_chooses_on_the_other_families() -> None:
    from experiments.families.thresholds import leave_one_out as rules_out

    rows = []
    for rate in (0.1, 0.3):
        # two ring families and one open-road family: A wins on r/a and o/c, B on r/c
        rows += [_row("r/a", "ring", "IRL A", rate, 0.9), _row("r/a", "ring", "IRL B", rate, 0.5)]
        rows += [_row("r/c", "ring", "IRL A", rate, 0.2), _row("r/c", "ring", "IRL B", rate, 0.8)]
        rows += [
            _row("o/c", "open-road", "IRL A", rate, 0.6),
            _row("o/c", "open-road", "IRL B", rate, 0.5),
        ]
    rr = per_rate(rows)
    out = {r["held_out"]: r for r in leave_one_out(rr, ["IRL A", "IRL B"], by="family")}
    assert set(out) == {"r/a", "r/c", "o/c"}
    # held out r/a: B averages 0.65 on r/c and o/c, A 0.4; held out r/c: A 0.75 against 0.5
    assert out["r/a"]["chosen"] == "IRL B" and out["r/a"]["f1"] == pytest.approx(0.5)
    assert out["r/c"]["chosen"] == "IRL A" and out["r/c"]["f1"] == pytest.approx(0.2)
    assert out["o/c"]["chosen"] == "IRL B"  # B 0.65 on the two ring families, A 0.55
    # by source, the ring's two families are held out together
    assert {r["held_out"] for r in leave_one_out(rr, ["IRL A", "IRL B"])} == {"ring", "open-road"}
    text = markdown(rr, "cmd", 1.0)
    assert "Leave one family out" in text and "| r/c | IRL A | 0.20 | 0.20 |" in text
    # the threshold screen's folds over per-family means, the same way
    fm = {
        "otsu (the default)": {"r/a": 0.9, "r/c": 0.2, "o/c": 0.6},
        "fence": {"r/a": 0.5, "r/c": 0.8, "o/c": 0.5},
    }
    folds = {held: (best, f1) for held, best, f1 in rules_out(fm, lambda f: f)}
    assert folds["r/a"] == ("fence", 0.5) and folds["r/c"] == ("otsu (the default)", 0.2)


def test_a_kept_recording_is_read_back_instead_of_recorded_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import experiments.families.data as fd
    from experiments.families.benchmark import recorded
    from observations.record import Observation

    calls: list[int] = []

    def fake_record(
        family: Family, seed: int, rate: float
    ) -> tuple[list[Observation], dict[str, bool]]:
        calls.append(seed)
        return [Observation("a", 0.0, 30.0, 1), Observation("a", 1.0, 31.0, 1)], {"a": True}

    monkeypatch.setattr(fd, "record", fake_record)
    cell = Cell(Family("ring", "cautious", 150.0, {"n": 60}), 3, 0.2)
    first = recorded(cell, tmp_path / "rec")
    again = recorded(cell, tmp_path / "rec")
    assert calls == [3] and again == first and first[1] == {"a": True}
    assert [p.name for p in (tmp_path / "rec").iterdir()] == ["ring-60_cautious_150s_3_0.2.pkl.gz"]
    recorded(cell)  # nowhere to keep it: recorded every time
    assert calls == [3, 3]
