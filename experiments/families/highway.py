"""An independent-simulator traffic family: labelled follower-leader observations from highway-env.

The drivers are highway-env's own models (PyPI ``highway-env``; IDM car following and MOBIL lane
changing in ``IDMVehicle``, the linear controllers of ``AggressiveVehicle``), stepped directly on
a ``Road`` (``road.act(); road.step(dt)``): no gym environment, no rendering, no window. The
observations follow the contract (``shared/CONTRACT.md`` section 1), so they go through
``tas detect`` like the SUMO ones; nothing of ``sumo_scenarios``' driver models is used.

Road and clock
    A straight 3000 m road of 3 lanes (``RoadNetwork.straight_road_network``, lanes 4 m wide,
    speed limit set to 40 m/s so that no target speed is clipped). The road starts empty at
    t = -80 s; drivers arrive at its start as a Poisson stream of rate
    ``n_vehicles * 25.5 m/s / 3000 m`` (25.5 m/s: the measured mean speed), so that about
    ``n_vehicles`` drive on it once it has filled (with 60: about 43 at t = 0, 45-60 from
    t = 20 s on, about 6 vehicles per km and lane). An arriving driver takes a random lane among
    those whose entry admits at least 15 m/s (its target, at most the speed of the nearest
    vehicle within 150 m, at most what leaves IDM spacing 10 m + 1.5 s x v); if none does, it
    waits. Drivers leave at the end of the road and are gone. Step 0.1 s; one observation per
    vehicle on the road every 1.0 s, t = 0, 1, ... < ``seconds`` after the 80 s warm-up.

Drivers and labels
    The roster (arrival times, who is anomalous, target speeds) is drawn before the run from
    ``numpy.random.default_rng([seed, ...])``; highway-env's own draws (``randomize_behavior``,
    the erratic redraws, the entry lane) use a second seeded generator passed as
    ``Road.np_random``. highway-env draws nothing from ``numpy.random``'s or Python's global
    state (checked in its source), so one seed gives identical observations. Drivers arrive no
    earlier than t = -80 s and no later than 5 s before the last sample, and none can leave
    before t = 0 (IDM and the linear controller never accelerate beyond the target speed, so
    no vehicle drives faster than 33 m/s, and 80 s x 33 m/s < 3000 m), so every driver of the
    roster is observed: ``labels`` (agent_id -> anomalous, agents ``hw0``, ``hw1``, ... in
    arrival order) covers exactly the observed drivers, of which exactly
    ``round(anomaly_rate * len(labels))`` are anomalous, drawn without replacement. (A driver
    that crashed before its first sample would stay in ``labels`` unobserved; none has.)

Kinds (every driver draws its target speed uniformly in [23, 33] m/s; highway-env measures IDM
distances centre to centre, so DISTANCE_WANTED 10 m is a 5 m bumper gap)

===============================  ============  ============  ==============  ============  =====
parameter                        normal        cautious      aggressive      erratic       unit
===============================  ============  ============  ==============  ============  =====
class                            IDMVehicle    CautiousIDM-  ShortHeadway-   ErraticIDM-
                                               Vehicle       Aggressive-     Vehicle
                                               (IDMVehicle)  Vehicle         (IDMVehicle)
                                                             (Aggressive-
                                                             Vehicle)
car following                    IDM           IDM           linear          IDM
target_speed                     U(23, 33)     U(23, 33)     U(23, 33)       U(23, 33),    m/s
                                                                             redrawn every
                                                                             U(2, 5) s
COMFORT_ACC_MAX (IDM a)          3.0           3.0           -               3.0           m/s^2
COMFORT_ACC_MIN (IDM -b)         -5.0          -5.0          -               -5.0          m/s^2
DELTA (IDM exponent)             U(3.5, 4.5)   U(3.5, 4.5)   -               U(3.5, 4.5)   -
DISTANCE_WANTED (centre)         10.0          25.0          10.0            10.0          m
TIME_WANTED                      1.5           2.5           1.5             1.5           s
ACCELERATION_PARAMETERS          -             -             0.107, 0.036,   -             1/s,
  (linear gains on target-speed                              0.5                           1/s,
  error, closing speed, gap                                                                1/s^2
  shortfall below DISTANCE_
  WANTED + v TIME_WANTED)
POLITENESS (MOBIL)               0.0           0.5           0.0             0.0           -
LANE_CHANGE_MIN_ACC_GAIN         0.2           1.0           1.0             0.2           m/s^2
LANE_CHANGE_MAX_BRAKING_IMPOSED  2.0           1.0           2.0             2.0           m/s^2
LANE_CHANGE_DELAY                1.0           1.0           1.0             1.0           s
ACC_MAX (command clip)           6.0           6.0           6.0             6.0           m/s^2
===============================  ============  ============  ==============  ============  =====

normal
    highway-env's ``IDMVehicle`` with its class defaults and ``randomize_behavior()`` (DELTA).
cautious
    ``CautiousIDMVehicle``: the same IDM/MOBIL with highway-env's defensive headway and
    lane-change gain (``DefensiveVehicle.TIME_WANTED`` 2.5 s, its ``LANE_CHANGE_MIN_ACC_GAIN``
    1.0 m/s^2), a 20 m bumper jam distance (the SUMO family's cautious s0), politeness 0.5 and
    at most 1 m/s^2 imposed braking. highway-env's own ``DefensiveVehicle`` was tried and not
    kept: a linear controller that reacts only to gaps below 10 m + 2.5 s x v, it keeps
    *smaller* gaps than the IDM drivers in this traffic (seed 0, 150 s, 60 vehicles: mean gap
    96.5 m against 113.4 m).
aggressive
    ``ShortHeadwayAggressiveVehicle``: highway-env's ``AggressiveVehicle`` (a ``LinearVehicle``
    with weak gap feedback, 0.5 where ``DefensiveVehicle`` has 2.0) given the IDM drivers'
    1.5 s headway (``IDMVehicle.TIME_WANTED``). As shipped it inherits 2.5 s, the defensive
    headway, and behaves here like ``DefensiveVehicle`` (mean gap 94.6 m against 111.1 m over
    150 s; over 40 s at seed 0, 117.7 m against 116.1 m: no difference). With its own 1.0 m/s^2
    lane-change gain it changes lanes less than the normal drivers: a tailgater, not an eager
    lane changer.
erratic
    ``ErraticIDMVehicle``: normal IDM/MOBIL parameters, but the target speed is redrawn from
    [23, 33] m/s every 2-5 s (uniform): the same mean desired speed and normal gaps, with
    frequent accelerations and brakings (IDM answers a drop of the target with up to -6 m/s^2).

Observation fields
    ``lane``: highway-env numbers lanes by increasing y and its y axis points to the driver's
    right (x forward, screen coordinates: ``LANE_RIGHT`` is index + 1 and its
    ``right_lane_reward`` rises with the index), so its lane 2 is the rightmost; the contract's
    lane is ``2 - highway-env's index`` (0 = rightmost). ``leader``: the nearest vehicle ahead
    with the same current lane index and a bumper-to-bumper gap of at most 200 m, else
    leader_id, leader_speed and gap are None. ``gap``: centre distance minus half the two
    lengths (clipped at 0 during lane changes). ``accel``: the acceleration the driver commands
    at t (``vehicle.action["acceleration"]`` after ``road.act()``, applied until t + 0.1 s).
    Values are rounded to 3 decimals.

Crashes: a vehicle that highway-env marks ``crashed`` is removed from the road and not observed
afterwards (``HighwayRun.crashed``). None crashed in the runs checked: the three kinds at seeds
0-2 (150 s, 60 vehicles, rate 0.2), the as-shipped Aggressive/DefensiveVehicle runs quoted above,
and the tests' short runs.

Speed: 150 s with 60 vehicles take about 10-13 s of wall time on one core; ``_StraightRoad``
answers highway-env's neighbour query and collision pre-check with numpy on the straight lanes
(identical observations to ``Road``'s loops on 40 s runs, about twice as fast).

    python -m experiments.families.highway --seed 0 --anomaly-rate 0.2 --kind cautious \
        --out obs.jsonl --labels labels.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# highway-env registers its gym environments (and imports pygame) on import; nothing here opens
# a window: no environment is made, the Road is stepped directly.
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import AggressiveVehicle, DefensiveVehicle, IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from observations.record import Observation

KINDS = ("cautious", "aggressive", "erratic")
# the paper's own anomaly (case study B): IDM jam distance ten times larger, MOBIL politeness
# 0.25 against the normal drivers' 0.5; not one of the benchmark's families, a test of the
# detector on the anomaly the method was designed for
PAPER_KIND = "paper"

N_LANES = 3
ROAD_LENGTH_M = 3000.0
SPEED_LIMIT_MPS = Vehicle.MAX_SPEED  # 40: high enough that IDM never clips a target speed
DT_S = 0.1  # simulation step [s]
STEPS_PER_SAMPLE = 10  # one observation per vehicle every 1.0 s
WARMUP_S = 80.0  # simulated before t = 0, not recorded
LEADER_RANGE_M = 200.0  # bumper to bumper
TARGET_SPEED_MPS = (23.0, 33.0)  # uniform, every driver's (the erratic one's redraws too)
V_REF_MPS = 25.5  # measured mean speed; sets the inflow that keeps about n_vehicles on the road
ERRATIC_REDRAW_S = (2.0, 5.0)  # uniform interval between two target-speed redraws [s]
ENTRY_MIN_SPEED_MPS = 15.0  # a lane whose entry admits less than this is blocked for now
ENTRY_LOOK_M = 150.0  # an entering driver matches the speed of a vehicle this close
ARRIVAL_STOP_S = 5.0  # no arrivals in the last seconds of the recording
DECIMALS = 3


class CautiousIDMVehicle(IDMVehicle):  # type: ignore[misc]  # highway-env is untyped
    """highway-env's IDM/MOBIL with a cautious driver's parameters (see the module table)."""

    DISTANCE_WANTED = 20.0 + Vehicle.LENGTH  # [m] centre to centre: 20 m bumper to bumper
    TIME_WANTED = DefensiveVehicle.TIME_WANTED  # 2.5 s, highway-env's defensive headway
    POLITENESS = 0.5
    LANE_CHANGE_MIN_ACC_GAIN = DefensiveVehicle.LANE_CHANGE_MIN_ACC_GAIN  # 1.0 m/s^2
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 1.0  # [m/s^2]


class ShortHeadwayAggressiveVehicle(AggressiveVehicle):  # type: ignore[misc]
    """highway-env's ``AggressiveVehicle`` with the IDM drivers' headway.

    As shipped, ``AggressiveVehicle`` inherits ``LinearVehicle.TIME_WANTED`` = 2.5 s, the same
    headway as ``DefensiveVehicle`` (the two differ only in their gains), so it tracks a longer
    safe distance than the normal IDM drivers' 1.5 s; here it gets ``IDMVehicle.TIME_WANTED``.
    Everything else is the class's own (see the module table).
    """

    TIME_WANTED = IDMVehicle.TIME_WANTED  # 1.5 s


class ErraticIDMVehicle(IDMVehicle):  # type: ignore[misc]
    """highway-env's IDM/MOBIL with normal parameters, but the target speed is redrawn from
    ``TARGET_SPEED_MPS`` every ``ERRATIC_REDRAW_S`` seconds (uniform), with the road's rng."""

    redraw_left_s: float = 0.0

    def step(self, dt: float) -> None:
        super().step(dt)
        self.redraw_left_s -= dt
        if self.redraw_left_s <= 0.0:
            rng = self.road.np_random
            self.target_speed = float(rng.uniform(*TARGET_SPEED_MPS))
            self.redraw_left_s = float(rng.uniform(*ERRATIC_REDRAW_S))


