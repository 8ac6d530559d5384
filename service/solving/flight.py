"""Single flight: one run of a function shared by every request that arrives while it runs."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Generic, TypeVar

T = TypeVar("T")
log = logging.getLogger("tas.service.flight")


class SingleFlight(Generic[T]):
    """``request()`` runs ``fn`` in a thread of its own, or joins the run in progress.

    The first request starts the run (never in the server's threadpool, so waiting requests
    hold no thread and reads are never queued behind it); later ones get the same future until
    it is done; a request after that starts a new run. The future cannot be cancelled: one
    client giving up stops nobody's run.
    """

    def __init__(self, fn: Callable[[], T], name: str) -> None:
        self._fn = fn
        self._name = name
        self._flight: Future[T] | None = None  # the run in progress
        self._lock = threading.Lock()
        self.thread: threading.Thread | None = None  # the latest run's thread

    def request(self) -> tuple[Future[T], bool]:
        """The future of the run in progress or of a new one; True when it joined one."""
        with self._lock:
            fut = self._flight
            if fut is not None:
                return fut, True
            fut = self._flight = Future()
            fut.set_running_or_notify_cancel()
            th = threading.Thread(target=self._fly, args=(fut,), name=self._name, daemon=True)
            self.thread = th
            th.start()
        return fut, False

    def _fly(self, fut: Future[T]) -> None:
        try:
            value = self._fn()
        except BaseException as e:  # the function turns its failures into values: this is a bug
            log.exception("%s raised", self._name)
            with self._lock:
                self._flight = None
            fut.set_exception(e)
            return
        with self._lock:  # done: the next request starts a new run
            self._flight = None
        fut.set_result(value)
