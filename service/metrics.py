"""Prometheus metrics of one app, on a registry of its own (never the process-global one)."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

if TYPE_CHECKING:  # ingest counts here too: no import of the solving side at load
    from service.solving.results import SolveSummary

_SOLVE_BUCKETS = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)
_RATE_WINDOW_S = 10.0


class ServiceMetrics:
    """Solve seconds, iterations, warm/cold counts, agents, transitions, ingest rate, flagged."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.solve_seconds = Histogram(
            "tas_solve_seconds",
            "Wall time of a solve [s]",
            ["start"],
            buckets=_SOLVE_BUCKETS,
            registry=r,
        )
        self.solve_iterations = Histogram(
            "tas_solve_iterations",
            "HiGHS iterations of a solve",
            ["start"],
            buckets=(0, 10, 100, 1_000, 10_000, 100_000, 1_000_000),
            registry=r,
        )
        self.solves = Counter(
            "tas_solves", "Solves by start (warm/cold) and status", ["start", "status"], registry=r
        )
        self.solve_requests = Counter(
            "tas_solve_requests",
            "POST /v1/solve calls, by whether they started a solve or joined the one in flight",
            ["flight"],
            registry=r,
        )
        self.last_iterations = Gauge(
            "tas_last_solve_iterations", "Iterations of the last solve", registry=r
        )
        self.agents = Gauge("tas_program_agents", "Agents in the last solved program", registry=r)
        self.phase_seconds = Gauge(
            "tas_last_solve_phase_seconds",
            "Time of the last decomposed solve in the master, the subproblems, transfer [s]",
            ["phase"],
            registry=r,
        )
        self.retried = Counter(
            "tas_solve_retried_batches",
            "Subproblem batches sent again after their worker was lost",
            registry=r,
        )
        self.backend = Gauge(
            "tas_solver_backend",
            "1 for where the last solve's subproblems ran (threads, processes, ray)",
            ["backend"],
            registry=r,
        )
        self.cluster_nodes = Gauge(
            "tas_solver_cluster_nodes", "Nodes of the cluster the subproblems run on", registry=r
        )
        self.cluster_cpus = Gauge(
            "tas_solver_cluster_cpus", "CPUs of the cluster the subproblems run on", registry=r
        )
        self.window_agents = Gauge(
            "tas_window_agents", "Agents in the window at the last solve", registry=r
        )
        self.transitions = Gauge(
            "tas_window_transitions", "Transitions in the window at the last solve", registry=r
        )
        self.flagged = Gauge(
            "tas_flagged_agents", "Agents flagged by the last usable solve", registry=r
        )
        self.stale = Gauge("tas_result_stale", "1 when the published answer is stale", registry=r)
        self.ingested = Counter("tas_observations", "Observations accepted", ["source"], registry=r)
        self.rejected = Counter(
            "tas_observation_batches_rejected",
            "Batches rejected (422/413/401)",
            ["code"],
            registry=r,
        )
        self.refused = Counter(
            "tas_observation_batches_refused",
            "Batches refused with 422, by reason: json (not a JSON body of observations), field "
            "(a field invalid or out of its bounds), time_order (an agent's t not after its "
            "previous), clock (a new time without TAS_WINDOW__CLOCK_QUORUM agents)",
            ["reason"],
            registry=r,
        )
        for reason in ("json", "field", "time_order", "clock"):
            self.refused.labels(reason=reason)  # every reason exported from the start, at 0
        self.ingest_rate = Gauge(
            "tas_ingest_rate",
            f"Observations accepted per second over the last {_RATE_WINDOW_S:g} s",
            registry=r,
        )
        self.delay = Gauge(
            "tas_detection_delay_seconds",
            "Simulated seconds from an anomalous agent's first sample to its first flag, over the "
            "flagged anomalous agents in the window (only when the scenario's labels are known)",
            ["quantile"],
            registry=r,
        )
        self.delayed = Gauge(
            "tas_detected_anomalous_agents",
            "Anomalous agents in the window that have been flagged (scenario labels known)",
            registry=r,
        )
        self._recent: deque[tuple[float, int]] = deque()
        self._lock = threading.Lock()
        self.ingest_rate.set_function(self._rate)

    def watch_store(self, store: Any) -> None:
        """Export what the store's caps dropped (its ``dropped_samples``, ``dropped_agents``)."""
        self.registry.register(_DroppedCollector(store))

    def watch_events(self, broker: Any) -> None:
        """Export the live page's event stream (``service.api.events.EventBroker``): clients
        connected, events sent by kind, events dropped from full client queues."""
        self.registry.register(_EventsCollector(broker))

    def observe_ingest(self, n: int, source: str) -> None:
        self.ingested.labels(source=source).inc(n)
        now = time.monotonic()
        with self._lock:
            self._recent.append((now, n))
            self._prune(now)

    def _prune(self, now: float) -> None:
        while self._recent and self._recent[0][0] < now - _RATE_WINDOW_S:
            self._recent.popleft()

    def _rate(self) -> float:
        with self._lock:
            self._prune(time.monotonic())
            return sum(n for _, n in self._recent) / _RATE_WINDOW_S

    def observe_delays(self, delays_s: list[float]) -> None:
        """The detection delays [s] of the flagged anomalous agents (service.solving.flags)."""
        self.delayed.set(len(delays_s))
        for q, key in ((0.5, "p50"), (0.9, "p90")):
            value = float(np.quantile(delays_s, q)) if delays_s else float("nan")
            self.delay.labels(quantile=key).set(value)

    def observe_solve(
        self, summary: SolveSummary, *, window_agents: int, flagged: int | None, stale: bool
    ) -> None:
        start = "warm" if summary.warm_start else "cold"
        self.solves.labels(start=start, status=summary.status).inc()
        self.window_agents.set(window_agents)
        self.transitions.set(summary.transitions)
        self.stale.set(1.0 if stale else 0.0)
        if summary.status == "no_data":
            return
        self.solve_seconds.labels(start=start).observe(summary.seconds)
        self.solve_iterations.labels(start=start).observe(summary.iterations)
        self.last_iterations.set(summary.iterations)
        self.agents.set(summary.agents)
        if flagged is not None:
            self.flagged.set(flagged)
        info = summary.info
        if info is not None and info.backend:  # a decomposed solve
            for phase, value in (
                ("master", info.master_seconds),
                ("subproblems", info.subproblem_seconds),
                ("transfer", info.transfer_seconds),
            ):
                self.phase_seconds.labels(phase=phase).set(value)
            self.retried.inc(info.retried_batches)
            self.backend.clear()
            self.backend.labels(backend=info.backend).set(1.0)
            self.cluster_nodes.set(info.nodes)
            self.cluster_cpus.set(info.cpus)

    def observe_cluster(self, info: dict[str, Any]) -> None:
        """The cluster joined at start (``service.solving.cluster.describe``)."""
        self.cluster_nodes.set(float(info["nodes"]))
        self.cluster_cpus.set(float(info["cpus"]))


