"""The supervised ceiling of the families benchmark: per-driver quantities and the CV AUC."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from detection.tracks import AgentTrack
from experiments.families.ceiling import FEATURES, ceiling, features

pytest.importorskip("sklearn")


def _track(gap_m: float, speed_mps: float, n: int = 60, seed: int = 0) -> AgentTrack:
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)
    speed = speed_mps + 0.1 * rng.standard_normal(n)
    gap = np.full(n, gap_m)
    gap[:10] = np.nan  # no leader for the first 10 s
    return AgentTrack(
        agent_id=f"a{seed}",
        t_s=t,
        speed_mps=speed,
        accel_mps2=np.full(n, np.nan),
        lane=np.zeros(n, dtype=np.int64),
        leader_speed_mps=np.where(np.isnan(gap), np.nan, speed),
        gap_m=gap,
    )


def test_features_read_headway_while_following() -> None:
    f = dict(zip(FEATURES, features(_track(gap_m=60.0, speed_mps=30.0)), strict=True))
    assert f["share following"] == pytest.approx(50 / 60)
    assert f["headway median"] == pytest.approx(2.0, rel=0.02)
    assert f["gap median"] == pytest.approx(60.0)
    assert f["lane changes"] == 0.0
    never = dict(zip(FEATURES, features(_track(gap_m=400.0, speed_mps=30.0)), strict=True))
    assert never["share following"] == 0.0 and never["headway q10"] == 10.0


def test_ceiling_separates_what_is_separable_and_not_noise() -> None:
    rng = np.random.default_rng(3)
    y = np.r_[np.zeros(80), np.ones(20)].astype(np.int64)
    X = rng.standard_normal((100, 3))
    assert 0.3 < ceiling(X, y, seed=0) < 0.7  # nothing to learn
    X[:, 1] += 3.0 * y  # one quantity carries the label
    assert ceiling(X, y, seed=0) > 0.95


def test_a_kept_run_reads_as_the_distance_to_the_targets_family_by_family(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Per family: the ceiling over its cells beside the stored row of the default, and how
    far the default is from AUC = ceiling - 0.05 and F1 = 0.75."""
    import experiments.families.benchmark as benchmark
    import experiments.families.ceiling as ceiling_mod

    rng = np.random.default_rng(0)
    y = np.r_[np.zeros(40), np.ones(10)].astype(np.int64)
    X = rng.standard_normal((50, 2))
    X[:, 0] += 4.0 * y  # separable: the ceiling is about 1
    noise = rng.standard_normal((50, 2))  # nothing to learn: about 0.5
    data = {"ring-105/cautious/600s": X, "ring-60/erratic/150s": noise}
    monkeypatch.setattr(benchmark, "recorded", lambda cell, keep: (cell.family.name, {}))
    monkeypatch.setattr(ceiling_mod, "tracks_cell", lambda name, labels: (data[name], y))
    rows = [("ring-105/cautious/600s", 0.97, 0.80), ("ring-60/erratic/150s", 0.60, 0.30)]
    lines = [
        json.dumps(
            {"key": f"{fam}|900|0.2", "rows": [{"method": "IRL default", "auc": a, "f1": f}]}
        )
        for fam, a, f in rows
    ]
    cells = tmp_path / "cells.jsonl"
    cells.write_text("\n".join(lines) + "\n", encoding="utf-8")
    table = ceiling_mod.kept_run(cells, tmp_path)
    by_family = {r.split(" | ")[0].lstrip("| "): r.split(" | ") for r in table.splitlines()}
    dense = by_family["ring-105/cautious/600s"]
    assert float(dense[2]) > 0.95 and float(dense[5]) == 0.0  # AUC 0.97 is within 0.05
    assert float(dense[7].rstrip(" |")) == 0.0  # F1 0.80 >= 0.75
    sparse = by_family["ring-60/erratic/150s"]
    assert float(sparse[2]) < 0.75  # noise: a low ceiling, so a low AUC target
    assert float(sparse[7].rstrip(" |")) == pytest.approx(0.45)
    assert "AUC target met on" in table and "F1 >= 0.75 on 1." in table
