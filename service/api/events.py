"""Server-sent events for the live page: one broker task, a bounded queue per client.

The broker watches the worker's published ``WorkerState`` (a new object after every solve, so an
identity check every ``poll_s`` is enough: the worker needs no hook) and the store's newest
positions, builds each payload once (in a thread: never on the event loop) and puts the encoded
bytes on every subscriber's queue. A queue holds at most ``queue_size`` events and drops its
oldest when full, so a slow client loses old events and never slows the broker, the worker or
another client. Events (``docs/service.md``, "The live page"):

``road``       once per connection: the lanes of the embedded scenario's network (centre lines in
               the plane of the observations' x, y) or no lanes for an external stream
``solve``      after every solve: summary, threshold, R_0 with the state grid's axes, the agents
               (score, flag, history; the explanation of each flagged one) and the timeline
``positions``  every ``period_s``: each agent's newest position with its current score and flag

A connection gets the road, the last solve and the last positions at once, then live events,
through ``sse_starlette.EventSourceResponse`` (``service.api.app``): it sends the heartbeat
comments and ends the stream when the client goes away or uvicorn is asked to exit. The
payloads themselves are built by ``service.api.event_payloads``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

from service.api.event_payloads import (
    TIMELINE,
    encode,
    positions_payload,
    solve_payload,
    timeline_entry,
)
from service.ingest.window_counts import AgentPosition
from service.solving.results import DetectionResult, WorkerState

log = logging.getLogger("tas.service.events")


class Subscriber:
    """One client's queue: at most ``size`` events, the oldest dropped when full."""

    def __init__(self, size: int) -> None:
        self._items: deque[bytes] = deque(maxlen=size)
        self._ready = asyncio.Event()
        self.dropped = 0

    def put(self, item: bytes) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)
        self._ready.set()

    async def get(self, timeout_s: float) -> bytes | None:
        """The next event, or None after ``timeout_s`` without one."""
        if not self._items:
            self._ready.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._ready.wait(), timeout_s)
        return self._items.popleft() if self._items else None


@dataclass
class BrokerStats:
    solve_events: int = 0
    position_events: int = 0
    dropped: int = 0  # events dropped from full client queues
    last_solve_bytes: int = 0
    last_positions_bytes: int = 0


class EventBroker:
    """Builds the page's events and fans them out (one asyncio task; ``start``/``stop``)."""

    def __init__(
        self,
        state: Callable[[], WorkerState],
        positions: Callable[[], list[AgentPosition]],
        grid: dict[str, Any],
        road: dict[str, Any],
        *,
        period_s: float = 1.0,
        poll_s: float = 0.25,
        queue_size: int = 16,
    ) -> None:
        self._state, self._positions = state, positions
        self.grid = grid
        self.period_s, self.poll_s, self.queue_size = period_s, poll_s, queue_size
        self._road = encode("road", road)
        self._subs: set[Subscriber] = set()
        self._seen: WorkerState | None = None
        self._timeline: deque[dict[str, Any]] = deque(maxlen=TIMELINE)
        self._last_solve: bytes | None = None
        self._last_positions: bytes | None = None
        self._next_positions = 0.0
        self._ids = 0
        self._task: asyncio.Task[None] | None = None
        self.stats = BrokerStats()

    @property
    def subscribers(self) -> int:
        return len(self._subs)

    def subscribe(self) -> Subscriber:
        """A new client's queue, holding the road, the last solve and the last positions."""
        sub = Subscriber(self.queue_size)
        for item in (self._road, self._last_solve, self._last_positions):
            if item is not None:
                sub.put(item)
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self._subs.discard(sub)

    def _publish(self, item: bytes) -> None:
        for sub in self._subs:
            before = sub.dropped
            sub.put(item)
            self.stats.dropped += sub.dropped - before

    def _id(self) -> int:
        self._ids += 1
        return self._ids

    async def step(self) -> None:
        """Publish a solve event if the worker published since, positions if they are due."""
        st = self._state()
        if st is not self._seen:
            self._seen = st
            self._timeline.append(timeline_entry(st, time.time()))
            timeline, event_id = tuple(self._timeline), self._id()
            self._last_solve = await asyncio.to_thread(
                lambda: encode("solve", solve_payload(st, self.grid, timeline), event_id)
            )
            self.stats.solve_events += 1
            self.stats.last_solve_bytes = len(self._last_solve)
            self._publish(self._last_solve)
        now = time.monotonic()
        if now >= self._next_positions:
            self._next_positions = now + self.period_s
            res = st.result
            # the store's lock and the JSON in a thread: never on the event loop
            item = await asyncio.to_thread(self._positions_event, res)
            if item is not None:
                self._last_positions = item
                self.stats.position_events += 1
                self.stats.last_positions_bytes = len(item)
                self._publish(item)

    def _positions_event(self, res: DetectionResult | None) -> bytes | None:
        pos = self._positions()
        if not pos and self._last_positions is None:
            return None  # a stream without positions: no event at all
        return encode("positions", positions_payload(pos, res), self._id())

    async def _run(self) -> None:
        while True:
            try:
                await self.step()
            except Exception:  # a failed payload must not end the page's updates
                log.exception("building an event failed")
            await asyncio.sleep(self.poll_s)

    def start(self) -> None:
        """Run the broker on the running event loop."""
        self._task = asyncio.get_running_loop().create_task(self._run(), name="tas-events")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def stream(broker: EventBroker, *, max_s: float = 60.0) -> AsyncIterator[bytes]:
    """One client's events, the body of an ``sse_starlette.EventSourceResponse`` (which sends the
    heartbeat comments and ends the stream when the client goes away or uvicorn is asked to
    exit). It ends by itself after ``max_s``: the browser reconnects after ``retry`` ms and gets
    the current state at once."""
    sub = broker.subscribe()
    try:
        yield b"retry: 1000\n\n"
        deadline = time.monotonic() + max_s
        while (left_s := deadline - time.monotonic()) > 0:
            item = await sub.get(left_s)
            if item is not None:
                yield item
    finally:
        broker.unsubscribe(sub)
