"""The detector's fit in a persistent child process, so that a solve holds none of the API's GIL.

A solve in a thread of the API process holds the GIL in the short highspy calls and the numpy
work of the decomposition, and every read that arrives meanwhile waits (measured: p99 150-160 ms
during a solve against 8-10 ms idle, README "Performance at scale"). ``ProcessDetector`` has the
interface the worker uses of ``solver.JointIRLDetector`` and runs its ``fit`` in one child
process (``spawn``: the API process has threads) that keeps one ``JointIRLDetector`` for its
lifetime, so the warm-start state (the HiGHS session's basis, the decomposition's cuts and bases)
carries over between solves as it does in-process. ``call(fn, ...)`` runs any other function of
the fitted detector there too (the worker's explanations: ``detection.explain.explain_agents``,
a tenth of a second of Python at 1500 drivers that would compete with the reads for the GIL). The
protocol, one pipe, one request at a time::

    parent -> child   (hyperparameters, fn, args, kwargs)     fn(detector, *args, **kwargs)
                      None                                    exit
    child -> parent   ("ok", fitted, value)                   fitted: the public ``*_`` state
                      ("failed", fitted, message, SolveInfo)  SolveFailedError
                      ("raised", fitted, exception, tb)       any other exception of fn

After each answer the fitted attributes (every public attribute and property of the child's
detector whose name ends in ``_``: ``scores_``, ``r0_``, ``solve_``, ``metric_``, ...) are
copied onto the ``ProcessDetector``, so that code written against the detector reads them
unchanged. A ``SolveFailedError`` of the child is raised in the parent with its ``solve``; any
other exception as itself when it pickles (else a RuntimeError naming it), with the child's
traceback as its cause. A child that dies (killed, crashed) fails the call in flight with
``FitProcessDied``; the next call starts a new child, which starts cold (so does a call that
finds the child dead: its request goes to a new one).

With ``cluster`` (``TAS_SOLVER__RAY_ADDRESS``) the child joins that Ray cluster at start
(``service.solving.cluster.connect``) and its detector decomposes on it; a join that fails is the
answer to the first request (the service's start), and a cluster lost during a fit makes
``_fit`` fit again in-process, for good, with the reason in ``cluster_lost_``.

The child runs at a lower CPU priority than the API (``NICENESS``), ignores SIGINT (the parent
decides when it ends: ``close()``) and exits as soon as its parent process is gone, as the
scenario's child does (``sumo_scenarios.process``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import threading
import traceback
import weakref
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any, TypeVar

from sumo_scenarios.process import die_with_parent

T = TypeVar("T")
SHUTDOWN_S = 2.0  # how long an ending child gets before it is terminated, then killed [s]
# the child's CPU priority below the API process's (os.nice): the solve is background work and
# may use every core, and a request that waits for a core waits as long as one waiting for
# the GIL (bench_reads, 2 cores: at nice 0 the requests sent as a solve begins take 30-90 ms)
NICENESS = 10


class FitProcessDied(RuntimeError):
    """The fit's child process died before it answered; the message names its exit code."""


class RemoteTraceback(Exception):
    """The child's traceback, attached as the cause of an exception re-raised in the parent."""

    def __init__(self, tb: str) -> None:
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return f"\n(in the fit process)\n{self.tb}"


def fitted_attributes(det: Any) -> dict[str, Any]:
    """The fitted state of an estimator: its public attributes and properties ending in ``_``
    (those not set yet are left out)."""
    out = {k: v for k, v in vars(det).items() if k.endswith("_") and not k.startswith("_")}
    for name in dir(type(det)):
        if name.endswith("_") and not name.startswith("_"):
            if isinstance(getattr(type(det), name), property):
                try:
                    out[name] = getattr(det, name)
                except AttributeError:  # a property of attributes no fit has set yet
                    pass
    return out


def _portable(e: BaseException) -> BaseException:
    """``e`` itself when it survives pickling, else a RuntimeError with its name and message."""
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:
        return RuntimeError(f"{type(e).__name__}: {e}")
    return e


def _fit(det: Any, *args: Any, **kwargs: Any) -> None:
    """``det.fit`` as a call of the child (its value, the detector, stays there). A fit whose
    Ray cluster is lost is made again in this process, and so is every later one: the lost
    cluster's message stays in ``cluster_lost_`` (the service's /healthz reports it)."""
    from service.solving.cluster import is_cluster_lost

    try:
        det.fit(*args, **kwargs)
    except Exception as e:
        if not is_cluster_lost(e):
            raise
        det.placement = None
        det.cluster_lost_ = f"{e}; solving in-process"
        det.fit(*args, **kwargs)


def cluster_of(det: Any) -> dict[str, Any] | None:
    """The cluster the child's detector solves on (``service.solving.cluster.describe``), or
    None."""
    from service.solving.cluster import describe

    placement = getattr(det, "placement", None)
    address = getattr(det, "cluster_address_", "")
    return None if placement is None else describe(placement, address)


def _join(det: Any, address: str | None) -> BaseException | None:
    """Put the cluster at ``address`` under ``det`` (None: none asked); the error, if any."""
    if address is None:
        return None
    from service.solving.cluster import ClusterError, connect

    try:
        det.placement = connect(address)
    except ClusterError as e:
        det.cluster_lost_ = f"{e}; solving in-process"
        return e
    det.cluster_address_ = address
    return None


