"""Service settings from environment variables (prefix ``TAS_``, sections split by ``__``).

Examples: ``TAS_WINDOW__LENGTH_S=600``, ``TAS_SOLVER__PERIOD_S=5``, ``TAS_THRESHOLD__EPS=0.2``,
``TAS_SCENARIO__SEED=7``, ``TAS_API_TOKEN=secret``. Nothing is built at import time: call
``Settings()`` where the settings are needed (``create_app`` and ``tas serve`` do).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.ingest.clock import DEFAULT_QUORUM
from sumo_scenarios.config import AnomalyProfile

if TYPE_CHECKING:
    from detection.pipeline import PipelineConfig
    from solver.discretize import Discretization
    from sumo_scenarios.config import ScenarioConfig
    from sumo_scenarios.sumocfg import SumocfgConfig


def _named(var: str, check: Callable[[], object]) -> None:
    """Run a consumer's own validation; its ValueError comes back naming the setting ``var``.

    Every setting another component also checks (the solver, the discretisation, the scenario)
    is validated here by that component's own code, so the settings check and the component
    cannot disagree; the Field bounds document the range and are never wider than it.
    """
    try:
        check()
    except ValueError as e:
        raise ValueError(f"{var}: {e}") from None


class WindowSettings(BaseModel):
    """The trajectory window the detector sees (times are simulation time)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    length_s: float = Field(default=300.0, gt=0.0, le=86_400.0, description="window length W [s]")
    max_step_s: float = Field(
        default=2.0,
        gt=0.0,
        le=60.0,
        description="a longer step between two samples splits a trajectory [s]",
    )
    min_samples: int = Field(
        default=2,
        ge=2,
        le=100_000,
        description="samples an agent needs in the window to enter the program: min_samples - 1 "
        "transitions (steps of at most max_step_s), as `tas detect --min-transitions`, and a "
        "state seen 5 times",
    )
    max_agent_samples: int = Field(
        default=5_000,
        ge=2,
        le=10_000_000,
        description="samples kept at most per agent (its oldest dropped first; 300 s at 10 Hz "
        "are 3001); below min_samples no agent enters the program",
    )
    max_agents: int = Field(
        default=20_000, ge=1, le=1_000_000, description="agents kept at most (oldest dropped first)"
    )
    max_skew_s: float = Field(
        default=60.0,
        gt=0.0,
        le=1e9,
        description="a sample more than this ahead of the stream's clock (the newest accepted t) "
        "starts a new time, believed only with TAS_WINDOW__CLOCK_QUORUM agents within this "
        "span of it; otherwise refused with 422 [s]",
    )
    clock_quorum: int = Field(
        default=DEFAULT_QUORUM,
        ge=1,
        le=1000,
        description="distinct agents with a sample within TAS_WINDOW__MAX_SKEW_S of a new time "
        "(in the batch or the batches refused since the last accepted one) that make the clock "
        "jump there, also for the first data into an empty store; 1: any sample may",
    )

    def discretization(self) -> Discretization:
        """The states and actions of the window: the project's default (``tas detect``'s),
        split at ``max_step_s``."""
        import dataclasses

        from detection.defaults import DEFAULT_PIPELINE

        return dataclasses.replace(DEFAULT_PIPELINE.disc, max_step_s=self.max_step_s)

    def pipeline(self) -> PipelineConfig:
        """The detection pipeline of the window: ``tas detect``'s default on ``discretization()``,
        scoring the agents with ``min_samples - 1`` transitions (``detection.pipeline``'s one
        rule of who is scored)."""
        import dataclasses

        from detection.defaults import DEFAULT_PIPELINE

        return dataclasses.replace(
            DEFAULT_PIPELINE, disc=self.discretization(), min_transitions=self.min_samples - 1
        )

    @model_validator(mode="after")
    def _the_discretization_accepts(self) -> WindowSettings:
        _named("TAS_WINDOW__MAX_STEP_S", self.discretization)
        return self


