"""The observation record of the contract (``shared/CONTRACT.md`` section 1), and its validation.

One sample of one follower (the *agent*) at one time. Pure Python: no SUMO needed, so the service,
the offline tools and the tests share it.

The optional position fields ``x``, ``y`` (in the road's own plane) and ``pos`` (distance along the
road) [m] are for the live page: validated (finite numbers), kept and served, never used by the
detector. ``to_dict`` writes them only when set, so a stream without positions reads as before.

Every number has bounds (``BOUNDS``), wide enough for any real road and narrow enough that no
value reaches the features as an infinity or an integer that overflows a packed column: a value
outside them is an ``ObservationError`` naming the field, like any other invalid value.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

FIELDS = (
    "agent_id",
    "t",
    "speed",
    "accel",
    "lane",
    "leader_id",
    "leader_speed",
    "gap",
    "x",
    "y",
    "pos",
)
POSITION_FIELDS = ("x", "y", "pos")  # optional, never used by the detector

# The closed range [lo, hi] of every numeric field. lane: an index that fits any packed integer
# column; speed 150 m/s = 540 km/h; accel 50 m/s^2 = 5 g, beyond any braking or launch; gap 10 km,
# beyond any sensor's range; positions 1e8 m, beyond any projected coordinate on Earth; t 1e10 s
# (317 years), which holds Unix time in seconds.
BOUNDS: dict[str, tuple[float, float]] = {
    "t": (-1e10, 1e10),  # [s]
    "speed": (0.0, 150.0),  # [m/s]
    "accel": (-50.0, 50.0),  # [m/s^2]
    "lane": (0, 255),
    "leader_speed": (0.0, 150.0),  # [m/s]
    "gap": (0.0, 10_000.0),  # [m]
    "x": (-1e8, 1e8),  # [m]
    "y": (-1e8, 1e8),  # [m]
    "pos": (-1e8, 1e8),  # [m]
}
LANE_MAX = int(BOUNDS["lane"][1])
_T, _SPEED, _ACCEL, _GAP, _XY = (BOUNDS[k] for k in ("t", "speed", "accel", "gap", "x"))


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


def _number(d: Mapping[str, Any], name: str, *, optional: bool) -> float | None:
    if name not in d or d[name] is None:
        if optional:
            return None
        raise ObservationError(name, "field required")
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ObservationError(name, f"must be a number, got {type(v).__name__}")
    lo, hi = BOUNDS[name]
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float's range
        raise ObservationError(name, f"must be a number in [{lo:g}, {hi:g}]") from None
    if not lo <= x <= hi:  # NaN fails too
        raise ObservationError(name, f"must be a number in [{lo:g}, {hi:g}], got {x:g}")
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
    if type(lane) is not int or not 0 <= lane <= LANE_MAX:
        return None
    if type(t) not in num or type(speed) not in num:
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
    # the comparisons fail for NaN, as in _checked; leader_speed has speed's bounds, y and pos x's
    if not (_T[0] <= t <= _T[1] and _SPEED[0] <= speed <= _SPEED[1]):
        return None
    if accel is not None and not _ACCEL[0] <= accel <= _ACCEL[1]:
        return None
    for p in (x, y, pos):
        if p is not None and not _XY[0] <= p <= _XY[1]:
            return None
    if leader_id is not None and not (
        _SPEED[0] <= leader_speed <= _SPEED[1] and _GAP[0] <= gap <= _GAP[1]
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
    t = _number(d, "t", optional=False)
    speed = _number(d, "speed", optional=False)
    accel = _number(d, "accel", optional=True)
    lane = d.get("lane")
    if isinstance(lane, bool) or not isinstance(lane, int) or not 0 <= lane <= LANE_MAX:
        raise ObservationError("lane", f"must be an integer in [0, {LANE_MAX}]")
    leader_id = d.get("leader_id")
    if leader_id is not None and (not isinstance(leader_id, str) or not 1 <= len(leader_id) <= 128):
        raise ObservationError("leader_id", "must be null or a string of 1-128 characters")
    leader_speed = _number(d, "leader_speed", optional=True)
    gap = _number(d, "gap", optional=True)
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
    x = _number(d, "x", optional=True)
    y = _number(d, "y", optional=True)
    pos = _number(d, "pos", optional=True)
    assert t is not None and speed is not None
    return Observation(agent_id, t, speed, lane, accel, leader_id, leader_speed, gap, x, y, pos)
