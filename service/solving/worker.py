"""The background solve: when to solve the window, and what to publish.

Every ``period_s`` the worker takes a snapshot of the store and solves it as
``service.solving.solve`` says (the agents of ``detection.pipeline.scored_agents``'s rule, the
transition model held by ``service.solving.model_refresh``, ``detection.fitting.fit_counts``:
``tas detect``'s path) with one ``JointIRLDetector(warm_start=True, problem="partial")`` that it
keeps between solves: the detector holds the HiGHS session and carries the previous basis over
to the agents still in the window. A failed or time-limited solve keeps the last good answer and
marks it stale, and so does a solve without data; nothing stops the loop but its Event. The loop
runs in a thread, and so does each solve requested over HTTP (``request_solve``: concurrent
requests share one solve, ``service.solving.flight``). The fit itself runs in a persistent child
process (``service.solving.fit_process``), which keeps the detector, and with it the warm start,
between solves: in a thread it would hold the GIL in short HiGHS and numpy calls and the reads
would wait. A detector passed in (tests) is fitted in the calling thread instead.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from concurrent.futures import Future
from typing import Any

from detection.explain import explain_agents
from detection.fitting import fit_counts
from detection.pipeline import AgentData, rule_text, scored_agents
from service.ingest.store import StoreSnapshot, TrajectoryStore
from service.metrics import ServiceMetrics
from service.settings import Settings
from service.solving.fit_process import ProcessDetector
from service.solving.flags import FlagTracker
from service.solving.flight import SingleFlight
from service.solving.model_refresh import ModelRefresh
from service.solving.read_cache import Served
from service.solving.results import DetectionResult, SolveSummary, WorkerState
from service.solving.solve import answer, detector_kwargs, reference_dwelling, window_end

log = logging.getLogger("tas.service.worker")
LOOP_DURATIONS = 5  # solves whose longest duration paces the loop (SolveWorker._loop)
# the loop's lead over the longest of those: a solve of the same window can take longer than
# the last five (live window, 28 solves: 0.74 s after a longest-of-five of 0.41 s)
LOOP_LEAD = 2.0


def next_wake(t0: float, end: float, period_s: float, durations: Iterable[float]) -> float:
    """When the loop starts its next solve [s, monotonic]: so that the answer is out one period
    after ``t0`` (``LOOP_LEAD`` times the longest recent duration ahead of it), and never less
    than a tenth of the period after this solve's ``end``."""
    lead = LOOP_LEAD * max(durations, default=0.0)
    return max(t0 + period_s - lead, end + 0.1 * period_s)


