"""The headless SUMO run (the only module that imports libsumo).

libsumo runs one simulation per process, is not thread-safe and holds the GIL while stepping:
use ``Simulation`` directly only in a process of its own (``sumo_scenarios.process`` does that
for the service). SUMO's own lane-change decisions are switched off (lane-change mode 512:
no autonomous changes, SUMO's safety checks kept); every lane change is commanded by MOBIL
(``sumo_scenarios.mobil``).

Observations carry the contract's optional positions (for the live page; the detector ignores
them): ``x``, ``y`` from ``vehicle.getPosition`` (front bumper, the network's plane) and ``pos``
the ring coordinate (the edge's offset plus the lane position, in [0, ring length)).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np

from observations.record import Observation
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.drivers import Driver, labels, ou_step, sample_drivers
from sumo_scenarios.extract import VehicleRecord, observation_from_record
from sumo_scenarios.mobil import Car
from sumo_scenarios.mobil_vec import decide_vec
from sumo_scenarios.reading import ScenarioError, read_record, start_sumo
from sumo_scenarios.routes import read_ring, write_routes

LANE_CHANGE_MODE = 512  # no autonomous lane changes; SUMO still refuses unsafe commanded ones
_MIN_SPEED_FACTOR = 0.2  # floor of a wandering speed factor with its own, larger noise [-]
# libsumo allows one open simulation per process (this one or a SumocfgSimulation)
_active: list[object] = []
__all__ = ["ScenarioError", "Simulation", "SimulationStats"]


@dataclass(frozen=True)
class SimulationStats:
    """Counters of one run so far."""

    steps: int
    sim_seconds: float  # simulated time, warm-up included [s]
    wall_seconds: float  # wall-clock time spent in the run [s]
    vehicle_steps: int  # sum over steps of the vehicles in the network
    collisions: int  # vehicles involved in collisions (SUMO's count)
    teleports: int  # SUMO teleports (jams or collisions)
    lane_changes_commanded: int  # changeLane calls issued by MOBIL
    lane_changes_executed: int  # lane index changes seen in SUMO

    @property
    def vehicles_per_step(self) -> float:
        return self.vehicle_steps / self.steps if self.steps else 0.0

    @property
    def speedup(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")


class OpenSumo:
    """What every libsumo run of this process shares: at most one is open at a time (libsumo
    holds one simulation per process), it is a context manager, and ``close`` stops SUMO and
    removes the run's files once. A subclass calls ``_claim`` before starting SUMO and
    ``_opened`` once it runs, and sets ``_ls`` (libsumo) and ``_tmp`` (its directory)."""

    _ls: Any
    _tmp: tempfile.TemporaryDirectory[str]

    @staticmethod
    def _claim() -> None:
        if _active:
            raise ScenarioError("a SUMO simulation is already open in this process (libsumo)")

    def _opened(self) -> None:
        _active.append(self)
        self._open = True

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Stop SUMO and remove the run's files; safe to call more than once."""
        if not getattr(self, "_open", False):
            return
        self._open = False
        try:
            self._ls.close()
        finally:
            _active.remove(self)
            self._tmp.cleanup()


