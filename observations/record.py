"""The observation record of the contract (``shared/CONTRACT.md`` section 1), and its validation.

One sample of one follower (the *agent*) at one time. Pure Python: no SUMO needed, so the service,
the offline tools and the tests share it.

The optional position fields ``x``, ``y`` (in the road's own plane) and ``pos`` (distance along the
road) [m] are for the live page: validated (finite numbers), kept and served, never used by the
detector. ``to_dict`` writes them only when set, so a stream without positions reads as before.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

FIELDS = ("agent_id", "t", "speed", "accel", "lane", "leader_id", "leader_speed", "gap", "x", "y",
          "pos")  # fmt: skip
POSITION_FIELDS = ("x", "y", "pos")  # optional, never used by the detector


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
    x: float | None = None  # [m] front bumper in the road's plane (optional; the live page)
    y: float | None = None  # [m]
    pos: float | None = None  # [m] distance along the road (optional; the live page)

    def to_dict(self) -> dict[str, Any]:
        """The contract's JSON object (field order as in the contract; positions only if set)."""
        d: dict[str, Any] = {
            "agent_id": self.agent_id,
            "t": self.t,
            "speed": self.speed,
            "accel": self.accel,
            "lane": self.lane,
            "leader_id": self.leader_id,
            "leader_speed": self.leader_speed,
            "gap": self.gap,
        }
        if self.x is not None:
            d["x"] = self.x
        if self.y is not None:
            d["y"] = self.y
        if self.pos is not None:
            d["pos"] = self.pos
        return d

    @property
    def has_position(self) -> bool:
        return self.x is not None or self.pos is not None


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
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float's range
        raise ObservationError(name, "must be finite") from None
    if not math.isfinite(x):
        raise ObservationError(name, "must be finite")
    if minimum is not None and x < minimum:
        raise ObservationError(name, f"must be >= {minimum:g}, got {x:g}")
    return x


_FIELD_SET = frozenset(FIELDS)
_PLAIN_NUMBERS = (float, int)  # exact types: bool and other subclasses take the full check


def observation_from_dict(d: Mapping[str, Any]) -> Observation:
    """Validate one JSON object against the contract; raises ObservationError naming the field."""
    o = _plain_valid(d)
    return o if o is not None else _checked(d)


def _plain_valid(d: Any) -> Observation | None:
    """The common case in one pass (about half the time of ``_checked``, which the service's
    ingest rate needs): a plain dict whose every value has its plain JSON type and lies in range.
    None whenever anything else is the case: ``_checked`` then decides and names the field.
    It accepts only what ``_checked`` accepts, with the same result (tested on random objects)."""
    if type(d) is not dict or not d.keys() <= _FIELD_SET:
        return None
    g: Callable[[str], Any] = d.get  # Any: the types are checked one by one below
    agent_id, t, speed, lane = g("agent_id"), g("t"), g("speed"), g("lane")
    accel, leader_id, leader_speed, gap = g("accel"), g("leader_id"), g("leader_speed"), g("gap")
    x, y, pos = g("x"), g("y"), g("pos")
    num = _PLAIN_NUMBERS
    if type(agent_id) is not str or not 1 <= len(agent_id) <= 128:
        return None
    if type(lane) is not int or lane < 0 or type(t) not in num or type(speed) not in num:
        return None
    if accel is not None and type(accel) not in num:
        return None
    if (x is not None and type(x) not in num) or (y is not None and type(y) not in num):
        return None
    if pos is not None and type(pos) not in num:
        return None
    if leader_id is None:
        if leader_speed is not None or gap is not None:
            return None
    elif type(leader_id) is not str or not 1 <= len(leader_id) <= 128:
        return None
    elif type(leader_speed) not in num or type(gap) not in num:
        return None
    try:  # every value is a plain int or float now; an int beyond float's range: None
        t, speed = float(t), float(speed)
        accel = None if accel is None else float(accel)
        if leader_id is not None:
            leader_speed, gap = float(leader_speed), float(gap)
        x = None if x is None else float(x)
        y = None if y is None else float(y)
        pos = None if pos is None else float(pos)
    except OverflowError:
        return None
    finite = math.isfinite
    if not (finite(t) and finite(speed) and speed >= 0.0):
        return None
    if accel is not None and not finite(accel):
        return None
    for p in (x, y, pos):
        if p is not None and not finite(p):
            return None
    if leader_id is not None and not (
        finite(leader_speed) and leader_speed >= 0.0 and finite(gap) and gap >= 0.0
    ):
        return None
    return Observation(agent_id, t, speed, lane, accel, leader_id, leader_speed, gap, x, y, pos)


def _checked(d: Mapping[str, Any]) -> Observation:
    """Every rule of the contract, one field after the other, naming the first that fails."""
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
    x = _number(d, "x", optional=True, minimum=None)
    y = _number(d, "y", optional=True, minimum=None)
    pos = _number(d, "pos", optional=True, minimum=None)
    assert t is not None and speed is not None
    return Observation(agent_id, t, speed, lane, accel, leader_id, leader_speed, gap, x, y, pos)
