"""Drawing the drivers of one run from the config's profiles and seed (pure, no SUMO)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_scenarios.config import DriverProfile, ScenarioConfig
from sumo_scenarios.mobil import IdmParams, MobilParams


@dataclass(frozen=True)
class Driver:
    """One vehicle's driver: its kind, label and the parameters drawn for it."""

    vehicle_id: str
    kind: str  # "normal", "cautious", "aggressive" or "erratic"
    anomalous: bool
    speed_factor: float  # desired speed = speed_factor x lane speed limit
    idm: IdmParams
    mobil: MobilParams
    length_m: float
    # the speed factor's wander: the profile's own, else the scenario's
    speed_noise: float  # [-] stationary standard deviation
    speed_noise_tau_s: float  # [s] correlation time


def _anomaly_kinds(config: ScenarioConfig) -> list[str]:
    k = config.n_anomalous
    if config.anomaly_profile == "mixed":
        return ["cautious" if j % 2 == 0 else "aggressive" for j in range(k)]
    return [config.anomaly_profile] * k


def _profile(config: ScenarioConfig, kind: str) -> DriverProfile:
    profiles = {
        "normal": config.normal,
        "cautious": config.cautious,
        "aggressive": config.aggressive,
        "erratic": config.erratic,
    }
    return profiles[kind]


def sample_drivers(config: ScenarioConfig) -> list[Driver]:
    """The run's drivers, ``veh0 .. veh{N-1}``; which ones are anomalous is random (seeded).

    Per driver, the speed factor and the politeness are drawn uniformly around the profile's
    centre; the other parameters are the profile's (its speed noise, if it has its own).
    """
    rng = np.random.default_rng([config.seed, 0x5EED])
    n = config.n_vehicles
    kinds = ["normal"] * n
    for slot, kind in zip(rng.permutation(n), _anomaly_kinds(config), strict=False):
        kinds[int(slot)] = kind
    u_speed = rng.uniform(-1.0, 1.0, size=n)
    u_polite = rng.uniform(-1.0, 1.0, size=n)
    drivers = []
    for k in range(n):
        prof = _profile(config, kinds[k])
        idm = IdmParams(
            accel_mps2=prof.accel_mps2,
            decel_mps2=prof.decel_mps2,
            tau_s=prof.tau_s,
            min_gap_m=prof.min_gap_m,
            delta=prof.delta,
        )
        mobil = MobilParams(
            politeness=float(prof.politeness + prof.politeness_spread * u_polite[k]),
            threshold_mps2=prof.threshold_mps2,
            b_safe_mps2=prof.b_safe_mps2,
            bias_right_mps2=prof.bias_right_mps2,
        )
        drivers.append(
            Driver(
                vehicle_id=f"{config.id_prefix}{k}",
                kind=kinds[k],
                anomalous=kinds[k] != "normal",
                speed_factor=round(
                    float(prof.speed_factor + prof.speed_factor_spread * u_speed[k]), 4
                ),
                idm=idm,
                mobil=mobil,
                length_m=prof.length_m,
                speed_noise=config.speed_noise if prof.speed_noise is None else prof.speed_noise,
                speed_noise_tau_s=(
                    config.speed_noise_tau_s
                    if prof.speed_noise_tau_s is None
                    else prof.speed_noise_tau_s
                ),
            )
        )
    return drivers


def ou_step(
    x: np.ndarray,
    mean: np.ndarray,
    std: float | np.ndarray,
    tau_s: float | np.ndarray,
    dt_s: float,
    z: np.ndarray,
) -> np.ndarray:
    """One exact Ornstein-Uhlenbeck step of the speed factors ``x`` (shape (N,)) towards ``mean``
    with stationary standard deviation ``std`` and correlation time ``tau_s`` [s] (scalars or
    (N,)); ``z`` are standard normal draws (N,)."""
    decay = np.exp(-dt_s / tau_s)
    return np.asarray(mean + (x - mean) * decay + std * np.sqrt(1.0 - decay * decay) * z)


def labels(drivers: list[Driver]) -> dict[str, bool]:
    """Ground truth, agent_id -> anomalous (evaluation only)."""
    return {d.vehicle_id: d.anomalous for d in drivers}
