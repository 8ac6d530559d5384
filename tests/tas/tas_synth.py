"""A tiny generator of synthetic observations for the offline-detection tests.

Normal agents follow a simple gap-keeping rule (accelerate when the gap is large, brake when it
is small, rarely change lane); anomalous agents keep braking and change lanes often. This is
test input for the pipeline, not a traffic model.
"""

from __future__ import annotations

import numpy as np


def synth_lines(
    rng: np.random.Generator, n_agents: int, steps: int, anomalous: set[int], dt: float = 1.0
) -> list[dict[str, object]]:
    """Observations of ``n_agents`` agents for ``steps`` samples each, interleaved by time."""
    rows: list[dict[str, object]] = []
    state = [[float(rng.uniform(24, 34)), float(rng.uniform(20, 120)), 0] for _ in range(n_agents)]
    for k in range(steps):
        for i in range(n_agents):
            v, gap, lane = state[i]
            lead_v = 30.0 + 3.0 * np.sin(0.1 * k + i)
            if i in anomalous:
                acc = -1.0 if v > 22 else 0.0
                if rng.random() < 0.2:
                    lane = 1 - lane
            else:
                acc = 1.0 if gap > 60 else (-1.0 if gap < 40 else 0.0)
                if rng.random() < 0.02:
                    lane = 1 - lane
            has_leader = gap < 150
            rows.append(
                {
                    "agent_id": f"veh{i}",
                    "t": k * dt,
                    "speed": round(v, 3),
                    "accel": acc,
                    "lane": lane,
                    "leader_id": f"lead{i}" if has_leader else None,
                    "leader_speed": round(lead_v, 3) if has_leader else None,
                    "gap": round(gap, 3) if has_leader else None,
                }
            )
            v = max(0.0, v + acc * dt)
            gap = float(np.clip(gap + (lead_v - v) * dt, 2.0, 200.0))
            state[i] = [v, gap, lane]
    return rows
