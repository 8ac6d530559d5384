"""Rebuild the ring-road network: writes ``ring.nod.xml``/``ring.edg.xml`` and runs netconvert.

Usage (from the repository root): ``python3 -m sumo_scenarios.network.build``

The ring is a circle of ``RING_LENGTH_M`` metres split into ``N_ARCS`` edges whose shapes follow
the circle, three lanes each, speed limit ``SPEED_LIMIT_MPS``. Internal junction links are left out
(``--no-internal-links``) so that a vehicle's ring coordinate is simply the edge offset plus its
lane position, the same on every lane.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RING_LENGTH_M = 3000.0  # circumference of the centre line [m]
N_ARCS = 4  # edges around the ring
N_LANES = 3
SPEED_LIMIT_MPS = 36.0  # lane speed; drivers' desired speed = speedFactor * this [m/s]
POINTS_PER_ARC = 24  # shape points per edge


def _point(angle_rad: float, radius_m: float) -> tuple[float, float]:
    centre = radius_m + 100.0  # keep coordinates positive
    return centre + radius_m * math.cos(angle_rad), centre + radius_m * math.sin(angle_rad)


def write_sources() -> None:
    """Write the plain node and edge files (counter-clockwise ring, right-hand traffic)."""
    radius = RING_LENGTH_M / (2.0 * math.pi)
    nodes = ['<?xml version="1.0" encoding="UTF-8"?>', "<nodes>"]
    edges = ['<?xml version="1.0" encoding="UTF-8"?>', "<edges>"]
    for k in range(N_ARCS):
        x, y = _point(2.0 * math.pi * k / N_ARCS, radius)
        nodes.append(f'    <node id="n{k}" x="{x:.3f}" y="{y:.3f}" type="priority"/>')
    for k in range(N_ARCS):
        a0 = 2.0 * math.pi * k / N_ARCS
        a1 = 2.0 * math.pi * (k + 1) / N_ARCS
        pts = [
            _point(a0 + (a1 - a0) * j / POINTS_PER_ARC, radius) for j in range(POINTS_PER_ARC + 1)
        ]
        shape = " ".join(f"{x:.3f},{y:.3f}" for x, y in pts)
        edges.append(
            f'    <edge id="e{k}" from="n{k}" to="n{(k + 1) % N_ARCS}" numLanes="{N_LANES}" '
            f'speed="{SPEED_LIMIT_MPS}" priority="1" shape="{shape}"/>'
        )
    nodes.append("</nodes>")
    edges.append("</edges>")
    (HERE / "ring.nod.xml").write_text("\n".join(nodes) + "\n")
    (HERE / "ring.edg.xml").write_text("\n".join(edges) + "\n")


def netconvert_command() -> list[str]:
    """The netconvert call (run in this directory) that makes ``ring.net.xml``."""
    import sumo

    return [
        str(Path(sumo.SUMO_HOME) / "bin" / "netconvert"),
        "--node-files",
        "ring.nod.xml",
        "--edge-files",
        "ring.edg.xml",
        "--no-internal-links",
        "true",
        "--no-turnarounds",
        "true",
        "--junctions.corner-detail",
        "0",
        "--output-file",
        "ring.net.xml",
    ]


def main() -> int:
    write_sources()
    return subprocess.run(netconvert_command(), cwd=HERE, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
