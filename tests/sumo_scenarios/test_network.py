"""The committed ring network and the route file (netconvert, no simulation)."""

from __future__ import annotations

import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from sumo_scenarios.config import DEFAULT_NET_FILE, NETWORK_DIR, ScenarioConfig
from sumo_scenarios.drivers import sample_drivers
from sumo_scenarios.network import build
from sumo_scenarios.routes import read_ring, start_positions, write_routes


def test_ring_geometry() -> None:
    ring = read_ring(DEFAULT_NET_FILE)
    assert ring.edges == ("e0", "e1", "e2", "e3")
    assert ring.n_lanes == 3
    assert ring.length_m == pytest.approx(3000.0, rel=1e-3)
    assert ring.speed_limit_mps == pytest.approx(36.0)
    assert ring.locate(ring.length_m + 10.0) == (0, pytest.approx(10.0))
    edge, pos = ring.locate(ring.offsets_m["e2"] + 5.0)
    assert (edge, pos) == (2, pytest.approx(5.0))


def test_committed_net_is_what_the_build_makes(tmp_path: Path) -> None:
    for name in ("build.py", "ring.nod.xml", "ring.edg.xml"):
        shutil.copy(NETWORK_DIR / name, tmp_path / name)
    cmd = build.netconvert_command()
    subprocess.run(cmd, cwd=tmp_path, check=True, capture_output=True)

    def body(path: Path) -> str:  # drop the generation-time comment
        text = path.read_text()
        return text[text.index("<net ") :]

    assert body(tmp_path / "ring.net.xml") == body(DEFAULT_NET_FILE)


def test_route_file(tmp_path: Path) -> None:
    cfg = ScenarioConfig(n_vehicles=30, anomaly_rate=0.2)
    ring = read_ring(DEFAULT_NET_FILE)
    path = tmp_path / "r.rou.xml"
    drivers = sample_drivers(cfg)
    write_routes(path, drivers, cfg, ring, [36.0, 36.0, 20.0, 36.0])
    root = ET.parse(path).getroot()
    vtypes = {t.get("id"): t for t in root.iter("vType")}
    vehicles = list(root.iter("vehicle"))
    assert len(vehicles) == 30 and len(vtypes) == 30
    for d, v in zip(drivers, vehicles, strict=True):
        t = vtypes[v.get("type")]
        assert t.get("carFollowModel") == "IDM"
        assert float(t.get("minGap", "nan")) == d.idm.min_gap_m
        assert float(t.get("tau", "nan")) == d.idm.tau_s
        assert float(v.get("departSpeed", "nan")) <= 0.8 * d.speed_factor * 20.0 + 0.01
    assert sorted({int(v.get("departLane", "-1")) for v in vehicles}) == [0, 1, 2]


@pytest.mark.parametrize("n", [1, 2, 30, 80, 160, 161])
def test_start_positions_space_each_lane_evenly(n: int) -> None:
    ring = read_ring(DEFAULT_NET_FILE)
    xs = start_positions(n, ring)
    for lane in range(ring.n_lanes):
        pos = sorted(xs[lane :: ring.n_lanes])
        if len(pos) < 2:
            continue
        gaps = [(b - a) % ring.length_m for a, b in zip(pos, pos[1:] + pos[:1], strict=True)]
        assert max(gaps) - min(gaps) < 1e-6
        assert min(gaps) == pytest.approx(ring.length_m / len(pos))


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("<net", "not a SUMO network"),
        ("<net/>", "no edges"),
        (
            '<net><edge id="a" from="x" to="y"><lane id="a_0" length="9" speed="3"/></edge></net>',
            "not a ring",
        ),
    ],
)
def test_bad_network_is_named(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.net.xml"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle) as info:
        read_ring(path)
    assert str(path) in str(info.value)