class _DroppedCollector(Collector):
    """``tas_window_dropped_total{cap}``: samples the per-agent cap (``agent_samples``) and the
    agent cap (``agents``, counting the agents) removed from the window;
    ``tas_window_producers``, ``tas_window_runs`` and ``tas_stream_clock_seconds``, read from
    the store at each scrape."""

    def __init__(self, store: Any) -> None:
        self.store = store

    def collect(self) -> Iterator[Metric]:
        m = CounterMetricFamily(
            "tas_window_dropped",
            "Removed from the window by its caps: samples by TAS_WINDOW__MAX_AGENT_SAMPLES "
            "(cap=agent_samples), agents by TAS_WINDOW__MAX_AGENTS (cap=agents)",
            labels=["cap"],
        )
        m.add_metric(["agent_samples"], float(self.store.dropped_samples))
        m.add_metric(["agents"], float(self.store.dropped_agents))
        yield m
        producers, runs = self.store.producer_counts()
        yield GaugeMetricFamily(
            "tas_window_producers",
            "Producers with an agent in the window (the unnamed stream counts as one)",
            value=float(producers),
        )
        yield GaugeMetricFamily(
            "tas_window_runs",
            "Runs of producers with an agent in the window (the unnamed stream counts as one)",
            value=float(runs),
        )
        now = self.store.snapshot_clock()
        yield GaugeMetricFamily(
            "tas_stream_clock_seconds",
            "The stream's clock: the newest accepted sample time [s] (NaN before the first)",
            value=float("nan") if now is None else now,
        )


class _EventsCollector(Collector):
    """``tas_event_clients``, ``tas_events_total{event}``, ``tas_events_dropped_total``: the
    ``GET /v1/events`` stream, read from the broker at each scrape."""

    def __init__(self, broker: Any) -> None:
        self.broker = broker

    def collect(self) -> Iterator[Metric]:
        st = self.broker.stats
        clients = GaugeMetricFamily(
            "tas_event_clients",
            "Clients connected to GET /v1/events",
            value=self.broker.subscribers,
        )
        sent = CounterMetricFamily(
            "tas_events", "Events built for GET /v1/events, by kind", labels=["event"]
        )
        sent.add_metric(["solve"], float(st.solve_events))
        sent.add_metric(["positions"], float(st.position_events))
        dropped = CounterMetricFamily(
            "tas_events_dropped",
            "Events dropped from a slow client's full queue (the oldest goes first)",
            value=float(st.dropped),
        )
        yield from (clients, sent, dropped)