class SolverSettings(BaseModel):
    """The background solve. The detector is the project's one default
    (``detection.defaults``, as ``tas detect``); only the paper's gamma and lambda, HiGHS and the
    majority's dwelling are settings here."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    period_s: float = Field(
        default=5.0, ge=0.1, le=3600.0, description="wall-clock seconds between solves"
    )
    gamma: float = Field(default=0.9, gt=0.0, lt=1.0, description="discount factor")
    lam: float = Field(
        default=10.0, gt=0.0, le=1e6, description="weight of the reward distances (lambda)"
    )
    time_limit_s: float = Field(
        default=60.0, gt=0.0, le=3600.0, description="HiGHS time limit per solve [s]"
    )
    method: Literal["auto", "simplex", "ipm", "benders"] = Field(
        default="auto",
        description="HiGHS algorithm; benders: the decomposition at any size (auto: from 100 "
        "blocks on)",
    )
    warm_start: bool = Field(default=True, description="keep the HiGHS basis between solves")
    model_refresh_s: float = Field(
        default=300.0,
        ge=0.0,
        le=86_400.0,
        description="simulated seconds the transition model is held between re-estimates "
        "(also re-estimated when the window's transitions double); 0: at every solve",
    )
    dwelling_model: str | None = Field(
        default=None,
        description="a `tas fit-model` file: the majority-dwelling term uses where its training "
        "traffic dwells (its states must be the service's); null: estimated from the window",
    )

    ray_address: str | None = Field(
        default=None,
        description="run the decomposition's subproblems on a Ray cluster: local (an instance "
        "owned by the service), auto (the one `ray start` made on this machine) or host:port "
        "(a remote head); null: in the service's own process",
    )

    @model_validator(mode="after")
    def _the_solver_accepts(self) -> SolverSettings:
        from service.solving.cluster import check_address
        from solver import JointIRLDetector

        address = self.ray_address
        if address is not None:
            _named("TAS_SOLVER__RAY_ADDRESS", lambda: check_address(address))

        # each setting through the detector's own parameter check (run again at every fit)
        for var, kw, value in (
            ("TAS_SOLVER__GAMMA", "gamma", self.gamma),
            ("TAS_SOLVER__LAM", "lam", self.lam),
            ("TAS_SOLVER__TIME_LIMIT_S", "time_limit_s", self.time_limit_s),
            ("TAS_SOLVER__METHOD", "solver", self.method),
        ):
            params: dict[str, Any] = {kw: value}
            _named(var, JointIRLDetector(**params)._check_params)
        return self


class ThresholdSettings(BaseModel):
    """How distances become flags; both null: the automatic rule."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    eps: float | None = Field(
        default=None, ge=0.0, allow_inf_nan=False, description="fixed threshold on the distance"
    )
    contamination: float | None = Field(
        default=None, gt=0.0, le=0.5, description="expected share of anomalous agents"
    )

    @model_validator(mode="after")
    def _the_solver_accepts(self) -> ThresholdSettings:
        import numpy as np

        from solver.thresholds import threshold_choice, threshold_contamination, threshold_eps

        scores = np.zeros(1)
        eps, contamination = self.eps, self.contamination
        if eps is not None:  # the rules' own checks, as at every solve
            _named("TAS_THRESHOLD__EPS", lambda: threshold_eps(scores, eps))
        if contamination is not None:
            _named(
                "TAS_THRESHOLD__CONTAMINATION",
                lambda: threshold_contamination(scores, contamination),
            )
        _named(
            "TAS_THRESHOLD__EPS, TAS_THRESHOLD__CONTAMINATION",
            lambda: threshold_choice(eps, contamination),
        )
        return self


