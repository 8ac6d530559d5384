"""The ring emits positions (x, y in the network's plane, pos along the ring) that fit its shape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.simulation import Simulation

pytestmark = pytest.mark.sumo


def test_ring_positions_lie_on_the_ring_and_agree_with_pos() -> None:
    cfg = ScenarioConfig(seconds=20.0, warmup_s=10.0, seed=2, n_vehicles=45)
    with Simulation(cfg) as sim:
        obs = [o for step in sim.steps() for o in step]
        length_m = sim.ring.length_m
    assert all(o.x is not None and o.y is not None and o.pos is not None for o in obs)
    x = np.array([o.x for o in obs])
    y = np.array([o.y for o in obs])
    pos = np.array([o.pos for o in obs])
    assert pos.min() >= 0.0 and pos.max() < length_m
    cx, cy = (x.max() + x.min()) / 2, (y.max() + y.min()) / 2
    r = np.hypot(x - cx, y - cy)
    radius = length_m / (2 * math.pi)  # lane 0's length; the outer lanes lie a few m further
    assert r.min() > radius - 3.0 and r.max() < radius + 12.0
    # pos is the arc length: the angle around the centre is pos / radius, up to one rotation
    angle = np.arctan2(y - cy, x - cx)
    turn = np.angle(np.exp(1j * (angle - pos / length_m * 2 * math.pi)))  # (k,) wrapped
    ref = np.angle(np.exp(1j * turn).mean())
    off = np.abs(np.angle(np.exp(1j * (turn - ref))))
    assert off.max() < 0.03  # radians: ~14 m on the ring
