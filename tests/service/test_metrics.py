"""Metrics live on a registry per app and count what they claim."""

from __future__ import annotations

from prometheus_client import REGISTRY, generate_latest

from service.metrics import ServiceMetrics
from service.solving.results import SolveSummary
from solver.result import SolveInfo


def test_each_app_has_its_own_registry() -> None:
    a, b = ServiceMetrics(), ServiceMetrics()  # the same names twice: no clash
    a.observe_ingest(50, "http")
    assert b"tas_observations_total" not in generate_latest(REGISTRY)
    assert 'tas_observations_total{source="http"} 50.0' in generate_latest(a.registry).decode()
    assert 'tas_observations_total{source="http"} 50.0' not in generate_latest(b.registry).decode()
    # 50 observations over the 10 s rate window
    assert "tas_ingest_rate 5.0" in generate_latest(a.registry).decode()


def test_solve_counts_by_start_and_status() -> None:
    m = ServiceMetrics()
    warm = SolveSummary.of(SolveInfo("optimal", 0.15, 120, True, "lp", 40), 0.2, 900)
    cold = SolveSummary.of(SolveInfo("time_limit", 1.4, 3000, False, "lp", 41), 1.5, 910)
    m.observe_solve(warm, window_agents=45, flagged=3, stale=False)
    m.observe_solve(cold, window_agents=46, flagged=None, stale=True)
    text = generate_latest(m.registry).decode()
    assert 'tas_solves_total{start="warm",status="optimal"} 1.0' in text
    assert 'tas_solves_total{start="cold",status="time_limit"} 1.0' in text
    assert 'tas_solve_seconds_sum{start="cold"} 1.5' in text
    assert "tas_flagged_agents 3.0" in text and "tas_result_stale 1.0" in text
    assert "tas_window_transitions 910.0" in text and "tas_last_solve_iterations 3000.0" in text
