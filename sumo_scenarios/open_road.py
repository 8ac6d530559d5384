"""A second SUMO traffic family: SUMO's own driver models on an open motorway with ramps.

The ring (``sumo_scenarios.simulation``) uses IDM with lane changes decided in Python (MOBIL);
here SUMO decides everything itself, so that the detector meets drivers it was not designed
around: car following ``IDM`` or ``Krauss``, lane changing ``LC2013`` or ``SL2015`` (the sublane
model, run with ``--lateral-resolution``).

Road (built with netconvert from plain nodes/edges/connections into the run's temporary
directory, about 0.5 s; nothing is committed): a three-lane motorway of 5 km, speed limit
36 m/s (129.6 km/h, as the ring)::

    A --in (1 km)-- B --m1 (1 km)-- C --m2 (1.5 km)-- D --m3 (1.5 km)-- E
                                   /                   \\
                     on-ramp (1 lane, 25 m/s)    off-ramp (1 lane, 25 m/s)

The on-ramp joins the rightmost lane at a ``zipper`` node C (ramp and lane 0 alternate), the
off-ramp leaves from the rightmost lane at D. No lane is added or dropped on the motorway, so
the lane index (0 = rightmost, SUMO's own) means the same lane along the whole road, and a lane
change in the observations is always a real one. Vehicles enter at A and at the on-ramp and
leave at E or at the off-ramp, so they come and go during the recording (partial observation).

Demand (all drawn with a numpy rng seeded by ``seed``; SUMO gets ``--seed seed``): Poisson
arrivals of ``demand_vph`` at A (``exit_share`` of them bound for the off-ramp) and
``ramp_vph`` at the on-ramp (``ramp_exit_share`` of them to the off-ramp), inserted with
``departLane="free"``, ``departSpeed="desired"`` (a vehicle that cannot enter safely at its
desired speed waits: ``stats["insertion_backlog"]``). The default 4000 + 600 veh/h was measured
(seed 0, rate 0.2, each kind, IDM+LC2013 and Krauss+SL2015): speed 5th-95th percentiles from
13-34 m/s (cautious, IDM) to 28-40 m/s (aggressive, Krauss), gaps 20-30 m to 135-165 m, a short
queue on the on-ramp before the zipper, no teleports or collisions, at most 6 vehicles still
waiting to enter at the end; 4500 + 700 veh/h also runs but leaves up to 18 waiting.
``prefill`` also puts vehicles on the motorway at time 0 at the density of the demand at about
30 m/s (``departPos="random_free"``, ``departSpeed="max"``: lowered to a safe speed), so that the
road is in its steady state after the warm-up instead of still filling (a vehicle needs about
150 s for the 5 km).
Every vehicle is anomalous with probability ``anomaly_rate`` (so the realised share is close to,
not exactly, the rate) and then of kind ``anomaly_kind``. Each vehicle has a vType of its own
(parameters below, drawn per vehicle); labels cover exactly the vehicles observed.

Driver parameters (SUMO vType attributes; units: accel/decel [m/s^2], tau [s], minGap [m],
speedFactor [-] multiplies the lane's speed limit, sigma [-] in [0, 1], lc* [-] eagerness factors).
U(a, b): drawn uniformly per vehicle; N(m, s)|[a, b]: normal, clipped (numpy, seeded).

================  ==============  ==========  ============  ==============  ==================
attribute         normal          cautious    aggressive    erratic         SUMO default
================  ==============  ==========  ============  ==============  ==================
accel             2.6             1.5         3.5           2.6             2.6 (passenger)
decel             4.5             4.5         5.0           4.5             4.5 (passenger)
tau               U(0.8, 1.2)     2.0         0.6           U(0.8, 1.2)     1.0
minGap            U(2.0, 3.0)     6.0         1.0           U(2.0, 3.0)     2.5 (passenger)
speedFactor       N(1, .1)|.8,1.2 N(.9,.05)   N(1.15, .05)  as normal, then 1.0, speedDev 0.1
                                  |.8, 1.0    |1.05, 1.25   redrawn U(.7,   (passenger)
                                                            1.25) ~4 s (*)
sigma (Krauss)    0.5             0.5         0.5           0.95            0.5
lcStrategic       1.0             1.0         1.0           1.0             1.0
lcCooperative     1.0             1.0         0.2           1.0             1.0, range [0, 1]
lcSpeedGain       1.0             0.1         5.0           3.0             1.0
lcKeepRight       1.0             3.0         0.1           3.0             1.0
lcAssertive       1.0             1.0         3.0           1.0             1.0 (required gap
                                                                            divided by it)
lcSpeedGainRight  0.1             0.1         0.1           1.0             0.1 (1.0: symmetric)
length            5.0             5.0         5.0           5.0             5.0 (passenger)
================  ==============  ==========  ============  ==============  ==================

(*) erratic: every step each erratic vehicle redraws its speed factor with probability
step / ``erratic_redraw_s`` (``vehicle.setSpeedFactor``), so its desired speed jumps every few
seconds under both car-following models; under Krauss its dawdling sigma is also high. SUMO's
IDM does not use sigma (the parameter table lists sigma for Krauss, SKOrig, PW2009 only), so the
value is written only for Krauss. High lcSpeedGain together with high lcKeepRight and a
symmetric lcSpeedGainRight make the erratic drivers change lanes often in both directions.
Cautious drivers keep SUMO's default lcAssertive: with 0.7 (larger gaps required) those bound
for the off-ramp could not reach the right lane, stopped at its end and broke the road down
(measured); IDM's own gap acceptance is already conservative (documented caution).

Sources (SUMO documentation, 1.28):
- https://sumo.dlr.de/docs/Definition_of_Vehicles,_Vehicle_Types,_and_Routes.html, "Car
  Following Model Parameters" (minGap, accel, decel, sigma default 0.5 in [0, 1], tau default 1,
  which models use sigma; IDM delta 4, stepping 0.25) and "Lane-Changing Models" (lcStrategic,
  lcCooperative, lcSpeedGain, lcKeepRight default 1.0, lcAssertive default 1 "the required gap
  is divided by this value", lcSpeedGainRight default 0.1, SL2015 needs the sublane model);
  vehicle attributes departLane/departSpeed; "Speed Distributions" (speedFactor, speedDev).
- https://sumo.dlr.de/docs/Vehicle_Type_Parameter_Defaults.html (passenger: accel 2.6,
  decel 4.5, minGap 2.5, length 5, speedDev 0.1).
- https://sumo.dlr.de/docs/Simulation/SublaneModel.html (``--lateral-resolution``).
- https://sumo.dlr.de/docs/Simulation/VehicleSpeed.html (desired speed = speedFactor x limit).
- https://sumo.dlr.de/docs/TraCI/Vehicle_Value_Retrieval.html: ``getLeader`` returns the
  distance *minus the follower's minGap*; it is added back (``sumo_scenarios.reading``) so that
  ``gap`` is bumper to bumper. Leaders farther than ``leader_range_m`` (200 m) are no leader.

The run is a generated SUMO configuration (``write_sumocfg``: network, routes and
``road.sumocfg``) run through the same path as a user's ``tas simulate --sumocfg``
(``sumo_scenarios.sumocfg_sim.SumocfgSimulation``), with two additions of its own: the erratic
drivers' speed-factor draws every step and ``pos`` along the motorway. libsumo runs one
simulation per process and holds the GIL while stepping, so ``record_open_road`` runs it in a
fresh child process (``spawn``) and returns plain data. Same config, same observations: SUMO's
``--seed`` and the numpy rng are both the seed.

Each observation carries the optional positions of the contract (for the live page; the
detector ignores them): ``x``, ``y`` SUMO's ``vehicle.getPosition`` (front bumper, the
network's plane) and ``pos`` the distance from node A along the straight motorway (on a ramp,
the point of the motorway beside the vehicle).

Command line::

    python3 -m sumo_scenarios.open_road --seed 0 --anomaly-kind aggressive \\
        --out obs.jsonl --labels labels.json
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json
import math
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from observations.record import Observation
from sumo_scenarios.sumocfg import SumocfgConfig

ANOMALY_KINDS = ("cautious", "aggressive", "erratic")
CAR_FOLLOW_MODELS = ("IDM", "Krauss")
LANE_CHANGE_MODELS = ("LC2013", "SL2015")

SPEED_LIMIT_MPS = 36.0  # motorway [m/s] (129.6 km/h; the ring's limit)
RAMP_SPEED_MPS = 25.0  # on- and off-ramp [m/s] (90 km/h)
N_LANES = 3
PREFILL_SPEED_MPS = 30.0  # speed at which the prefill density is computed [m/s]

# motorway nodes along x [m]; the ramps' far ends lie beside the road
_NODES = {"A": (0.0, 0.0), "B": (1000.0, 0.0), "C": (2000.0, 0.0), "D": (3500.0, 0.0),
          "E": (5000.0, 0.0), "R": (1700.0, -120.0), "X": (3800.0, -120.0)}  # fmt: skip
_NODE_TYPES = {"C": "zipper"}
MAIN_EDGES = (("in", "A", "B"), ("m1", "B", "C"), ("m2", "C", "D"), ("m3", "D", "E"))
ON_RAMP, OFF_RAMP = ("on", "R", "C"), ("off", "D", "X")
ROUTES = {
    "main": ("in", "m1", "m2", "m3"),
    "main_exit": ("in", "m1", "m2", "off"),
    "ramp": ("on", "m2", "m3"),
    "ramp_exit": ("on", "m2", "off"),
}


@dataclass(frozen=True)
class Kind:
    """A driver kind's vType parameters (see the module docstring's table)."""

    accel: float  # [m/s^2]
    decel: float  # [m/s^2]
    tau: tuple[float, float]  # U(lo, hi) [s]
    min_gap: tuple[float, float]  # U(lo, hi) [m]
    speed_factor: tuple[float, float, float, float]  # N(mean, dev) clipped to [lo, hi]
    sigma: float  # Krauss only
    lc: dict[str, float]  # lane-change attributes


_DEFAULT_LC = {
    "lcStrategic": 1.0,
    "lcCooperative": 1.0,
    "lcSpeedGain": 1.0,
    "lcKeepRight": 1.0,
    "lcAssertive": 1.0,
    "lcSpeedGainRight": 0.1,
}
# Kind(accel, decel, tau, min_gap, speed_factor, sigma, lc): the docstring's table
# fmt: off
KINDS: dict[str, Kind] = {
    "normal": Kind(2.6, 4.5, (0.8, 1.2), (2.0, 3.0), (1.0, 0.1, 0.8, 1.2), 0.5, _DEFAULT_LC),
    "cautious": Kind(
        1.5, 4.5, (2.0, 2.0), (6.0, 6.0), (0.9, 0.05, 0.8, 1.0), 0.5,
        {**_DEFAULT_LC, "lcCooperative": 1.0, "lcSpeedGain": 0.1, "lcKeepRight": 3.0},
    ),
    "aggressive": Kind(
        3.5, 5.0, (0.6, 0.6), (1.0, 1.0), (1.15, 0.05, 1.05, 1.25), 0.5,
        {**_DEFAULT_LC, "lcCooperative": 0.2, "lcSpeedGain": 5.0, "lcKeepRight": 0.1,
         "lcAssertive": 3.0},
    ),
    "erratic": Kind(
        2.6, 4.5, (0.8, 1.2), (2.0, 3.0), (1.0, 0.1, 0.8, 1.2), 0.95,
        {**_DEFAULT_LC, "lcSpeedGain": 3.0, "lcKeepRight": 3.0, "lcSpeedGainRight": 1.0},
    ),
}
# fmt: on
ERRATIC_FACTOR_RANGE = (0.7, 1.25)  # erratic drivers redraw their speed factor in U(lo, hi)
VEHICLE_LENGTH_M = 5.0


@dataclass(frozen=True)
class OpenRoadConfig:
    """One open-road run. Times in simulated seconds; ``t`` of the observations starts at 0 at
    the end of the warm-up and runs to below ``seconds``."""

    seed: int
    seconds: float = 150.0  # recorded duration [s]
    anomaly_rate: float = 0.2  # probability that a vehicle is anomalous
    anomaly_kind: str = "cautious"  # "cautious", "aggressive" or "erratic"
    car_follow: str = "IDM"  # "IDM" or "Krauss"
    lane_change: str = "LC2013"  # "LC2013" or "SL2015"
    demand_vph: float = 4000.0  # mainline arrivals at the start of the road [veh/h]
    ramp_vph: float = 600.0  # on-ramp arrivals [veh/h]
    exit_share: float = 0.15  # share of mainline vehicles bound for the off-ramp
    ramp_exit_share: float = 0.1  # share of on-ramp vehicles bound for the off-ramp
    warmup_s: float = 120.0  # simulated before recording [s]
    prefill: bool = True  # vehicles on the motorway at time 0 (steady state sooner)
    step_length_s: float = 0.5  # SUMO step [s]
    sample_period_s: float = 1.0  # one observation per vehicle every this [s]
    leader_range_m: float = 200.0  # leaders farther (bumper to bumper) are no leader [m]
    lateral_resolution_m: float = 0.8  # SL2015's sublane width [m] (--lateral-resolution)
    erratic_redraw_s: float = 4.0  # mean time between an erratic driver's speed-factor draws
    id_prefix: str = "or"  # vehicle ids are <prefix><n>

    def __post_init__(self) -> None:
        def check(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"OpenRoadConfig: {what}")

        for name, allowed in (
            ("anomaly_kind", ANOMALY_KINDS),
            ("car_follow", CAR_FOLLOW_MODELS),
            ("lane_change", LANE_CHANGE_MODELS),
        ):
            check(getattr(self, name) in allowed, f"{name} must be one of {allowed}")
        check(0.0 <= self.anomaly_rate <= 1.0, "anomaly_rate must be in [0, 1]")
        check(math.isfinite(self.seconds) and self.seconds > 0, "seconds must be > 0")
        check(0.01 <= self.step_length_s <= 1.0, "step_length_s must be in [0.01, 1]")
        for name in ("sample_period_s", "warmup_s"):
            ratio = getattr(self, name) / self.step_length_s
            check(
                ratio >= 1 and abs(ratio - round(ratio)) < 1e-9,
                f"{name} must be a positive multiple of step_length_s",
            )
        check(self.demand_vph >= 0 and self.ramp_vph >= 0, "demands must be >= 0")
        check(
            0 <= self.exit_share <= 1 and 0 <= self.ramp_exit_share <= 1,
            "exit shares must be in [0, 1]",
        )
        check(self.leader_range_m > 0, "leader_range_m must be > 0")
        check(self.lateral_resolution_m > 0, "lateral_resolution_m must be > 0")
        check(self.erratic_redraw_s >= self.step_length_s, "erratic_redraw_s must be >= a step")
        check(len(self.id_prefix) <= 100, "id_prefix too long")


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the run as written to the route file."""

    vehicle_id: str
    kind: str  # "normal" or the anomaly kind
    depart_s: float
    route: tuple[str, ...]
    tau_s: float
    min_gap_m: float
    speed_factor: float
    prefill_edge: str | None = None  # set for vehicles inserted on the road at time 0

    @property
    def anomalous(self) -> bool:
        return self.kind != "normal"


