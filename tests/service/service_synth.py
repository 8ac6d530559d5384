"""Synthetic follower-leader observations for the service tests (no SUMO).

Two kinds of drivers follow fixed rules on the discretised state: normal drivers brake when the
gap is short and speed up when slow; anomalous ones do the opposite of the normal rule. Speeds
and gaps react to the chosen acceleration, so the estimated transition model is informative.
"""

from __future__ import annotations

import numpy as np

from observations.record import Observation


def _accel(kind: str, speed: float, gap: float | None, rng: np.random.Generator) -> float:
    if kind == "normal":
        if gap is not None and gap < 50.0:
            a = -1.0
        elif speed < 27.0:
            a = 1.0
        else:
            a = 0.0
    else:
        a = 1.0 if gap is not None and gap < 50.0 else (-1.0 if speed > 24.0 else 0.0)
    return a + float(rng.normal(0.0, 0.05))


def drive(
    agent_id: str, kind: str, t0: float, steps: int, rng: np.random.Generator, dt: float = 1.0
) -> list[Observation]:
    """``steps`` samples of one driver starting at ``t0`` [s], one every ``dt`` [s]."""
    speed = float(rng.uniform(22.0, 34.0))
    gap = float(rng.uniform(20.0, 140.0))
    lead = speed + float(rng.normal(0.0, 2.0))
    lane = int(rng.integers(0, 3))
    out: list[Observation] = []
    for k in range(steps):
        has_leader = gap < 150.0
        a = _accel(kind, speed, gap if has_leader else None, rng)
        out.append(
            Observation(
                agent_id=agent_id,
                t=t0 + k * dt,
                speed=speed,
                lane=lane,
                accel=a,
                leader_id="L" + agent_id if has_leader else None,
                leader_speed=max(lead, 0.0) if has_leader else None,
                gap=gap if has_leader else None,
            )
        )
        speed = float(np.clip(speed + a * dt * 2.0, 15.0, 40.0))
        lead = float(np.clip(lead + rng.normal(0.0, 1.0), 15.0, 40.0))
        gap = float(np.clip(gap + (lead - speed) * dt * 3.0 + rng.normal(0.0, 5.0), 2.0, 160.0))
        if rng.random() < 0.05:
            lane = (lane + 1) % 3
    return out


def fleet(
    n_normal: int, n_anomalous: int, steps: int, rng: np.random.Generator, t0: float = 0.0
) -> tuple[list[Observation], set[str]]:
    """All samples of a fleet, time-ordered; returns them and the anomalous agent ids."""
    obs: list[Observation] = []
    bad: set[str] = set()
    for i in range(n_normal + n_anomalous):
        kind = "normal" if i < n_normal else "anomalous"
        aid = f"{'n' if kind == 'normal' else 'x'}{i}"
        if kind != "normal":
            bad.add(aid)
        obs += drive(aid, kind, t0, steps, rng)
    obs.sort(key=lambda o: o.t)
    return obs, bad
