"""The embedded scenario: a SUMO child process whose batches a thread moves into the store.

libsumo is not thread-safe and holds the GIL, so the simulation runs in its own process
(``sumo_scenarios.process.ScenarioProcess``); this thread only receives finished batches. The
child paces itself to ``speedup`` simulated seconds per wall second (0: as fast as it runs), so
the window fills in ``length_s / speedup`` wall seconds and the solver is not starved of CPU.

The scenario is the ring or a user's ``.sumocfg`` (``ScenarioSettings.sumocfg``), whose labels
arrive with its batches (from ``anomalous_vtype``). Its batches are those of producer
``scenario`` (``service.ingest.producers.EMBEDDED``), and each simulation is a run of it: when a
run ends the next one starts with the next seed, and its first batch opens the producer's next
run (``fresh``), whose agents are new (``scenario:2:veh0``) and whose times the store places
after the window's clock, so agents of different runs never collide and time never goes back.
A crashed run is reported through ``failure`` (the health endpoint shows it) and restarted after
a pause that doubles with every crash in a row (1 s, 2 s, 4 s, ... at most 60 s).
A service restarted on a persisted window continues the same way: its producer's runs are in
the database, so the first simulation opens the run after the last one and is placed after the
rebuilt window's clock, with the seed after it (the replayed runs' ground truth is not known
again: ``labels`` covers the runs of this process). The batches are *vouched* (simulated
times): the clock rule asks no quorum of them, so a run of fewer vehicles than
``TAS_WINDOW__CLOCK_QUORUM`` starts an empty store too.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from service.ingest.batches import BatchError
from service.ingest.persist import PersistError
from service.ingest.producers import EMBEDDED, agent_key
from service.ingest.store import TrajectoryStore
from service.metrics import ServiceMetrics
from service.settings import ScenarioSettings

log = logging.getLogger("tas.service.feeder")

_RESTART_PAUSE_S = 1.0  # pause before restarting a crashed scenario [s] ...
_MAX_RESTART_PAUSE_S = 60.0  # ... doubled with every crash in a row, up to this [s]


def restart_pause_s(crashes: int, first_s: float, max_s: float) -> float:
    """The backoff after ``crashes`` (>= 1) crashes in a row: first_s, 2 first_s, ..., max_s."""
    return float(min(max_s, first_s * 2.0 ** min(crashes - 1, 64)))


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
        self.runs = 0  # simulations started before the current one (its seed is seed + runs)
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

    def _resume(self) -> None:
        """On a rebuilt window the seeds go on after the runs the database holds."""
        known = self.store.run_of(EMBEDDED)
        self.runs = 0 if known is None else known.run

    def _loop(self) -> None:
        self._resume()
        while not self._stop.is_set():
            try:
                self._run_one()
            except Exception as e:  # ScenarioCrashed or a failure to start
                if self._stop.is_set():
                    break
                self.failure = f"scenario failed: {type(e).__name__}: {e}"
                self.crashes += 1  # in a row: reset by the next accepted batch
                pause = restart_pause_s(self.crashes, *self.restart_pause_s)
                log.error("%s; restarting in %.1f s", self.failure, pause)
                if self._stop.wait(pause):
                    break
            self.runs += 1

    @property
    def pid(self) -> int | None:
        """Process id of the running scenario child; None between runs."""
        with self._proc_lock:
            proc = self._proc
        return None if proc is None else proc.pid

    def _run_one(self) -> None:
        """One simulation into the store, as the next run of producer ``scenario``."""
        from sumo_scenarios.process import ScenarioProcess

        s = self.settings
        proc = ScenarioProcess(s.config(self.runs), s.batch_seconds, pace=s.pace())
        with self._proc_lock:
            self._proc = proc
        self._forget_runs_that_left_the_store()
        run: int | None = None  # the store's run number, once the first batch is accepted
        try:
            for batch in proc:
                if self._stop.is_set():
                    break
                if not batch:
                    continue
                try:  # simulated times: no quorum; the first accepted batch opens the run
                    n = self.store.add(batch, source=EMBEDDED, vouched=True, fresh=run is None)
                except (BatchError, PersistError) as e:  # must not stop the service
                    if self.metrics is not None and isinstance(e, BatchError):
                        self.metrics.refused.labels(reason=e.reason).inc()
                    self.failure = f"scenario batch rejected: {e}"
                    log.error(self.failure)
                    continue
                self.failure, self.crashes = None, 0
                current = self.store.run_of(EMBEDDED)  # the run the batch went to
                assert current is not None
                run = current.run
                self._add_labels(run, proc.labels())
                if self.metrics is not None:
                    self.metrics.observe_ingest(n, "scenario")
        finally:
            with self._proc_lock:
                self._proc = None
            proc.close()
        if run is None and proc.finished:  # e.g. a configuration without traffic
            raise RuntimeError("the scenario run ended without a single observation")

    def _add_labels(self, run: int, labels: dict[str, bool]) -> None:
        """The run's labels under its agent keys (a .sumocfg's arrive with the batches); the
        dict is replaced, not changed, so that ``labels()`` in another thread never sees it
        change size."""
        known = self._run_labels.get(run, {})
        if len(labels) != len(known):
            self._run_labels[run] = {agent_key(EMBEDDED, run, k): v for k, v in labels.items()}
