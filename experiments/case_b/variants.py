"""The ladder of case study B: the method as printed, then one change at a time.

Each rung keeps everything of the previous one and adds one change, so the table shows what each
change buys. The last rung is the project default (``JointIRLDetector()``), used by
`tas detect`; the state-design candidates and the tried variants branch off the last distance rung.
"""

from __future__ import annotations

from dataclasses import replace

from detection.defaults import DEFAULT_PIPELINE, HEADWAY_DISCRETIZATION
from detection.pipeline import PipelineConfig
from experiments.case_b.evaluate import EPS, Variant, with_detector, with_formulation, with_pipeline
from solver import PAPER, Formulation, JointIRLDetector
from solver.discretize import Discretization

AS_PRINTED = Variant(
    name="as printed",
    pipeline=PipelineConfig(),
    # beta a decision variable >= 0, hard margins, every row kept, raw L_inf distance on the
    # visited states: problem (P_relax) of the paper
    detector={
        **PAPER,
        "formulation": Formulation(
            beta_mode="variable",
            beta_floor=0.0,
            elastic=False,
            drop_uninformative=False,
            normalize=False,
        ),
    },
    eps=EPS,
)


def variants() -> list[Variant]:
    """The rungs, in order; the last one is the default configuration."""
    v0 = AS_PRINTED
    v1 = with_formulation(v0, "+ margin floor", beta_floor=None)
    v2 = with_formulation(v1, "+ elastic margins", elastic=True)
    v3 = with_formulation(v2, "+ drop uninformative rows", drop_uninformative=True)
    v4 = with_formulation(v3, "+ normalised distance", normalize=True)
    v5 = with_formulation(v4, "+ fixed margin", beta_mode="fixed", beta_floor=None)
    v6 = with_pipeline(v5, DISTANCE_NAME, min_state_samples=DEFAULT_PIPELINE.min_state_samples)
    *beyond, last = beyond_policy(v6)
    # fixed thresholds are reported for the method as printed, the last rung that scores the
    # distance and the default only
    quiet = [replace(v, eps=()) for v in (v1, v2, v3, v4, v5, *beyond)]
    ladder = [v0, *quiet[:5], v6, *quiet[5:], last]
    if last.pipeline != DEFAULT_PIPELINE or _params(last.detector) != _params({}):
        raise AssertionError("the last rung must be the project default (JointIRLDetector())")
    return [*ladder, *candidates(v6), *tried(v6)]


# Time-headway cuts from the driver profiles (sumo_scenarios/config.py), not from any pool: IDM's
# desired headway s0/v + T at 15..30 m/s is 0.73..0.77 s (aggressive), 1.57..1.63 s (normal),
# 2.17..2.83 s (cautious); 1.1 s and 1.9 s lie between the groups, 3 s above the cautious one.
HEADWAY_CUTS_S = (1.1, 1.9)


def candidates(default: Variant) -> list[Variant]:
    """State design and policy extraction measured on top of the last distance rung (not
    adopted).

    Time headway: the gap dimension is gap / speed [s] cut at ``HEADWAY_CUTS_S`` (27 states, as
    the paper's), labels ``v<27|dv-4..4|thw1.1..1.9``. Entry window: each agent's policy (eq. 3)
    from the first 3 samples (3 s) of every stay in a state, i.e. its reaction on entering the
    state rather than the equilibrium dwell, where every driver keeps its speed; the transition
    model P still uses every transition. The third rung is the time headway (without the entry
    window) with one sample every 3 s, the sampling that helped on the cautious profile in the
    first --runs 3 run after the slack re-pricing (docs/case-b.md).
    """
    thw = replace(default.pipeline.disc, gap_mode="headway", headway_cuts_s=HEADWAY_CUTS_S)
    default = replace(default, eps=())
    v1 = with_pipeline(default, "+ time headway gap/speed (cuts 1.1, 1.9 s)", disc=thw)
    v2 = with_pipeline(v1, "+ policy from the first 3 s of each stay", entry_window=3)
    v3 = with_pipeline(v1, "+ time headway and 3 s sampling period", sample_period_s=3.0)
    return [v1, v2, v3]


