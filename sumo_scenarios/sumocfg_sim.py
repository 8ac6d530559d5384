"""A user's ``.sumocfg`` run headless with libsumo, read as the contract's observations.

SUMO decides everything (the configuration's own car-following and lane-changing models); every
sample period after the warm-up every vehicle in the network gives one observation through
``sumo_scenarios.reading.read_record``, as the ring and the open road do: leader and gap from
``getLeader`` (plus the follower's minGap: bumper to bumper), the leader's speed, ``getLaneIndex``
(0 = rightmost, SUMO's own), ``getAcceleration``, ``x``, ``y`` from ``getPosition`` and ``pos``
from ``getDistance`` (the distance the vehicle has driven since it entered) for the live page.

Like ``Simulation``, use it only in a process of its own (libsumo: one simulation per process,
not thread-safe, holds the GIL); ``sumo_scenarios.process.ScenarioProcess`` runs it in a child.
The run ends after ``seconds`` of recording, at the configuration's end, or when no vehicle is
left or still to come (``simulation.getMinExpectedNumber() == 0``), whichever comes first.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from observations.record import Observation
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.extract import observation_from_record
from sumo_scenarios.reading import ScenarioError, read_record, start_sumo
from sumo_scenarios.simulation import OpenSumo, Simulation, SimulationStats
from sumo_scenarios.sumocfg import SumocfgConfig

StepHook = Callable[[Any, int], None]  # (libsumo, step number) after every step
PosOf = Callable[[Any, str], float]  # (libsumo's vehicle domain, vehicle id) -> pos [m]


def _odometer(veh: Any, v: str) -> float:
    return float(veh.getDistance(v))


class SumocfgSimulation(OpenSumo):
    """A running ``.sumocfg``; iterate ``steps()`` for observations. Context manager.

    ``on_step`` and ``pos_of`` let a generated configuration keep its own per-step actions and
    its own road coordinate (the open road); ``extra_args`` are more SUMO options."""

    def __init__(
        self,
        config: SumocfgConfig,
        *,
        lanechange_output: str | Path | None = None,
        work_dir: str | Path | None = None,
        extra_args: Sequence[str] = (),
        on_step: StepHook | None = None,
        pos_of: PosOf = _odometer,
    ) -> None:
        self._claim()
        import libsumo

        self.config = config
        self.files = config.files  # checked again here: the files may have gone since
        self._ls: Any = libsumo
        self._on_step, self._pos_of = on_step, pos_of
        self.labels: dict[str, bool] = {}  # agent_id -> anomalous, every vehicle observed
        self._fresh: dict[str, bool] = {}  # labels not yet taken (``take_labels``)
        self._seen: set[str] = set()
        self._counts = dict(steps=0, vehicle_steps=0, collisions=0, teleports=0, executed=0)
        self._wall_s = 0.0
        self._tmp = tempfile.TemporaryDirectory(prefix="tas-sumocfg-", dir=work_dir)
        errors = Path(self._tmp.name) / "errors.log"
        args = [
            "sumo",
            "-c",
            str(self.files.path),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--error-log",
            str(errors),
            *extra_args,
        ]
        if config.seed is not None:
            args += ["--seed", str(config.seed)]
        if config.step_length_s is not None:
            args += ["--step-length", f"{config.step_length_s:g}"]
        if lanechange_output is not None:
            args += ["--lanechange-output", str(lanechange_output)]
        try:
            start_sumo(self._ls, args, errors)
        except BaseException:
            self._tmp.cleanup()
            raise
        self._opened()

    def take_labels(self) -> dict[str, bool]:
        """Labels of the vehicles observed since the last call (empty without a pattern)."""
        out, self._fresh = self._fresh, {}
        return out

    def pending(self) -> int:
        """Vehicles waiting to be inserted now."""
        return len(self._ls.simulation.getPendingVehicles())

    def stats(self) -> SimulationStats:
        c = self._counts
        return SimulationStats(
            steps=c["steps"],
            sim_seconds=c["steps"] * self._step_s,
            wall_seconds=self._wall_s,
            vehicle_steps=c["vehicle_steps"],
            collisions=c["collisions"],
            teleports=c["teleports"],
            lane_changes_commanded=0,
            lane_changes_executed=c["executed"],
        )

    @property
    def _step_s(self) -> float:
        return float(self._ls.simulation.getDeltaT()) if self._open else self.config.step_s

    def _last_step(self) -> float:
        """The last step to run (inf: until the traffic ends)."""
        cfg = self.config
        every = round(cfg.sample_period_s / self._step_s)
        warm = round(cfg.warmup_s / self._step_s)
        if cfg.seconds is None:
            return math.inf
        n_samples = math.ceil(cfg.seconds / cfg.sample_period_s - 1e-9)
        return warm + (n_samples - 1) * every

    def steps(self) -> Iterator[list[Observation]]:
        """Run; yield, every sample period after the warm-up, one observation per vehicle."""
        if not self._open or self._counts["steps"]:
            raise ScenarioError("steps() runs once, on an open simulation")
        ls, cfg, c = self._ls, self.config, self._counts
        dt = self._step_s
        every, warm = round(cfg.sample_period_s / dt), round(cfg.warmup_s / dt)
        last, end = self._last_step(), self.files.end_s
        state: dict[str, tuple[str, int]] = {}  # vehicle -> (road, lane) at its last sample
        i = 0
        t0 = time.perf_counter()
        while i < last:
            i += 1
            ls.simulationStep()
            c["steps"] += 1
            c["collisions"] += ls.simulation.getCollidingVehiclesNumber()
            c["teleports"] += ls.simulation.getStartingTeleportNumber()
            c["vehicle_steps"] += ls.vehicle.getIDCount()
            if self._on_step is not None:
                self._on_step(ls, i)
            k = i - warm
            if k >= 0 and k % every == 0:
                obs, state = self._sample(k * dt, state)
                self._wall_s += time.perf_counter() - t0
                yield obs
                t0 = time.perf_counter()
            now = ls.simulation.getTime()
            if (end is not None and now >= end - 1e-9) or ls.simulation.getMinExpectedNumber() <= 0:
                break
        self._wall_s += time.perf_counter() - t0

    def _sample(
        self, t_s: float, last: dict[str, tuple[str, int]]
    ) -> tuple[list[Observation], dict[str, tuple[str, int]]]:
        """This step's observations, and every vehicle's (road, lane) for the next sample."""
        veh, cfg = self._ls.vehicle, self.config
        ids = list(veh.getIDList())
        speeds = {v: float(veh.getSpeed(v)) for v in ids}
        now: dict[str, tuple[str, int]] = {}
        out = []
        for v in ids:
            lane = int(veh.getLaneIndex(v))
            now[v] = road_lane = (veh.getRoadID(v), lane)
            before = last.get(v)
            if before is not None and before[0] == road_lane[0] and before[1] != lane:
                self._counts["executed"] += 1  # a lane change on the same edge
            if v not in self._seen:
                self._see(v)
            rec = read_record(
                veh,
                v,
                t_s,
                lane=lane,
                min_gap_m=float(veh.getMinGap(v)),
                leader_range_m=cfg.leader_range_m,
                speeds=speeds,
                pos_m=self._pos_of(veh, v),
            )
            out.append(observation_from_record(rec, cfg.leader_range_m))
        return out, now

    def _see(self, v: str) -> None:
        self._seen.add(v)
        label = self.config.is_anomalous(self._ls.vehicle.getTypeID(v))
        if label is not None:
            self.labels[v] = self._fresh[v] = label


def open_simulation(
    config: ScenarioConfig | SumocfgConfig,
    *,
    lanechange_output: str | Path | None = None,
    work_dir: str | Path | None = None,
) -> Simulation | SumocfgSimulation:
    """The simulation of either kind of scenario (call only in a process of its own)."""
    if isinstance(config, SumocfgConfig):
        return SumocfgSimulation(config, lanechange_output=lanechange_output, work_dir=work_dir)
    return Simulation(config, lanechange_output=lanechange_output, work_dir=work_dir)
