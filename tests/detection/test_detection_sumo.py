"""The default detector on short SUMO ring runs, one per anomaly kind: its ranking is far above
chance for cautious, aggressive and erratic drivers alike (ROC AUC >= 0.85), including erratic
drivers on the sparse ring, which the regret under R_0 (``score="regret"`` on the paper's
states) ranks near chance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sumo_runs import simulate

from detection.defaults import DEFAULT_PIPELINE, PAPER_STATES_PIPELINE
from detection.metrics import roc_auc
from detection.pipeline import PipelineConfig, fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks

# (anomaly kind, vehicles, seconds): a dense, a middle and a sparse ring
RUNS = [("cautious", 105, 300), ("aggressive", 105, 150), ("erratic", 60, 300)]


def _auc(obs: Path, labels: dict[str, bool], cfg: PipelineConfig, **params: str) -> float:
    tracks = read_tracks(obs)
    det = detect_tracks(tracks, fit_model(tracks, cfg), cfg, params)
    y = np.array([labels[a] for a in det.agent_ids], dtype=np.int64)
    return roc_auc(y, det.detector.scores_)


@pytest.mark.sumo
@pytest.mark.slow
@pytest.mark.parametrize(("kind", "vehicles", "seconds"), RUNS)
def test_the_default_ranks_every_kind_of_anomalous_driver_high(
    tmp_path: Path, kind: str, vehicles: int, seconds: int
) -> None:
    obs, labels = simulate(tmp_path, kind, vehicles, seconds, seed=5)
    assert 0 < sum(labels.values()) < len(labels)
    auc = _auc(obs, labels, DEFAULT_PIPELINE)
    assert auc >= 0.85, f"{kind}: AUC {auc:.2f}"
    if kind == "erratic":  # the regret's blind spot: drivers who change speed at random
        regret = _auc(obs, labels, PAPER_STATES_PIPELINE, score="regret")
        assert regret < 0.8 < auc, f"regret AUC {regret:.2f}, default {auc:.2f}"
