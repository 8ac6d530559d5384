"""The background solve: store snapshot -> transition model P -> policies -> warm-started detector.

Every ``period_s`` the worker takes a snapshot of the store, estimates ``P`` from the window's
transition counts ``D`` and derives each agent's policy and visited states from its action counts
``Q_i`` (the paper's eq. (3)) with the same functions and defaults as ``tas detect``
(``detection.pipeline``, ``detection.defaults``)
and fits one ``JointIRLDetector(warm_start=True, problem="partial")`` that it keeps between
solves: the detector holds the HiGHS session and carries the previous basis over to the agents
still in the window. A failed or time-limited solve keeps the last good answer and marks it stale,
and so does a solve without data; nothing stops the loop but its Event. The loop runs in a
thread, and so does each solve requested over HTTP (``request_solve``: concurrent requests share
one solve). The fit itself runs in a persistent child process (``service.fit_process``), which
keeps the detector, and with it the warm start, between solves: in a thread it held the GIL in
short HiGHS and numpy calls and the reads waited. A detector passed in (tests) is fitted in the
calling thread instead.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from concurrent.futures import Future
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.defaults import DEFAULT_PIPELINE
from detection.explain import explain_agents
from detection.pipeline import drop_rare_states, policies_of
from service.fit_process import ProcessDetector
from service.flags import FlagTracker
from service.metrics import ServiceMetrics
from service.model_refresh import ModelRefresh
from service.read_cache import Served
from service.results import (
    AgentResult,
    DetectionResult,
    SolveSummary,
    WindowInfo,
    WorkerState,
    make_result,
)
from service.settings import Settings
from service.store import StoreSnapshot, TrajectoryStore
from solver.thresholds import threshold_choice

log = logging.getLogger("tas.service.worker")
LOOP_DURATIONS = 5  # solves whose longest duration paces the loop (SolveWorker._loop)
# the loop's lead over the longest of those: a solve of the same window can take longer than
# the last five (live window, 28 solves: 0.74 s after a longest-of-five of 0.41 s)
LOOP_LEAD = 2.0


def detector_kwargs(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of ``JointIRLDetector``: the project's one default
    (``JointIRLDetector()``, as ``tas detect``) on the partial program, with the
    service's HiGHS settings and threshold rule."""
    s, th = settings.solver, settings.threshold
    kw: dict[str, Any] = {
        "gamma": s.gamma,
        "lam": s.lam,
        "problem": "partial",
        "time_limit_s": s.time_limit_s,
        "warm_start": s.warm_start,
        "solver": s.method,
    }
    kw["threshold"] = threshold_choice(th.eps, th.contamination)
    return kw