@dataclass(frozen=True)
class OpenRoadRun:
    """What one run returns: observations, labels, counters."""

    observations: list[Observation]
    labels: dict[str, bool]  # agent_id -> anomalous, for every observed agent
    stats: dict[str, float]


# ---------------------------------------------------------------------------- network


def _sumo_env() -> dict[str, str]:
    import sumo

    return {**os.environ, "SUMO_HOME": str(sumo.SUMO_HOME)}


def write_network_sources(directory: Path) -> tuple[Path, Path, Path]:
    """Write the plain node, edge and connection files of the road into ``directory``."""
    nod = ['<?xml version="1.0" encoding="UTF-8"?>', "<nodes>"]
    for nid, (x, y) in _NODES.items():
        nod.append(
            f'    <node id="{nid}" x="{x:.1f}" y="{y:.1f}" '
            f'type="{_NODE_TYPES.get(nid, "priority")}"/>'
        )
    edg = ['<?xml version="1.0" encoding="UTF-8"?>', "<edges>"]
    for eid, a, b in MAIN_EDGES:
        edg.append(
            f'    <edge id="{eid}" from="{a}" to="{b}" numLanes="{N_LANES}" '
            f'speed="{SPEED_LIMIT_MPS}" priority="3"/>'
        )
    for eid, a, b in (ON_RAMP, OFF_RAMP):
        edg.append(
            f'    <edge id="{eid}" from="{a}" to="{b}" numLanes="1" '
            f'speed="{RAMP_SPEED_MPS}" priority="1"/>'
        )
    con = ['<?xml version="1.0" encoding="UTF-8"?>', "<connections>"]
    for (up, _, _), (down, _, _) in zip(MAIN_EDGES, MAIN_EDGES[1:], strict=False):
        for lane in range(N_LANES):  # straight through, lane by lane
            con.append(
                f'    <connection from="{up}" to="{down}" fromLane="{lane}" toLane="{lane}"/>'
            )
    con.append('    <connection from="on" to="m2" fromLane="0" toLane="0"/>')
    con.append('    <connection from="m2" to="off" fromLane="0" toLane="0"/>')
    nod.append("</nodes>")
    edg.append("</edges>")
    con.append("</connections>")
    paths = (directory / "road.nod.xml", directory / "road.edg.xml", directory / "road.con.xml")
    for path, lines in zip(paths, (nod, edg, con), strict=True):
        path.write_text("\n".join(lines) + "\n")
    return paths


