"""The project's default pipeline, shared by `tas detect`, the service and the benchmarks (on the
paper's case study B states, 27), and ``CHI2_PIPELINE`` / ``CHI2_DETECTOR``, the robust
chi-square score. The default detector is ``solver.JointIRLDetector()`` itself.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from detection.pipeline import PipelineConfig
from solver.discretize import Discretization

# The chi-square score's states: relative speed x time headway, no speed cut (speed says
# least of the three: normal drivers differ in desired speed). The headway cuts span
# 0.75-6 s, so that both the short headways of tailgating and the long ones of cautious
# following have bins of their own; a headway of 6 s or more reads as free driving (with
# "no leader"). docs/results.md has the measurements behind the choice.
HEADWAY_DISCRETIZATION = Discretization(
    speed_cuts_mps=(),
    gap_mode="headway",
    headway_cuts_s=(0.75, 1.0, 1.5, 2.0, 3.0, 4.5, 6.0),
)

DEFAULT_PIPELINE = PipelineConfig(
    disc=Discretization(),
    sample_period_s=None,
    min_transitions=1,
    min_state_samples=5,  # a state seen fewer times gives a policy by chance
    prior="uniform",
    alpha=0.0,
)

# The robust chi-square of each driver's shares of headway, acceleration and lane changes
# (solver.occupancy; two-sided, where the regret is linear in the occupancy) on the headway
# states: higher than the default on the benchmark's 150 s subset (docs/results.md), measured
# there as "IRL chi2"; `tas detect --score chi2` runs it.
CHI2_PIPELINE = replace(DEFAULT_PIPELINE, disc=HEADWAY_DISCRETIZATION)
CHI2_DETECTOR: dict[str, Any] = {"score": "chi2"}  # keyword arguments of JointIRLDetector