class PoliteIDMVehicle(IDMVehicle):  # type: ignore[misc]
    """The normal driver of a ``PAPER_KIND`` run: highway-env's IDM/MOBIL, politeness 0.5."""

    POLITENESS = 0.5


class PaperJamVehicle(IDMVehicle):  # type: ignore[misc]
    """The paper's anomalous driver: jam distance 10 x highway-env's 5 m (bumper to bumper),
    politeness 0.25."""

    DISTANCE_WANTED = 10 * (IDMVehicle.DISTANCE_WANTED - Vehicle.LENGTH) + Vehicle.LENGTH
    POLITENESS = 0.25


class _StraightRoad(Road):  # type: ignore[misc]
    """highway-env's Road with two faster, equivalent queries for parallel straight lanes.

    ``neighbour_vehicles`` evaluates the same rule as Road's (lane-local longitudinal coordinate,
    ``on_lane`` with a 1 m margin, nearest ahead and behind) on numpy arrays of the positions
    taken once per ``act`` (positions do not change while vehicles decide); ``step`` only runs
    ``handle_collisions`` for pairs that pass Road's own spherical pre-check distance bound.
    """

    _pos: np.ndarray | None = None
    _index: dict[int, int] | None = None

    def act(self) -> None:
        self._pos = np.array([v.position for v in self.vehicles]).reshape(-1, 2)
        self._index = {id(v): i for i, v in enumerate(self.vehicles)}
        try:
            super().act()
        finally:
            self._pos = None
            self._index = None

    def neighbour_vehicles(
        self, vehicle: Any, lane_index: LaneIndex | None = None
    ) -> tuple[Any, Any]:
        if self._pos is None or self._index is None or self.objects:
            found: tuple[Any, Any] = super().neighbour_vehicles(vehicle, lane_index)
            return found
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        d = self._pos - lane.start
        s_v = d @ lane.direction
        lat = d @ lane.direction_lateral
        ok = (np.abs(lat) <= lane.width / 2 + 1) & (s_v >= -lane.VEHICLE_LENGTH)
        ok &= s_v < lane.length + lane.VEHICLE_LENGTH
        me = self._index.get(id(vehicle))
        if me is not None:
            ok[me] = False
        front = np.flatnonzero(ok & (s_v >= s))
        rear = np.flatnonzero(ok & (s_v < s))
        v_front = v_rear = None
        if front.size:
            sf = s_v[front]
            # Road keeps the last of equal nearest ones ahead, the first of equal ones behind
            v_front = self.vehicles[int(front[np.flatnonzero(sf == sf.min())[-1]])]
        if rear.size:
            sr = s_v[rear]
            v_rear = self.vehicles[int(rear[np.flatnonzero(sr == sr.max())[0]])]
        return v_front, v_rear

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        n = len(self.vehicles)
        if n < 2:
            return
        pos = np.array([v.position for v in self.vehicles])
        reach = np.array([v.diagonal / 2 for v in self.vehicles])
        move = np.array([abs(v.speed) * dt for v in self.vehicles])
        order = np.argsort(pos[:, 0], kind="stable")
        bound = 2 * reach.max() + move.max()
        xs = pos[order, 0]
        pairs: list[tuple[int, int]] = []
        for a in range(n):
            b = a + 1
            while b < n and xs[b] - xs[a] <= bound:
                i, j = int(order[a]), int(order[b])
                pairs.append((min(i, j), max(i, j)))
                b += 1
        for i, j in sorted(pairs):
            self.vehicles[i].handle_collisions(self.vehicles[j], dt)


