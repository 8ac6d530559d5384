"""IDM and MOBIL as pure functions (no SUMO)."""

from __future__ import annotations

import math

import pytest

from sumo_scenarios.mobil import (
    NO_GAP,
    Car,
    IdmParams,
    Lanes,
    MobilParams,
    decide,
    idm_acceleration,
    incentive,
    ring_gap,
)

IDM = IdmParams(accel_mps2=1.5, decel_mps2=2.0, tau_s=1.5, min_gap_m=2.0, delta=4.0)
RING = 3000.0


def car(vid: str, lane: int, x: float, v: float, v0: float = 33.0) -> Car:
    return Car(vid, lane, x % RING, v, v0, 5.0, IDM)


def mobil(p: float = 0.25, th: float = 0.1, b_safe: float = 3.0, bias: float = 0.0) -> MobilParams:
    return MobilParams(politeness=p, threshold_mps2=th, b_safe_mps2=b_safe, bias_right_mps2=bias)


def test_idm_free_road_and_equilibrium() -> None:
    assert idm_acceleration(IDM, 33.0, 33.0, NO_GAP, 0.0) == pytest.approx(0.0)
    assert idm_acceleration(IDM, 0.0, 33.0, NO_GAP, 0.0) == pytest.approx(IDM.accel_mps2)
    v, v0 = 25.0, 33.0
    s_star = IDM.min_gap_m + v * IDM.tau_s
    s_e = s_star / math.sqrt(1.0 - (v / v0) ** IDM.delta)  # equilibrium gap at equal speeds
    assert idm_acceleration(IDM, v, v0, s_e, v) == pytest.approx(0.0, abs=1e-9)
    assert (
        idm_acceleration(IDM, v, v0, 0.8 * s_e, v) < 0 < idm_acceleration(IDM, v, v0, 1.2 * s_e, v)
    )
    # approaching a slower leader brakes harder than following one at the same speed
    assert idm_acceleration(IDM, v, v0, s_e, v - 5) < idm_acceleration(IDM, v, v0, s_e, v)
    # a touching gap gives a strong, finite braking
    assert -1e9 < idm_acceleration(IDM, 10.0, v0, 0.0, 10.0) < -100


def test_jam_distance_matters_at_standstill() -> None:
    cautious = IdmParams(1.5, 2.0, 1.5, 20.0, 4.0)
    # at rest 10 m behind a stopped car: normal driver creeps forward, cautious one would brake
    assert idm_acceleration(IDM, 0.0, 33.0, 10.0, 0.0) > 0
    assert idm_acceleration(cautious, 0.0, 33.0, 10.0, 0.0) < 0


def test_ring_gap_wraps() -> None:
    a, b = car("a", 0, 2990.0, 30), car("b", 0, 40.0, 30)
    assert ring_gap(a, b, RING) == pytest.approx(45.0)  # 10 m to the seam, 40 m, minus 5 m length
    assert ring_gap(b, a, RING) == pytest.approx(2990.0 - 5.0 - 40.0)


def test_neighbours_wrap_and_exclude_self() -> None:
    cars = [car("a", 0, 100.0, 30), car("b", 0, 2900.0, 30), car("c", 1, 500.0, 30)]
    lanes = Lanes(cars, RING)
    leader, follower = lanes.neighbours(0, 100.0, exclude="a")
    assert leader is not None and follower is not None
    assert leader.vehicle_id == "b" and follower.vehicle_id == "b"  # alone with b on the ring
    leader, follower = lanes.neighbours(0, 3000.0 - 50.0, exclude="")
    assert leader is not None and leader.vehicle_id == "a"  # wraps over the seam
    assert follower is not None and follower.vehicle_id == "b"
    assert lanes.neighbours(2, 0.0, exclude="") == (None, None)


def test_stuck_behind_slow_leader_changes_left() -> None:
    ego = car("ego", 0, 1000.0, 28.0)
    slow = car("slow", 0, 1040.0, 20.0, v0=20.0)  # content at its speed, and selfish
    changes = decide([ego, slow], {"ego": mobil(), "slow": mobil(p=0.0)}, 3, RING)
    assert [(c.vehicle_id, c.from_lane, c.to_lane) for c in changes] == [("ego", 0, 1)]
    assert changes[0].incentive_mps2 > 0


def test_no_change_without_advantage_unless_keep_right() -> None:
    ego = car("ego", 1, 1000.0, 33.0)  # free road, at desired speed: nothing to gain
    assert decide([ego], {"ego": mobil(bias=0.0)}, 3, RING) == []
    changes = decide([ego], {"ego": mobil(th=0.1, bias=0.2)}, 3, RING)
    assert [(c.from_lane, c.to_lane) for c in changes] == [(1, 0)]  # bias pulls it right


def test_safety_criterion_blocks_cutting_in() -> None:
    ego = car("ego", 0, 1000.0, 25.0)
    slow = car("slow", 0, 1030.0, 15.0)
    fast_follower = car("fast", 1, 990.0, 33.0)  # would have to brake very hard
    lanes = Lanes([ego, slow, fast_follower], RING)
    assert incentive(ego, 1, lanes, mobil(b_safe=3.0)) is None
    # a driver accepting extreme braking of others would go
    value = incentive(ego, 1, lanes, mobil(b_safe=1e6, p=0.0))
    assert value is not None and value > 0


def test_overlapping_target_is_unsafe() -> None:
    ego = car("ego", 0, 1000.0, 25.0)
    beside = car("beside", 1, 1002.0, 25.0)  # overlaps the ego's body
    lanes = Lanes([ego, beside], RING)
    assert incentive(ego, 1, lanes, mobil(b_safe=1e9)) is None


def test_politeness_weighs_the_new_followers_loss() -> None:
    ego = car("ego", 0, 1000.0, 27.0)
    slow = car("slow", 0, 1060.0, 24.0)
    follower = car("fol", 1, 950.0, 30.0)  # forced to brake moderately if ego cuts in
    lanes = Lanes([ego, slow, follower], RING)
    selfish = incentive(ego, 1, lanes, mobil(p=0.0, b_safe=10.0))
    polite = incentive(ego, 1, lanes, mobil(p=1.0, b_safe=10.0))
    assert selfish is not None and polite is not None
    assert selfish > 0 > polite


def test_decide_stays_within_lanes() -> None:
    cars = [car(f"c{k}", k % 3, 30.0 * k, 20.0 + k % 7) for k in range(60)]
    params = {c.vehicle_id: mobil(p=0.0, th=0.0, b_safe=100.0) for c in cars}
    for change in decide(cars, params, n_lanes=3, ring_length_m=RING):
        assert 0 <= change.to_lane < 3 and abs(change.to_lane - change.from_lane) == 1
