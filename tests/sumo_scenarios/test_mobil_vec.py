"""The vectorised MOBIL agrees with the readable reference on random snapshots (no SUMO)."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_scenarios.mobil import Car, IdmParams, MobilParams, decide
from sumo_scenarios.mobil_vec import decide_vec

RING = 3000.0


def snapshot(rng: np.random.Generator, n: int) -> tuple[list[Car], dict[str, MobilParams]]:
    cars, params = [], {}
    for k in range(n):
        u = rng.uniform
        idm = IdmParams(
            float(u(1, 2.5)),
            float(u(1.5, 3)),
            float(u(0.6, 1.8)),
            float(rng.choice([1.0, 2.0, 20.0])),
            4.0,
        )
        vid = f"veh{k}"
        cars.append(
            Car(
                vid,
                int(rng.integers(0, 3)),
                float(u(0, RING)),
                float(u(0, 38)),
                float(u(22, 40)),
                5.0,
                idm,
            )
        )
        params[vid] = MobilParams(
            float(rng.uniform(-0.1, 0.6)),
            float(rng.uniform(0, 0.3)),
            float(rng.uniform(1, 6)),
            float(rng.uniform(0, 0.3)),
        )
    return cars, params


@pytest.mark.parametrize("n", [0, 1, 2, 3, 7, 30, 80, 200])
def test_same_decisions_as_the_reference(rng: np.random.Generator, n: int) -> None:
    for _ in range(20):
        cars, params = snapshot(rng, n)
        ref = decide(cars, params, 3, RING)
        vec = decide_vec(cars, params, 3, RING)
        assert [(c.vehicle_id, c.from_lane, c.to_lane) for c in vec] == [
            (c.vehicle_id, c.from_lane, c.to_lane) for c in ref
        ]
        for a, b in zip(vec, ref, strict=True):
            assert a.incentive_mps2 == pytest.approx(b.incentive_mps2, rel=1e-9, abs=1e-9)


def test_dense_platoon_cases_agree(rng: np.random.Generator) -> None:
    # realistic spacing (no overlaps), many cars per lane: the simulation's regime
    for _ in range(20):
        cars, params = snapshot(rng, 90)
        cars = [
            Car(
                c.vehicle_id,
                k % 3,
                (k * 33.3 + float(rng.uniform(0, 8))) % RING,
                c.speed_mps,
                c.desired_speed_mps,
                c.length_m,
                c.idm,
            )
            for k, c in enumerate(cars)
        ]
        ref = decide(cars, params, 3, RING)
        assert [(c.vehicle_id, c.to_lane) for c in decide_vec(cars, params, 3, RING)] == [
            (c.vehicle_id, c.to_lane) for c in ref
        ]
