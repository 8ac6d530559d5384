"""The transition model the worker fits on: re-estimated on a schedule, held in between.

P describes the road and the discretisation, not the drivers who happen to be in the window,
and it changes little from one period to the next (10 % of the drivers replaced moves its
entries by 0.002 on average, benchmarks/scale_pool.py at 1000 drivers). Re-estimating it at
every solve costs more than it buys: every agent's block of the program depends on P, so a new
P invalidates every cut and basis the decomposition kept (solver.decompose), and the re-solve
is as slow as a cold one. Held between refreshes, only the blocks of agents whose policy or
visited states changed are new.

The rule (``ModelRefresh.P``): estimate P from the window's transition counts when there is no
estimate yet, when ``refresh_s`` simulated seconds have passed since the last one, or when the
window holds at least twice the transitions the last estimate was made from (so the model
grows with the window while it fills at start-up, instead of keeping the first seconds' P for
a whole refresh period). ``refresh_s = 0`` re-estimates at every solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detection.pipeline import PipelineConfig, TransitionModel

GROWTH = 2.0  # re-estimate when the window holds this many times the model's transitions


@dataclass(frozen=True)
class HeldModel:
    """One estimate: P (m, n, n), the window end it was made at and its transition count."""

    P: NDArray[np.float64]
    t_end: float
    transitions: int


class ModelRefresh:
    """Hands out the P to fit on (see the module docstring for when it is re-estimated)."""

    def __init__(self, cfg: PipelineConfig, refresh_s: float) -> None:
        if not refresh_s >= 0:
            raise ValueError(f"refresh_s: must be >= 0, got {refresh_s}")
        self.cfg = cfg
        self.refresh_s = float(refresh_s)
        self.held: HeldModel | None = None
        self.estimates = 0  # how many times P was estimated (for tests and logs)

    def due(self, t_end: float, transitions: int) -> bool:
        """Whether a window ending at ``t_end`` with ``transitions`` transitions needs a new P."""
        h = self.held
        return (
            h is None
            or self.refresh_s == 0
            or t_end - h.t_end >= self.refresh_s
            or t_end < h.t_end  # time went backwards: a new simulation run or a reset store
            or transitions >= GROWTH * max(h.transitions, 1)
        )

    def P(self, D: NDArray[np.int64], n_agents: int, t_end: float) -> NDArray[np.float64]:
        """P (m, n, n) for a solve of the window with counts ``D`` ending at ``t_end``."""
        transitions = int(np.asarray(D).sum())
        if self.due(t_end, transitions):
            P = TransitionModel(self.cfg, D, n_agents).P()
            self.held = HeldModel(P, float(t_end), transitions)
            self.estimates += 1
        assert self.held is not None
        return self.held.P
