"""The HTTP API's answers as small frozen values (``shared/CONTRACT.md`` section 3).

Each keeps the body it was read from (``to_dict()``): fields the service adds later stay
reachable there, since the API's bodies are open to additions.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any


def _time(text: str | None) -> dt.datetime | None:
    return None if text is None else dt.datetime.fromisoformat(text)


@dataclass(frozen=True)
class _Body:
    raw: dict[str, Any] = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON body as the service sent it."""
        return dict(self.raw)


@dataclass(frozen=True)
class Health(_Body):
    """``GET /healthz``: ``ok`` or ``degraded`` (then ``reason``), and whether an answer exists."""

    status: str
    solved: bool
    reason: str | None

    @classmethod
    def of(cls, d: dict[str, Any]) -> Health:
        return cls(d, d["status"], bool(d.get("solved", False)), d.get("reason"))


@dataclass(frozen=True)
class Solve(_Body):
    """A solve summary (``POST /v1/solve``, ``Reward.solve``)."""

    status: str  # optimal, time_limit, infeasible, no_data, error, ...
    seconds: float  # [s] the solve's wall time
    iterations: int
    warm_start: bool
    method: str
    agents: int

    @classmethod
    def of(cls, d: dict[str, Any]) -> Solve:
        return cls(
            d,
            d["status"],
            float(d["seconds"]),
            int(d["iterations"]),
            bool(d["warm_start"]),
            d.get("method", ""),
            int(d.get("agents", 0)),
        )


@dataclass(frozen=True)
class Window(_Body):
    """The window an answer was computed on: simulation times [s], its agents and transitions,
    and ``taken_at``, when the service read it (everything accepted before is in it)."""

    start: float | None
    end: float | None
    agents: int
    transitions: int
    taken_at: dt.datetime | None

    @classmethod
    def of(cls, d: dict[str, Any]) -> Window:
        return cls(
            d,
            d.get("start"),
            d.get("end"),
            int(d["agents"]),
            int(d["transitions"]),
            _time(d.get("taken_at")),
        )


@dataclass(frozen=True)
class Reward(_Body):
    """``GET /v1/reward``: R_0 over the states, the answer's window and solve."""

    states: list[str]
    r0: list[float]  # (n,) R_0 in the order of ``states``
    solved_at: dt.datetime
    window: Window
    solve: Solve
    threshold: float
    metric: str
    stale: bool  # the latest solve did not replace this answer (``stale_reason`` says why)
    stale_reason: str | None

    @classmethod
    def of(cls, d: dict[str, Any]) -> Reward:
        solved_at = _time(d["solved_at"])
        assert solved_at is not None
        return cls(
            d,
            list(d["states"]),
            [float(x) for x in d["r0"]],
            solved_at,
            Window.of(d["window"]),
            Solve.of(d["solve"]),
            float(d["threshold"]),
            d["metric"],
            bool(d.get("stale", False)),
            d.get("stale_reason"),
        )

    def r0_by_state(self) -> dict[str, float]:
        return dict(zip(self.states, self.r0, strict=True))


@dataclass(frozen=True)
class Agent(_Body):
    """An agent object: its score against the threshold, visited states with their rewards,
    and (when computed) its explanation."""

    agent_id: str
    score: float  # the detection measure ``Reward.metric`` names (averaged over solves)
    distance: float  # this solve's raw measure (the contract's first field)
    flagged: bool
    visited_states: list[str]
    reward: dict[str, float]  # R_i on the visited states
    transitions: int
    explanation: dict[str, Any] | None

    @classmethod
    def of(cls, d: dict[str, Any]) -> Agent:
        return cls(
            d,
            d["agent_id"],
            float(d.get("score", d["distance"])),
            float(d["distance"]),
            bool(d["flagged"]),
            list(d["visited_states"]),
            {k: float(v) for k, v in d["reward"].items()},
            int(d.get("transitions", 0)),
            d.get("explanation"),
        )

    @property
    def summary(self) -> str | None:
        """The explanation in words."""
        return None if self.explanation is None else self.explanation.get("summary")


@dataclass(frozen=True)
class Agents(_Body):
    """``GET /v1/agents`` (``total``: the agents matching, before ``limit``/``offset``) and
    ``GET /v1/anomalies`` (the flagged, largest score first); iterable over ``agents``."""

    threshold: float
    agents: list[Agent]
    total: int | None
    stale: bool

    @classmethod
    def of(cls, d: dict[str, Any]) -> Agents:
        return cls(
            d,
            float(d["threshold"]),
            [Agent.of(a) for a in d["agents"]],
            d.get("total"),
            bool(d.get("stale", False)),
        )

    def __iter__(self) -> Iterator[Agent]:
        return iter(self.agents)

    def __len__(self) -> int:
        return len(self.agents)

    @property
    def ids(self) -> list[str]:
        return [a.agent_id for a in self.agents]


@dataclass(frozen=True)
class Scenario(_Body):
    """``GET /v1/scenario``: the embedded scenario's settings and its ground truth (agent_id ->
    anomalous); ``enabled`` False under ``--no-scenario``."""

    enabled: bool
    settings: dict[str, Any] | None
    labels: dict[str, bool]
    failure: str | None

    @classmethod
    def of(cls, d: dict[str, Any]) -> Scenario:
        return cls(
            d, bool(d["enabled"]), d.get("settings"), dict(d.get("labels") or {}), d.get("failure")
        )