@dataclass(frozen=True)
class Driver:
    """One driver of the roster, drawn before the run."""

    agent_id: str
    kind: str  # "normal", "paper-normal", one of KINDS or PAPER_KIND
    anomalous: bool
    target_speed_mps: float
    arrival_s: float  # [s] on the observation clock (negative: during the warm-up)


@dataclass(frozen=True)
class HighwayRun:
    """``record``'s result with the run's bookkeeping."""

    observations: list[Observation]
    labels: dict[str, bool]
    drivers: list[Driver]
    crashed: list[str]  # agent ids dropped after a crash
    unobserved: list[str]  # drivers of the roster never sampled (should be empty)
    mean_on_road: float  # vehicles on the road, averaged over the sample instants
    lane_changes: int  # lane changes seen between consecutive samples


def _make_vehicle(
    kind: str, road: Road, position: np.ndarray, speed: float, target: float
) -> IDMVehicle:
    v: IDMVehicle
    if kind == "normal":
        v = IDMVehicle(road, position, speed=speed, target_speed=target)
        v.randomize_behavior()
    elif kind == "cautious":
        v = CautiousIDMVehicle(road, position, speed=speed, target_speed=target)
        v.randomize_behavior()
    elif kind == "aggressive":
        v = ShortHeadwayAggressiveVehicle(road, position, speed=speed, target_speed=target)
        v.collecting_data = False
    elif kind == "paper-normal":
        v = PoliteIDMVehicle(road, position, speed=speed, target_speed=target)
        v.randomize_behavior()
    elif kind == PAPER_KIND:
        v = PaperJamVehicle(road, position, speed=speed, target_speed=target)
        v.randomize_behavior()
    elif kind == "erratic":
        v = ErraticIDMVehicle(road, position, speed=speed, target_speed=target)
        v.randomize_behavior()
        v.redraw_left_s = float(road.np_random.uniform(*ERRATIC_REDRAW_S))
    else:
        raise ValueError(f"unknown kind {kind!r}")
    return v