class Simulation(OpenSumo):
    """A running SUMO scenario; iterate ``steps()`` for observations. Context manager."""

    def __init__(
        self,
        config: ScenarioConfig,
        *,
        lanechange_output: str | Path | None = None,
        work_dir: str | Path | None = None,
    ):
        """Start SUMO. ``work_dir``: where the run's temporary files go (default: the system's
        temporary directory); ``lanechange_output``: a file for SUMO's lane-change log."""
        self._claim()
        import libsumo

        self.config = config
        self.drivers: list[Driver] = sample_drivers(config)
        self.labels: dict[str, bool] = labels(self.drivers)
        try:
            self.ring = read_ring(config.net_file)
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"network: {exc}") from None
        self._ls: Any = libsumo
        n_edges, net_limit = len(self.ring.edges), self.ring.speed_limit_mps
        try:
            self._edge_limits = config.edge_speed_limits(n_edges, net_limit)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        self._base_limits = config.edge_speed_limits(n_edges, net_limit, zone_active=False)
        self._limits = dict(zip(self.ring.edges, self._edge_limits, strict=True))
        self._zone_active: bool | None = None
        self._tmp = tempfile.TemporaryDirectory(prefix="tas-sumo-", dir=work_dir)
        try:
            self._start_sumo(lanechange_output)
        except BaseException:
            self._tmp.cleanup()
            raise
        self._opened()
        self._init_state()

    def _start_sumo(self, lanechange_output: str | Path | None) -> None:
        config = self.config
        routes = Path(self._tmp.name) / "scenario.rou.xml"
        write_routes(routes, self.drivers, config, self.ring, self._edge_limits)
        errors = Path(self._tmp.name) / "errors.log"
        args = [
            "sumo",
            "-n",
            str(config.net_file),
            "-r",
            str(routes),
            "--step-length",
            f"{config.step_length_s:g}",
            "--seed",
            str(config.seed),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--error-log",
            str(errors),
            "--collision.action",
            "warn",
            "--collision.mingap-factor",
            "0",
        ]
        if lanechange_output is not None:
            args += ["--lanechange-output", str(lanechange_output)]
        start_sumo(self._ls, args, errors)

    def _init_state(self) -> None:
        config = self.config
        self._offsets = self.ring.offsets_m
        self._by_id = {d.vehicle_id: d for d in self.drivers}
        self._index = {d.vehicle_id: k for k, d in enumerate(self.drivers)}
        self._mobil = {d.vehicle_id: d.mobil for d in self.drivers}
        self._factor_mean = np.array([d.speed_factor for d in self.drivers])
        self._factor = self._factor_mean.copy()
        # drivers whose profile wanders differently from the scenario's (the erratic kind)
        noise = np.array([d.speed_noise for d in self.drivers])
        tau_s = np.array([d.speed_noise_tau_s for d in self.drivers])
        self._own = (noise != config.speed_noise) | (tau_s != config.speed_noise_tau_s)  # (N,)
        self._own_noise, self._own_tau_s = noise[self._own], tau_s[self._own]
        self._speed_rng = np.random.default_rng([config.seed, 0x5BEED])
        self._lanes: dict[str, int] = {}  # lane of every vehicle, read every step
        self._state: dict[str, tuple[str, float, float]] = {}
        self._state_step = -1
        self._counts = dict(
            steps=0, vehicle_steps=0, collisions=0, teleports=0, commanded=0, executed=0
        )
        self._wall_s = 0.0

    def take_labels(self) -> dict[str, bool]:
        """Labels not yet handed out: none, the ring's are known from the start (``labels``)."""
        return {}

    def stats(self) -> SimulationStats:
        c = self._counts
        return SimulationStats(
            steps=c["steps"],
            sim_seconds=c["steps"] * self.config.step_length_s,
            wall_seconds=self._wall_s,
            vehicle_steps=c["vehicle_steps"],
            collisions=c["collisions"],
            teleports=c["teleports"],
            lane_changes_commanded=c["commanded"],
            lane_changes_executed=c["executed"],
        )

    def _step(self) -> list[str]:
        ls = self._ls
        ls.simulationStep()
        c = self._counts
        c["steps"] += 1
        c["collisions"] += ls.simulation.getCollidingVehiclesNumber()
        c["teleports"] += ls.simulation.getStartingTeleportNumber()
        ids: list[str] = list(ls.vehicle.getIDList())
        c["vehicle_steps"] += len(ids)
        for v in ids:  # every step, so that no executed change goes uncounted
            lane = ls.vehicle.getLaneIndex(v)
            if self._lanes.get(v, lane) != lane:
                c["executed"] += 1
            self._lanes[v] = lane
        return ids

    def _start(self) -> None:
        ids = self._step()
        missing = sorted(set(self._by_id) - set(ids))
        if missing:
            raise ScenarioError(
                f"{len(missing)} of {len(self._by_id)} vehicles could not be inserted "
                f"(first: {missing[0]}); lower n_vehicles or depart_speed_mps"
            )
        for v in ids:
            self._ls.vehicle.setLaneChangeMode(v, LANE_CHANGE_MODE)

    def _apply_speed_limits(self, t_s: float) -> None:
        """Set the edges' limits for time ``t_s`` (the slow zone may switch on or off)."""
        active = self.config.slow_zone_active(t_s)
        if active == self._zone_active:
            return
        self._zone_active = active
        limits = self._edge_limits if active else self._base_limits
        for edge, limit in zip(self.ring.edges, limits, strict=True):
            self._ls.edge.setMaxSpeed(edge, limit)
            self._limits[edge] = limit

    def cars(self) -> list[Car]:
        """The vehicles now, as MOBIL sees them (ring positions, speeds, desired speeds)."""
        return self._cars(sorted(self._lanes, key=self._index.__getitem__))

    def _read(self, ids: list[str]) -> dict[str, tuple[str, float, float]]:
        """(road, lane position [m], speed [m/s]) of every vehicle, read once per step."""
        step = self._counts["steps"]
        if self._state_step != step:
            veh = self._ls.vehicle
            self._state = {
                v: (veh.getRoadID(v), veh.getLanePosition(v), veh.getSpeed(v)) for v in ids
            }
            self._state_step = step
        return self._state

    def _cars(self, ids: list[str]) -> list[Car]:
        state = self._read(ids)
        cars = []
        for v in ids:
            road, pos, speed = state[v]
            if road not in self._offsets:
                continue  # not on a normal edge of the ring (cannot happen without internal links)
            d = self._by_id[v]
            cars.append(
                Car(
                    vehicle_id=v,
                    lane=self._lanes[v],
                    x_m=self._offsets[road] + pos,
                    speed_mps=speed,
                    desired_speed_mps=self._factor[self._index[v]] * self._limits[road],
                    length_m=d.length_m,
                    idm=d.idm,
                )
            )
        return cars

    def _fluctuate_speeds(self) -> None:
        """Let every driver's desired speed wander (the scenario's noise; a profile's own, if it
        has one: see ScenarioConfig)."""
        cfg = self.config
        own = self._own
        if cfg.speed_noise == 0 and not own.any():
            return
        z = self._speed_rng.standard_normal(len(self.drivers))
        dt_s = cfg.lane_change_period_s
        # the whole vector with the scenario's noise first: runs without own-noise drivers draw
        # and compute exactly as before the profiles had their own
        factor = ou_step(
            self._factor, self._factor_mean, cfg.speed_noise, cfg.speed_noise_tau_s, dt_s, z
        )
        if own.any():
            wander = ou_step(
                self._factor[own],
                self._factor_mean[own],
                self._own_noise,
                self._own_tau_s,
                dt_s,
                z[own],
            )
            # a factor near 0 would stop the car (and SUMO refuses negative ones)
            factor[own] = np.maximum(wander, _MIN_SPEED_FACTOR)
        self._factor = factor
        present = set(self._ls.vehicle.getIDList())
        for k, d in enumerate(self.drivers):
            if d.vehicle_id in present:
                self._ls.vehicle.setSpeedFactor(d.vehicle_id, float(self._factor[k]))

    def _change_lanes(self, ids: list[str]) -> None:
        cars = self._cars(ids)
        c = self._counts
        for change in decide_vec(cars, self._mobil, self.ring.n_lanes, self.ring.length_m):
            # one step to act: SUMO executes it in the next step or drops it as unsafe
            self._ls.vehicle.changeLane(
                change.vehicle_id, change.to_lane, self.config.step_length_s
            )
            c["commanded"] += 1

    def _records(self, ids: list[str], t_s: float) -> list[VehicleRecord]:
        state = self._read(ids)
        speeds = {v: st[2] for v, st in state.items()}
        out = []
        for v in ids:
            road, lane_pos, _ = state[v]
            offset = self._offsets.get(road)  # None off the ring's normal edges (never here)
            out.append(
                read_record(
                    self._ls.vehicle,
                    v,
                    t_s,
                    lane=self._lanes[v],
                    min_gap_m=self._by_id[v].idm.min_gap_m,
                    leader_range_m=self.config.leader_range_m,
                    speeds=speeds,
                    pos_m=None if offset is None else offset + lane_pos,
                )
            )
        return out

    def steps(self) -> Iterator[list[Observation]]:
        """Run the scenario; yield, every sample period after the warm-up, one observation per
        vehicle (``t`` = simulated time minus warm-up [s]). Ends after ``config.seconds``."""
        cfg = self.config
        if not self._open:
            raise ScenarioError("simulation is closed")
        if self._counts["steps"]:
            raise ScenarioError("steps() can be iterated only once per Simulation")
        every_sample, every_lc = cfg.every(cfg.sample_period_s), cfg.every(cfg.lane_change_period_s)
        warm_steps = cfg.every(cfg.warmup_s) if cfg.warmup_s else 0
        total = warm_steps + int(round(cfg.seconds / cfg.step_length_s))
        t0 = time.perf_counter()
        self._apply_speed_limits(0.0)
        self._start()
        order = {v: k for k, v in enumerate(self._by_id)}
        for i in range(1, total):
            self._apply_speed_limits(i * cfg.step_length_s)
            ids = self._step()
            ids.sort(key=order.__getitem__)
            if i % every_lc == 0:
                self._fluctuate_speeds()
                self._change_lanes(ids)
            k = i - warm_steps
            if k >= 0 and k % every_sample == 0:
                t_rel = k * cfg.step_length_s
                obs = [
                    observation_from_record(r, cfg.leader_range_m)
                    for r in self._records(ids, t_rel)
                ]
                self._wall_s += time.perf_counter() - t0
                yield obs
                t0 = time.perf_counter()
        self._wall_s += time.perf_counter() - t0