def reference_dwelling(path: str | None, states: tuple[str, ...]) -> NDArray[np.float64] | None:
    """The training dwelling of the model file ``path`` (``TAS_SOLVER__DWELLING_MODEL``), None
    without a path; raises ValueError naming the setting when the file is unreadable, has no
    dwelling or other states than the service's."""
    if path is None:
        return None
    from detection.pipeline import ModelFileError, load_model

    where = f"TAS_SOLVER__DWELLING_MODEL: {path}"
    try:
        model = load_model(path)
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file") from None
    except (ModelFileError, OSError) as e:
        raise ValueError(f"{where}: {e}") from None
    if tuple(model.cfg.disc.state_labels()) != states:
        raise ValueError(f"{where}: its states are not the service's ({len(states)} states)")
    if model.dwelling is None:
        raise ValueError(f"{where}: the file has no dwelling (refit it with `tas fit-model`)")
    return model.dwelling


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
        self.states = tuple(store.disc.state_labels())
        self.dwelling = reference_dwelling(settings.solver.dwelling_model, self.states)
        self.flags = FlagTracker()
        self.model = ModelRefresh(DEFAULT_PIPELINE, settings.solver.model_refresh_s)
        self._served = Served()
        self._solve_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._solved_version: int | None = None
        self._data_wait = 0.0  # [s] age of the newest data in the last solved snapshot
        self._flight: Future[SolveSummary] | None = None  # the on-demand solve in progress
        self._flight_lock = threading.Lock()
        self._flight_thread: threading.Thread | None = None

    @property
    def state(self) -> WorkerState:
        """The published state (replaced as a whole, never mutated)."""
        return self._served.state

    @property
    def served(self) -> Served:
        """The published state with its read bodies (``service.read_cache``), one value."""
        return self._served

    # ---- one solve -----------------------------------------------------------------------------

    def run_once(self, *, force: bool = True) -> SolveSummary:
        """Solve on the current window and publish the answer; never raises for a failed solve.

        With ``force=False`` a window unchanged since the last usable solve is not solved again.
        """
        with self._solve_lock:
            snap = self.store.snapshot()
            st = self.state
            if not force and st.last_solve is not None and snap.version == self._solved_version:
                return st.last_solve
            # how long the window's newest data had waited when this solve took it (the loop
            # starts the next solve that much earlier)
            arrived = snap.end_arrived
            self._data_wait = 0.0 if arrived is None else max(0.0, time.monotonic() - arrived)
            Q = drop_rare_states(snap.Q, DEFAULT_PIPELINE.min_state_samples)
            keep = (snap.samples >= self.settings.window.min_samples) & (Q.sum(axis=(1, 2)) > 0)
            if not keep.any():  # nothing to solve: whatever is served no longer describes it
                summary = SolveSummary(
                    "no_data", 0.0, 0, False, "lp", 0, transitions=snap.n_transitions
                )
                n = self.settings.window.min_samples
                reason = f"no data: no agent has {n} samples in the window"
                if st.result is not None:
                    reason += "; answer of an earlier window"
                self._solved_version = snap.version  # the loop waits for new data
                self._publish(st.result, summary, True, reason, snap)
                return summary
            return self._solve(snap, Q, np.flatnonzero(keep))

    def _solve(
        self, snap: StoreSnapshot, Q: NDArray[np.int64], rows: NDArray[np.intp]
    ) -> SolveSummary:
        from solver import SolveFailedError

        t0 = time.perf_counter()
        prev = self.state.result
        try:
            t_end = float(snap.window_end) if snap.window_end is not None else 0.0
            # estimated as tas detect does, held between refreshes (service.model_refresh)
            P = self.model.P(snap.D, len(rows), t_end)
            policies, visited = policies_of(Q[rows])  # (N, n) each
            extra = {} if self.dwelling is None else {"dwelling": self.dwelling}
            self.detector.fit(P, policies, visited, counts=Q[rows], disc=self.store.disc, **extra)
        except SolveFailedError as e:
            summary = self._summary(e.solve, time.perf_counter() - t0, snap, message=str(e))
            log.warning("solve failed (%s): keeping the last answer", summary.status)
            self._publish(prev, summary, True, f"solve failed: {summary.status}: {e}", snap)
            return summary
        except Exception as e:  # a bug or bad numerics must not stop the service
            if self._stop.is_set():  # stop() ended the fit's child under it: not a fault
                log.info("solve interrupted by the shutdown: %s", e)
            else:
                log.exception("solve raised")
            summary = SolveSummary(
                "error",
                time.perf_counter() - t0,
                0,
                False,
                "lp",
                len(rows),
                transitions=snap.n_transitions,
                message=f"{type(e).__name__}: {e}",
            )
            self._publish(prev, summary, True, f"solve error: {type(e).__name__}: {e}", snap)
            return summary
        summary = self._summary(self.detector.solve_, time.perf_counter() - t0, snap)
        result = self._result(snap, rows, visited, summary, P, Q[rows])
        if summary.status == "optimal":
            self._solved_version = snap.version
            self._publish(result, summary, False, None, snap)
        elif prev is None:  # a usable time-limited answer beats none at all
            self._publish(result, summary, True, f"solve stopped: {summary.status}", snap)
        else:
            self._publish(
                prev,
                summary,
                True,
                f"solve stopped: {summary.status}; answer of the previous solve",
                snap,
            )
        return summary

    def _summary(
        self, info: Any, seconds: float, snap: StoreSnapshot, message: str | None = None
    ) -> SolveSummary:
        return SolveSummary(
            status=str(info.status),
            seconds=seconds,
            iterations=int(info.iterations),
            warm_start=bool(info.warm_start),
            method=str(info.method),
            agents=int(info.agents),
            solver_seconds=float(info.seconds),
            objective=None if info.objective is None else float(info.objective),
            transitions=snap.n_transitions,
            message=message,
            solver=str(getattr(info, "solver", "")),
            blocks=int(getattr(info, "blocks", 0)),
            backend=str(getattr(info, "backend", "")),
            nodes=int(getattr(info, "nodes", 0)),
            cpus=float(getattr(info, "cpus", 0.0)),
            rounds=int(getattr(info, "rounds", 0)),
            master_seconds=float(getattr(info, "master_seconds", 0.0)),
            subproblem_seconds=float(getattr(info, "subproblem_seconds", 0.0)),
            transfer_seconds=float(getattr(info, "transfer_seconds", 0.0)),
            retried_batches=int(getattr(info, "retried_batches", 0)),
        )

    def _result(
        self,
        snap: StoreSnapshot,
        rows: NDArray[np.intp],
        visited: NDArray[np.bool_],
        summary: SolveSummary,
        P: NDArray[np.float64],
        Q: NDArray[np.int64],
    ) -> DetectionResult:
        """The published answer of the fit ``_solve`` just made, with the P (m, n, n) and the
        agents' counts Q (N, n, m, rare states dropped) it was fitted on."""
        det = self.detector
        scores = np.asarray(det.scores_, dtype=np.float64)
        rewards = np.asarray(det.rewards_, dtype=np.float64)
        slack = np.asarray(getattr(det, "slack_", np.zeros(len(rows))), dtype=np.float64)
        trans = snap.Q.sum(axis=(1, 2))
        ids = [snap.agent_ids[i] for i in rows.tolist()]
        t_end = float(snap.window_end) if snap.window_end is not None else 0.0
        fl = self.flags.update(ids, scores, float(det.threshold_), t_end, snap.first_t[rows])
        # the words behind each score (detection.explain), against the served flags
        why = self._explain(P, Q, flagged=fl.flagged, threshold=fl.threshold,
                            flag_scores=fl.scores)  # fmt: skip
        agents = [
            AgentResult(
                agent_id=ids[k],
                distance=float(scores[k]),
                flagged=bool(fl.flagged[k]),
                visited=tuple(int(s) for s in np.flatnonzero(visited[k])),
                reward=tuple(float(x) for x in rewards[k]),
                slack=float(slack[k]),
                samples=int(snap.samples[i]),
                transitions=int(trans[i]),
                last_t=float(snap.last_t[i]),
                score=float(fl.scores[k]),
                flagged_since=fl.flagged_since[k],
                history=fl.history[k],
                explanation=why[k],
            )
            for k, i in enumerate(rows.tolist())
        ]
        window = WindowInfo(snap.window_start, snap.window_end, len(rows), snap.n_transitions)
        return make_result(
            states=self.states,
            r0=np.asarray(det.r0_),
            threshold=fl.threshold,
            metric=str(det.metric_),  # the agents' "distance" fields carry these scores
            agents=agents,
            window=window,
            solve=summary,
        )

    def _explain(
        self, P: NDArray[np.float64], Q: NDArray[np.int64], **kw: Any
    ) -> list[dict[str, Any]]:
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
        # (1-4 requests then waited 80-160 ms); the state and its bodies change as one value
        self._served = served.then(st)
        if self.metrics is not None:
            flagged = None if result is None else len(result.flagged())
            self.metrics.observe_solve(
                summary, window_agents=snap.n_agents, flagged=flagged, stale=stale
            )

    # ---- the cluster ---------------------------------------------------------------------------

    def join_cluster(self) -> dict[str, Any] | None:
        """The Ray cluster the fits run on (``service.cluster.describe``; None without
        ``TAS_SOLVER__RAY_ADDRESS``); raises ``service.cluster.ClusterError`` naming the
        address when it cannot be reached (the service then does not start)."""
        if self._fitter is None or self._fitter.cluster is None:
            return None
        from service.fit_process import cluster_of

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
        """A solve now, shared by every request that arrives while it runs (single flight).

        The first request starts the solve in a thread of its own (never the server's
        threadpool, so waiting requests hold no thread and reads are never queued behind
        solves); later ones get the same future until it is done; a request after that starts
        a new solve. The future cannot be cancelled: one client giving up stops nobody's solve.
        """
        with self._flight_lock:
            fut = self._flight
            joined = fut is not None
            if fut is None:
                fut = self._flight = Future()
                fut.set_running_or_notify_cancel()
                th = threading.Thread(
                    target=self._fly, args=(fut,), name="tas-solve-on-demand", daemon=True
                )
                self._flight_thread = th
                th.start()
        if self.metrics is not None:
            self.metrics.solve_requests.labels(flight="joined" if joined else "started").inc()
        return fut

    def _fly(self, fut: Future[SolveSummary]) -> None:
        try:
            summary = self.run_once()
        except BaseException as e:  # run_once turns solve failures into values; this is a bug
            log.exception("on-demand solve raised")
            with self._flight_lock:
                self._flight = None
            fut.set_exception(e)
            return
        with self._flight_lock:  # done: the next request starts a new solve
            self._flight = None
        fut.set_result(summary)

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
        batches: up to 0.5 s at the scenario's pace); waiting a full period *after* it (the
        loop before) served answers up to period + d + w old. Here the next solve starts at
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
        for t in (th, self._flight_thread):
            if t is not None:
                t.join(max(0.0, deadline - time.monotonic()))
        if self._fitter is not None:
            self._fitter.close()  # a solve that began as the loop stopped started a new child
        return not any(t is not None and t.is_alive() for t in (th, self._flight_thread))
