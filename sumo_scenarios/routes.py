"""The ring's geometry and the SUMO route file of one run (pure: XML reading and writing only)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.drivers import Driver

MAX_SPEED_BOUND_MPS = 60.0  # no vehicle is faster; sizes the number of laps in a route


@dataclass(frozen=True)
class Ring:
    """A closed chain of edges; ``offsets_m[e]`` is where edge ``e`` starts on the ring."""

    edges: tuple[str, ...]
    lengths_m: tuple[float, ...]
    n_lanes: int
    speed_limit_mps: float

    @property
    def length_m(self) -> float:
        return float(sum(self.lengths_m))

    @property
    def offsets_m(self) -> dict[str, float]:
        out, acc = {}, 0.0
        for e, length in zip(self.edges, self.lengths_m, strict=True):
            out[e] = acc
            acc += length
        return out

    def locate(self, x_m: float) -> tuple[int, float]:
        """(edge index, position on the edge [m]) of ring coordinate ``x_m``."""
        x = x_m % self.length_m
        for k, length in enumerate(self.lengths_m):
            if x < length:
                return k, x
            x -= length
        return len(self.edges) - 1, self.lengths_m[-1]


def read_ring(net_file: str | Path) -> Ring:
    """The ring of a SUMO network whose normal edges form one closed chain."""
    try:
        root = ET.parse(net_file).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{net_file}: not a SUMO network: {exc}") from None
    edges: dict[str, tuple[str, str, list[ET.Element]]] = {}
    for e in root.iter("edge"):
        if e.get("function"):
            continue  # internal edges
        lanes = e.findall("lane")
        edges[e.get("from", "")] = (e.get("id", ""), e.get("to", ""), lanes)
    if not edges:
        raise ValueError(f"{net_file}: no edges")
    start = min(edges)
    order: list[str] = []
    lengths: list[float] = []
    node = start
    n_lanes, speed = None, None
    while True:
        if node not in edges:
            raise ValueError(f"{net_file}: node {node} has no outgoing edge: not a ring")
        eid, to, lanes = edges[node]
        order.append(str(eid))
        lengths.append(float(lanes[0].get("length", "nan")))
        n_lanes = len(lanes) if n_lanes is None else min(n_lanes, len(lanes))
        speed = float(lanes[0].get("speed", "nan"))
        node = to
        if node == start:
            break
        if len(order) > len(edges):
            raise ValueError(f"{net_file}: edges do not close into a single ring")
    if len(order) != len(edges):
        raise ValueError(f"{net_file}: {len(edges) - len(order)} edges are not on the ring")
    assert n_lanes is not None and speed is not None
    return Ring(tuple(order), tuple(lengths), n_lanes, speed)


@dataclass(frozen=True)
class LaneShape:
    """One lane of a network as drawn: its centre line in the network's plane (the plane of the
    observations' ``x``, ``y``), for the live page."""

    lane_id: str
    index: int  # 0 = rightmost
    width_m: float
    points: tuple[tuple[float, float], ...]  # centre line [m], in driving direction


def lane_shapes(net_file: str | Path) -> list[LaneShape]:
    """Every lane of the network's normal edges (internal edges left out)."""
    try:
        root = ET.parse(net_file).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{net_file}: not a SUMO network: {exc}") from None
    out = []
    for e in root.iter("edge"):
        if e.get("function"):
            continue
        for lane in e.findall("lane"):
            pts = tuple(
                (float(x), float(y))
                for x, y in (p.split(",")[:2] for p in lane.get("shape", "").split())
            )
            width = float(lane.get("width", "3.2"))  # SUMO's default lane width [m]
            out.append(LaneShape(lane.get("id", ""), int(lane.get("index", "0")), width, pts))
    return out