def build_network(directory: str | Path) -> Path:
    """Write the plain files and run netconvert; returns the ``.net.xml`` path."""
    import sumolib

    directory = Path(directory)
    nod, edg, con = write_network_sources(directory)
    net = directory / "road.net.xml"
    cmd = [
        sumolib.checkBinary("netconvert"),
        "--node-files",
        str(nod),
        "--edge-files",
        str(edg),
        "--connection-files",
        str(con),
        "--output-file",
        str(net),
        "--no-turnarounds",
        "true",
        "--no-warnings",
        "true",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, env=_sumo_env(), check=False)
    if done.returncode != 0 or not net.exists():
        raise RuntimeError(f"netconvert failed ({done.returncode}): {done.stderr.strip()}")
    return net


# ---------------------------------------------------------------------------- demand


def _edge_length(eid: str) -> float:
    ends = {e: (a, b) for e, a, b in (*MAIN_EDGES, ON_RAMP, OFF_RAMP)}
    a, b = ends[eid]
    (xa, ya), (xb, yb) = _NODES[a], _NODES[b]
    return math.hypot(xb - xa, yb - ya)


def draw_vehicles(cfg: OpenRoadConfig) -> list[Vehicle]:
    """Every vehicle of the run (seeded): prefill, mainline and on-ramp arrivals."""
    rng = np.random.default_rng([cfg.seed, 0x0BE2])
    horizon = cfg.warmup_s + cfg.seconds
    plan: list[tuple[float, tuple[str, ...], str | None]] = []  # depart, route, prefill edge
    if cfg.prefill:
        flow_main = cfg.demand_vph / 3600.0
        flows = {
            "in": flow_main,
            "m1": flow_main,
            "m2": flow_main + cfg.ramp_vph / 3600.0,
            "m3": flow_main * (1 - cfg.exit_share)
            + cfg.ramp_vph / 3600.0 * (1 - cfg.ramp_exit_share),
        }
        for eid, flow in flows.items():
            n = int(round(flow / PREFILL_SPEED_MPS * _edge_length(eid)))
            tail = ROUTES["main"][ROUTES["main"].index(eid) :]
            for _ in range(n):
                route = tail
                if eid != "m3" and rng.random() < cfg.exit_share:
                    route = (*tail[:-1], "off")
                plan.append((0.0, route, eid))
    for vph, share, through, exiting in (
        (cfg.demand_vph, cfg.exit_share, "main", "main_exit"),
        (cfg.ramp_vph, cfg.ramp_exit_share, "ramp", "ramp_exit"),
    ):
        if vph <= 0:
            continue
        t = float(rng.exponential(3600.0 / vph))
        while t < horizon:
            depart = round(t, 1)
            plan.append((depart, ROUTES[exiting if rng.random() < share else through], None))
            t += float(rng.exponential(3600.0 / vph))
    plan.sort(key=lambda p: p[0])  # stable: prefill first, then by departure
    out = []
    for n, (depart, route, edge) in enumerate(plan):
        kind = cfg.anomaly_kind if rng.random() < cfg.anomaly_rate else "normal"
        k = KINDS[kind]
        mean, dev, lo, hi = k.speed_factor
        out.append(
            Vehicle(
                vehicle_id=f"{cfg.id_prefix}{n}",
                kind=kind,
                depart_s=depart,
                route=route,
                tau_s=round(float(rng.uniform(*k.tau)), 3),
                min_gap_m=round(float(rng.uniform(*k.min_gap)), 3),
                speed_factor=round(float(np.clip(rng.normal(mean, dev), lo, hi)), 4),
                prefill_edge=edge,
            )
        )
    return out


