"""The project's default pipeline and detector settings, shared by `tas detect` and case study B.

One configuration serves both anomaly profiles of case study B (see docs/case-b.md for the
measurements behind each choice).
"""

from __future__ import annotations

from typing import Any

from detection.pipeline import PipelineConfig
from solver.discretize import Discretization

DEFAULT_PIPELINE = PipelineConfig(
    disc=Discretization(),
    sample_period_s=None,
    min_transitions=1,
    min_state_samples=5,  # a state seen fewer times gives a policy by chance
    prior="uniform",
    alpha=0.0,
)

# Keyword arguments of solver.JointIRLDetector; callers override single keys. Beyond the
# solver's defaults (docs/case-b.md, "The ladder"): shared action costs in the reward, the
# regret under R_0 (where a driver dwells and what it does there) as the detection measure,
# a margin of 0.01, the unvisited-state rows for every action and the majority-dwelling term
# (with the model's training dwelling when the model has one,
# detection.pipeline.TransitionModel.dwelling).
DEFAULT_DETECTOR: dict[str, Any] = {
    "threshold": "auto",
    "action_cost": True,
    "score": "regret",
    "beta": 0.01,
    "unvisited": "all",
    "dwell_weight": 1000.0,  # R_0 makes the majority's dwelling states its peaks (docs/case-b.md)
}
