"""Config validation and the drawing of drivers (no SUMO)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sumo_scenarios.config import (
    AGGRESSIVE,
    ANOMALY_PROFILES,
    CAUTIOUS,
    ERRATIC,
    NORMAL,
    DriverProfile,
    ScenarioConfig,
)
from sumo_scenarios.drivers import labels, sample_drivers


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seconds", 0.0),
        ("anomaly_rate", 1.5),
        ("anomaly_profile", "sleepy"),
        ("n_vehicles", 0),
        ("sample_period_s", 0.7),
        ("step_length_s", 5.0),
        ("leader_range_m", -1.0),
        ("slow_zone_duty", 0.0),
    ],
)
def test_bad_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        ScenarioConfig(**{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("min_gap_m", 0.0),
        ("speed_noise", -0.1),
        ("speed_noise", 0.6),
        ("speed_noise_tau_s", 0.0),
        ("speed_noise_tau_s", float("nan")),
    ],
)
def test_bad_profile_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        DriverProfile(name="x", **{field: value})  # type: ignore[arg-type]


def test_paper_anomaly_shape() -> None:
    assert CAUTIOUS.min_gap_m == pytest.approx(10 * NORMAL.min_gap_m)
    assert CAUTIOUS.politeness - NORMAL.politeness == pytest.approx(0.25)
    same = {f.name for f in dataclasses.fields(DriverProfile)} - {"name", "min_gap_m", "politeness"}
    assert all(getattr(CAUTIOUS, f) == getattr(NORMAL, f) for f in same)
    assert AGGRESSIVE.min_gap_m < NORMAL.min_gap_m and AGGRESSIVE.tau_s < NORMAL.tau_s
    assert AGGRESSIVE.politeness < NORMAL.politeness
    assert AGGRESSIVE.threshold_mps2 < NORMAL.threshold_mps2


def test_erratic_shape_normal_gaps_wandering_speed_eager_changes() -> None:
    own = {"name", "threshold_mps2", "speed_noise", "speed_noise_tau_s"}
    same = {f.name for f in dataclasses.fields(DriverProfile)} - own
    assert all(getattr(ERRATIC, f) == getattr(NORMAL, f) for f in same)
    cfg = ScenarioConfig()
    assert NORMAL.speed_noise is None and NORMAL.speed_noise_tau_s is None  # the scenario's
    assert ERRATIC.speed_noise is not None and ERRATIC.speed_noise > 2 * cfg.speed_noise
    assert ERRATIC.speed_noise_tau_s is not None
    assert ERRATIC.speed_noise_tau_s < cfg.speed_noise_tau_s / 3
    assert ERRATIC.threshold_mps2 < NORMAL.threshold_mps2
    assert "erratic" in ANOMALY_PROFILES


def test_erratic_drivers_carry_their_own_speed_noise() -> None:
    cfg = ScenarioConfig(anomaly_rate=0.25, anomaly_profile="erratic", n_vehicles=40)
    drivers = sample_drivers(cfg)
    assert sum(d.kind == "erratic" for d in drivers) == 10
    for d in drivers:
        assert d.anomalous == (d.kind == "erratic")
        prof = ERRATIC if d.anomalous else NORMAL
        noise = cfg.speed_noise if prof.speed_noise is None else prof.speed_noise
        assert (d.speed_noise, d.mobil.threshold_mps2) == (noise, prof.threshold_mps2)
        assert d.idm.min_gap_m == NORMAL.min_gap_m and d.idm.tau_s == NORMAL.tau_s


@pytest.mark.parametrize("rate", [0.0, 0.1, 0.2, 0.4, 1.0])
def test_anomaly_rate_is_exact(rate: float) -> None:
    cfg = ScenarioConfig(anomaly_rate=rate, n_vehicles=50)
    lab = labels(sample_drivers(cfg))
    assert len(lab) == 50 and sum(lab.values()) == round(rate * 50)


def test_mixed_profile_has_both_kinds() -> None:
    drivers = sample_drivers(
        ScenarioConfig(anomaly_rate=0.4, anomaly_profile="mixed", n_vehicles=50)
    )
    kinds = [d.kind for d in drivers]
    assert kinds.count("cautious") == 10 and kinds.count("aggressive") == 10
    assert "erratic" not in kinds  # mixed stays cautious and aggressive
    assert all(d.anomalous == (d.kind != "normal") for d in drivers)


def test_drivers_follow_their_profile() -> None:
    drivers = sample_drivers(ScenarioConfig(anomaly_rate=0.3, n_vehicles=200))
    for d in drivers:
        prof = CAUTIOUS if d.anomalous else NORMAL
        assert d.idm.min_gap_m == prof.min_gap_m
        assert abs(d.mobil.politeness - prof.politeness) <= prof.politeness_spread + 1e-12
        assert abs(d.speed_factor - prof.speed_factor) <= prof.speed_factor_spread + 1e-4
    p_normal = np.mean([d.mobil.politeness for d in drivers if not d.anomalous])
    p_cautious = np.mean([d.mobil.politeness for d in drivers if d.anomalous])
    assert p_cautious - p_normal == pytest.approx(0.25, abs=0.05)


def test_seeded() -> None:
    a = sample_drivers(ScenarioConfig(seed=7))
    assert a == sample_drivers(ScenarioConfig(seed=7))
    assert a != sample_drivers(ScenarioConfig(seed=8))
