"""The scenario in a child process of its own, streaming batches of observations to the parent.

libsumo runs one simulation per process, is not thread-safe and holds the GIL while it steps, so
the service (and ``tas simulate``) run it in a child started with the ``spawn`` context. The
child pushes messages on a queue::

    ("batch", ([observation tuples], {agent_id: label}))  every ``batch_seconds`` of simulated
                                      time, with the labels of the vehicles new in it (those
                                      of a ``.sumocfg``'s run come from the types SUMO gives)
    ("done", SimulationStats)         at the normal end
    ("error", "Type: message\\n<traceback>")  when the scenario raised

The child is always shut down: ``close()`` (also on ``__exit__`` and at interpreter exit, the
child being a daemon) asks it to stop, then terminates and finally kills it; the child ignores
SIGINT (the parent decides), and it exits as soon as its parent process is gone (a watchdog
thread blocks on the parent's sentinel pipe). A child that dies without "done" raises
``ScenarioCrashed`` in the parent, naming the exit code or the child's exception.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import queue
import shutil
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from types import TracebackType
from typing import Any

from observations.record import Observation
from sumo_scenarios.batching import batches
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.drivers import labels, sample_drivers
from sumo_scenarios.simulation import SimulationStats  # libsumo is imported only when running
from sumo_scenarios.sumocfg import SumocfgConfig

AnyConfig = ScenarioConfig | SumocfgConfig

_POLL_S = 0.2  # how often a waiting parent checks that the child is alive [s]


class ScenarioCrashed(RuntimeError):
    """The scenario child process died or raised; the message names the cause."""


def die_with_parent() -> None:
    """Exit as soon as the parent process is gone, however it ended.

    A watchdog thread blocks on the parent's sentinel pipe, which closes when the parent
    process dies (even by SIGKILL). Not PR_SET_PDEATHSIG: that fires when the parent *thread*
    that started the child exits, which would kill a scenario started from a short-lived thread.
    """
    parent = mp.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()
        os._exit(3)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


class _StopSignal:
    """The parent's "stop" as the child sees it: the read end of a pipe the parent closes.

    Not a multiprocessing Event: a child killed (SIGKILL) while it waits on an Event leaves the
    Event's condition expecting a wake-up acknowledgement that never comes, and the parent's
    ``set()`` then blocks forever. Closing a pipe takes no lock the child could hold.
    """

    def __init__(self, reader: Connection) -> None:
        self._reader = reader

    def wait(self, timeout: float) -> bool:
        """True once stopped (waits up to ``timeout`` seconds for it)."""
        try:
            return bool(self._reader.poll(timeout))  # nothing is ever sent: readable means EOF
        except (EOFError, OSError):
            return True

    def is_set(self) -> bool:
        return self.wait(0.0)


def _put(q: Any, item: tuple[str, Any], stop: Any) -> bool:
    """Put on the bounded queue unless asked to stop; False when stopped."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.5)
            return True
        except queue.Full:
            continue
    return False