def beyond_policy(v: Variant) -> list[Variant]:
    """The rungs after the last distance rung; the last one is the default.

    Action costs: shared costs c_a of braking, accelerating and changing lanes in the reward
    (``JointIRLDetector(action_cost=True)``); without them no state reward explains a driver
    who keeps speed and lane in every state, and every agent needs margin slack. Dwelling
    regret: the detection measure is the reward per step an agent forgoes, under R_0, in the
    states it spends its time in (``score="regret"``), which sees *where* drivers settle, the
    difference the distance cannot see (docs/case-b.md). Then the margin 0.01 (rewards at a
    scale where the regret's floor of 1 % of R_0's range is not dominated by the tie-break
    terms) and the unvisited-state rows for every action (with them, the minority cannot
    set R_0 on the states only it visits). Last, the majority-dwelling term: R_0 must also make the
    states where the majority (the larger occupancy cluster) spends its time the best reachable ones
    (``dwell_weight``), so that which group R_0 follows on the shared states is not left
    to the policies, which both groups share there. That rung estimates the majority's
    dwelling from the pool alone (``reference=False``); the default takes it from the training
    trajectories instead (``TransitionModel.dwelling``, their larger occupancy cluster): at 40 %
    anomalous the pool's larger cluster can be the anomalous one, the training traffic's (20 %)
    is the ordinary one. Then the term's weight 1000 instead of 300 (screened with the
    training dwelling, docs/case-b.md). Last, the robust chi-square score on the headway states
    (``solver.occupancy``): two-sided in the drivers' short headways and speed changes, where
    the regret is linear in the occupancy.
    """
    v1 = with_detector(v, "+ action costs", action_cost=True)
    v2 = with_detector(v1, "+ regret score (dwelling and actions)", score="regret")
    v3 = with_detector(v2, "+ margin 0.01", beta=0.01)
    v4 = with_detector(v3, "+ every-action unvisited rows", unvisited="all")
    v5 = replace(with_detector(v4, TERM_NAME, dwell_weight=300.0), reference=False)
    v6 = replace(v5, name=REFERENCE_NAME, reference=True)
    v7 = with_detector(v6, WEIGHT_NAME, dwell_weight=JointIRLDetector().dwell_weight)
    v8 = with_pipeline(
        with_detector(v7, "", score="chi2"), DEFAULT_NAME, disc=HEADWAY_DISCRETIZATION
    )
    return [v1, v2, v3, v4, v5, v6, v7, v8]


def tried(default: Variant) -> list[Variant]:
    """Changes measured on top of the last distance rung and not kept (they did not help)."""
    finer = Discretization(
        dv_cuts_mps=(-1.0, 1.0),
        gap_cuts_m=tuple(float(g) for g in range(30, 140, 10)),
        accel_cuts_mps2=(0.0,),
    )
    default = replace(default, eps=())
    return [
        with_pipeline(default, "tried: finer dv/gap bins, sign-only accel", disc=finer),
        with_pipeline(default, "tried: 3 s sampling period", sample_period_s=3.0),
        with_pipeline(default, "tried: state-pooled prior", prior="state-pooled"),
    ]


def _params(kw: dict[str, object]) -> dict[str, object]:
    """Every hyperparameter of a detector built with ``kw`` (defaults filled in)."""
    d = JointIRLDetector(**kw)  # type: ignore[arg-type]
    return {k: v for k, v in vars(d).items() if not k.startswith("_")}


DISTANCE_NAME = "+ 5 samples per visited state"
TERM_NAME = "+ majority dwelling term"
REFERENCE_NAME = "+ dwelling of the training traffic"
WEIGHT_NAME = "+ dwelling weight 1000"
DEFAULT_NAME = "+ chi-square score on headway states (default)"
