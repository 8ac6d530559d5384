"""IDM accelerations and MOBIL lane-change decisions on a ring road (pure functions, no SUMO).

IDM (Treiber, Hennecke, Helbing 2000), with bumper-to-bumper gap s and approach rate
dv = v - v_lead::

    a_IDM = a * (1 - (v / v0)^delta - (s* / s)^2),  s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))

MOBIL (Kesting, Treiber, Helbing 2007), for the ego c changing to a target lane where n would
be its new follower, o its old follower (tilde = after the change)::

    incentive: (a~_c - a_c) + p ((a~_n - a_n) + (a~_o - a_o)) > threshold + bias
    safety:    a~_n >= -b_safe

with a keep-right bias: ``+bias_right`` to go left, ``-bias_right`` to go right. Both gaps to the
new leader and the new follower must also be positive.

Positions are ring coordinates: the front bumper's distance along the ring [m], in
[0, ring_length_m); a vehicle occupies (x - length, x].
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

NO_GAP = math.inf  # gap to a leader that does not exist


@dataclass(frozen=True)
class IdmParams:
    """IDM parameters of one driver: SUMO's accel, decel, tau, minGap, delta."""

    accel_mps2: float  # a
    decel_mps2: float  # b
    tau_s: float  # T
    min_gap_m: float  # s0
    delta: float = 4.0


@dataclass(frozen=True)
class MobilParams:
    """MOBIL parameters of one driver."""

    politeness: float  # p
    threshold_mps2: float
    b_safe_mps2: float
    bias_right_mps2: float = 0.0


@dataclass(frozen=True)
class Car:
    """One vehicle as the lane-change model sees it."""

    vehicle_id: str
    lane: int  # 0 = rightmost
    x_m: float  # front bumper, ring coordinate [m]
    speed_mps: float
    desired_speed_mps: float  # v0
    length_m: float
    idm: IdmParams


@dataclass(frozen=True)
class LaneChange:
    """A commanded lane change and why."""

    vehicle_id: str
    from_lane: int
    to_lane: int
    incentive_mps2: float  # left-hand side of the incentive criterion, bias included


def idm_acceleration(
    idm: IdmParams,
    speed_mps: float,
    desired_speed_mps: float,
    gap_m: float,
    leader_speed_mps: float,
) -> float:
    """IDM acceleration [m/s^2]; ``gap_m = NO_GAP`` (inf) means a free road."""
    free = 1.0 - math.pow(speed_mps / desired_speed_mps, idm.delta)
    if math.isinf(gap_m):
        return idm.accel_mps2 * free
    dv = speed_mps - leader_speed_mps
    s_star = idm.min_gap_m + max(
        0.0,
        speed_mps * idm.tau_s + speed_mps * dv / (2.0 * math.sqrt(idm.accel_mps2 * idm.decel_mps2)),
    )
    s = max(gap_m, 1e-3)  # a touching gap means maximal braking, not a division by zero
    return idm.accel_mps2 * (free - (s_star / s) * (s_star / s))


def _accel_behind(follower: Car | None, leader: Car | None, ring_length_m: float) -> float:
    """IDM acceleration of ``follower`` when ``leader`` is directly ahead (0 when no follower)."""
    if follower is None:
        return 0.0
    if leader is None or leader is follower:
        return idm_acceleration(
            follower.idm, follower.speed_mps, follower.desired_speed_mps, NO_GAP, 0.0
        )
    gap = ring_gap(follower, leader, ring_length_m)
    return idm_acceleration(
        follower.idm, follower.speed_mps, follower.desired_speed_mps, gap, leader.speed_mps
    )


def ring_gap(follower: Car, leader: Car, ring_length_m: float) -> float:
    """Bumper-to-bumper gap [m] from ``follower``'s front to ``leader``'s rear along the ring."""
    return (leader.x_m - leader.length_m - follower.x_m) % ring_length_m