def _roster(
    rng: np.random.Generator, anomaly_rate: float, anomaly_kind: str, n_vehicles: int, t_last: float
) -> list[Driver]:
    """Every driver of the run: Poisson arrivals from -WARMUP_S to ``t_last - ARRIVAL_STOP_S``,
    exactly ``round(anomaly_rate * n)`` of them anomalous (drawn without replacement)."""
    q = n_vehicles * V_REF_MPS / ROAD_LENGTH_M  # [veh/s]
    arrivals: list[float] = []
    t = -WARMUP_S
    stop = max(t_last - ARRIVAL_STOP_S, 0.0)
    while True:
        t += float(rng.exponential(1.0 / q))
        if t > stop:
            break
        arrivals.append(t)
    n = len(arrivals)
    k = int(round(anomaly_rate * n))
    anomalous = np.zeros(n, dtype=bool)
    anomalous[rng.choice(n, size=k, replace=False)] = True
    targets = rng.uniform(*TARGET_SPEED_MPS, size=n)
    return [
        Driver(f"hw{i}", kind, bool(a), float(v), t)
        for i, (a, v, t) in enumerate(zip(anomalous, targets, arrivals, strict=True))
        for kind in [anomaly_kind if a else _normal_kind(anomaly_kind)]
    ]


def _normal_kind(anomaly_kind: str) -> str:
    """The normal drivers' kind in a run of ``anomaly_kind``: politeness 0.5 beside the paper's
    anomaly (its normal drivers' value), highway-env's defaults otherwise."""
    return "paper-normal" if anomaly_kind == PAPER_KIND else "normal"


