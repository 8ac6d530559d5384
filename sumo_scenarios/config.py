"""Scenario and driver parameters: every default of the SUMO scenario, with units, in one place.

Drivers follow IDM (car following, SUMO's ``carFollowModel="IDM"``) and MOBIL (lane changing,
``sumo_scenarios.mobil``). Four driver kinds:

================  ======  ========  ==========  =======  ================================
parameter         normal  cautious  aggressive  erratic  unit / meaning
================  ======  ========  ==========  =======  ================================
accel             1.5     1.5       2.5         1.5      [m/s^2] IDM maximum acceleration a
decel             2.0     2.0       3.0         2.0      [m/s^2] IDM comfortable deceleration b
tau               1.5     1.5       0.7         1.5      [s] IDM time headway T
min_gap           2.0     20.0      1.0         2.0      [m] IDM jam distance s0 (``minGap``)
delta             4.0     4.0       4.0         4.0      [-] IDM acceleration exponent
speed_factor      1.0     1.0       1.1         1.0      [-] centre: desired speed / limit
speed_spread      0.12    0.12      0.05        0.12     [-] half-width of the uniform factor
speed_noise       (0.06)  (0.06)    (0.06)      0.15     [-] std of the factor's wander
speed_noise_tau   (30)    (30)      (30)        8.0      [s] its correlation time
politeness        0.25    0.50      0.05        0.25     [-] MOBIL p, centre
politeness_sprd   0.10    0.10      0.05        0.10     [-] half-width of the uniform p
threshold         0.1     0.1       0.05        0.02     [m/s^2] MOBIL switching threshold
b_safe            3.0     3.0       5.0         3.0      [m/s^2] MOBIL safe braking (new foll.)
bias_right        0.1     0.1       0.0         0.1      [m/s^2] MOBIL keep-right bias
length            5.0     5.0       5.0         5.0      [m] vehicle length
================  ======  ========  ==========  =======  ================================

Cautious drivers are the paper's anomaly (case study B): s0 ten times the normal one and the
politeness centre 0.25 higher, everything else equal. Aggressive drivers are a second kind of
anomaly: short jam distance and headway, eager (low threshold, no keep-right bias), impolite.
Erratic drivers are neither: normal gaps and politeness, but a desired speed that wanders
2.5 times as far and about four times as fast as everyone else's, and eager lane changes (a
fifth of the normal threshold). Values in parentheses are the scenario's (``ScenarioConfig``),
not the profile's: a profile without its own ``speed_noise`` wanders like the road's drivers.

The road (``ScenarioConfig``): a 3000 m three-lane ring, limit 36 m/s, with 80 vehicles (27 per
km over three lanes). A 750 m section (edge ``e2``) drops its limit to 18 m/s for 45 s of every
180 s (a variable speed limit): traffic brakes, queues, and accelerates away, so speeds, relative
speeds and gaps spread over their bins. Every driver's speed factor also wanders slowly
(Ornstein-Uhlenbeck, standard deviation 0.06, correlation time 30 s), the same for all kinds
but the erratic one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

AnomalyProfile = Literal["cautious", "aggressive", "erratic", "mixed"]
ANOMALY_PROFILES: tuple[str, ...] = ("cautious", "aggressive", "erratic", "mixed")
NETWORK_DIR = Path(__file__).resolve().parent / "network"
DEFAULT_NET_FILE = NETWORK_DIR / "ring.net.xml"


@dataclass(frozen=True)
class DriverProfile:
    """One kind of driver: IDM and MOBIL parameters (see the module table for units)."""

    name: str
    accel_mps2: float = 1.5  # IDM a
    decel_mps2: float = 2.0  # IDM b
    tau_s: float = 1.5  # IDM T
    min_gap_m: float = 2.0  # IDM s0
    delta: float = 4.0  # IDM exponent
    speed_factor: float = 1.0  # desired speed / lane speed limit, centre
    speed_factor_spread: float = 0.12  # half-width of the uniform distribution
    politeness: float = 0.25  # MOBIL p, centre
    politeness_spread: float = 0.10  # half-width of the uniform distribution
    threshold_mps2: float = 0.1  # MOBIL switching threshold
    b_safe_mps2: float = 3.0  # MOBIL: new follower must not brake harder than this
    bias_right_mps2: float = 0.1  # MOBIL keep-right bias
    length_m: float = 5.0
    # the speed factor's Ornstein-Uhlenbeck wander (stationary standard deviation [-] and
    # correlation time [s]); None: the scenario's (ScenarioConfig.speed_noise, speed_noise_tau_s)
    speed_noise: float | None = None
    speed_noise_tau_s: float | None = None

    def __post_init__(self) -> None:
        positive = (
            "accel_mps2",
            "decel_mps2",
            "tau_s",
            "min_gap_m",
            "delta",
            "speed_factor",
            "b_safe_mps2",
            "length_m",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DriverProfile.{name} must be a finite number > 0, got {value}")
        for name in (
            "speed_factor_spread",
            "politeness_spread",
            "threshold_mps2",
            "bias_right_mps2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"DriverProfile.{name} must be a finite number >= 0, got {value}")
        if self.speed_factor_spread >= self.speed_factor:
            raise ValueError("DriverProfile.speed_factor_spread must be < speed_factor")
        if not math.isfinite(self.politeness):
            raise ValueError("DriverProfile.politeness must be finite")
        if self.speed_noise is not None and not 0.0 <= self.speed_noise <= 0.5:
            raise ValueError(
                f"DriverProfile.speed_noise must be None or in [0, 0.5], got {self.speed_noise}"
            )
        tau = self.speed_noise_tau_s
        if tau is not None and not (math.isfinite(tau) and tau > 0):
            raise ValueError(f"DriverProfile.speed_noise_tau_s must be None or > 0, got {tau}")


NORMAL = DriverProfile(name="normal")
CAUTIOUS = DriverProfile(name="cautious", min_gap_m=20.0, politeness=0.50)
AGGRESSIVE = DriverProfile(
    name="aggressive",
    accel_mps2=2.5,
    decel_mps2=3.0,
    tau_s=0.7,
    min_gap_m=1.0,
    speed_factor=1.1,
    speed_factor_spread=0.05,
    politeness=0.05,
    politeness_spread=0.05,
    threshold_mps2=0.05,
    b_safe_mps2=5.0,
    bias_right_mps2=0.0,
)
ERRATIC = DriverProfile(
    name="erratic", threshold_mps2=0.02, speed_noise=0.15, speed_noise_tau_s=8.0
)


@dataclass(frozen=True)
class ScenarioConfig:
    """One simulation run. Times in seconds of simulated time.

    ``seconds`` of observations are recorded after ``warmup_s`` of settling; observation times
    ``t`` run from 0 (the end of the warm-up). ``n_vehicles`` drivers share the 3 km, three-lane
    ring (80 vehicles = 27 veh/km over three lanes); exactly ``round(anomaly_rate * n_vehicles)``
    of them are anomalous, of the kind ``anomaly_profile`` (``mixed``: alternately cautious and
    aggressive).
    """

    seconds: float = 600.0  # recorded duration [s]
    seed: int = 1
    anomaly_rate: float = 0.2  # fraction of anomalous drivers, [0, 1]
    anomaly_profile: AnomalyProfile = "cautious"
    n_vehicles: int = 80  # vehicles on the ring (fixed population)
    step_length_s: float = 0.5  # SUMO step [s]
    sample_period_s: float = 1.0  # one observation per vehicle every this [s]
    lane_change_period_s: float = 1.0  # MOBIL decides every this [s]
    # every driver's speed factor wanders around its own value (Ornstein-Uhlenbeck, updated every
    # lane_change_period_s): stationary standard deviation and correlation time; 0 disables;
    # a profile with its own (DriverProfile.speed_noise, the erratic one) uses its own
    speed_noise: float = 0.06  # [-] (x 36 m/s: about 2.2 m/s)
    speed_noise_tau_s: float = 30.0  # [s]
    warmup_s: float = 60.0  # simulated before recording starts [s]
    leader_range_m: float = 200.0  # leaders farther than this are reported as none [m]
    speed_limit_mps: float | None = None  # limit of every ring edge [m/s]; None: the net's (33)
    # a slower section (like road works) on ring edge ``slow_zone_edge``: it compresses and
    # releases the traffic, so speeds, relative speeds and gaps vary; None: no slow zone
    slow_zone_speed_mps: float | None = 18.0
    slow_zone_edge: int = 2  # index of the ring edge (750 m of the 3000 m) [-]
    # the zone is active for the first ``slow_zone_duty`` of every ``slow_zone_period_s``
    # (a variable speed limit); None: always active
    slow_zone_period_s: float | None = 180.0
    slow_zone_duty: float = 0.25
    depart_speed_mps: float = 20.0  # speed at insertion [m/s]
    id_prefix: str = "veh"  # agent ids are f"{id_prefix}{k}"
    net_file: str = str(DEFAULT_NET_FILE)
    normal: DriverProfile = field(default=NORMAL)
    cautious: DriverProfile = field(default=CAUTIOUS)
    aggressive: DriverProfile = field(default=AGGRESSIVE)
    erratic: DriverProfile = field(default=ERRATIC)

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"ScenarioConfig.{name} {what}, got {getattr(self, name)!r}")

        check("seconds", math.isfinite(self.seconds) and self.seconds > 0, "must be > 0")
        check("seed", isinstance(self.seed, int) and 0 <= self.seed < 2**31, "must be in [0, 2^31)")
        check("anomaly_rate", 0.0 <= self.anomaly_rate <= 1.0, "must be in [0, 1]")
        check(
            "anomaly_profile",
            self.anomaly_profile in ANOMALY_PROFILES,
            f"must be one of {', '.join(ANOMALY_PROFILES)}",
        )
        check(
            "n_vehicles",
            isinstance(self.n_vehicles, int) and 1 <= self.n_vehicles <= 2000,
            "must be an integer in [1, 2000]",
        )
        check("step_length_s", 0.01 <= self.step_length_s <= 2.0, "must be in [0.01, 2] s")
        for name in ("sample_period_s", "lane_change_period_s"):
            ratio = getattr(self, name) / self.step_length_s
            check(
                name,
                ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6,
                "must be a positive multiple of step_length_s",
            )
        check("speed_noise", 0.0 <= self.speed_noise <= 0.5, "must be in [0, 0.5]")
        check("speed_noise_tau_s", self.speed_noise_tau_s > 0, "must be > 0")
        check("warmup_s", math.isfinite(self.warmup_s) and self.warmup_s >= 0, "must be >= 0")
        check("leader_range_m", self.leader_range_m > 0, "must be > 0")
        check(
            "speed_limit_mps",
            self.speed_limit_mps is None or 1.0 <= self.speed_limit_mps <= 60.0,
            "must be None or in [1, 60] m/s",
        )
        check(
            "slow_zone_speed_mps",
            self.slow_zone_speed_mps is None or 1.0 <= self.slow_zone_speed_mps <= 60.0,
            "must be None or in [1, 60] m/s",
        )
        check(
            "slow_zone_period_s",
            self.slow_zone_period_s is None or self.slow_zone_period_s > 0,
            "must be None or > 0",
        )
        check("slow_zone_duty", 0.0 < self.slow_zone_duty <= 1.0, "must be in (0, 1]")
        check("depart_speed_mps", self.depart_speed_mps >= 0, "must be >= 0")
        check("id_prefix", 1 <= len(self.id_prefix) <= 64, "must have 1-64 characters")

    @property
    def n_anomalous(self) -> int:
        """Number of anomalous drivers (round half to even of rate x vehicles)."""
        return int(round(self.anomaly_rate * self.n_vehicles))

    def edge_speed_limits(
        self, n_edges: int, net_limit_mps: float, *, zone_active: bool = True
    ) -> list[float]:
        """Speed limit of each ring edge [m/s]: the base limit, and the slow zone's on its edge
        (when ``zone_active``)."""
        base = net_limit_mps if self.speed_limit_mps is None else self.speed_limit_mps
        limits = [base] * n_edges
        if self.slow_zone_speed_mps is not None:
            if not 0 <= self.slow_zone_edge < n_edges:
                raise ValueError(
                    f"ScenarioConfig.slow_zone_edge {self.slow_zone_edge}: the ring "
                    f"has {n_edges} edges"
                )
            if zone_active:
                limits[self.slow_zone_edge] = self.slow_zone_speed_mps
        return limits

    def slow_zone_active(self, t_s: float) -> bool:
        """Whether the slow zone's limit applies at simulated time ``t_s`` [s]."""
        if self.slow_zone_speed_mps is None:
            return False
        if self.slow_zone_period_s is None:
            return True
        return (t_s % self.slow_zone_period_s) < self.slow_zone_duty * self.slow_zone_period_s

    def every(self, period_s: float) -> int:
        """A period expressed in simulation steps."""
        return int(round(period_s / self.step_length_s))