def write_routes(path: Path, vehicles: Sequence[Vehicle], cfg: OpenRoadConfig) -> None:
    """The SUMO route file: one vType per vehicle, then the vehicles by departure."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    for rid, edges in ROUTES.items():
        lines.append(f'    <route id="{rid}" edges="{" ".join(edges)}"/>')
    for v in vehicles:
        k = KINDS[v.kind]
        attrs = {
            "id": f"t_{v.vehicle_id}",
            "vClass": "passenger",
            "length": VEHICLE_LENGTH_M,
            "carFollowModel": cfg.car_follow,
            "laneChangeModel": cfg.lane_change,
            "accel": k.accel,
            "decel": k.decel,
            "tau": v.tau_s,
            "minGap": v.min_gap_m,
            "speedFactor": v.speed_factor,
            "speedDev": 0.0,
            **k.lc,
        }
        if cfg.car_follow == "Krauss":
            attrs["sigma"] = k.sigma
        lines.append("    <vType " + " ".join(f'{a}="{x}"' for a, x in attrs.items()) + "/>")
    for v in vehicles:
        common = f'id="{v.vehicle_id}" type="t_{v.vehicle_id}" depart="{v.depart_s:.1f}"'
        if v.prefill_edge is None:
            lines.append(
                f'    <vehicle {common} departLane="free" departSpeed="desired">'
                f'<route edges="{" ".join(v.route)}"/></vehicle>'
            )
        else:
            lines.append(
                f'    <vehicle {common} departLane="random" departPos="random_free" '
                f'departSpeed="max"><route edges="{" ".join(v.route)}"/>'
                "</vehicle>"
            )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------- the run


def _observation_tuple(o: Observation) -> tuple[Any, ...]:
    return (
        o.agent_id,
        o.t,
        o.speed,
        o.lane,
        o.accel,
        o.leader_id,
        o.leader_speed,
        o.gap,
        o.x,
        o.y,
        o.pos,
    )


Rows = list[tuple[Any, ...]]  # observation tuples, in Observation's field order
Positions = dict[tuple[str, float], tuple[str, float]]  # (agent, t) -> (SUMO lane id, front [m])


@dataclass(frozen=True)
class ChildResult:
    """What the child process sends back (plain data)."""

    rows: Rows
    labels: dict[str, bool]
    stats: dict[str, float]
    positions: Positions  # empty unless asked for (tests: gap against positions)


def write_sumocfg(directory: Path, vehicles: Sequence[Vehicle], cfg: OpenRoadConfig) -> Path:
    """The road, its demand and ``road.sumocfg`` in ``directory``: the run is a generated
    configuration, run through the same path as a user's (``SumocfgSimulation``)."""
    from sumo_scenarios.configs import write_sumocfg as write_config

    net = build_network(directory)
    routes = directory / "road.rou.xml"
    write_routes(routes, vehicles, cfg)
    options = {"collision.action": "warn", "time-to-teleport": "300"}
    if cfg.lane_change == "SL2015":
        options["lateral-resolution"] = f"{cfg.lateral_resolution_m:g}"
    return write_config(
        directory / "road.sumocfg", net, [routes], step_length_s=cfg.step_length_s, options=options
    )