def _child_main(conn: Connection, params: dict[str, Any], cluster: str | None = None) -> None:
    """The child: one detector, and every request a function applied to it, until EOF or None.
    With ``cluster`` it joins that Ray cluster first; when that fails, the first request
    raises the error and the detector solves in-process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group; the parent decides
    die_with_parent()
    os.nice(NICENESS)
    from solver import JointIRLDetector, SolveFailedError

    det = JointIRLDetector(**params)
    failed = _join(det, cluster)
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        if failed is not None:
            conn.send(("raised", fitted_attributes(det), _portable(failed), str(failed)))
            failed = None
            continue
        hyper, fn, args, kwargs = msg
        for k, v in hyper.items():
            setattr(det, k, v)
        reply: tuple[Any, ...]
        try:
            value = fn(det, *args, **kwargs)
        except SolveFailedError as e:
            reply = ("failed", fitted_attributes(det), str(e), e.solve)
        except Exception as e:
            reply = ("raised", fitted_attributes(det), _portable(e), traceback.format_exc())
        else:
            reply = ("ok", fitted_attributes(det), value)
        try:
            conn.send(reply)
        except OSError:  # the parent is gone
            return


class _Child:
    """One running child process and the parent's end of its pipe."""

    def __init__(self, params: dict[str, Any], cluster: str | None = None) -> None:
        ctx = mp.get_context("spawn")
        self.conn, theirs = ctx.Pipe()
        self.proc: BaseProcess = ctx.Process(
            target=_child_main, args=(theirs, params, cluster), name="tas-fit", daemon=True
        )
        self.proc.start()
        theirs.close()  # only the child holds its end: its death reads as EOF here

    def end(self) -> int | None:
        """Ask the child to exit (EOF on its pipe), terminate then kill it if it does not;
        its exit code. Safe to call more than once."""
        self.conn.close()
        self.proc.join(SHUTDOWN_S if self.proc.is_alive() else 0.0)
        for stop in (self.proc.terminate, self.proc.kill):
            if self.proc.is_alive():
                stop()
                self.proc.join(SHUTDOWN_S)
        return self.proc.exitcode


class ProcessDetector:
    """``solver.JointIRLDetector(**params)`` whose ``fit`` runs in a persistent child process
    (with ``cluster``, a Ray address: its decomposition on that cluster,
    ``service.solving.cluster``).

    The hyperparameters are attributes, as on the detector, sent with every fit (setting one
    here changes the child's detector from the next fit on); the fitted attributes are copied
    here after each fit (module docstring). One fit at a time; ``close()`` ends the child (a
    fit in flight then raises ``FitProcessDied``); a fit after that starts a new child.
    """

    def __init__(self, cluster: str | None = None, **params: Any) -> None:
        self.cluster = cluster  # a Ray address (service.solving.cluster) the child solves on
        self._params = tuple(params)
        for k, v in params.items():
            setattr(self, k, v)
        self._lock = threading.Lock()  # one fit at a time on the one pipe
        self._child: _Child | None = None
        self._finalizer: weakref.finalize[Any, Any] | None = None

    @property
    def pid(self) -> int | None:
        """Process id of the running child; None before the first fit and after ``close()``."""
        child = self._child
        return None if child is None else child.proc.pid

    def start(self) -> None:
        """Start the child now (else the first fit does), so that it is ready when needed."""
        with self._lock:
            self._running()

    def _running(self) -> _Child:
        child = self._child
        if child is not None and not child.proc.is_alive():  # died between fits: start afresh
            self._discard()
            child = None
        if child is None:
            params = {k: getattr(self, k) for k in self._params}
            # a child after one that lost its cluster solves in-process from the start
            cluster = None if getattr(self, "cluster_lost_", None) else self.cluster
            child = self._child = _Child(params, cluster)
            self._finalizer = weakref.finalize(self, child.end)
        return child

    def _discard(self) -> int | None:
        child, self._child = self._child, None
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        return None if child is None else child.end()

    def fit(self, P: Any, policies: Any, visited: Any = None, **kwargs: Any) -> ProcessDetector:
        """``JointIRLDetector.fit`` with the same arguments, in the child; returns self."""
        self.call(_fit, P, policies, visited, **kwargs)
        return self

    def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """``fn(detector, *args, **kwargs)`` in the child, on its detector; its value. ``fn``
        must be importable by name (a module-level function), arguments and value picklable."""
        from solver import SolveFailedError

        hyper = {k: getattr(self, k) for k in self._params}
        with self._lock:
            child = self._running()
            try:
                try:
                    child.conn.send((hyper, fn, args, kwargs))
                except OSError:  # it died before this request (no reader): a new one takes it
                    self._discard()
                    child = self._running()
                    child.conn.send((hyper, fn, args, kwargs))
                reply = child.conn.recv()
            except (EOFError, OSError):
                code = self._discard()
                raise FitProcessDied(
                    f"the fit process {child.proc.pid} died during {fn.__name__} (exit code "
                    f"{code}); the next fit starts a new one, cold"
                ) from None
        kind, fitted = reply[0], reply[1]
        self.__dict__.update(fitted)
        if kind == "failed":
            raise SolveFailedError(reply[2], reply[3])
        if kind == "raised":
            raise reply[2] from RemoteTraceback(reply[3])
        value: T = reply[2]
        return value

    def close(self) -> None:
        """End the child: at once when idle; during a fit by terminating it (killing it when
        that takes longer than ``SHUTDOWN_S``): the fit then raises ``FitProcessDied`` and
        discards it. Safe to call more than once."""
        if self._lock.acquire(blocking=False):
            try:
                self._discard()
            finally:
                self._lock.release()
            return
        child = self._child
        if child is None:
            return
        for stop in (child.proc.terminate, child.proc.kill):
            stop()
            if wait([child.proc.sentinel], SHUTDOWN_S):  # the fit's thread reaps it
                return
