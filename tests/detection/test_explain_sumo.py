"""The regret's explanations on a real (short) SUMO run: cautious drivers (s0 = 20 m) are
explained by the longer gaps they keep than the majority at the same speed (the regret on the
paper's states, ``tas detect --score regret``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from sumo_runs import simulate

from detection.defaults import PAPER_STATES_PIPELINE as PIPELINE
from detection.pipeline import fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks
from detection.words import gap_words, state_parts


@pytest.mark.sumo
@pytest.mark.slow
def test_flagged_cautious_drivers_are_explained_by_their_longer_gaps(tmp_path: Path) -> None:
    # the ring at 160 vehicles, where the families benchmark says the regret has a signal
    obs, cautious = simulate(tmp_path, "cautious", 160, 150, seed=1)
    tracks = read_tracks(obs)
    det = detect_tracks(tracks, fit_model(tracks, PIPELINE), PIPELINE, {"score": "regret"})
    disc, why = det.disc, det.explanations()
    caught = [i for i, a in enumerate(det.agent_ids) if det.detector.labels_[i] and cautious[a]]
    assert len(caught) >= 10  # the premise: the detector finds cautious drivers here
    longer = 0
    for i in caught:
        ex = why[i]
        top = ex["states"][0]
        _, _, gap = state_parts(disc, top["state_index"])
        assert top["share"] > top["majority_share"]  # it dwells where the majority does not
        assert ex["summary"].startswith("Flagged")
        shorter = [
            f"where most drivers at that speed keep {gap_words(disc, g)}" for g in range(gap)
        ]
        if any(words in top["text"] for words in shorter):
            longer += 1  # a longer gap than the majority's at its speed, and the words say so
    assert longer >= 0.8 * len(caught)