class Lanes:
    """The cars of each lane sorted by ring position, for neighbour look-ups."""

    def __init__(self, cars: Sequence[Car], ring_length_m: float) -> None:
        self.ring_length_m = ring_length_m
        self._by_lane: dict[int, list[Car]] = {}
        for car in sorted(cars, key=lambda c: (c.lane, c.x_m, c.vehicle_id)):
            self._by_lane.setdefault(car.lane, []).append(car)
        self._xs = {lane: [c.x_m for c in cs] for lane, cs in self._by_lane.items()}
        self._accel: dict[tuple[str, str], float] = {}

    def accel(self, follower: Car | None, leader: Car | None) -> float:
        """IDM acceleration of ``follower`` behind ``leader`` (memoised: one snapshot, and a car
        moved to another lane keeps its position and speed, so the pair of ids decides)."""
        if follower is None:
            return 0.0
        key = (follower.vehicle_id, "" if leader is None else leader.vehicle_id)
        value = self._accel.get(key)
        if value is None:
            value = self._accel[key] = _accel_behind(follower, leader, self.ring_length_m)
        return value

    def neighbours(self, lane: int, x_m: float, exclude: str) -> tuple[Car | None, Car | None]:
        """(leader, follower) in ``lane`` around position ``x_m``, ignoring car ``exclude``.

        The leader is the first car whose front is strictly ahead of ``x_m`` (wrapping round the
        ring), the follower the last one at or behind it.
        """
        cars = self._by_lane.get(lane, [])
        n = len(cars)
        i = bisect.bisect_right(self._xs.get(lane, []), x_m)
        leader = follower = None
        for k in range(n):
            c = cars[(i + k) % n]
            if c.vehicle_id != exclude:
                leader = c
                break
        for k in range(1, n + 1):
            c = cars[(i - k) % n]
            if c.vehicle_id != exclude:
                follower = c
                break
        return leader, follower


def incentive(ego: Car, target_lane: int, lanes: Lanes, mobil: MobilParams) -> float | None:
    """MOBIL's incentive [m/s^2] for ``ego`` to move to ``target_lane``, minus the threshold and
    bias; ``None`` when the change is unsafe. Change when the result is > 0."""
    L = lanes.ring_length_m
    old_leader, old_follower = lanes.neighbours(ego.lane, ego.x_m, ego.vehicle_id)
    new_leader, new_follower = lanes.neighbours(target_lane, ego.x_m, ego.vehicle_id)
    if (
        new_leader is not None
        and ring_gap(ego, new_leader, L) > L - ego.length_m - new_leader.length_m
    ):
        return None  # the new leader overlaps the ego (wrapped gap)
    if new_follower is not None:
        if ring_gap(new_follower, ego, L) > L - ego.length_m - new_follower.length_m:
            return None  # the new follower overlaps the ego
    moved = Car(
        ego.vehicle_id,
        target_lane,
        ego.x_m,
        ego.speed_mps,
        ego.desired_speed_mps,
        ego.length_m,
        ego.idm,
    )
    a_n_new = lanes.accel(new_follower, moved)
    if new_follower is not None and a_n_new < -mobil.b_safe_mps2:
        return None
    a_c = lanes.accel(ego, old_leader)
    a_c_new = lanes.accel(moved, new_leader)
    a_n = lanes.accel(new_follower, new_leader)
    a_o = lanes.accel(old_follower, ego)
    a_o_new = lanes.accel(old_follower, old_leader)
    gain = (a_c_new - a_c) + mobil.politeness * ((a_n_new - a_n) + (a_o_new - a_o))
    bias = mobil.bias_right_mps2 if target_lane > ego.lane else -mobil.bias_right_mps2
    return gain - mobil.threshold_mps2 - bias


def decide(
    cars: Sequence[Car], mobil: Mapping[str, MobilParams], n_lanes: int, ring_length_m: float
) -> list[LaneChange]:
    """Lane changes MOBIL commands now, all judged on the same snapshot ``cars``.

    Each car considers the lanes left and right of its own and takes the one with the larger
    positive incentive. Output order follows ``cars``.
    """
    lanes = Lanes(cars, ring_length_m)
    changes = []
    for ego in cars:
        best: LaneChange | None = None
        for target in (ego.lane + 1, ego.lane - 1):
            if not 0 <= target < n_lanes:
                continue
            value = incentive(ego, target, lanes, mobil[ego.vehicle_id])
            if value is not None and value > 0 and (best is None or value > best.incentive_mps2):
                best = LaneChange(ego.vehicle_id, ego.lane, target, value)
        if best is not None:
            changes.append(best)
    return changes
