"""The observation record of the contract (``shared/CONTRACT.md`` section 1), and its validation.

One sample of one follower (the *agent*) at one time. Pure Python: no SUMO needed, so the service,
the offline tools and the tests share it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

FIELDS = ("agent_id", "t", "speed", "accel", "lane", "leader_id", "leader_speed", "gap")


class ObservationError(ValueError):
    """An observation failed validation; ``field`` names the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True, slots=True)
class Observation:
    """One follower-leader sample. Units: s, m/s, m/s^2, m."""

    agent_id: str
    t: float  # [s]
    speed: float  # [m/s], >= 0
    lane: int  # 0 = rightmost
    accel: float | None = None  # [m/s^2]; None: derive from consecutive speeds
    leader_id: str | None = None
    leader_speed: float | None = None  # [m/s]; None exactly when leader_id is None
    gap: float | None = None  # [m] bumper to bumper; None when no leader

    def to_dict(self) -> dict[str, Any]:
        """The contract's JSON object (field order as in the contract)."""
        return {
            "agent_id": self.agent_id,
            "t": self.t,
            "speed": self.speed,
            "accel": self.accel,
            "lane": self.lane,
            "leader_id": self.leader_id,
            "leader_speed": self.leader_speed,
            "gap": self.gap,
        }


def _number(
    d: Mapping[str, Any], name: str, *, optional: bool, minimum: float | None
) -> float | None:
    if name not in d or d[name] is None:
        if optional:
            return None
        raise ObservationError(name, "field required")
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ObservationError(name, f"must be a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x):
        raise ObservationError(name, "must be finite")
    if minimum is not None and x < minimum:
        raise ObservationError(name, f"must be >= {minimum:g}, got {x:g}")
    return x


def observation_from_dict(d: Mapping[str, Any]) -> Observation:
    """Validate one JSON object against the contract; raises ObservationError naming the field."""
    if not isinstance(d, Mapping):
        raise ObservationError("observation", "must be a JSON object")
    unknown = set(d) - set(FIELDS)
    if unknown:
        raise ObservationError(sorted(unknown)[0], "unknown field")
    agent_id = d.get("agent_id")
    if not isinstance(agent_id, str) or not 1 <= len(agent_id) <= 128:
        raise ObservationError("agent_id", "must be a string of 1-128 characters")
    t = _number(d, "t", optional=False, minimum=None)
    speed = _number(d, "speed", optional=False, minimum=0.0)
    accel = _number(d, "accel", optional=True, minimum=None)
    lane = d.get("lane")
    if isinstance(lane, bool) or not isinstance(lane, int) or lane < 0:
        raise ObservationError("lane", "must be an integer >= 0")
    leader_id = d.get("leader_id")
    if leader_id is not None and (not isinstance(leader_id, str) or not 1 <= len(leader_id) <= 128):
        raise ObservationError("leader_id", "must be null or a string of 1-128 characters")
    leader_speed = _number(d, "leader_speed", optional=True, minimum=0.0)
    gap = _number(d, "gap", optional=True, minimum=0.0)
    if leader_id is None:
        if leader_speed is not None:
            raise ObservationError("leader_speed", "must be null when leader_id is null")
        if gap is not None:
            raise ObservationError("gap", "must be null when leader_id is null")
    else:
        if leader_speed is None:
            raise ObservationError("leader_speed", "required when leader_id is set")
        if gap is None:
            raise ObservationError("gap", "required when leader_id is set")
    assert t is not None and speed is not None
    return Observation(agent_id, t, speed, lane, accel, leader_id, leader_speed, gap)
