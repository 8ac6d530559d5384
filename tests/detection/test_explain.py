"""detection.explain: the states behind an agent's regret or distance, in words that follow the cuts
(on the paper's states, which those scores were designed on)."""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
import pytest
from detection_synth import gap_keepers

from detection.defaults import PAPER_STATES_PIPELINE as PIPELINE
from detection.explain import score_contributions
from detection.fitting import Detection
from detection.pipeline import fit_model
from detection.result import detect_tracks, result_object
from detection.words import state_parts, state_words
from solver.discretize import Discretization

LONG = {3, 11}  # the long-gap drivers of the pool


@pytest.fixture(scope="module")
def pool() -> Detection:
    """A training pool of ordinary drivers and a test pool with two long-gap drivers. The
    detector does not flag exactly them on every seed of this toy pool (7 of 12 seeds; the
    SUMO test below is the real case); the tests assert the premise on this seed."""
    rng = np.random.default_rng(1)
    model = fit_model(gap_keepers(rng, 20, 300, set()), PIPELINE)
    return detect_tracks(gap_keepers(rng, 20, 300, LONG), model, PIPELINE, {"score": "regret"})


def _pct(x: float) -> str:
    return "under 1 %" if x < 0.005 else f"{100 * x:.0f} %"


def _index(det: Detection, agent_id: str) -> int:
    return det.agent_ids.index(agent_id)


def test_a_long_gap_driver_is_explained_by_its_long_gap_states(pool: Detection) -> None:
    disc, why = pool.disc, pool.explanations()
    top_gap = len(disc.gap_cuts_m)  # the bin over the last cut (100 m by default)
    over = f"{disc.gap_cuts_m[-1]:g} m or more"
    for k in sorted(LONG):
        i = _index(pool, f"veh{k}")
        assert pool.detector.labels_[i] == 1  # the pool's premise: the detector flags it
        ex = why[i]
        assert ex["summary"].startswith("Flagged") and over in ex["summary"]
        assert 2 <= len(ex["states"]) <= 3
        for st in ex["states"]:
            assert state_parts(disc, st["state_index"])[2] == top_gap
            assert st["state"].endswith(f"gap>={disc.gap_cuts_m[-1]:g}")
            assert over in st["text"] and _pct(st["share"]) + " of its time" in st["text"]
            assert st["share"] > st["majority_share"]  # the majority does not dwell there
        # and most of its score comes from them
        assert sum(st["contribution"] for st in ex["states"]) > 0.8 * ex["score"]
    normal = [i for i, a in enumerate(pool.agent_ids) if not pool.detector.labels_[i]]
    assert normal and all(why[i]["summary"].startswith("Drives like the majority") for i in normal)


def test_contributions_sum_to_the_regret_and_the_listed_numbers_are_the_datas(
    pool: Detection,
) -> None:
    det, Q = pool.detector, pool.counts
    occ = Q.sum(axis=2).astype(float)
    c = score_contributions(det, pool.P, Q)
    np.testing.assert_allclose(c.sum(axis=1), det.regret_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.maximum(c.sum(axis=1), 0.0), det.scores_, atol=1e-12)
    labels, actions = pool.disc.state_labels(), pool.disc.action_labels()
    flagged = det.scores_ > det.threshold_
    share = occ / occ.sum(axis=1, keepdims=True)
    for i, ex in enumerate(pool.explanations()):
        assert ex["score"] == pytest.approx(det.scores_[i], abs=1e-12)
        listed = [st["state_index"] for st in ex["states"]]
        if c[i].max() > 0:  # the listed states are the largest contributions, largest first
            assert listed == [int(s) for s in np.argsort(-c[i], kind="stable")[: len(listed)]]
        others = [j for j in range(len(det.scores_)) if j != i and not flagged[j]]
        for st, s in zip(ex["states"], listed, strict=True):
            assert st["state"] == labels[s]
            assert st["contribution"] == pytest.approx(c[i, s], abs=1e-12)
            assert st["share"] == pytest.approx(share[i, s], abs=1e-6)
            assert st["majority_share"] == pytest.approx(share[others, s].mean(), abs=1e-6)
            assert st["action"] == actions[int(np.argmax(Q[i, s]))]
            pooled = Q[others, s].sum(axis=0)
            want = actions[int(np.argmax(pooled))] if pooled.sum() else "none"
            assert st["majority_action"] == want


def test_the_result_object_carries_every_explanation_as_json(pool: Detection) -> None:
    res = json.loads(json.dumps(result_object(pool)))
    keys = {"state", "text", "share", "majority_share", "contribution", "action", "majority_action"}
    for a in res["agents"]:
        ex = a["explanation"]
        assert isinstance(ex["summary"], str) and ex["summary"]
        assert all(keys <= set(st) for st in ex["states"])
        assert ex["score"] == pytest.approx(a["distance"], abs=1e-9)


def test_the_paper_distance_is_explained_by_its_largest_state_term() -> None:
    rng = np.random.default_rng(8)
    tracks = gap_keepers(rng, 12, 200, {2})
    model = fit_model(tracks, PIPELINE)
    det = detect_tracks(tracks, model, PIPELINE, {"score": "distance"})
    assert det.detector.metric_ == "linf_visited"
    c = score_contributions(det.detector, det.P, det.counts)
    np.testing.assert_allclose(c.max(axis=1), det.detector.scores_, atol=1e-9)
    for i, ex in enumerate(det.explanations()):
        if det.detector.scores_[i] > 0:
            assert ex["states"][0]["contribution"] == pytest.approx(det.detector.scores_[i])


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"speed_cuts_mps": (20.0, 25.0, 33.5), "gap_cuts_m": (30.0, 120.0)},
        {"dv_cuts_mps": (-6.0, -1.0, 2.0), "gap_cuts_m": (75.0,)},
        {"gap_mode": "headway", "headway_cuts_s": (0.8, 1.6, 2.4)},
    ],
)
def test_state_words_follow_the_cuts(kw: dict[str, Any]) -> None:
    disc = Discretization(**kw)
    unit = "s" if disc.gap_mode == "headway" else "m"
    for s, label in enumerate(disc.state_labels()):
        words = state_words(disc, s)
        v, dv, gap = label.split("|")
        for part, u in ((v, "m/s"), (gap, unit)):
            nums = part.lstrip("vgapthw<>=").split("..")
            if ".." in part:
                assert f"{nums[0]}-{nums[1]} {u}" in words
            elif "<" in part:
                assert f"under {nums[0]} {u}" in words
            else:
                assert f"{nums[0]} {u} or more" in words
        edges = dv.removeprefix("dv").lstrip("<>=").split("..")
        numbers = re.findall(r"[0-9.]+", words.split(", ")[-1])  # the relative-speed part
        assert {f"{abs(float(e)):g}" for e in edges} == set(numbers)
        assert ("(or no leader)" in words) == gap.startswith(("gap>=", "thw>="))
