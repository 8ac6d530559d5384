"""The fit in its child process (service.solving.fit_process): the same answers as in-process, the
warm start kept in the child, failures as the worker expects them, a dead child replaced."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from service_synth import drive, fleet

from service.ingest.store import TrajectoryStore
from service.settings import Settings
from service.solving.fit_process import NICENESS, FitProcessDied, ProcessDetector, RemoteTraceback
from service.solving.solve import detector_kwargs
from service.solving.worker import SolveWorker
from solver import JointIRLDetector, SolveFailedError
from solver.discretize import Discretization

SETTINGS = Settings(scenario={"enabled": False})


@pytest.fixture
def store(rng: np.random.Generator) -> TrajectoryStore:
    st = TrajectoryStore(Discretization(), window_s=300.0)
    st.add(fleet(30, 4, 100, rng)[0])
    return st


def _gone(pid: int, timeout_s: float = 5.0) -> bool:
    """True once process ``pid`` has ended within ``timeout_s``: reaped, or a zombie whose
    threads have all exited (before that its parent cannot reap it: it still looks alive)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            threads = len(os.listdir(f"/proc/{pid}/task"))
        except FileNotFoundError:
            return True
        if stat.rsplit(")", 1)[1].split()[0] == "Z" and threads == 1:
            return True
        time.sleep(0.05)
    return False


def _answer(worker: SolveWorker) -> list[tuple[Any, ...]]:
    res = worker.state.result
    assert res is not None
    return [
        (a.agent_id, a.distance, a.flagged, a.reward, a.slack, a.explanation) for a in res.agents
    ]


def test_the_child_gives_the_in_process_answer_first_and_warm(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    child = SolveWorker(store, SETTINGS)
    here = SolveWorker(store, SETTINGS, detector=JointIRLDetector(**detector_kwargs(SETTINGS)))
    assert isinstance(child.detector, ProcessDetector)
    try:
        for step in range(2):  # a cold solve, then a warm re-solve with one more driver
            a, b = child.run_once(), here.run_once()
            assert a.status == b.status == "optimal" and a.warm_start == b.warm_start == (step > 0)
            assert a.info is not None and b.info is not None
            assert (a.iterations, a.objective, a.agents, a.method) == (
                b.iterations,
                b.objective,
                b.agents,
                b.method,
            )
            assert (a.info.solver, a.info.blocks) == (b.info.solver, b.info.blocks)
            assert _answer(child) == _answer(here)
            rc, rh = child.state.result, here.state.result
            assert rc is not None and rh is not None
            assert rc.threshold == rh.threshold and rc.metric == rh.metric == "chi2"
            np.testing.assert_array_equal(rc.r0, rh.r0)
            assert child.detector.pid is not None
            if step == 0:
                store.add(drive("late", "anomalous", 150.0, 30, rng))
    finally:
        child.stop()


def test_the_fitted_attributes_come_back_and_hyperparameters_go_out() -> None:
    kw = {**detector_kwargs(SETTINGS), "score": "regret"}  # no discretisation on this MDP
    det = ProcessDetector(**kw)
    rng = np.random.default_rng(3)
    P = rng.random((2, 3, 3))
    P /= P.sum(axis=2, keepdims=True)
    policies = rng.integers(0, 2, size=(6, 3))
    Q = rng.integers(0, 9, size=(6, 3, 2))  # samples per agent, state and action
    try:
        assert det.fit(P, policies, counts=Q) is det
        ref = JointIRLDetector(**kw).fit(P, policies, counts=Q)
        for name in (
            "scores_",
            "rewards_",
            "slack_",
            "r0_",
            "action_costs_",
            "block_of_",
            "regret_",
            "extended_rewards_",
        ):
            np.testing.assert_array_equal(getattr(det, name), getattr(ref, name), err_msg=name)
        for name in ("threshold_", "metric_", "score_scale_", "problem_", "distance_"):
            assert getattr(det, name) == getattr(ref, name), name
        assert det.solve_.status == "optimal" and det.gamma == ref.gamma
        pid = det.pid
        assert pid is not None  # below the API's CPU priority: the reads get a core first
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, mine + NICENESS)
        det.lam = 0.5  # reaches the child's detector at the next fit, same process
        ref.lam = 0.5
        det.fit(P, policies, counts=Q)
        ref.fit(P, policies, counts=Q)
        assert det.pid == pid
        np.testing.assert_array_equal(det.r0_, ref.r0_)
        assert det.solve_.objective == ref.solve_.objective
        # an exception of the fit: the same type and message, the child's traceback as its cause
        with pytest.raises(ValueError, match="policies: expected shape") as e:
            det.fit(P, policies[:, :2], counts=Q)
        assert isinstance(e.value.__cause__, RemoteTraceback)
        assert "validate_inputs" in str(e.value.__cause__)
        assert det.pid == pid  # the child lives on
    finally:
        det.close()
    assert det.pid is None and _gone(pid)


