"""From raw per-vehicle SUMO readings to contract observations (pure, no SUMO).

SUMO's ``vehicle.getLeader(ego, dist)`` reports the distance from the ego's front bumper to the
leader's rear bumper *minus the ego's minGap*; the contract wants the bumper-to-bumper gap, so
``observation_from_record`` adds the ego's minGap back. A leader farther than the configured range
is reported as no leader.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from observations.record import Observation

DECIMALS = 3  # output rounding: mm, mm/s, mm/s^2, ms; keeps files small and byte-stable


@dataclass(frozen=True)
class VehicleRecord:
    """What the simulation reads for one vehicle at one sample time."""

    vehicle_id: str
    t_s: float  # sample time [s]
    speed_mps: float
    accel_mps2: float
    lane: int  # SUMO lane index, 0 = rightmost
    min_gap_m: float  # the ego's SUMO minGap [m]
    leader_id: str | None  # as returned by getLeader (None or "" when there is none)
    leader_gap_sumo_m: float | None  # getLeader's gap: bumper gap minus the ego's minGap [m]
    leader_speed_mps: float | None
    x_m: float | None = None  # front bumper in the network's plane [m] (SUMO getPosition)
    y_m: float | None = None
    pos_m: float | None = None  # distance along the road [m]; None where not on it


def _r(x: float) -> float:
    # + 0.0 turns -0.0 into 0.0 so that output text does not depend on the sign of zero
    return round(x, DECIMALS) + 0.0


def _r_opt(x: float | None) -> float | None:
    return None if x is None else _r(x)


def observation_from_record(rec: VehicleRecord, leader_range_m: float) -> Observation:
    """The contract observation of one record; the leader is kept only within ``leader_range_m``."""
    leader_id = rec.leader_id or None
    gap: float | None = None
    leader_speed: float | None = None
    if leader_id is not None:
        if rec.leader_gap_sumo_m is None or rec.leader_speed_mps is None:
            raise ValueError(f"record of {rec.vehicle_id}: leader {leader_id} without gap or speed")
        bumper_gap = rec.leader_gap_sumo_m + rec.min_gap_m
        if bumper_gap <= leader_range_m:
            gap = _r(max(0.0, bumper_gap))
            leader_speed = _r(max(0.0, rec.leader_speed_mps))
        else:
            leader_id = None
    return Observation(
        agent_id=rec.vehicle_id,
        t=_r(rec.t_s),
        speed=_r(max(0.0, rec.speed_mps)),
        lane=int(rec.lane),
        accel=_r(rec.accel_mps2),
        leader_id=leader_id,
        leader_speed=leader_speed,
        gap=gap,
        x=_r_opt(rec.x_m),
        y=_r_opt(rec.y_m),
        pos=_r_opt(rec.pos_m),
    )


def to_json_line(obs: Observation) -> str:
    """One JSONL line (without newline) in the contract's field order."""
    return json.dumps(obs.to_dict())