class _Hooks:
    """What the open road does beyond a plain configuration: erratic drivers redraw their
    speed factors (every step, seeded), ``pos`` is the distance from node A along the motorway
    (on a ramp, the point of the motorway beside the vehicle), and optionally every sample's
    lane id and front-bumper lane position are kept (tests: gap against positions)."""

    def __init__(self, cfg: OpenRoadConfig, by_id: dict[str, Vehicle], keep: Positions | None):
        self.cfg, self.by_id, self.positions = cfg, by_id, keep
        self.rng = np.random.default_rng([cfg.seed, 0xE4A7])
        self.warm = int(round(cfg.warmup_s / cfg.step_length_s))
        self.every = int(round(cfg.sample_period_s / cfg.step_length_s))
        self.x_start: float | None = None

    def step(self, ls: Any, i: int) -> None:
        veh, cfg = ls.vehicle, self.cfg
        if self.x_start is None:
            self.x_start = float(ls.junction.getPosition("A")[0])
        if cfg.anomaly_kind == "erratic":
            ids = sorted(veh.getIDList())
            draws = self.rng.random(len(ids))
            for v, u in zip(ids, draws, strict=True):
                if self.by_id[v].kind == "erratic" and u < cfg.step_length_s / cfg.erratic_redraw_s:
                    veh.setSpeedFactor(v, float(self.rng.uniform(*ERRATIC_FACTOR_RANGE)))
        k = i - self.warm
        if self.positions is not None and k >= 0 and k % self.every == 0:
            t = round(k * cfg.step_length_s, 3) + 0.0  # as the observation's t
            for v in veh.getIDList():
                self.positions[(v, t)] = (veh.getLaneID(v), veh.getLanePosition(v))

    def pos(self, veh: Any, v: str) -> float:
        assert self.x_start is not None  # set by the first step
        return float(veh.getPosition(v)[0]) - self.x_start


