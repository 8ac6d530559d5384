"""Synthetic follower-leader pools for the explanation tests: gap keepers with a target gap.

Every driver follows a leader whose speed swings around 29 m/s and keeps its gap near its own
target: it speeds up when the gap is above the target band and brakes below it. The ordinary
drivers aim at 50-100 m; a long-gap driver aims well over 100 m (as the SUMO scenario's cautious
drivers do with s0 = 20 m). Test input for the pipeline, not a traffic model.
"""

from __future__ import annotations

import numpy as np

from detection.tracks import AgentTrack, tracks_from_observations
from observations.record import observation_from_dict

NORMAL_GAP_M = (55.0, 85.0)  # the ordinary band [m], inside the default 50..100 bin
LONG_GAP_M = (120.0, 145.0)  # the long-gap band [m], over the default 100 m cut
SWING_MPS = 1.5  # amplitude of the leaders' speed swing around 29 m/s


def gap_keepers(
    rng: np.random.Generator, n_agents: int, steps: int, long_gap: set[int], dt: float = 1.0
) -> list[AgentTrack]:
    """Tracks of ``n_agents`` drivers, ``steps`` samples each; those in ``long_gap`` keep long
    gaps."""
    rows: list[dict[str, object]] = []
    for i in range(n_agents):
        lo, hi = LONG_GAP_M if i in long_gap else NORMAL_GAP_M
        v = float(rng.uniform(27.5, 30.5))
        gap = float(rng.uniform(lo, hi))
        lane = int(rng.integers(0, 3))
        phase = float(rng.uniform(0, 2 * np.pi))
        for k in range(steps):
            lead_v = 29.0 + SWING_MPS * np.sin(0.05 * k + phase)
            acc = 0.8 if gap > hi else (-0.8 if gap < lo else 0.0)
            acc += float(rng.normal(0.0, 0.1))
            if rng.random() < 0.01:
                lane = (lane + 1) % 3
            rows.append(
                {
                    "agent_id": f"veh{i}",
                    "t": k * dt,
                    "speed": round(v, 3),
                    "accel": acc,
                    "lane": lane,
                    "leader_id": f"lead{i}",
                    "leader_speed": round(lead_v, 3),
                    "gap": round(gap, 3),
                }
            )
            v = max(0.0, v + acc * dt)
            gap = float(np.clip(gap + (lead_v - v) * dt, 2.0, 400.0))
    return tracks_from_observations(observation_from_dict(r) for r in rows)
