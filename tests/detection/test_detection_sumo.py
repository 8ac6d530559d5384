"""The default detector on short SUMO ring runs, one per anomaly kind: its ranking is far above
chance for cautious, aggressive and erratic drivers alike (ROC AUC >= 0.85), including erratic
drivers on the sparse ring, which the regret under R_0 (``score="regret"`` on the paper's
states) ranks near chance, and cautious drivers on a short dense run, whom the regret ranks
well but flags too few of."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sumo_runs import simulate

from detection.defaults import DEFAULT_PIPELINE, PAPER_STATES_PIPELINE
from detection.metrics import f1, roc_auc
from detection.pipeline import PipelineConfig, fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks

# (anomaly kind, vehicles, seconds): a middle and a sparse ring
RUNS = [("cautious", 105, 300), ("aggressive", 105, 150), ("erratic", 60, 300)]


def _scored(
    obs: Path, labels: dict[str, bool], cfg: PipelineConfig, **params: str
) -> tuple[float, float]:
    """ROC AUC of the scores and F1 of the flags."""
    tracks = read_tracks(obs)
    det = detect_tracks(tracks, fit_model(tracks, cfg), cfg, params)
    y = np.array([labels[a] for a in det.agent_ids], dtype=np.int64)
    return roc_auc(y, det.detector.scores_), f1(y, np.asarray(det.detector.labels_, dtype=bool))


@pytest.mark.sumo
@pytest.mark.slow
@pytest.mark.parametrize(("kind", "vehicles", "seconds"), RUNS)
def test_the_default_ranks_every_kind_of_anomalous_driver_high(
    tmp_path: Path, kind: str, vehicles: int, seconds: int
) -> None:
    obs, labels = simulate(tmp_path, kind, vehicles, seconds, seed=5)
    assert 0 < sum(labels.values()) < len(labels)
    auc, _ = _scored(obs, labels, DEFAULT_PIPELINE)
    assert auc >= 0.85, f"{kind}: AUC {auc:.2f}"
    if kind == "erratic":  # the regret's blind spot: drivers who change speed at random
        regret, _ = _scored(obs, labels, PAPER_STATES_PIPELINE, score="regret")
        assert regret < 0.8 < auc, f"regret AUC {regret:.2f}, default {auc:.2f}"


@pytest.mark.sumo
@pytest.mark.slow
def test_the_default_flags_cautious_drivers_the_regret_leaves_unflagged(tmp_path: Path) -> None:
    """150 s of the dense ring: the regret ranks the cautious drivers well, but its threshold
    flags a handful of them; the default's flags find them."""
    obs, labels = simulate(tmp_path, "cautious", 160, 150, seed=5)
    auc, f1_default = _scored(obs, labels, DEFAULT_PIPELINE)
    _, f1_regret = _scored(obs, labels, PAPER_STATES_PIPELINE, score="regret")
    assert auc >= 0.85 and f1_default >= 0.75, f"default AUC {auc:.2f}, F1 {f1_default:.2f}"
    assert f1_regret < 0.5, f"regret F1 {f1_regret:.2f}"
