"""The project's default pipeline, shared by `tas detect`, the service and the benchmarks; the
default detector is ``solver.JointIRLDetector()`` itself (the robust chi-square score).
``PAPER_STATES_PIPELINE`` is the same pipeline on the paper's case study B states (27), which
the paper's configuration (``solver.PAPER``) and the regret score were designed on.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from detection.pipeline import PipelineConfig
from solver.discretize import Discretization

# The default states: relative speed x time headway, no speed cut (speed says least: normal
# drivers differ in desired speed). The headway cuts span 0.75-6 s, so that both the short
# headways of tailgating and the long ones of cautious following have bins of their own; a
# headway of 6 s or more reads as free driving (with "no leader"). The score reads the short
# end of each driver's headways from these bins (solver.occupancy). docs/results.md has the
# measurements behind the choice.
HEADWAY_DISCRETIZATION = Discretization(
    speed_cuts_mps=(),
    gap_mode="headway",
    headway_cuts_s=(0.75, 1.0, 1.5, 2.0, 3.0, 4.5, 6.0),
)

DEFAULT_PIPELINE = PipelineConfig(
    disc=HEADWAY_DISCRETIZATION,
    sample_period_s=None,
    min_transitions=1,
    min_state_samples=5,  # a state seen fewer times gives a policy by chance
    prior="uniform",
    alpha=0.0,
)

PAPER_STATES_PIPELINE = replace(DEFAULT_PIPELINE, disc=Discretization())


def pipeline_for(score: str | None = None, *, paper: bool = False) -> PipelineConfig:
    """The pipeline of a detection that estimates its transition model from the data under test:
    the default, or the paper's states for the paper's configuration and for the regret and
    distance scores, which were designed on them."""
    return PAPER_STATES_PIPELINE if paper or score in ("regret", "distance") else DEFAULT_PIPELINE


def with_default_filters(cfg: PipelineConfig) -> PipelineConfig:
    """A model file's configuration (discretisation, sampling, prior) with the default per-agent
    filters: who is scored is a choice of the detection, not of the training data."""
    return replace(
        cfg,
        min_transitions=DEFAULT_PIPELINE.min_transitions,
        min_state_samples=DEFAULT_PIPELINE.min_state_samples,
    )


def detector_choices(
    *,
    score: str | None = None,
    eps: float | None = None,
    contamination: float | None = None,
    paper: bool = False,
    **params: Any,
) -> dict[str, Any]:
    """Keyword arguments of ``solver.JointIRLDetector`` for a detection: the paper's
    configuration (``solver.PAPER``) when ``paper``, overridden by ``params``, the ``score`` and
    the threshold (a fixed ``eps`` or a ``contamination`` share; neither: the automatic rule)."""
    from solver import PAPER
    from solver.thresholds import threshold_choice

    kw = {**(PAPER if paper else {}), **params}
    if score is not None:
        kw["score"] = score
    if eps is not None or contamination is not None:
        kw["threshold"] = threshold_choice(eps, contamination)
    return kw