def run_here(cfg: OpenRoadConfig, positions: bool = False) -> ChildResult:
    """Run the simulation in this process (libsumo: call only in a fresh process of its own).

    Returns observation rows, labels of the observed agents and counters (wall seconds,
    teleports, collisions, insertion backlog, vehicles loaded/observed); with ``positions``
    also every sample's lane id and front-bumper lane position."""
    from sumo_scenarios.sumocfg_sim import SumocfgSimulation

    wall0 = time.perf_counter()
    vehicles = draw_vehicles(cfg)
    by_id = {v.vehicle_id: v for v in vehicles}
    hooks = _Hooks(cfg, by_id, {} if positions else None)
    with tempfile.TemporaryDirectory(prefix="tas-open-road-") as tmp:
        path = write_sumocfg(Path(tmp), vehicles, cfg)
        run = SumocfgConfig(
            sumocfg=str(path),
            seconds=cfg.seconds,
            seed=cfg.seed,
            sample_period_s=cfg.sample_period_s,
            warmup_s=cfg.warmup_s,
            leader_range_m=cfg.leader_range_m,
        )
        os.environ.setdefault("SUMO_HOME", _sumo_env()["SUMO_HOME"])
        wall_setup = time.perf_counter() - wall0
        with SumocfgSimulation(run, work_dir=tmp, on_step=hooks.step, pos_of=hooks.pos) as sim:
            rows = [_observation_tuple(o) for sample in sim.steps() for o in sample]
            backlog, st = sim.pending(), sim.stats()
    observed = sorted({r[0] for r in rows}, key=lambda v: int(v[len(cfg.id_prefix) :]))
    labels = {v: by_id[v].anomalous for v in observed}
    stats = {
        "teleports": float(st.teleports),
        "collisions": float(st.collisions),
        "wall_loop_s": st.wall_seconds,
        "sim_seconds": st.sim_seconds,
        "insertion_backlog": float(backlog),
        "wall_s": time.perf_counter() - wall0,
        "wall_setup_s": wall_setup,
        "vehicles_loaded": len(by_id),
        "vehicles_observed": len(observed),
        "anomalous_observed": sum(labels.values()),
    }
    return ChildResult(rows, labels, stats, hooks.positions or {})