def _child_main(
    config: AnyConfig,
    batch_seconds: float,
    pace: float | None,
    q: Any,
    stop: Any,
    lanechange_output: str | None,
    work_dir: str,
) -> None:
    """Entry point of the child process (``stop``: the read end of the parent's stop pipe)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    stop = _StopSignal(stop)
    from sumo_scenarios.sumocfg_sim import open_simulation

    try:
        with open_simulation(config, lanechange_output=lanechange_output, work_dir=work_dir) as sim:
            wall0 = time.monotonic()
            samples = itertools.takewhile(lambda _: not stop.is_set(), sim.steps())
            for batch in batches(samples, batch_seconds, config.sample_period_s):
                if pace is not None:  # simulated seconds per wall-clock second
                    t_end = batch[-1].t + config.sample_period_s
                    if stop.wait(max(0.0, wall0 + t_end / pace - time.monotonic())):
                        return
                rows = [_as_tuple(o) for o in batch]
                if not _put(q, ("batch", (rows, sim.take_labels())), stop):
                    return
            if not stop.is_set():
                _put(q, ("done", sim.stats()), stop)
    except BaseException as exc:  # reported to the parent, never swallowed
        text = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
        _put(q, ("error", text), stop)
        raise SystemExit(1) from None


def _as_tuple(o: Observation) -> tuple[Any, ...]:
    return (
        o.agent_id,
        o.t,
        o.speed,
        o.lane,
        o.accel,
        o.leader_id,
        o.leader_speed,
        o.gap,
        o.x,
        o.y,
        o.pos,
    )


def check_stream(batch_seconds: float, pace: float | None) -> None:
    """``ScenarioProcess``'s checks of its stream arguments (also the service's settings check)."""
    if not batch_seconds > 0:
        raise ValueError(f"batch_seconds must be > 0, got {batch_seconds}")
    if pace is not None and not pace > 0:
        raise ValueError(f"pace must be None or > 0, got {pace}")


class ScenarioProcess:
    """A running scenario child. Iterate for batches ``list[Observation]``; context manager.

    ``batch_seconds``: simulated seconds per batch. ``pace``: simulated seconds per wall-clock
    second (e.g. 1.0 for real time); None runs as fast as possible. ``max_batches``: size of the
    queue; a consumer that falls that far behind makes the child wait. ``lanechange_output``:
    a file for SUMO's own lane-change log (for verification).
    """

    def __init__(
        self,
        config: AnyConfig,
        batch_seconds: float = 10.0,
        *,
        pace: float | None = None,
        max_batches: int = 256,
        lanechange_output: str | None = None,
    ) -> None:
        check_stream(batch_seconds, pace)
        self.config = config
        # the ring's labels are known from the start; a .sumocfg's arrive with the batches
        self._labels = labels(sample_drivers(config)) if isinstance(config, ScenarioConfig) else {}
        self._stats: SimulationStats | None = None
        self._finished = False
        self._closed = False
        # the child's files live here, and the parent removes them even when the child was killed
        self._work_dir = tempfile.mkdtemp(prefix="tas-scenario-")
        ctx = mp.get_context("spawn")
        self._queue: Any = ctx.Queue(maxsize=max_batches)
        stop_reader, self._stop = ctx.Pipe(duplex=False)  # closing _stop tells the child to stop
        self._proc: BaseProcess = ctx.Process(
            target=_child_main,
            args=(
                config,
                batch_seconds,
                pace,
                self._queue,
                stop_reader,
                lanechange_output,
                self._work_dir,
            ),
            name=f"tas-scenario-seed{config.seed}",
            daemon=True,
        )
        try:
            self._proc.start()
        except BaseException:
            self._stop.close()
            shutil.rmtree(self._work_dir, ignore_errors=True)
            raise
        finally:
            stop_reader.close()  # the child has its own copy

    @property
    def work_dir(self) -> str:
        """The child's temporary directory (removed by ``close()``)."""
        return self._work_dir

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def finished(self) -> bool:
        """True once the child reported its normal end."""
        return self._finished

    def labels(self) -> dict[str, bool]:
        """Ground truth agent_id -> anomalous (evaluation only): the ring's every driver from
        the start; a ``.sumocfg``'s vehicles observed so far (none without a vType pattern)."""
        return dict(self._labels)

    def stats(self) -> SimulationStats | None:
        """The child's counters once finished, else None."""
        return self._stats

    def get(self, timeout: float | None = None) -> list[Observation] | None:
        """The next batch; None when the run has finished. Raises TimeoutError after ``timeout``
        seconds without a batch and ScenarioCrashed when the child died or raised."""
        if self._finished:
            return None
        if self._closed:
            raise ScenarioCrashed("scenario process was closed before the run finished")
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = (
                _POLL_S if deadline is None else min(_POLL_S, max(0.0, deadline - time.monotonic()))
            )
            try:
                kind, payload = self._queue.get(timeout=wait)
            except queue.Empty:
                if not self._proc.is_alive():
                    return self._handle(*self._late_message_or_crash())
                if deadline is not None and time.monotonic() >= deadline:
                    raise TimeoutError(
                        f"no observations from the scenario within {timeout} s"
                    ) from None
                continue
            return self._handle(kind, payload)

    def _handle(self, kind: str, payload: Any) -> list[Observation] | None:
        if kind == "batch":
            rows, fresh = payload
            self._labels.update(fresh)
            return [Observation(*row) for row in rows]
        if kind == "done":
            self._stats, self._finished = payload, True
            self._proc.join(timeout=5.0)
            return None
        self.close()
        raise ScenarioCrashed(f"scenario process raised {payload}")

    def _late_message_or_crash(self) -> tuple[str, Any]:
        """After the child exited: a message still in the pipe, else raise ScenarioCrashed."""
        try:
            item: tuple[str, Any] = self._queue.get(timeout=0.5)
            return item
        except queue.Empty:
            code = self._proc.exitcode
            self.close()
            raise ScenarioCrashed(
                f"scenario process (pid {self._proc.pid}) died with exit code {code}"
                + (f" (signal {-code})" if code is not None and code < 0 else "")
                + " without reporting an error"
            ) from None

    def __iter__(self) -> Iterator[list[Observation]]:
        while True:
            batch = self.get()
            if batch is None:
                return
            yield batch

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child (politely, then terminate, then kill); safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        self._stop.close()  # never blocks, even when the child was killed
        deadline = time.monotonic() + timeout
        while self._proc.is_alive() and time.monotonic() < deadline:
            self._drain()
            self._proc.join(timeout=0.1)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)
        self._drain()
        self._queue.close()
        self._queue.join_thread()
        shutil.rmtree(self._work_dir, ignore_errors=True)

    def _drain(self) -> None:
        try:
            while True:
                self._queue.get_nowait()
        except (queue.Empty, OSError, ValueError):
            pass

    def __enter__(self) -> ScenarioProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