def run(
    seed: int,
    anomaly_rate: float,
    anomaly_kind: str,
    *,
    seconds: float = 150.0,
    n_vehicles: int = 60,
) -> HighwayRun:
    """``record`` with the roster and the run's bookkeeping (crashes, vehicles on the road)."""
    kinds = (*KINDS, PAPER_KIND)
    if anomaly_kind not in kinds:
        raise ValueError(f"anomaly_kind must be one of {kinds}, got {anomaly_kind!r}")
    if not 0.0 <= anomaly_rate <= 1.0:
        raise ValueError(f"anomaly_rate must be in [0, 1], got {anomaly_rate}")
    if not seconds > 0 or n_vehicles < 1:
        raise ValueError("seconds must be > 0 and n_vehicles >= 1")
    # nobody can reach the end of the road before t = 0: every driver arrives during the warm-up
    # or later and is therefore observed at least once
    assert WARMUP_S * TARGET_SPEED_MPS[1] < ROAD_LENGTH_M - Vehicle.LENGTH
    n_samples = max(int(math.ceil(seconds / (DT_S * STEPS_PER_SAMPLE) - 1e-9)), 1)  # t < seconds
    t_last = (n_samples - 1) * DT_S * STEPS_PER_SAMPLE
    rng = np.random.default_rng([seed, 0x48574159])
    drivers = _roster(rng, anomaly_rate, anomaly_kind, n_vehicles, t_last)
    net = RoadNetwork.straight_road_network(
        lanes=N_LANES, length=ROAD_LENGTH_M, speed_limit=SPEED_LIMIT_MPS
    )
    road = _StraightRoad(network=net, np_random=np.random.default_rng([seed, 0x524F4144]))
    lanes = [net.get_lane(("0", "1", j)) for j in range(N_LANES)]
    ids: dict[int, str] = {}  # id(vehicle) -> agent_id
    queue: list[Driver] = []
    nxt = 0
    observations: list[Observation] = []
    seen: set[str] = set()
    last_lane: dict[str, int] = {}
    crashed: list[str] = []
    on_road = 0
    lane_changes = 0
    warm_steps = int(round(WARMUP_S / DT_S))
    total = warm_steps + (n_samples - 1) * STEPS_PER_SAMPLE + 1
    for step in range(total):
        t = (step - warm_steps) * DT_S
        while nxt < len(drivers) and drivers[nxt].arrival_s <= t + 1e-9:
            queue.append(drivers[nxt])
            nxt += 1
        while queue:
            d = queue[0]
            entry = _entry(road, lanes, d.target_speed_mps)
            if entry is None:
                break
            lane_id, speed = entry
            v = _make_vehicle(
                d.kind, road, lanes[lane_id].position(0.0, 0.0), speed, d.target_speed_mps
            )
            road.vehicles.append(v)
            ids[id(v)] = d.agent_id
            queue.pop(0)
        road.act()
        if step >= warm_steps and (step - warm_steps) % STEPS_PER_SAMPLE == 0:
            on_road += len(road.vehicles)
            obs, changes = _sample(road, ids, round(t, 6), last_lane)
            lane_changes += changes
            observations.extend(obs)
            seen.update(o.agent_id for o in obs)
        road.step(DT_S)
        keep = []
        for v in road.vehicles:
            if not v.crashed and v.position[0] < ROAD_LENGTH_M - Vehicle.LENGTH:
                keep.append(v)
                continue
            # gone: crashed (dropped from now on; not seen so far, see the module docstring)
            # or at the end of the road
            if v.crashed:
                crashed.append(ids[id(v)])
            del ids[id(v)]
        road.vehicles = keep
    labels = {d.agent_id: d.anomalous for d in drivers}
    unobserved = [d.agent_id for d in drivers if d.agent_id not in seen]
    return HighwayRun(
        observations, labels, drivers, crashed, unobserved, on_road / n_samples, lane_changes
    )


