"""The ladder of case study B: the method as printed, then one change at a time.

Each rung keeps everything of the previous one and adds one change, so the table shows what each
change buys. The last rung is the project default (``tas.defaults``), used by `tas detect`.
"""

from __future__ import annotations

from experiments.case_b_eval import EPS, Variant, with_detector
from tas.defaults import DEFAULT_DETECTOR, DEFAULT_PIPELINE
from tas.pipeline import PipelineConfig

AS_PRINTED = Variant(
    name="as printed",
    pipeline=PipelineConfig(),
    # beta a decision variable >= 0, hard margins, every row kept, raw L_inf distance on the
    # visited states: problem (P_relax) of the paper
    detector={
        "beta_mode": "variable",
        "beta_floor": 0.0,
        "elastic": False,
        "drop_uninformative": False,
        "normalize": False,
    },
    eps=EPS,
)


def variants() -> list[Variant]:
    """The rungs, in order; the last one is the default configuration."""
    v0 = AS_PRINTED
    v1 = with_detector(v0, "+ margin floor", beta_floor=None)
    v2 = with_detector(v1, "+ elastic margins", elastic=True)
    v3 = with_detector(v2, "+ drop uninformative rows", drop_uninformative=True)
    v4 = with_detector(v3, "+ normalised distance", normalize=True)
    ladder = [v0, v1, v2, v3, v4]
    default = Variant(DEFAULT_NAME, DEFAULT_PIPELINE, dict(DEFAULT_DETECTOR), eps=EPS)
    return [*ladder, default]


DEFAULT_NAME = "default"
