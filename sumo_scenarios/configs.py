"""SUMO configurations written to a directory, to run with ``tas simulate --sumocfg``.

- ``write_sumocfg``: a ``.sumocfg`` naming a network, route files and more SUMO options.
- ``write_motorway``: the kind of configuration a user brings, made here from scratch: a
  straight two-way motorway from ``netgenerate`` (``--grid`` with one row of nodes:
  ``segments`` edges of ``segment_m`` per direction, three lanes, limit ``SPEED_LIMIT_MPS``) and
  ``n_vehicles`` vehicles of two vTypes, ``normal`` and ``aggressive`` (small ``tau`` and
  ``minGap``, high ``speedFactor``, eager lane changes), each vehicle aggressive with
  probability ``aggressive_share``, departing uniformly over ``depart_window_s`` in either
  direction (seeded numpy draws). Labels: ``--anomalous-vtype 'aggr*'``.
- ``write_ring``: the built-in ring's network and drivers (``ScenarioConfig``) as a
  ``.sumocfg`` with SUMO's own driver models: IDM car following as the ring's, but lane changes
  decided by SUMO's LC2013 instead of MOBIL in Python. vType ids are ``<kind>_<vehicle id>``
  (``--anomalous-vtype 'cautious_*'``).

Command line::

    python3 -m sumo_scenarios.configs motorway DIR --vehicles 300
    python3 -m sumo_scenarios.configs ring DIR --seed 1
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sumo_scenarios.config import ScenarioConfig

SPEED_LIMIT_MPS = 30.0  # the motorway's limit [m/s] (108 km/h)
N_LANES = 3
STEP_LENGTH_S = 0.5  # the motorway's SUMO step [s]
VEHICLE_LENGTH_M = 5.0
# vType attributes (SUMO's units: accel/decel [m/s^2], tau [s], minGap [m], speedFactor [-])
VTYPES: dict[str, dict[str, str]] = {
    "normal": {"accel": "2.6", "decel": "4.5", "tau": "1.2", "minGap": "2.5",
               "speedFactor": "1.0", "speedDev": "0.08", "sigma": "0.5"},
    "aggressive": {"accel": "3.5", "decel": "5.0", "tau": "0.5", "minGap": "0.8",
                   "speedFactor": "1.25", "speedDev": "0.05", "sigma": "0.5",
                   "lcSpeedGain": "5", "lcKeepRight": "0.1", "lcAssertive": "3"},
}  # fmt: skip


def sumo_env() -> dict[str, str]:
    """The environment with SUMO_HOME of the installed ``eclipse-sumo``."""
    import sumo

    return {**os.environ, "SUMO_HOME": str(sumo.SUMO_HOME)}


def _binary(name: str) -> str:
    import sumo

    return str(Path(sumo.SUMO_HOME) / "bin" / name)


def write_sumocfg(
    path: Path,
    net_file: Path,
    route_files: Sequence[Path],
    *,
    end_s: float | None = None,
    step_length_s: float | None = None,
    options: Mapping[str, str] | None = None,
) -> Path:
    """A ``.sumocfg`` at ``path`` (file names relative to its directory where they are inside)."""

    def rel(p: Path) -> str:
        try:
            return str(p.resolve().relative_to(path.parent.resolve()))
        except ValueError:
            return str(p.resolve())

    root = ET.Element("configuration")
    inp = ET.SubElement(root, "input")
    ET.SubElement(inp, "net-file", value=rel(net_file))
    ET.SubElement(inp, "route-files", value=",".join(rel(r) for r in route_files))
    if end_s is not None or step_length_s is not None:  # SUMO reads an empty one as an option
        time = ET.SubElement(root, "time")
        if end_s is not None:
            ET.SubElement(time, "end", value=f"{end_s:g}")
        if step_length_s is not None:
            ET.SubElement(time, "step-length", value=f"{step_length_s:g}")
    if options:
        other = ET.SubElement(root, "processing")
        for name, value in options.items():
            ET.SubElement(other, name, value=value)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def motorway_network(directory: Path, segments: int = 4, segment_m: float = 1000.0) -> Path:
    """The two-way motorway from netgenerate; returns the ``.net.xml``."""
    net = directory / "motorway.net.xml"
    cmd = [
        _binary("netgenerate"),
        "--grid",
        "--grid.x-number",
        str(segments + 1),
        "--grid.y-number",
        "1",
        "--grid.x-length",
        f"{segment_m:g}",
        "--default.lanenumber",
        str(N_LANES),
        "--default.speed",
        f"{SPEED_LIMIT_MPS:g}",
        "--no-turnarounds",
        "true",
        "--output-file",
        str(net),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
    if done.returncode != 0 or not net.exists():
        raise RuntimeError(f"netgenerate failed ({done.returncode}): {done.stderr.strip()}")
    return net


def _nodes(segments: int) -> list[str]:
    return [f"{chr(ord('A') + k)}0" for k in range(segments + 1)]  # netgenerate's grid names


def write_motorway(
    directory: str | Path,
    n_vehicles: int = 300,
    *,
    seed: int = 0,
    aggressive_share: float = 0.2,
    depart_window_s: float = 300.0,
    end_s: float | None = None,
    segments: int = 4,
    segment_m: float = 1000.0,
    options: Mapping[str, str] | None = None,
) -> Path:
    """Network, routes and ``motorway.sumocfg`` in ``directory``; returns the ``.sumocfg``."""
    if not 2 <= segments <= 25:
        raise ValueError(f"segments must be in [2, 25], got {segments}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    net = motorway_network(directory, segments, segment_m)
    nodes = _nodes(segments)
    east = [a + b for a, b in zip(nodes, nodes[1:], strict=False)]
    west = [b + a for a, b in zip(nodes, nodes[1:], strict=False)][::-1]
    rng = np.random.default_rng([seed, 0x3070])
    departs = np.sort(rng.uniform(0.0, depart_window_s, n_vehicles))
    aggressive = rng.random(n_vehicles) < aggressive_share
    eastbound = rng.random(n_vehicles) < 0.5
    root = ET.Element("routes")
    for name, attrs in VTYPES.items():
        ET.SubElement(root, "vType", {"id": name, "length": f"{VEHICLE_LENGTH_M:g}", **attrs})
    ET.SubElement(root, "route", id="east", edges=" ".join(east))
    ET.SubElement(root, "route", id="west", edges=" ".join(west))
    for k in range(n_vehicles):
        ET.SubElement(
            root,
            "vehicle",
            {
                "id": f"m{k}",
                "type": "aggressive" if aggressive[k] else "normal",
                "route": "east" if eastbound[k] else "west",
                "depart": f"{departs[k]:.2f}",
                "departLane": "free",
                "departSpeed": "desired",
            },
        )
    ET.indent(root)
    routes = directory / "motorway.rou.xml"
    ET.ElementTree(root).write(routes, encoding="utf-8", xml_declaration=True)
    return write_sumocfg(
        directory / "motorway.sumocfg",
        net,
        [routes],
        end_s=end_s,
        step_length_s=STEP_LENGTH_S,
        options=options,
    )


def write_ring(directory: str | Path, config: ScenarioConfig | None = None) -> Path:
    """The ring's network and the drivers of ``config`` as ``ring.sumocfg`` in ``directory``
    (SUMO's own lane changing; the run's end at warm-up + seconds)."""
    from sumo_scenarios.drivers import sample_drivers
    from sumo_scenarios.routes import read_ring, write_routes

    config = config if config is not None else ScenarioConfig()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    ring = read_ring(config.net_file)
    drivers = sample_drivers(config)
    routes = directory / "ring.rou.xml"
    limits = config.edge_speed_limits(len(ring.edges), ring.speed_limit_mps)
    write_routes(routes, drivers, config, ring, limits, type_ids="kind")
    end_s = config.warmup_s + config.seconds
    options = {"seed": str(config.seed), "collision.action": "warn", "collision.mingap-factor": "0"}
    if config.slow_zone_speed_mps is not None:
        zone = _slow_zone(directory / "ring.add.xml", config, ring.edges, ring.n_lanes, end_s)
        options["additional-files"] = zone.name
    return write_sumocfg(
        directory / "ring.sumocfg",
        Path(config.net_file),
        [routes],
        end_s=end_s,
        step_length_s=config.step_length_s,
        options=options,
    )


def _slow_zone(
    path: Path, config: ScenarioConfig, edges: Sequence[str], n_lanes: int, end_s: float
) -> Path:
    """The ring's slow zone as a SUMO variable speed sign (speed -1: the lane's own limit)."""
    edge = edges[config.slow_zone_edge]
    lanes = " ".join(f"{edge}_{k}" for k in range(n_lanes))
    root = ET.Element("additional")
    sign = ET.SubElement(root, "variableSpeedSign", id="slow_zone", lanes=lanes)
    period = config.slow_zone_period_s
    on_s = end_s if period is None else config.slow_zone_duty * period
    t_s = 0.0
    while t_s < end_s:
        ET.SubElement(sign, "step", time=f"{t_s:g}", speed=f"{config.slow_zone_speed_mps:g}")
        if on_s < (end_s if period is None else period):
            ET.SubElement(sign, "step", time=f"{t_s + on_s:g}", speed="-1")
        t_s = end_s if period is None else t_s + period
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python3 -m sumo_scenarios.configs", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("kind", choices=["motorway", "ring"])
    ap.add_argument("directory")
    ap.add_argument("--vehicles", type=int, default=None, help="vehicles (motorway: inserted)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=600.0, help="ring: recorded seconds")
    args = ap.parse_args(argv)
    if args.kind == "motorway":
        path = write_motorway(args.directory, args.vehicles or 300, seed=args.seed)
    else:
        n = args.vehicles or ScenarioConfig.n_vehicles
        path = write_ring(
            args.directory, ScenarioConfig(seed=args.seed, n_vehicles=n, seconds=args.seconds)
        )
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