def _entry(road: Road, lanes: Sequence[Any], target: float) -> tuple[int, float] | None:
    """A lane and speed for a driver entering at the start of the road, or None (all blocked).

    The speed is the target, at most the nearest vehicle's speed when one is within
    ``ENTRY_LOOK_M``, and at most what leaves normal IDM spacing (``DISTANCE_WANTED +
    v TIME_WANTED``) to it; lanes where that is below ``ENTRY_MIN_SPEED_MPS`` are blocked. One
    free lane is drawn at random.
    """
    options: list[tuple[int, float]] = []
    for j in range(len(lanes)):
        rear = None
        for v in road.vehicles:
            if v.lane_index[2] == j and (rear is None or v.position[0] < rear.position[0]):
                rear = v
        speed = target
        if rear is not None:
            dist = float(rear.position[0])
            if dist < ENTRY_LOOK_M:
                speed = min(speed, max(float(rear.speed), 0.0))
            speed = min(speed, (dist - IDMVehicle.DISTANCE_WANTED) / IDMVehicle.TIME_WANTED)
        if speed >= ENTRY_MIN_SPEED_MPS:
            options.append((j, speed))
    if not options:
        return None
    return options[int(road.np_random.integers(len(options)))]


def _r(x: float) -> float:
    return round(float(x), DECIMALS) + 0.0


