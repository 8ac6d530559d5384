"""Immutable values the worker publishes and the routes read (no FastAPI, no HiGHS here)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.ingest.producers import split_key
from solver.result import SolveInfo

# the fields of the solver's SolveInfo the solve object serves, after the contract's six
# (service.api.schemas.Solve), and those of them rounded to the microsecond [s]
SERVED_INFO = (
    "solver",
    "blocks",
    "backend",
    "nodes",
    "cpus",
    "rounds",
    "master_seconds",
    "subproblem_seconds",
    "transfer_seconds",
    "retried_batches",
    "cached",
)
ROUNDED_INFO = frozenset({"master_seconds", "subproblem_seconds", "transfer_seconds"})


@dataclass(frozen=True)
class SolveSummary:
    """What one solve did: the solver's own account (``info``) and the service's around it.

    ``status`` is the detector's (``optimal``, ``time_limit``, ``infeasible``, ``error``, ...) or
    ``no_data`` when no agent had enough samples to enter the program. ``info`` is None when no
    program was solved (no data, or an error before HiGHS answered).
    """

    status: str
    seconds: float  # wall time of the whole solve (model estimate + program + HiGHS) [s]
    agents: int  # agents in the program
    transitions: int = 0  # transitions in the window that estimated P
    message: str | None = None  # why a solve failed
    info: SolveInfo | None = None  # the detector's solve_ (HiGHS's time, phases, backend)

    @classmethod
    def of(
        cls, info: SolveInfo, seconds: float, transitions: int, message: str | None = None
    ) -> SolveSummary:
        """The summary of a solve that ran the program and reported ``info``."""
        return cls(str(info.status), seconds, int(info.agents), transitions, message, info)

    @property
    def iterations(self) -> int:
        return 0 if self.info is None else int(self.info.iterations)

    @property
    def warm_start(self) -> bool:
        return False if self.info is None else bool(self.info.warm_start)

    @property
    def method(self) -> str:
        return "lp" if self.info is None else str(self.info.method)

    @property
    def objective(self) -> float | None:
        obj = None if self.info is None else self.info.objective
        return None if obj is None else float(obj)

    def to_dict(self) -> dict[str, Any]:
        """The contract's ``solve`` object with the extras (``service.api.schemas.Solve``)."""
        info = (
            SolveInfo(self.status, 0.0, 0, False, "lp", self.agents)
            if self.info is None
            else self.info
        )
        extra = {k: getattr(info, k) for k in SERVED_INFO}
        return {
            "status": self.status,
            "seconds": round(self.seconds, 6),
            "iterations": self.iterations,
            "warm_start": self.warm_start,
            "method": self.method,
            "agents": self.agents,
            "solver_seconds": None if self.info is None else round(float(info.seconds), 6),
            "objective": self.objective,
            "transitions": self.transitions,
            "message": self.message,
            **{k: round(float(v), 6) if k in ROUNDED_INFO else v for k, v in extra.items()},
        }


@dataclass(frozen=True)
class WindowInfo:
    """The window a result was computed on (simulation time [s]), and when the solve read it
    (wall clock, UTC: every batch accepted before that is in it)."""

    start: float | None
    end: float | None
    agents: int  # agents in the program
    transitions: int  # transitions that estimated P
    taken_at: dt.datetime | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": self.start,
            "end": self.end,
            "agents": self.agents,
            "transitions": self.transitions,
            "taken_at": None if self.taken_at is None else self.taken_at.isoformat(),
        }


