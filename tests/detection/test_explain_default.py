"""detection.explain, the default score: the features' parts sum to the score, the action cells
against R_0's soft policy sum to the driver's action deviance, R_i departs from R_0 where the
driver differs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from detection_synth import gap_keepers

from detection.defaults import DEFAULT_PIPELINE
from detection.fitting import Detection
from detection.pipeline import fit_model
from detection.result import detect_tracks, result_object

LONG = {3, 11}  # drivers of the pool that keep long gaps


@pytest.fixture(scope="module")
def pool() -> Detection:
    rng = np.random.default_rng(1)
    tracks = gap_keepers(rng, 20, 300, LONG)
    return detect_tracks(tracks, fit_model(tracks, DEFAULT_PIPELINE), DEFAULT_PIPELINE)


def test_the_long_gap_drivers_are_flagged_for_their_headway(pool: Detection) -> None:
    det, why = pool.detector, pool.explanations()
    assert det.metric_ == "chi2"
    top = {pool.agent_ids[i] for i in np.argsort(-det.scores_)[: len(LONG)]}
    assert top == {f"veh{k}" for k in LONG}  # they score highest, and are flagged
    assert all(det.labels_[pool.agent_ids.index(f"veh{k}")] for k in LONG)
    for k in LONG:
        ex = why[pool.agent_ids.index(f"veh{k}")]
        assert ex["summary"].startswith("Flagged")
        top = ex["shares"][0]
        assert top["share"] == "headway q10" and top["contribution"] > 0
        assert "time headway" in ex["summary"]


def test_contributions_sum_exactly_to_the_score(pool: Detection) -> None:
    det = pool.detector
    feats = det.features_
    for i, ex in enumerate(pool.explanations()):
        assert ex["score"] == pytest.approx(det.scores_[i], abs=1e-12)
        total = sum(e["contribution"] for e in ex["shares"])
        assert total == pytest.approx(det.scores_[i], rel=1e-9, abs=1e-9)
        for e in ex["shares"]:  # the listed values are the driver's own features
            k = feats.labels.index(e["share"])
            assert e["value"] == pytest.approx(feats.X[i, k], abs=1e-6)
        cs = [e["contribution"] for e in ex["shares"]]
        assert cs == sorted(cs, reverse=True)


def test_the_result_object_is_json_with_shares_and_states(pool: Detection) -> None:
    res = json.loads(json.dumps(result_object(pool)))
    assert res["metric"] == "chi2"
    for a in res["agents"]:
        ex = a["explanation"]
        assert ex["score"] == pytest.approx(a["distance"], abs=1e-9)
        assert ex["shares"] and ex["states"]
        assert all({"state", "text", "share", "majority_share"} <= set(st) for st in ex["states"])


def test_the_action_cells_sum_to_the_deviance_against_r0s_soft_policy(pool: Detection) -> None:
    from solver.soft_policy import action_deviance

    det = pool.detector
    pi0 = det.majority_reward_.policy
    for i, ex in enumerate(pool.explanations()):
        dev = action_deviance(pool.counts[i], pi0)
        assert ex["actions"]["deviance"] == pytest.approx(dev.total, abs=1e-6)
        parts = dev.deviance.sum(axis=1)
        listed = [st["contribution"] for st in ex["states"]]
        assert listed == sorted(listed, reverse=True)
        assert listed[0] == pytest.approx(parts.max(), abs=1e-6)  # the largest part comes first
        for st in ex["states"]:
            a = pool.disc.action_labels().index(st["action"])
            assert st["majority_rate"] == pytest.approx(pi0[st["state_index"], a], abs=1e-6)


def test_r0_is_informative_and_the_flagged_drivers_reward_departs_from_it(pool: Detection) -> None:
    det = pool.detector
    seen = pool.counts[det.labels_ == 0].sum(axis=(0, 2)) > 0
    assert np.all(det.reported_r0_[seen] != 0.0)  # a value on every state the majority visits
    res = result_object(pool)
    assert res["r0"] == pytest.approx(list(det.reported_r0_), abs=1e-9)
    for k in LONG:
        ex = pool.explanations()[pool.agent_ids.index(f"veh{k}")]
        assert ex["departure"] and all("nats" in d["text"] for d in ex["departure"])


def test_the_benchmark_screen_scores_the_default_as_the_detector_does(pool: Detection) -> None:
    """experiments.families.scores reads the default's score without a solve: the same scores
    and flags as the fitted detector."""
    from experiments.families.scores import CANDIDATES

    Q = pool.counts.astype(np.float64)
    cell = {"Q": Q, "active": Q.sum(axis=(1, 2)) > 0, "disc": pool.disc}
    s, flags = CANDIDATES["default"](cell)
    np.testing.assert_allclose(s, pool.detector.scores_, rtol=1e-9, atol=1e-9)
    assert np.array_equal(flags, pool.detector.labels_ == 1)