def record_open_road_run(cfg: OpenRoadConfig) -> OpenRoadRun:
    """``record_open_road`` with the run's counters (wall time, teleports, ...)."""
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        res = ex.submit(run_here, cfg).result()
    return OpenRoadRun([Observation(*r) for r in res.rows], res.labels, res.stats)


def record_open_road(cfg: OpenRoadConfig) -> tuple[list[Observation], dict[str, bool]]:
    """Run the open-road scenario in a fresh child process; observations (by time, then
    vehicle) and ground-truth labels (agent_id -> anomalous) of every observed agent."""
    run = record_open_road_run(cfg)
    return run.observations, run.labels


# ---------------------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python3 -m sumo_scenarios.open_road", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", required=True, help="observations (.jsonl)")
    p.add_argument("--labels", required=True, help="ground truth agent_id -> anomalous (.json)")
    for f in dataclasses.fields(OpenRoadConfig):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else 0
        if isinstance(default, bool):
            p.add_argument(
                flag,
                type=lambda s: s.lower() in ("1", "true", "yes"),
                default=default,
                help=f"(default {default})",
            )
        else:
            p.add_argument(flag, type=type(default), default=default, help=f"(default {default})")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from sumo_scenarios.extract import to_json_line

    ns = _parser().parse_args(argv)
    kwargs = {f.name: getattr(ns, f.name) for f in dataclasses.fields(OpenRoadConfig)}
    try:
        cfg = OpenRoadConfig(**kwargs)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    run = record_open_road_run(cfg)
    Path(ns.out).write_text("".join(to_json_line(o) + "\n" for o in run.observations))
    n = len(run.observations)
    Path(ns.labels).write_text(json.dumps(run.labels, indent=0, sort_keys=True) + "\n")
    s = run.stats
    print(
        f"{n} observations of {len(run.labels)} vehicles ({int(s['anomalous_observed'])} "
        f"anomalous) in {s['wall_s']:.1f} s wall; teleports {int(s['teleports'])}, "
        f"collisions {int(s['collisions'])}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