class SolveWorker:
    """Owns the detector; ``run_once()`` solves now; ``start()``/``stop()`` run the loop."""

    def __init__(
        self,
        store: TrajectoryStore,
        settings: Settings,
        metrics: ServiceMetrics | None = None,
        detector: Any | None = None,
    ) -> None:
        self.store = store
        self.settings = settings
        self.metrics = metrics
        # the service's own detector fits in a child process; a detector given is fitted here
        self._fitter = (
            None
            if detector is not None
            else ProcessDetector(cluster=settings.solver.ray_address, **detector_kwargs(settings))
        )
        self.detector: Any = detector if detector is not None else self._fitter
        # tas detect's pipeline on the store's states: who is scored, and how P is estimated
        self.pipeline = dataclasses.replace(settings.window.pipeline(), disc=store.disc)
        self.states = tuple(store.disc.state_labels())
        self.dwelling = reference_dwelling(settings.solver.dwelling_model, self.states)
        self.flags = FlagTracker()
        self.model = ModelRefresh(self.pipeline, settings.solver.model_refresh_s)
        self._served = Served()
        self._solve_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._solved_version: int | None = None
        self._data_wait = 0.0  # [s] age of the newest data in the last solved snapshot
        self._on_demand = SingleFlight(self.run_once, "tas-solve-on-demand")

    @property
    def state(self) -> WorkerState:
        """The published state (replaced as a whole, never mutated)."""
        return self._served.state

    @property
    def served(self) -> Served:
        """The published state with its read bodies (``service.solving.read_cache``), one value."""
        return self._served

    # ---- one solve -----------------------------------------------------------------------------

    def run_once(self, *, force: bool = True) -> SolveSummary:
        """Solve on the current window and publish the answer; never raises for a failed solve.

        With ``force=False`` a window unchanged since the last usable solve is not solved again.
        """
        with self._solve_lock:
            snap = self.store.snapshot()
            st = self.state
            if st.last_solve is not None and snap.version == self._solved_version:
                if not force:
                    return st.last_solve
                if st.last_solve.info is not None and not st.stale:
                    return self._unchanged(st.last_solve, snap)
            # how long the window's newest data had waited when this solve took it (the loop
            # starts the next solve that much earlier)
            arrived = snap.end_arrived
            self._data_wait = 0.0 if arrived is None else max(0.0, time.monotonic() - arrived)
            trans = snap.Q.sum(axis=(1, 2))  # (N,) every agent's transitions in the window
            agents = scored_agents(snap.agent_ids, snap.Q, trans, self.pipeline)
            if agents.agent_ids:
                return self._solve(snap, agents)
            # nothing to solve: whatever is served no longer describes the window
            summary = SolveSummary("no_data", 0.0, 0, transitions=snap.n_transitions)
            reason = f"no data: no agent has {rule_text(self.pipeline)} in the window"
            if st.result is not None:
                reason += "; answer of an earlier window"
            self._solved_version = snap.version  # the loop waits for new data
            self._publish(st.result, summary, True, reason, snap)
            return summary

    def _unchanged(self, last: SolveSummary, snap: StoreSnapshot) -> SolveSummary:
        """A solve of a window that has not changed since the answer served (the same
        snapshot version, an optimal solve): that answer stands; nothing is fitted again and
        nothing republished (the served answer and its bodies are already this window's)."""
        assert last.info is not None
        info = dataclasses.replace(
            last.info,
            seconds=0.0,
            iterations=0,
            warm_start=True,
            rounds=0,
            master_seconds=0.0,
            subproblem_seconds=0.0,
            transfer_seconds=0.0,
            retried_batches=0,
            cached=True,
        )
        summary = SolveSummary.of(info, 0.0, snap.n_transitions)
        if self.metrics is not None:
            self.metrics.solves.labels(start="warm", status=summary.status).inc()
        return summary

    def _solve(self, snap: StoreSnapshot, agents: AgentData) -> SolveSummary:
        from solver import SolveFailedError

        t0 = time.perf_counter()
        prev = self.state.result
        try:
            # estimated as tas detect does, held between refreshes (service.solving.model_refresh)
            P = self.model.P(snap.D, len(agents.agent_ids), window_end(snap))
            found = fit_counts(agents, P, self.detector, self.store.disc, dwelling=self.dwelling)
        except SolveFailedError as e:
            summary = SolveSummary.of(
                e.solve, time.perf_counter() - t0, snap.n_transitions, message=str(e)
            )
            log.warning("solve failed (%s): keeping the last answer", summary.status)
            self._publish(prev, summary, True, f"solve failed: {summary.status}: {e}", snap)
            return summary
        except Exception as e:  # a bug or bad numerics must not stop the service
            if self._stop.is_set():  # stop() ended the fit's child under it: not a fault
                log.info("solve interrupted by the shutdown: %s", e)
            else:
                log.exception("solve raised")
            why = f"{type(e).__name__}: {e}"
            seconds = time.perf_counter() - t0
            n = len(agents.agent_ids)
            summary = SolveSummary("error", seconds, n, snap.n_transitions, message=why)
            self._publish(prev, summary, True, f"solve error: {why}", snap)
            return summary
        info = self.detector.solve_
        summary = SolveSummary.of(info, time.perf_counter() - t0, snap.n_transitions)
        result = answer(found, snap, summary, self.flags, self._explain)
        if summary.status == "optimal":
            self._solved_version = snap.version
            self._publish(result, summary, False, None, snap)
        elif prev is None:  # a usable time-limited answer beats none at all
            self._publish(result, summary, True, f"solve stopped: {summary.status}", snap)
        else:
            why = f"solve stopped: {summary.status}; answer of the previous solve"
            self._publish(prev, summary, True, why, snap)
        return summary

    def _explain(self, P: Any, Q: Any, **kw: Any) -> list[dict[str, Any]]:
        """``explain_agents`` of the fitted detector where it lives: in the fit's child process
        its tenth of a second of Python (1500 drivers) does not compete with the reads."""
        if self._fitter is not None:
            return self._fitter.call(explain_agents, P, Q, self.store.disc, **kw)
        return explain_agents(self.detector, P, Q, self.store.disc, **kw)

    def _publish(
        self,
        result: DetectionResult | None,
        summary: SolveSummary,
        stale: bool,
        reason: str | None,
        snap: StoreSnapshot,
    ) -> None:
        served = self._served
        st = WorkerState(result, summary, stale, reason, served.state.solves + 1, snap.last_gap)
        # the read bodies are serialised here, before the swap, not by the first read after it
        # (1-4 requests would then wait 80-160 ms); the state and its bodies change as one value
        self._served = served.then(st)
        if self.metrics is not None:
            flagged = None if result is None else len(result.flagged())
            self.metrics.observe_solve(
                summary, window_agents=snap.n_agents, flagged=flagged, stale=stale
            )

    # ---- the cluster ---------------------------------------------------------------------------

    def join_cluster(self) -> dict[str, Any] | None:
        """The Ray cluster the fits run on (``service.solving.cluster.describe``; None without
        ``TAS_SOLVER__RAY_ADDRESS``); raises ``service.solving.cluster.ClusterError`` naming the
        address when it cannot be reached (the service then does not start)."""
        if self._fitter is None or self._fitter.cluster is None:
            return None
        from service.solving.fit_process import cluster_of

        info = self._fitter.call(cluster_of)
        if self.metrics is not None and info is not None:
            self.metrics.observe_cluster(info)
        return info

    @property
    def cluster_problem(self) -> str | None:
        """Why the fits no longer run on the configured cluster (None: they do, or none)."""
        lost = getattr(self.detector, "cluster_lost_", None)
        return None if lost is None else f"solver cluster lost: {lost}"

    # ---- solves on demand ----------------------------------------------------------------------

    def request_solve(self) -> Future[SolveSummary]:
        """A solve now, shared by every request that arrives while it runs (single flight,
        ``service.solving.flight``); the future cannot be cancelled."""
        fut, joined = self._on_demand.request()
        if self.metrics is not None:
            self.metrics.solve_requests.labels(flight="joined" if joined else "started").inc()
        return fut

    # ---- the loop ------------------------------------------------------------------------------

    def start(self) -> None:
        """Run the periodic loop in a daemon thread."""
        if self._thread is not None:
            raise RuntimeError("worker already started")
        if self._fitter is not None:
            self._fitter.start()  # the child imports while the first period passes
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="tas-solve-worker", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        """Solve so that each answer is out within one period of the previous one's data.

        A solve started at t0 publishes at t0 + d (d: its duration) an answer about the window
        as it was at t0, whose newest data arrived a moment w before t0 (a feed posts in
        batches: up to 0.5 s at the scenario's pace); waiting a full period *after* it would serve
        answers up to period + d + w old. Here the next solve starts at
        t0 - w + period - 2 d_est, with d_est the longest of the last few durations, so that it
        is out within one period of that data's arrival even if it takes twice as long as any
        of them (solves come a little more often than once a period); never closer than a
        tenth of the period to the end of the previous solve (so a solve longer than the period
        does not run back to back with the next one). A pass that found nothing new to solve
        looks again a period later.
        """
        period = self.settings.solver.period_s
        recent: deque[float] = deque(maxlen=LOOP_DURATIONS)
        wake = time.monotonic() + period
        while not self._stop.wait(max(0.0, wake - time.monotonic())):
            t0 = time.monotonic()
            solves = self.state.solves
            try:
                self.run_once(force=False)
            except Exception:  # run_once already turns solve failures into values
                log.exception("worker iteration failed")
            end = time.monotonic()
            if self.state.solves == solves:  # nothing new to solve: look again in a period
                wake = t0 + period
                continue
            recent.append(end - t0)
            # the answer's age counts from when its newest data arrived, not from t0
            wake = next_wake(t0 - min(self._data_wait, period), end, period, recent)

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Stop the loop and end the fit's child process (a fit in flight fails, the answer
        served is kept); returns False when a solve in progress (of the loop or on demand)
        outlived ``timeout_s``."""
        self._stop.set()
        if self._fitter is not None:
            self._fitter.close()
        th, self._thread = self._thread, None
        deadline = time.monotonic() + timeout_s
        for t in (th, self._on_demand.thread):
            if t is not None:
                t.join(max(0.0, deadline - time.monotonic()))
        if self._fitter is not None:
            self._fitter.close()  # a solve that began as the loop stopped started a new child
        flight = self._on_demand.thread
        return not any(t is not None and t.is_alive() for t in (th, flight))