class ScenarioSettings(BaseModel):
    """The embedded SUMO scenario that ``tas serve`` streams into the store."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(
        default=True, description="run the embedded scenario (false: external ingest only)"
    )
    seed: int = Field(default=0, ge=0, le=2**31 - 1, description="seed of the simulation")
    anomaly_rate: float = Field(
        default=0.2, ge=0.0, le=1.0, description="share of anomalous drivers"
    )
    anomaly_profile: AnomalyProfile = Field(
        default="cautious",
        description="kind of anomalous drivers (the default: where the families benchmark says "
        "detection works, docs/families.md)",
    )
    seconds: float = Field(
        default=3600.0,
        gt=0.0,
        le=1e7,
        description="simulated seconds of one run (then the next seed runs)",
    )
    n_vehicles: int = Field(
        default=160,
        ge=1,
        le=2000,
        description="vehicles on the 3 km three-lane ring (160: 53 per km, where the families "
        "benchmark says detection works)",
    )
    batch_seconds: float = Field(
        default=5.0, gt=0.0, le=600.0, description="simulation seconds per batch sent to the store"
    )
    speedup: float = Field(
        default=10.0,
        ge=0.0,
        le=1e4,
        description="simulation seconds per wall second; 0: as fast as possible",
    )
    sumocfg: Path | None = Field(
        default=None,
        description="a SUMO configuration (.sumocfg) to run instead of the ring (seed: SUMO's "
        "--seed; seconds: recorded per run, or until the configuration ends; the ring's "
        "anomaly and vehicle settings do not apply)",
    )
    anomalous_vtype: str | None = Field(
        default=None,
        description="with sumocfg: vehicles whose vType id matches this glob (e.g. 'aggr*') "
        "are the anomalous ones of /v1/scenario's labels",
    )

    def pace(self) -> float | None:
        """``ScenarioProcess``'s pace: simulated seconds per wall second, None unpaced."""
        return self.speedup if self.speedup > 0 else None

    def config(self, run: int = 0) -> ScenarioConfig | SumocfgConfig:
        """The scenario of run ``run`` (seed ``seed + run``, wrapping at 2^31)."""
        from sumo_scenarios.config import ScenarioConfig
        from sumo_scenarios.sumocfg import SumocfgConfig

        seed = (self.seed + run) % 2**31
        if self.sumocfg is not None:
            return SumocfgConfig(
                sumocfg=str(self.sumocfg),
                seconds=self.seconds,
                seed=seed,
                anomalous_vtype=self.anomalous_vtype,
            )
        cfg = ScenarioConfig(
            seconds=self.seconds,
            seed=seed,
            anomaly_rate=self.anomaly_rate,
            anomaly_profile=self.anomaly_profile,
            n_vehicles=self.n_vehicles,
        )
        return cfg

    @model_validator(mode="after")
    def _the_scenario_accepts(self) -> ScenarioSettings:
        from sumo_scenarios.config import ScenarioConfig
        from sumo_scenarios.process import check_stream

        # each setting through ScenarioConfig's and ScenarioProcess's own checks
        for name in ("seconds", "seed", "anomaly_rate", "anomaly_profile", "n_vehicles"):
            value = getattr(self, name)
            _named(f"TAS_SCENARIO__{name.upper()}", partial(ScenarioConfig, **{name: value}))
        if self.enabled and self.sumocfg is not None:  # read now: a missing file stops the start
            _named("TAS_SCENARIO__SUMOCFG", self.config)
        elif self.anomalous_vtype is not None:
            raise ValueError(
                "TAS_SCENARIO__ANOMALOUS_VTYPE: needs TAS_SCENARIO__SUMOCFG (the "
                "ring labels its own drivers)"
            )
        _named("TAS_SCENARIO__BATCH_SECONDS", lambda: check_stream(self.batch_seconds, None))
        _named("TAS_SCENARIO__SPEEDUP", lambda: check_stream(1.0, self.pace()))
        return self


class Settings(BaseSettings):
    """Everything the service reads from the environment."""

    model_config = SettingsConfigDict(
        env_prefix="TAS_", env_nested_delimiter="__", extra="ignore", frozen=True
    )

    window: WindowSettings = Field(default_factory=WindowSettings)
    solver: SolverSettings = Field(default_factory=SolverSettings)
    threshold: ThresholdSettings = Field(default_factory=ThresholdSettings)
    scenario: ScenarioSettings = Field(default_factory=ScenarioSettings)
    api_token: SecretStr | None = Field(
        default=None, description="bearer token required by the POST endpoints; null: open"
    )
    data_dir: Path = Field(
        default=Path("."),
        description="directory of the observation database (tas-observations.sqlite3); "
        "default: the working directory",
    )
    persist: bool = Field(
        default=True,
        description="commit every accepted batch to the database before the 202 and rebuild "
        "the window from it at start (false: memory only)",
    )
    max_body_bytes: int = Field(
        default=8 * 1024 * 1024,
        ge=1024,
        le=1024**3,
        description="largest accepted request body [bytes]",
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field(
        default="info", description="log level"
    )

    @model_validator(mode="after")
    def _token_not_empty(self) -> Settings:
        if self.api_token is not None and not self.api_token.get_secret_value():
            raise ValueError(
                "TAS_API_TOKEN: must not be empty (unset it to disable authentication)"
            )
        return self


def env_var(loc: tuple[int | str, ...]) -> str:
    """The environment variable of a settings field: ("solver", "gamma") -> TAS_SOLVER__GAMMA."""
    return "TAS_" + "__".join(str(part).upper() for part in loc)


def describe(err: ValidationError) -> list[str]:
    """One line per invalid setting, each starting with the environment variable it names."""
    lines = []
    for e in err.errors():
        msg = str(e["msg"]).removeprefix("Value error, ")
        if msg.startswith("TAS_"):  # a consumer's check (``_named``): already names it
            lines.append(msg)
            continue
        if e["type"] == "extra_forbidden":
            msg = "not a setting (misspelt, or removed: the README lists the settings)"
        given = e.get("input")
        shown = "" if isinstance(given, dict) else f" (got {given!r})"
        lines.append(f"{env_var(tuple(e['loc']))}: {msg}{shown}")
    return lines
