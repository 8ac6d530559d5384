"""The solve worker with the real detector and HiGHS: warm re-solves, stale answers, the loop."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_synth import drive, fleet

from detection.defaults import DEFAULT_PIPELINE
from observations.record import Observation
from service.ingest.store import TrajectoryStore
from service.metrics import ServiceMetrics
from service.settings import Settings
from service.solving.worker import SolveWorker, detector_kwargs
from solver import JointIRLDetector
from solver.discretize import Discretization


def _settings(**solver: Any) -> Settings:
    return Settings(scenario={"enabled": False}, solver=solver)


@pytest.fixture
def store(rng: np.random.Generator) -> TrajectoryStore:
    st = TrajectoryStore(Discretization(), window_s=300.0)
    obs, _ = fleet(30, 4, 100, rng)
    st.add(obs)
    return st


@pytest.mark.parametrize("method", ["simplex", "auto"])
def test_warm_resolve_matches_a_cold_solve_and_reuses_the_basis(
    store: TrajectoryStore, rng: np.random.Generator, method: str
) -> None:
    worker = SolveWorker(store, _settings(method=method, warm_start=True))
    first = worker.run_once()
    assert first.status == "optimal" and not first.warm_start and first.iterations > 0
    store.add(drive("late", "normal", 150.0, 30, rng))  # one agent more, nothing else changes
    warm = worker.run_once()
    assert worker.model.estimates == 1  # the model is held between refreshes
    ref = SolveWorker(store, _settings(method="simplex", warm_start=False))
    ref.model.held = worker.model.held  # the same program: the same P
    cold = ref.run_once()
    assert warm.status == cold.status == "optimal"
    assert warm.warm_start and not cold.warm_start
    assert warm.agents == cold.agents == first.agents + 1
    assert warm.objective is not None and cold.objective is not None
    assert warm.objective == pytest.approx(cold.objective, rel=1e-7, abs=1e-9)
    # the carried-over basis: far fewer simplex iterations than a cold simplex solve (measured
    # on this fleet with the default detector: 790-840 warm against 2209 cold)
    assert 0 < warm.iterations < cold.iterations / 2
    res = worker.state.result
    assert res is not None and res.solve == warm and res.agent("late") is not None


def test_a_window_unchanged_since_its_answer_is_not_solved_again(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    worker = SolveWorker(store, _settings(warm_start=True))
    first = worker.run_once()
    served, solves = worker.state.result, worker.state.solves
    again = worker.run_once()  # forced, as POST /v1/solve: nothing came in since
    assert again.status == "optimal" and again.info is not None and again.info.cached
    assert again.iterations == 0 and again.objective == first.objective
    assert worker.state.result is served and worker.state.solves == solves
    store.add(drive("late", "normal", 150.0, 30, rng))
    third = worker.run_once()
    assert third.info is not None and not third.info.cached and third.agents == first.agents + 1


def test_the_model_is_held_between_refreshes_and_re_estimated_after(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    """service.solving.model_refresh in the worker: a re-solve inside the refresh period fits on the
    P of the solve before (so kept cuts and bases stay valid); with model_refresh_s=0 every
    solve estimates P from its window, as tas detect does."""
    held = SolveWorker(store, _settings(model_refresh_s=300.0))
    fresh = SolveWorker(store, _settings(model_refresh_s=0.0))
    held.run_once()
    fresh.run_once()
    assert held.model.held is not None and fresh.model.held is not None
    np.testing.assert_array_equal(held.model.held.P, fresh.model.held.P)
    first = held.model.held.P
    store.add(drive("late", "normal", 150.0, 30, rng))  # the window's counts change
    held.run_once()
    fresh.run_once()
    assert held.model.held.P is first and held.model.estimates == 1
    assert fresh.model.estimates == 2 and not np.array_equal(fresh.model.held.P, first)


def test_failed_solve_keeps_the_last_answer_and_marks_it_stale(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    metrics = ServiceMetrics()
    worker = SolveWorker(store, _settings(), metrics)
    good = worker.run_once()
    answer = worker.state.result
    assert good.status == "optimal" and answer is not None and not worker.state.stale
    worker.detector.time_limit_s = 1e-6  # a cold solve that stops before any usable point
    worker.detector.warm_start = False
    store.add(drive("late", "normal", 150.0, 30, rng))
    bad = worker.run_once()
    assert bad.status == "time_limit" and bad.message
    st = worker.state
    assert st.result is answer and st.stale and st.reason and "time_limit" in st.reason
    assert st.last_solve == bad
    assert metrics.stale._value.get() == 1.0
    worker.detector.time_limit_s = 60.0
    worker.detector.warm_start = True
    again = worker.run_once()
    assert again.status == "optimal" and not worker.state.stale
    assert worker.state.result is not answer


def test_no_agent_with_enough_samples_gives_no_data(rng: np.random.Generator) -> None:
    st = TrajectoryStore(Discretization(), window_s=300.0)
    st.add(drive("short", "normal", 0.0, 5, rng))  # 4 transitions: no state seen 5 times
    metrics = ServiceMetrics()
    worker = SolveWorker(st, _settings(), metrics)
    summary = worker.run_once()
    assert summary.status == "no_data" and summary.agents == 0
    state = worker.state
    assert state.result is None and state.stale  # nothing served describes this window
    assert state.reason is not None and "no data" in state.reason
    assert "a state seen 5 time(s)" in state.reason
    assert metrics.stale._value.get() == 1.0


def test_min_samples_selects_the_agents_as_tas_detect_min_transitions(
    store: TrajectoryStore,
) -> None:
    """The window's agents go through tas detect's rule (detection.pipeline.scored_agents): an
    agent of 8 samples in one state is scored by default and left out with min_samples 10."""
    steady = [Observation("steady", 100.0 + k, 30.0, 1, accel=0.0) for k in range(8)]
    store.add(steady)
    default = SolveWorker(store, _settings())
    assert default.pipeline.min_transitions == 1
    assert default.run_once().status == "optimal"
    assert default.state.result is not None and default.state.result.agent("steady") is not None
    ten = SolveWorker(store, Settings(scenario={"enabled": False}, window={"min_samples": 10}))
    assert ten.pipeline.min_transitions == 9
    assert ten.run_once().status == "optimal"
    res = ten.state.result
    assert res is not None and res.agent("steady") is None
    assert len(res.agents) == len(default.state.result.agents) - 1


def test_a_no_data_solve_marks_the_served_answer_stale(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    worker = SolveWorker(store, _settings())
    assert worker.run_once().status == "optimal" and not worker.state.stale
    answer = worker.state.result
    store.add(drive("late", "normal", 1000.0, 3, rng))  # the window moves past every agent
    assert worker.run_once().status == "no_data"
    st = worker.state
    assert st.result is answer and st.stale  # the old answer is still served, marked stale
    assert st.reason is not None and "earlier window" in st.reason
    assert worker.run_once(force=False).status == "no_data"  # unchanged: not solved again
    assert worker.state.solves == st.solves
    store.add(fleet(10, 1, 60, rng, t0=1003.0)[0])  # data again: a fresh answer
    assert worker.run_once().status == "optimal" and not worker.state.stale


def test_results_follow_the_detector(store: TrajectoryStore) -> None:
    worker = SolveWorker(store, _settings())
    worker.run_once()
    res = worker.state.result
    det = worker.detector
    assert res is not None
    snap = store.snapshot()
    assert res.window.agents == len(res.agents) == snap.n_agents
    assert res.window.transitions == snap.n_transitions
    assert res.metric == "chi2" and res.threshold == det.threshold_
    np.testing.assert_allclose(res.r0, det.reported_r0_)  # the majority's soft reward
    flagged = res.flagged()
    assert [a.distance for a in flagged] == sorted((a.distance for a in flagged), reverse=True)
    assert {a.agent_id for a in flagged} == {
        a.agent_id for a in res.agents if a.distance > res.threshold
    }
    k = DEFAULT_PIPELINE.min_state_samples
    rare = 0
    for i, aid in enumerate(snap.agent_ids):  # visited = states seen at least k times
        seen = snap.Q[i].sum(axis=1)
        a = res.agent(aid)
        assert a is not None and set(a.visited) == set(np.flatnonzero(seen >= k).tolist())
        rare += int(((seen > 0) & (seen < k)).sum())
    assert rare > 0  # the filter had something to drop
    lowest = min(a.distance for a in res.agents)
    assert len(res.flagged(threshold=lowest - 1.0)) == len(res.agents)


def test_loop_solves_periodically_and_stops_on_the_event(store: TrajectoryStore) -> None:
    worker = SolveWorker(store, _settings(period_s=0.1))
    worker.start()
    try:
        deadline = time.monotonic() + 30.0
        while worker.state.result is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert worker.state.result is not None
        solves = worker.state.solves
        time.sleep(0.5)  # unchanged window: the loop does not solve again
        assert worker.state.solves == solves
    finally:
        assert worker.stop(timeout_s=30.0)


def test_the_service_runs_the_one_default_detector(store: TrajectoryStore) -> None:
    worker = SolveWorker(store, _settings())
    summary = worker.run_once()
    det, res = worker.detector, worker.state.result
    assert summary.status == "optimal" and res is not None
    built, default = JointIRLDetector(**detector_kwargs(worker.settings)), JointIRLDetector()
    for key in ("score", "action_cost", "beta", "unvisited", "dwell_weight", "formulation"):
        assert getattr(built, key) == getattr(default, key), key  # the same as tas detect
    assert res.metric == "chi2" and det.chi2_ is not None
    np.testing.assert_allclose(det.scores_[det.block_of_ >= 0], det.chi2_.d2)
    by_id = {a.agent_id: a.distance for a in res.agents}
    ids = store.snapshot().agent_ids
    assert by_id[ids[0]] == pytest.approx(float(det.scores_[0]))


def test_a_dwelling_model_file_reaches_the_dwelling_term(
    store: TrajectoryStore, tmp_path: Path
) -> None:
    from dataclasses import replace

    from detection.pipeline import PipelineConfig, TransitionModel, save_model

    disc = Discretization()
    d = np.zeros(disc.n_states)
    d[[4, 13]] = [3.0, 1.0]
    counts = np.zeros((disc.n_states, disc.n_actions, disc.n_states), dtype=np.int64)
    model = TransitionModel(PipelineConfig(disc), counts, 10, d / d.sum())
    path = tmp_path / "model.json"
    save_model(model, path)
    kw: dict[str, Any] = {}
    worker = SolveWorker(store, _settings(**kw, dwelling_model=str(path)))
    assert worker.run_once().status == "optimal"
    np.testing.assert_allclose(
        worker.detector.dwelling_, [0.75 if s == 4 else 0.25 if s == 13 else 0.0 for s in range(27)]
    )
    plain = SolveWorker(store, _settings(**kw))
    assert plain.dwelling is None and plain.run_once().status == "optimal"
    assert not np.allclose(plain.detector.dwelling_, worker.detector.dwelling_)
    # bad files are refused at construction, naming the setting
    save_model(replace(model, dwelling=None), tmp_path / "old.json")
    other = TransitionModel(
        PipelineConfig(Discretization(gap_cuts_m=(40.0, 90.0))), counts, 10, d / d.sum()
    )
    save_model(other, tmp_path / "other.json")
    (tmp_path / "bad.json").write_text("{")
    for name, msg in (
        ("old.json", "has no dwelling"),
        ("other.json", "not the service's"),
        ("bad.json", "invalid JSON"),
        ("none.json", "no such file"),
    ):
        with pytest.raises(ValueError, match=f"TAS_SOLVER__DWELLING_MODEL: .*{name}: .*{msg}"):
            SolveWorker(store, _settings(**kw, dwelling_model=str(tmp_path / name)))


def test_serve_refuses_a_bad_dwelling_model_before_starting(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    env = {**os.environ, "TAS_SOLVER__DWELLING_MODEL": str(tmp_path / "none.json")}
    code = "import sys; from tas.cli import main; sys.exit(main())"
    r = subprocess.run(
        [sys.executable, "-c", code, "serve", "--no-scenario", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 2
    assert "TAS_SOLVER__DWELLING_MODEL" in r.stderr and "no such file" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_solve_records_how_long_its_newest_data_had_waited(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    """The loop starts the next solve that much earlier, so an answer's age (from the arrival
    of its newest data, not from the solve's start) stays within the period."""
    worker = SolveWorker(store, _settings())
    store.add(drive("late", "normal", 150.0, 30, rng))
    time.sleep(0.2)
    worker.run_once()
    assert 0.2 <= worker._data_wait < 5.0  # noqa: SLF001 - the loop's own input


def test_the_loop_starts_early_by_the_solve_time_so_answers_are_a_period_apart() -> None:
    from service.solving.worker import next_wake

    # a 0.5 s solve started at 10 s: the next starts at 14 s, so its answer is out by 15 s
    # even if it takes twice as long
    assert next_wake(10.0, 10.5, 5.0, [0.5]) == pytest.approx(14.0)
    # the longest of the recent solves sets the lead
    assert next_wake(10.0, 10.3, 5.0, [0.3, 1.2, 0.4]) == pytest.approx(12.6)
    # a solve longer than the period: a tenth of the period of rest after it, not back to back
    assert next_wake(10.0, 16.0, 5.0, [6.0]) == pytest.approx(16.5)