def test_a_solve_failed_in_the_child_keeps_the_last_answer_stale(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    worker = SolveWorker(store, SETTINGS)
    try:
        assert worker.run_once().status == "optimal"
        answer = worker.state.result
        worker.detector.time_limit_s = 1e-6  # a cold solve that stops before any usable point
        worker.detector.warm_start = False
        store.add(drive("late", "normal", 150.0, 30, rng))
        with pytest.raises(SolveFailedError) as e:  # as the fit raises it in-process
            worker.detector.fit(**_inputs(worker))
        assert e.value.solve.status == "time_limit" and worker.detector.solve_ == e.value.solve
        bad = worker.run_once()
        st = worker.state
        assert bad.status == "time_limit" and bad.message
        assert st.result is answer and st.stale and st.reason and "time_limit" in st.reason
    finally:
        worker.stop()


def _inputs(worker: SolveWorker) -> dict[str, Any]:
    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import TransitionModel, policies_of

    snap = worker.store.snapshot()
    P = TransitionModel(DEFAULT_PIPELINE, snap.D, snap.n_agents).P()
    policies, visited = policies_of(snap.Q)
    return {
        "P": P,
        "policies": policies,
        "visited": visited,
        "counts": snap.Q,
        "disc": worker.store.disc,
    }


def test_a_child_killed_between_solves_is_replaced_cold(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    worker = SolveWorker(store, SETTINGS)
    try:
        assert worker.run_once().status == "optimal"
        store.add(drive("late", "normal", 150.0, 30, rng))
        assert worker.run_once().warm_start
        pid = worker.detector.pid
        os.kill(pid, signal.SIGKILL)
        assert _gone(pid)  # dead before the next solve (a death racing the request fails it)
        # a window that changed (an unchanged one keeps its answer and fits nothing)
        store.add(drive("later", "normal", 300.0, 30, rng))
        again = worker.run_once()
        assert again.status == "optimal" and not again.warm_start  # a new child starts cold
        assert worker.detector.pid not in (None, pid) and not worker.state.stale
    finally:
        worker.stop()


def test_a_child_killed_during_a_solve_fails_that_solve_only(
    store: TrajectoryStore, rng: np.random.Generator
) -> None:
    worker = SolveWorker(store, SETTINGS)
    try:
        assert worker.run_once().status == "optimal"
        answer = worker.state.result
        pid = worker.detector.pid
        os.kill(pid, signal.SIGSTOP)  # the request cannot be read: the solve is in flight
        store.add(drive("late", "normal", 150.0, 30, rng))
        box: dict[str, Any] = {}
        th = threading.Thread(target=lambda: box.update(summary=worker.run_once()))
        th.start()
        time.sleep(0.5)
        assert th.is_alive()
        os.kill(pid, signal.SIGKILL)
        th.join(30.0)
        failed = box["summary"]
        assert failed.status == "error" and f"{FitProcessDied.__name__}: " in failed.message
        assert str(-signal.SIGKILL) in failed.message
        st = worker.state
        assert st.result is answer and st.stale and "solve error" in (st.reason or "")
        again = worker.run_once()  # the service recovers with a new child
        assert again.status == "optimal" and not worker.state.stale
        assert worker.detector.pid != pid and worker.state.result.agent("late") is not None
    finally:
        worker.stop()


def test_stop_ends_the_child_even_during_a_solve(
    store: TrajectoryStore, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="tas.service.solving.worker")
    worker = SolveWorker(store, Settings(scenario={"enabled": False}, solver={"period_s": 0.1}))
    worker.start()
    pid = worker.detector.pid
    assert pid is not None  # started with the loop, before the first solve
    deadline = time.monotonic() + 30.0
    while worker.state.result is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert worker.state.result is not None
    os.kill(pid, signal.SIGSTOP)  # a solve that would never end
    worker.store.add(drive("late", "normal", 150.0, 30, np.random.default_rng(1)))
    time.sleep(0.5)
    t0 = time.monotonic()
    assert worker.stop(timeout_s=30.0)
    assert time.monotonic() - t0 < 10.0 and _gone(pid) and worker.detector.pid is None
    # the fit that stop() cut short is not reported as a fault (no ERROR, no traceback)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_a_detector_given_is_fitted_in_process(store: TrajectoryStore) -> None:
    det = JointIRLDetector(**detector_kwargs(SETTINGS))
    worker = SolveWorker(store, SETTINGS, detector=det)
    assert worker.detector is det and worker.run_once().status == "optimal"
    assert worker.state.last_solve is not None
    assert worker.state.last_solve.iterations == det.solve_.iterations