def _sample(
    road: Road, ids: dict[int, str], t: float, last_lane: dict[str, int]
) -> tuple[list[Observation], int]:
    """One observation per vehicle on the road at ``t``, and the lane changes since the last."""
    vs = road.vehicles
    xs = np.array([v.position[0] for v in vs])
    lane = np.array([v.lane_index[2] for v in vs], dtype=np.int64)
    out: list[Observation] = []
    changes = 0
    for j in range(N_LANES):
        idx = np.flatnonzero(lane == j)
        idx = idx[np.argsort(xs[idx], kind="stable")]
        for a, i in enumerate(idx):
            v = vs[int(i)]
            agent = ids[id(v)]
            leader_id = leader_speed = gap = None
            if a + 1 < idx.size:
                u = vs[int(idx[a + 1])]
                g = float(u.position[0] - v.position[0]) - (v.LENGTH + u.LENGTH) / 2
                if g <= LEADER_RANGE_M:
                    leader_id = ids[id(u)]
                    leader_speed = _r(max(u.speed, 0.0))
                    gap = _r(max(g, 0.0))
            lane_obs = N_LANES - 1 - j  # highway-env's lane N_LANES-1 is the rightmost
            if agent in last_lane and last_lane[agent] != lane_obs:
                changes += 1
            last_lane[agent] = lane_obs
            out.append(
                Observation(
                    agent,
                    t,
                    _r(max(v.speed, 0.0)),
                    lane_obs,
                    _r(v.action["acceleration"]),
                    leader_id,
                    leader_speed,
                    gap,
                )
            )
    out.sort(key=lambda o: int(o.agent_id[2:]))
    return out, changes


def record(
    seed: int,
    anomaly_rate: float,
    anomaly_kind: str,
    *,
    seconds: float = 150.0,
    n_vehicles: int = 60,
) -> tuple[list[Observation], dict[str, bool]]:
    """Labelled observations of one highway-env run (see the module docstring).

    Returns the observations (time-major: every vehicle on the road at t = 0, then at t = 1, ...)
    and the labels, agent_id -> True for the anomalous drivers of kind ``anomaly_kind``
    ("cautious", "aggressive" or "erratic"); exactly ``round(anomaly_rate * len(labels))`` are
    True. Deterministic for a seed.
    """
    r = run(seed, anomaly_rate, anomaly_kind, seconds=seconds, n_vehicles=n_vehicles)
    return r.observations, r.labels


def main(argv: Sequence[str] | None = None) -> int:
    """Write one run's observations (JSONL) and labels (JSON object)."""
    from detection.tracks import write_observations

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--anomaly-rate", type=float, default=0.2)
    p.add_argument("--kind", choices=(*KINDS, PAPER_KIND), default="cautious")
    p.add_argument("--seconds", type=float, default=150.0, help="recorded seconds (default 150)")
    p.add_argument("--n-vehicles", type=int, default=60)
    p.add_argument("--out", default="obs.jsonl", help="observations file (default obs.jsonl)")
    p.add_argument("--labels", default="labels.json", help="labels file (default labels.json)")
    args = p.parse_args(argv)
    r = run(
        args.seed, args.anomaly_rate, args.kind, seconds=args.seconds, n_vehicles=args.n_vehicles
    )
    n = write_observations(args.out, r.observations)
    with open(args.labels, "w", encoding="utf-8") as fh:
        json.dump(r.labels, fh, indent=0, sort_keys=False)
        fh.write("\n")
    print(
        f"{n} observations of {len(r.labels)} drivers ({sum(r.labels.values())} {args.kind}), "
        f"{r.mean_on_road:.1f} on the road on average, {len(r.crashed)} crashed -> "
        f"{args.out}, {args.labels}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
