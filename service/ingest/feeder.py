"""The embedded scenario: a SUMO child process whose batches a thread moves into the store.

libsumo is not thread-safe and holds the GIL, so the simulation runs in its own process
(``sumo_scenarios.process.ScenarioProcess``); this thread only receives finished batches. The
child paces itself to ``speedup`` simulated seconds per wall second (0: as fast as it runs), so
the window fills in ``length_s / speedup`` wall seconds and the solver is not starved of CPU.

The scenario is the ring or a user's ``.sumocfg`` (``ScenarioSettings.sumocfg``), whose labels
arrive with its batches (from ``anomalous_vtype``). When a run ends the next one starts with the
next seed; its agent ids get a run prefix and its
times an offset, so agents of different runs never collide and time never goes back. A crashed
run is reported through ``failure`` (the health endpoint shows it) and restarted after a pause
that doubles with every crash in a row (1 s, 2 s, 4 s, ... at most 60 s).
A service restarted on a persisted window continues the same way: the first run starts after
the rebuilt window's clock, with the run number after the highest one in the window (the
replayed runs' ground truth is not known again: ``labels`` covers the runs of this process).
The gap between runs stays within the store's ``max_skew_s``, so a new run is never refused;
its batches are *vouched* (simulated times): the clock rule asks no quorum of them, so a run of
fewer vehicles than ``TAS_WINDOW__CLOCK_QUORUM`` starts an empty store too.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import threading
from collections.abc import Sequence
from typing import Any

from observations.record import Observation
from service.ingest.batches import BatchError
from service.ingest.persist import PersistError
from service.ingest.store import TrajectoryStore
from service.metrics import ServiceMetrics
from service.settings import ScenarioSettings

log = logging.getLogger("tas.service.feeder")

_RESTART_PAUSE_S = 1.0  # pause before restarting a crashed scenario [s] ...
_MAX_RESTART_PAUSE_S = 60.0  # ... doubled with every crash in a row, up to this [s]
_RUN_GAP_S = 10.0  # simulated seconds between two runs (at most half the store's max_skew_s)
_RUN_PREFIX = re.compile(r"r(\d+)\.")


def restart_pause_s(crashes: int, first_s: float, max_s: float) -> float:
    """The backoff after ``crashes`` (>= 1) crashes in a row: first_s, 2 first_s, ..., max_s."""
    return float(min(max_s, first_s * 2.0 ** min(crashes - 1, 64)))


def _shift(batch: Sequence[Observation], offset_s: float, prefix: str) -> list[Observation]:
    """The batch with times moved by ``offset_s`` and agent/leader ids prefixed."""
    if offset_s == 0.0 and not prefix:
        return list(batch)
    return [
        dataclasses.replace(
            o,
            t=o.t + offset_s,
            agent_id=prefix + o.agent_id,
            leader_id=None if o.leader_id is None else prefix + o.leader_id,
        )
        for o in batch
    ]


class ScenarioFeeder:
    """Runs scenario after scenario in a child process and feeds the store until stopped."""

    def __init__(
        self,
        store: TrajectoryStore,
        settings: ScenarioSettings,
        metrics: ServiceMetrics | None = None,
        *,
        restart_pause_s: tuple[float, float] = (_RESTART_PAUSE_S, _MAX_RESTART_PAUSE_S),
    ) -> None:
        self.store = store
        self.settings = settings
        self.metrics = metrics
        self.restart_pause_s = restart_pause_s  # (first, largest) pause after a crash [s]
        self.failure: str | None = None  # last scenario failure, cleared by the next batch
        self.crashes = 0  # crashes in a row (since the last accepted batch)
        self.runs = 0
        # ground truth per run still in the store's window: agent_id -> anomalous
        self._run_labels: dict[int, dict[str, bool]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc: Any = None
        self._proc_lock = threading.Lock()

    def labels(self) -> dict[str, bool]:
        """Ground truth of the recent runs, agent_id -> anomalous (for evaluation only)."""
        out: dict[str, bool] = {}
        for _, labels in sorted(list(self._run_labels.items())):  # list(): one atomic copy
            out.update(labels)
        return out

    def _forget_runs_that_left_the_store(self) -> None:
        """Drop the labels of earlier runs none of whose agents is still in the store (bounded
        memory), and keep those of every run the window still holds."""
        present = set(self.store.snapshot().agent_ids)
        for run, labels in list(self._run_labels.items()):
            if present.isdisjoint(labels):
                del self._run_labels[run]

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("feeder already started")
        self._thread = threading.Thread(target=self._loop, name="tas-scenario-feeder", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 15.0) -> None:
        """Stop feeding and terminate the SUMO child process."""
        self._stop.set()
        self._close_proc()
        th, self._thread = self._thread, None
        if th is not None:
            th.join(timeout_s)
            if th.is_alive():
                log.warning("scenario feeder did not stop within %.0f s", timeout_s)
        self._close_proc()

    def _close_proc(self) -> None:
        with self._proc_lock:
            proc = self._proc
        if proc is not None:
            proc.close()

    def _gap_s(self) -> float:
        skew = self.store.max_skew_s
        return _RUN_GAP_S if skew is None else min(_RUN_GAP_S, skew / 2)

    def _resume(self) -> float:
        """The first run's time offset: 0 on an empty store; on a rebuilt window, a gap after its
        clock, and ``runs`` moves past the run numbers in it (ids never collide)."""
        snap = self.store.snapshot()
        if snap.window_end is None:
            return 0.0
        found = [int(m.group(1)) for a in snap.agent_ids if (m := _RUN_PREFIX.match(a))]
        self.runs = max(found, default=0) + 1
        return snap.window_end + self._gap_s()

    def _loop(self) -> None:
        offset_s = self._resume()
        while not self._stop.is_set():
            try:
                end_s = self._run_one(offset_s)
            except Exception as e:  # ScenarioCrashed or a failure to start
                if self._stop.is_set():
                    break
                self.failure = f"scenario failed: {type(e).__name__}: {e}"
                self.crashes += 1  # in a row: reset by the next accepted batch
                pause = restart_pause_s(self.crashes, *self.restart_pause_s)
                log.error("%s; restarting in %.1f s", self.failure, pause)
                if self._stop.wait(pause):
                    break
                end_s = None
            self.runs += 1
            last = self.store.snapshot().window_end
            offset_s = max(offset_s, end_s or 0.0, last or 0.0) + self._gap_s()

    @property
    def pid(self) -> int | None:
        """Process id of the running scenario child; None between runs."""
        with self._proc_lock:
            proc = self._proc
        return None if proc is None else proc.pid

    def _run_one(self, offset_s: float) -> float | None:
        """One simulation run into the store; returns the last (shifted) sample time."""
        from sumo_scenarios.process import ScenarioProcess

        prefix = f"r{self.runs}." if self.runs else ""
        s = self.settings
        proc = ScenarioProcess(s.config(self.runs), s.batch_seconds, pace=s.pace())
        with self._proc_lock:
            self._proc = proc
        self._forget_runs_that_left_the_store()
        run = self.runs
        self._run_labels[run] = {prefix + k: v for k, v in proc.labels().items()}
        last_t: float | None = None
        try:
            for batch in proc:
                if self._stop.is_set():
                    break
                if not batch:
                    continue
                shifted = _shift(batch, offset_s, prefix)
                try:
                    n = self.store.add(shifted, vouched=True)  # simulated times: no quorum
                except (BatchError, PersistError) as e:  # must not stop the service
                    if self.metrics is not None and isinstance(e, BatchError):
                        self.metrics.refused.labels(reason=e.reason).inc()
                    self.failure = f"scenario batch rejected: {e}"
                    log.error(self.failure)
                    continue
                self.failure, self.crashes = None, 0
                last_t = max(o.t for o in shifted)
                self._add_labels(run, prefix, proc.labels())
                if self.metrics is not None:
                    self.metrics.observe_ingest(n, "scenario")
        finally:
            with self._proc_lock:
                self._proc = None
            proc.close()
        if last_t is None and proc.finished:  # e.g. a configuration without traffic
            raise RuntimeError("the scenario run ended without a single observation")
        return last_t

    def _add_labels(self, run: int, prefix: str, labels: dict[str, bool]) -> None:
        """Labels that arrive with the batches (a .sumocfg's); the dict is replaced, not
        changed, so that ``labels()`` in another thread never sees it change size."""
        known = self._run_labels.get(run, {})
        if len(labels) != len(known):
            self._run_labels[run] = {**known, **{prefix + k: v for k, v in labels.items()}}