def start_positions(n: int, ring: Ring) -> list[float]:
    """Ring coordinate [m] of vehicle k = 0..n-1 at the start: lane k mod (lanes), the lane's
    vehicles evenly spaced, lanes staggered by L / n."""
    lanes = ring.n_lanes
    out = []
    for k in range(n):
        lane, idx = k % lanes, k // lanes
        in_lane = (n - lane + lanes - 1) // lanes  # vehicles whose index is lane mod lanes
        out.append((idx / in_lane * ring.length_m + lane * ring.length_m / n) % ring.length_m)
    return out


def write_routes(
    path: Path,
    drivers: list[Driver],
    config: ScenarioConfig,
    ring: Ring,
    limits_mps: list[float],
    type_ids: Literal["vehicle", "kind"] = "vehicle",
) -> None:
    """One vType per driver (SUMO's IDM), one route per starting edge, evenly spaced departures.

    vType ids are ``t_<vehicle id>``, or with ``type_ids="kind"`` ``<kind>_<vehicle id>`` (a
    vehicle's label then shows in its type, for ``--anomalous-vtype``).

    Vehicle k starts in lane k mod (lanes), evenly spaced with the other vehicles of its lane
    (``start_positions``), all at t = 0, at
    the lowest of ``depart_speed_mps``, 80 % of its desired speed on the slowest edge
    (``limits_mps``: nobody starts too fast to brake for the slow zone) and the speed whose
    IDM safe gap s0 + v T, for the most careful driver, fills 70 % of the lane's spacing
    (dense rings start slowly instead of failing to insert).
    """
    horizon_s = config.warmup_s + config.seconds
    laps = math.ceil(horizon_s * MAX_SPEED_BOUND_MPS / ring.length_m) + 2
    root = ET.Element("routes")
    type_of = {
        d.vehicle_id: f"{'t' if type_ids == 'vehicle' else d.kind}_{d.vehicle_id}" for d in drivers
    }
    for d in drivers:
        ET.SubElement(
            root,
            "vType",
            {
                "id": type_of[d.vehicle_id],
                "carFollowModel": "IDM",
                "laneChangeModel": "LC2013",
                "accel": f"{d.idm.accel_mps2:g}",
                "decel": f"{d.idm.decel_mps2:g}",
                "emergencyDecel": "9",
                "tau": f"{d.idm.tau_s:g}",
                "minGap": f"{d.idm.min_gap_m:g}",
                "delta": f"{d.idm.delta:g}",
                "speedFactor": f"{d.speed_factor:g}",
                "speedDev": "0",
                "length": f"{d.length_m:g}",
                "maxSpeed": f"{MAX_SPEED_BOUND_MPS:g}",
            },
        )
    n_e = len(ring.edges)
    for j in range(n_e):
        lap = [ring.edges[(j + i) % n_e] for i in range(n_e)]
        ET.SubElement(root, "route", {"id": f"r{j}", "edges": " ".join(lap), "repeat": str(laps)})
    n = len(drivers)
    slowest = min(limits_mps)
    lane_gap_m = ring.length_m * ring.n_lanes / n - max(d.length_m for d in drivers)
    s0, tau = max(d.idm.min_gap_m for d in drivers), max(d.idm.tau_s for d in drivers)
    spacing_speed = max(0.0, (0.7 * lane_gap_m - s0) / tau)
    depart = config.depart_speed_mps
    for k, (d, x) in enumerate(zip(drivers, start_positions(n, ring), strict=True)):
        edge, pos = ring.locate(x)
        pos = min(max(pos, d.length_m + 0.1), ring.lengths_m[edge] - 0.1)
        ET.SubElement(
            root,
            "vehicle",
            {
                "id": d.vehicle_id,
                "type": type_of[d.vehicle_id],
                "route": f"r{edge}",
                "depart": "0",
                "departPos": f"{pos:.2f}",
                "departLane": str(k % ring.n_lanes),
                "departSpeed": f"{min(depart, 0.8 * d.speed_factor * slowest, spacing_speed):.2f}",
            },
        )
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
