"""SUMO floating-car data (``sumo --fcd-output``) as contract observations (``docs/import.md``).

Streams the XML with expat (the standard library's parser: line numbers for the errors, no
tree): one ``<timestep>`` is held at a time, so memory stays constant in the file's length.

- ``lane`` is a lane id ``<edge>_<index>``; SUMO's index 0 is already the rightmost lane;
- with ``leaderID``, ``leaderSpeed``, ``leaderGap`` (``--fcd-output.max-leader-distance`` or
  ``--fcd-output.attributes``), the leader is SUMO's own (the gap front bumper to back bumper;
  ``leaderID=""`` means none); without them the leader is the next vehicle ahead on the same lane
  at the same time step, and the gap is ``pos`` of the leader minus its length minus ``pos`` of
  the follower (``pos`` is the front bumper's). FCD has no vehicle lengths: they come from
  ``vtype_lengths`` (a route or additional file's ``<vType length>``) or ``length_m``;
- ``acceleration`` when present; otherwise the detection derives it from consecutive speeds;
- ``anomalous_vtype``: a glob on the ``type`` attribute; a matching vehicle is labelled anomalous.
"""

from __future__ import annotations

import fnmatch
import xml.parsers.expat
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from observations.record import Observation
from observations.recorded import RecordingError, gap_or_zero

DEFAULT_LENGTH_M = 5.0  # SUMO's default vehicle length (passenger cars)
_CHUNK_BYTES = 1 << 16


@dataclass(frozen=True, slots=True)
class _Vehicle:
    id: str
    type: str
    speed: float  # [m/s]
    pos: float  # [m] front bumper along the lane
    lane_id: str
    lane: int
    accel: float | None  # [m/s^2]
    x: float | None
    y: float | None
    leader: tuple[str, float, float] | None  # (id, speed [m/s], gap [m]) as SUMO wrote it
    sumo_leader: bool  # the leader attributes are present (then `leader` None means none)


def lane_index(lane_id: str) -> int:
    """The lane index of a SUMO lane id ``<edge>_<index>`` (internal lanes too: ``:J0_1_0``)."""
    _, sep, tail = lane_id.rpartition("_")
    if not sep or not tail.isdigit():
        raise ValueError(f"lane {lane_id!r} is not a SUMO lane id <edge>_<index>")
    return int(tail)


def vtype_lengths(path: str | Path) -> dict[str, float]:
    """``vType`` id -> length [m] of a SUMO route or additional file (types without a length
    attribute are left out: they take the reader's default)."""
    out: dict[str, float] = {}
    p = Path(path)

    def start(name: str, attrs: dict[str, str]) -> None:
        if name == "vType" and "id" in attrs and "length" in attrs:
            try:
                out[attrs["id"]] = float(attrs["length"])
            except ValueError:
                raise RecordingError(
                    p, parser.CurrentLineNumber, f"vType {attrs['id']}: length {attrs['length']!r}"
                ) from None

    parser = xml.parsers.expat.ParserCreate()
    parser.StartElementHandler = start
    try:
        with open(p, "rb") as fh:
            parser.ParseFile(fh)
    except xml.parsers.expat.ExpatError as e:
        raise RecordingError(
            p, e.lineno, f"XML: {xml.parsers.expat.errors.messages[e.code]}"
        ) from None
    return out


def _number(attrs: dict[str, str], name: str, *, optional: bool = False) -> float | None:
    if name not in attrs:
        if optional:
            return None
        raise ValueError(f"attribute {name} missing")
    try:
        return float(attrs[name])
    except ValueError:
        raise ValueError(f"attribute {name}={attrs[name]!r} is not a number") from None