@dataclass(frozen=True)
class AgentResult:
    """One agent's answer. ``reward`` is R_i over all n states (unvisited entries equal R_0)."""

    agent_id: str
    distance: float  # this solve's detection measure (the metric's raw score)
    flagged: (
        bool  # the stable flag (service.solving.flags): averaged score against averaged threshold
    )
    visited: tuple[int, ...]  # state indices the agent visited in the window
    reward: tuple[float, ...]  # (n,)
    slack: float  # elastic margin slack; > 0: no bounded reward explains the behaviour
    samples: int  # samples in the window
    transitions: int  # transitions in the window
    last_t: float  # newest sample time [s]
    score: float = 0.0  # the score averaged over recent solves, which the flag compares
    flagged_since: float | None = None  # [s] window end of the solve that raised the flag
    history: tuple[tuple[float, float], ...] = ()  # (window end [s], raw score), oldest first
    # detection.explain's words and numbers behind ``distance``; None when not computed
    explanation: Mapping[str, Any] | None = field(default=None, compare=False)

    def to_dict(self, states: tuple[str, ...], threshold: float | None = None) -> dict[str, Any]:
        """The contract's agent object; ``threshold`` re-thresholds the flag (``?eps=``) on the
        averaged score."""
        flagged = self.flagged if threshold is None else self.score > threshold
        source, run, _ = split_key(self.agent_id)
        return {
            "agent_id": self.agent_id,
            "distance": self.distance,
            "score": self.score,
            "flagged": bool(flagged),
            "flagged_since": self.flagged_since,
            "history": [{"t": t, "score": x} for t, x in self.history],
            "visited_states": [states[s] for s in self.visited],
            "reward": {states[s]: self.reward[s] for s in self.visited},
            "slack": self.slack,
            "samples": self.samples,
            "transitions": self.transitions,
            "last_t": self.last_t,
            "source": source,
            "run": run,
            "explanation": None if self.explanation is None else dict(self.explanation),
        }


@dataclass(frozen=True)
class DetectionResult:
    """A whole solve's answer; agents sorted by id, ``by_distance`` largest averaged score first;
    ``threshold`` is the averaged threshold the flags compare with (service.solving.flags)."""

    states: tuple[str, ...]  # (n,) state labels
    r0: tuple[float, ...]  # (n,) R_0
    threshold: float
    metric: str
    agents: tuple[AgentResult, ...]
    solved_at: dt.datetime
    window: WindowInfo
    solve: SolveSummary
    index: Mapping[str, int] = field(repr=False)
    by_distance: tuple[int, ...] = field(repr=False)

    def agent(self, agent_id: str) -> AgentResult | None:
        i = self.index.get(agent_id)
        return None if i is None else self.agents[i]

    def flagged(self, threshold: float | None = None) -> list[AgentResult]:
        """Flagged agents, largest score first (re-thresholded when ``threshold`` is given)."""
        out = [self.agents[i] for i in self.by_distance]
        if threshold is None:
            return [a for a in out if a.flagged]
        return [a for a in out if a.score > threshold]


def make_result(
    *,
    states: tuple[str, ...],
    r0: NDArray[np.float64],
    threshold: float,
    metric: str,
    agents: list[AgentResult],
    window: WindowInfo,
    solve: SolveSummary,
) -> DetectionResult:
    """Build a ``DetectionResult`` with its lookup tables."""
    ordered = tuple(sorted(agents, key=lambda a: a.agent_id))
    by_distance = tuple(
        sorted(range(len(ordered)), key=lambda i: (-ordered[i].score, ordered[i].agent_id))
    )
    return DetectionResult(
        states=states,
        r0=tuple(float(x) for x in r0),
        threshold=float(threshold),
        metric=metric,
        agents=ordered,
        solved_at=dt.datetime.now(dt.UTC),
        window=window,
        solve=solve,
        index={a.agent_id: i for i, a in enumerate(ordered)},
        by_distance=by_distance,
    )


@dataclass(frozen=True)
class WorkerState:
    """What the routes read, swapped atomically by the worker.

    ``result`` is the last usable answer; ``stale`` says the latest solve did not replace it
    (failed or timed out), ``reason`` why. ``stream_gap``: the latest hole (from, to) [s] in
    the stream that the clock jumped over, as the solve's window saw it (the page marks it).
    """

    result: DetectionResult | None = None
    last_solve: SolveSummary | None = None
    stale: bool = False
    reason: str | None = None
    solves: int = 0
    stream_gap: tuple[float, float] | None = None
