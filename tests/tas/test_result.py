"""detection.result.detect_tracks: which detector settings it uses."""

from __future__ import annotations

import numpy as np
from tas_synth import synth_lines

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import fit_model
from detection.result import detect_tracks
from detection.tracks import observation_from_dict, tracks_from_observations
from solver import PAPER, JointIRLDetector


def test_the_default_detector_applies_unless_the_caller_names_settings(
    rng: np.random.Generator,
) -> None:
    obs = [observation_from_dict(r) for r in synth_lines(rng, 10, 60, anomalous={3})]
    tracks = tracks_from_observations(obs)
    model = fit_model(tracks, DEFAULT_PIPELINE)
    det = detect_tracks(tracks, model, DEFAULT_PIPELINE).detector
    default = JointIRLDetector()
    for key in ("score", "action_cost", "beta", "unvisited", "dwell_weight", "formulation"):
        assert getattr(det, key) == getattr(default, key), key
    assert det.score == "chi2" and det.features_ is not None
    assert det.regret_.shape == (len(tracks),)  # the regret under R_0 is kept beside it
    # an experiment's variant spells out its settings on the paper's preset: nothing of the
    # default may leak into it (the case-B ladder's earlier rungs depend on this)
    plain = detect_tracks(tracks, model, DEFAULT_PIPELINE, {**PAPER, "lam": 5.0}).detector
    assert plain.score == "distance" and not plain.action_cost and plain.unvisited == "mean"
    assert plain.lam == 5.0 and plain.beta == 0.001 and plain.dwell_weight == 0.0


def test_the_models_training_dwelling_reaches_the_dwelling_term(rng: np.random.Generator) -> None:
    from dataclasses import replace

    from detection.pipeline import agent_counts
    from solver.detector import majority_dwelling

    train = tracks_from_observations(
        [observation_from_dict(r) for r in synth_lines(rng, 10, 60, anomalous=set())]
    )
    test = tracks_from_observations(
        [observation_from_dict(r) for r in synth_lines(rng, 10, 60, anomalous={1, 4, 6, 8})]
    )
    model = fit_model(train, DEFAULT_PIPELINE)
    assert model.dwelling is not None
    det = detect_tracks(test, model, DEFAULT_PIPELINE).detector
    np.testing.assert_allclose(det.dwelling_, model.dwelling)  # type: ignore[arg-type]
    own = detect_tracks(test, replace(model, dwelling=None), DEFAULT_PIPELINE).detector
    occ = agent_counts(test, DEFAULT_PIPELINE).Q.sum(axis=2).astype(float)
    np.testing.assert_allclose(own.dwelling_, majority_dwelling(occ))  # type: ignore[arg-type]
    assert np.abs(model.dwelling - majority_dwelling(occ)).sum() > 0.01  # the two differ
