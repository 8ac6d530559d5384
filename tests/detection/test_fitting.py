"""detection.fitting and the one rule of who is scored (detection.pipeline.scored_agents)."""

from __future__ import annotations

import numpy as np
import pytest

from detection.fitting import SOLVE_OPTIONS, detector_kwargs
from detection.pipeline import PipelineConfig, rule_text, scored_agents


def test_the_rule_needs_transitions_and_a_visited_state() -> None:
    cfg = PipelineConfig(min_transitions=6, min_state_samples=5)
    n, m = cfg.disc.n_states, cfg.disc.n_actions
    Q = np.zeros((4, n, m), dtype=np.int64)
    Q[0, 3, 1] = 7  # 7 transitions in one state: scored
    Q[1, 3, 1] = 4  # 4 transitions in one state: no state seen 5 times
    Q[1, 8, 0] = 3
    Q[2, 3, 1] = 5  # a visited state but only 5 transitions
    Q[3, 3, :2] = [3, 3]  # one state seen 6 times
    Q[3, 9, 0] = 2  # ... and a rare one, dropped
    trans = Q.sum(axis=(1, 2))
    data = scored_agents(["a", "b", "c", "d"], Q, trans, cfg)
    assert data.agent_ids == ["a", "d"] and data.skipped == ["b", "c"]
    assert data.rows.tolist() == [0, 3]
    assert data.n_transitions.tolist() == [7, 8]  # the transitions, rare states included
    assert data.Q[1, 9].sum() == 0 and data.Q[1, 3].sum() == 6
    assert Q[3, 9, 0] == 2  # the input is left alone
    assert rule_text(cfg) == "at least 6 transition(s) and a state seen 5 time(s)"


def test_detector_kwargs_layers_choices_and_solve_options() -> None:
    kw = detector_kwargs({"lam": 5.0}, solve={"warm_start": True, "problem": "partial"})
    assert kw == {"lam": 5.0, "warm_start": True, "problem": "partial"}
    assert detector_kwargs() == {}  # JointIRLDetector's own defaults are the project's
    with pytest.raises(ValueError, match="score"):
        detector_kwargs(solve={"score": "chi2"})  # a detection choice, not a solve option
    assert "score" not in SOLVE_OPTIONS
