"""Formulation: how ``JointIRLDetector`` departs from the program as printed, for experiments
and tests that measure each departure (``JointIRLDetector(formulation=Formulation(...))``).

The formulation as printed fails on real data in four ways; each field below handles one:

1. Trivial reward with a variable margin. With beta a decision variable (beta >= 0) the
   optimum can be beta = 0 with every R_i = R_0 constant: a constant reward makes every policy
   optimal, costs nothing in the distance term, and flags nobody. Handling: in
   ``beta_mode="variable"`` beta_s has the floor ``beta_floor`` (None: the detector's
   ``beta``) > 0, so every reward must make its policy optimal by a positive margin, which a
   constant reward cannot (``beta_floor=0`` restores the printed problem).
2. One unexplainable agent makes everything infeasible. With a fixed beta > 0, an agent whose
   empirical policy no bounded reward makes strictly optimal (the paper's Example III.1, or
   noisy counts) has no feasible R_i, and the joint program, hence everybody's answer, is
   infeasible. Handling (``elastic=True``): each agent's margin rows get a slack_i >= 0,
   measured in units of beta, that costs ``slack_penalty`` (rho, default 100) times the cost
   lam/N of flagging the agent per margin's worth; slack is thus dearer than flagging in the
   LP and in the MILP, and is used only where no reward meets the margin. The detector's
   ``slack_`` reports it in the units of the margin rows (beta * slack, so slack_i = beta: no
   margin at all): slack_i > 0 means no reward in the bounds explains agent i's behaviour by
   the margin beta.
3. Uninformative rows. Where another action has the same transition row as the policy's
   action, the margin row reads 0 >= beta_s: with a fixed beta it is infeasible (or forces
   slack on every agent visiting s), with a variable beta it forces beta_s = 0. Handling
   (``drop_uninformative=True``): such rows are removed (``solve_.dropped_rows`` counts them);
   an equal transition row gives no evidence either way.
4. Scale of the distances. d(R_0, R_i) grows with beta (a larger margin needs a larger
   reward range) and shrinks with lam, and rewards are defined only up to a positive affine
   map, so a fixed eps means different things on different data. Handling (``normalize``):
   the distances are divided by the range of R_0 on the states anyone visited
   (max - min of R_0 over the union of visited states), and the L1 distance is averaged over
   the compared states: score_i = ||H_i (R_0 - R_i)||_1 / (h_i * range) for "l1" and
   ||H_i (R_0 - R_i)||_inf / range for "linf". Both are invariant to R -> a R + b (a > 0)
   applied to all rewards and lie in [0, 1] when R_i stays within R_0's range.
   ``normalize=False`` gives the paper's raw ||.||_1 or ||.||_inf.

Two more fields change how the program is built, not what it means: ``merge_identical``
solves agents with equal policies as one block weighted by their number (same optimum), and
``null_action`` names the action whose cost is 0 with action costs (None: the action the
agents' policies choose most often).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_SLACK_PENALTY = 100.0
BETA_MODES: tuple[str, ...] = ("fixed", "variable")


@dataclass(frozen=True)
class Formulation:
    """The program's departures from the paper as printed (module docstring, one per field)."""

    beta_mode: str = "fixed"  # "fixed": beta_s = beta; "variable": beta_s >= floor, rewarded
    beta_floor: float | None = None  # the floor of a variable beta_s; None: the detector's beta
    elastic: bool = True  # margin slack, priced at slack_penalty
    drop_uninformative: bool = True  # remove margin rows whose two transition rows coincide
    normalize: bool = True  # distances in units of R_0's range (and averaged, for L1)
    slack_penalty: float = DEFAULT_SLACK_PENALTY  # rho: one margin's slack, in units of lam/N
    merge_identical: bool = True  # agents with equal policies share one block
    null_action: int | None = None  # the action of cost 0; None: the policies' most common

    def check(self) -> None:
        """Raise ValueError naming the first field (``formulation.<field>``) out of range."""
        if self.beta_mode not in BETA_MODES:
            raise ValueError(
                f"formulation.beta_mode: must be one of {BETA_MODES}, got {self.beta_mode!r}"
            )
        floor = self.beta_floor
        if floor is not None and not (np.isfinite(floor) and floor >= 0):
            raise ValueError(f"formulation.beta_floor: must be a finite number >= 0, got {floor}")
        rho = self.slack_penalty
        if not (np.isfinite(rho) and rho > 0):
            raise ValueError(f"formulation.slack_penalty: must be a finite number > 0, got {rho}")
        null = self.null_action
        if null is not None and (
            isinstance(null, bool) or not isinstance(null, int | np.integer) or null < 0
        ):
            raise ValueError(f"formulation.null_action: must be an integer >= 0, got {null!r}")
        for name in ("elastic", "drop_uninformative", "normalize", "merge_identical"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"formulation.{name}: must be True or False")
