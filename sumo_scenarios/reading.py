"""Reading a running SUMO: starting it, and one vehicle's record at a sample time.

Every scenario (the ring, the open road, a user's ``.sumocfg``) reads its observations through
``read_record``, so the leader, the gap and the positions mean the same everywhere. The libsumo
module is passed in (it is imported only inside the child process that runs the simulation).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sumo_scenarios.extract import VehicleRecord


class ScenarioError(RuntimeError):
    """The scenario could not be set up or ran into an impossible state."""


def start_sumo(ls: Any, args: Sequence[str], error_log: Path) -> None:
    """``libsumo.start(args)``; a failure raises ScenarioError with SUMO's own message (from
    ``error_log``, which ``args`` must name with ``--error-log``)."""
    try:
        ls.start(list(args))
    except Exception as exc:  # SUMO's own message is in its error log
        log = error_log.read_text(errors="replace").strip() if error_log.exists() else ""
        raise ScenarioError(f"SUMO did not start: {exc}" + (f": {log}" if log else "")) from None


def read_record(
    veh: Any,
    v: str,
    t_s: float,
    *,
    lane: int,
    min_gap_m: float,
    leader_range_m: float,
    speeds: Mapping[str, float],
    pos_m: float | None,
) -> VehicleRecord:
    """Vehicle ``v``'s record now (``veh``: libsumo's vehicle domain; ``speeds``: this step's
    speeds [m/s] of the vehicles already read).

    ``getLeader``'s distance excludes the ego's minGap, so the search range is the leader range
    plus the minGap, and the record adds the minGap back (``observation_from_record``: bumper to
    bumper, leaders beyond the range dropped). ``x``, ``y``: ``getPosition``, the front bumper in
    the network's plane."""
    leader = veh.getLeader(v, leader_range_m + min_gap_m)
    lid: str | None = None
    lgap: float | None = None
    lspeed: float | None = None
    if leader and leader[0] and leader[0] != v:
        lid, lgap = str(leader[0]), float(leader[1])
        lspeed = speeds[lid] if lid in speeds else float(veh.getSpeed(lid))
    x, y = veh.getPosition(v)
    return VehicleRecord(
        vehicle_id=v,
        t_s=t_s,
        speed_mps=speeds[v],
        accel_mps2=veh.getAcceleration(v),
        lane=lane,
        min_gap_m=min_gap_m,
        leader_id=lid,
        leader_gap_sumo_m=lgap,
        leader_speed_mps=lspeed,
        x_m=x,
        y_m=y,
        pos_m=pos_m,
    )