def _vehicle(attrs: dict[str, str]) -> _Vehicle:
    if "id" not in attrs:
        raise ValueError("attribute id missing")
    if "lane" not in attrs:
        raise ValueError("attribute lane missing (mesoscopic FCD has no lanes: not supported)")
    speed, pos = _number(attrs, "speed"), _number(attrs, "pos")
    assert speed is not None and pos is not None
    sumo_leader = "leaderID" in attrs
    leader = None
    if sumo_leader and attrs["leaderID"]:
        ls, lg = _number(attrs, "leaderSpeed"), _number(attrs, "leaderGap")
        assert ls is not None and lg is not None
        leader = (attrs["leaderID"], max(ls, 0.0), gap_or_zero(lg))
    return _Vehicle(
        attrs["id"],
        attrs.get("type", ""),
        max(speed, 0.0),
        pos,
        attrs["lane"],
        lane_index(attrs["lane"]),
        _number(attrs, "acceleration", optional=True),
        _number(attrs, "x", optional=True),
        _number(attrs, "y", optional=True),
        leader,
        sumo_leader,
    )


def _step_observations(
    t: float, vehicles: list[_Vehicle], lengths: dict[str, float], default_length_m: float
) -> list[Observation]:
    """One time step's observations: SUMO's leaders where written, else the next vehicle ahead
    on the same lane."""
    ahead: dict[str, _Vehicle] = {}
    by_lane: dict[str, list[_Vehicle]] = defaultdict(list)
    for veh in vehicles:
        if not veh.sumo_leader:
            by_lane[veh.lane_id].append(veh)
    for group in by_lane.values():
        group.sort(key=lambda u: u.pos)
        for back, front in zip(group, group[1:], strict=False):
            ahead[back.id] = front
    out = []
    for veh in vehicles:
        leader = veh.leader
        if not veh.sumo_leader and veh.id in ahead:
            f = ahead[veh.id]
            gap = f.pos - lengths.get(f.type, default_length_m) - veh.pos
            leader = (f.id, f.speed, gap_or_zero(gap))
        lid, ls, gap_m = leader if leader is not None else (None, None, None)
        out.append(
            Observation(
                veh.id, t, veh.speed, veh.lane, veh.accel, lid, ls, gap_m, veh.x, veh.y, veh.pos
            )
        )
    return out


def read_fcd(
    path: str | Path,
    *,
    length_m: float = DEFAULT_LENGTH_M,
    vtype_length_m: dict[str, float] | None = None,
    anomalous_vtype: str | None = None,
    labels: dict[str, bool] | None = None,
) -> Iterator[Observation]:
    """Observations of an FCD file, time step by time step; ``labels`` (when given and with
    ``anomalous_vtype``) receives agent id -> whether its type matches the glob."""
    p = Path(path)
    lengths = vtype_length_m or {}
    ready: list[Observation] = []
    step: list[_Vehicle] = []
    state: dict[str, float | None] = {"t": None}

    def start(name: str, attrs: dict[str, str]) -> None:
        if name == "timestep":
            try:
                state["t"] = float(attrs["time"])
            except (KeyError, ValueError):
                raise RecordingError(
                    p, parser.CurrentLineNumber, f"timestep: time {attrs.get('time')!r}"
                ) from None
        elif name == "vehicle" and state["t"] is not None:
            try:
                veh = _vehicle(attrs)
            except ValueError as e:
                raise RecordingError(p, parser.CurrentLineNumber, f"vehicle: {e}") from None
            step.append(veh)
            if labels is not None and anomalous_vtype is not None:
                labels[veh.id] = fnmatch.fnmatchcase(veh.type, anomalous_vtype)

    def end(name: str) -> None:
        if name == "timestep":
            t = state["t"]
            assert t is not None
            ready.extend(_step_observations(t, step, lengths, length_m))
            step.clear()
            state["t"] = None

    parser = xml.parsers.expat.ParserCreate()
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    with open(p, "rb") as fh:
        while True:
            chunk = fh.read(_CHUNK_BYTES)
            try:
                parser.Parse(chunk, not chunk)
            except xml.parsers.expat.ExpatError as e:
                yield from ready
                msg = xml.parsers.expat.errors.messages[e.code]
                raise RecordingError(p, e.lineno, f"XML: {msg}") from None
            except RecordingError:
                yield from ready
                raise
            yield from ready
            ready.clear()
            if not chunk:
                return
