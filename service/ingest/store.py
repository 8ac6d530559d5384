"""The windowed trajectory store: the last W seconds of every agent, with counts kept incrementally.

Per agent the store keeps its time-ordered samples with ``t >= now - W``, where *now* is the
newest sample time seen (simulation time), in ``service.ingest.window_counts.WindowCounts``: the
transition counts ``D`` (n, m, n) and every agent's action counts ``Q_i`` (n, m) are kept as the
samples arrive and leave, and always equal a recount of the window from scratch, so a solve
never rescans history.

A batch is validated entirely before anything is applied: a bad item raises ``BatchError`` naming
its index and field and leaves the store untouched. One lock serialises writers and snapshots, so
readers only ever see whole batches.

*The stream's clock* is the newest accepted sample time (``window_end``); only accepted data moves
it. With ``max_skew_s`` set, ``service.ingest.clock.ClockRule`` decides whether a batch may move
it: a sample more than ``max_skew_s`` ahead of the clock, or the first into an empty store, needs
``clock_quorum`` distinct agents near its time, so one stray ``t`` can neither evict the window
nor start it, and a stream that resumes after a gap is accepted.

With a ``journal`` (``service.ingest.persist.ObservationLog``) every valid batch is committed to it
under the lock, before it is applied, so the journal holds exactly the accepted batches in the
order the store applied them; ``restore`` replays them at start. A batch refused for the clock
is committed to it as evidence (the rule's only other state), so a restart decides alike.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from observations.record import Observation
from service.ingest.batches import BatchError, ClockRefusals, Journal, validate_batch
from service.ingest.clock import DEFAULT_QUORUM, ClockRule, Evidence, stream_gap
from service.ingest.window_counts import AgentPosition, WindowCounts
from solver.discretize import Discretization

IntArray = NDArray[np.int64]
log = logging.getLogger("tas.service.store")


@dataclass(frozen=True)
class StoreSnapshot:
    """An immutable, consistent view of the window. Arrays are read-only copies."""

    version: int  # increases with every applied batch
    window_start: float | None  # [s] oldest sample time in the window; None when empty
    window_end: float | None  # [s] newest sample time seen ("now")
    end_arrived: float | None  # time.monotonic() when window_end last advanced (wall clock)
    D: IntArray  # (n, m, n) transition counts D[s, a, s2]
    agent_ids: tuple[str, ...]  # (N,)
    Q: IntArray  # (N, n, m) per-agent action counts Q_i[s, a]
    samples: IntArray  # (N,) samples of each agent in the window
    last_t: NDArray[np.float64]  # (N,) newest sample time of each agent [s]
    first_t: NDArray[np.float64]  # (N,) oldest sample time of each agent in the window [s]
    n_samples: int
    n_transitions: int
    accepted_total: int  # samples accepted since start (monotone; for the ingest rate)
    # (from, to) [s]: the latest hole longer than max_skew_s the clock jumped over; None: none
    last_gap: tuple[float, float] | None = None
    # wall clock (UTC) when the copy was taken: every batch accepted before is in it
    taken_at: dt.datetime | None = None

    @property
    def n_agents(self) -> int:
        return len(self.agent_ids)


class TrajectoryStore:
    """Windowed per-agent samples with incrementally maintained D and Q_i (thread-safe)."""

    def __init__(
        self,
        discretization: Discretization,
        window_s: float,
        *,
        max_agents: int = 1_000_000,
        max_agent_samples: int = 1_000_000,
        max_skew_s: float | None = None,
        clock_quorum: int = DEFAULT_QUORUM,
        journal: Journal | None = None,
    ) -> None:
        if not window_s > 0:
            raise ValueError("window_s must be > 0")
        self.disc = discretization
        self.window_s = float(window_s)
        self.max_skew_s = max_skew_s  # None: any t ahead of the clock is accepted
        self.clock = None if max_skew_s is None else ClockRule(max_skew_s, clock_quorum)
        self.clock_refusals = ClockRefusals()
        self.journal = journal
        self._n = discretization.n_states
        self._m = discretization.n_actions
        self._counts = WindowCounts(discretization, max_agents, max_agent_samples)
        self._tracks = self._counts.tracks  # the same dict, read under the lock
        self._now: float | None = None
        self._now_arrived: float | None = None  # time.monotonic() when _now last advanced
        self._last_gap: tuple[float, float] | None = None  # StoreSnapshot.last_gap
        self._version = 0
        self._accepted_total = 0
        self._lock = threading.Lock()

    @property
    def dropped_samples(self) -> int:
        """Samples dropped by the per-agent cap since start."""
        return self._counts.dropped_samples

    @property
    def dropped_agents(self) -> int:
        """Agents dropped by the agent cap since start."""
        return self._counts.dropped_agents

    # ---- writing -------------------------------------------------------------------------------

    def add_dicts(self, items: Sequence[Any]) -> int:
        """Validate and store a batch of JSON objects; returns how many were accepted."""
        return self.add(validate_batch(items))

    def add(self, batch: Sequence[Observation], *, vouched: bool = False) -> int:
        """Store a batch all-or-nothing; raises ``BatchError`` when a sample goes back in time or
        the clock rule refuses it, and the journal's error when it cannot commit. ``vouched``:
        the embedded scenario's batches, whose jumps need no quorum."""
        return self._add(batch, replay=False, vouched=vouched)

    def restore(
        self, batches: Iterable[Sequence[Observation]], evidence: Iterable[Evidence] = ()
    ) -> tuple[int, int]:
        """Replay journaled batches (oldest first) through the same checks and discretisation,
        without the skew bound and without journaling them again. Returns (samples, batches
        skipped); a batch that fails the time checks is skipped with a warning. ``evidence``:
        the journal's batches refused for the clock since the last accepted one."""
        n = skipped = 0
        for batch in batches:
            try:
                n += self._add(batch, replay=True)
            except BatchError as e:
                skipped += 1
                log.warning("skipped a stored batch on replay: %s", e)
        if self.clock is not None:
            with self._lock:
                self.clock.restore(evidence)
        return n, skipped

    def _add(self, batch: Sequence[Observation], *, replay: bool, vouched: bool = False) -> int:
        if not batch:
            return 0
        nan = math.nan  # the None test inline: no function call per sample
        speed = np.array([o.speed for o in batch], dtype=np.float64)
        lead = np.array(
            [nan if o.leader_speed is None else o.leader_speed for o in batch], np.float64
        )
        gap = np.array([nan if o.gap is None else o.gap for o in batch], dtype=np.float64)
        states = self.disc.states(speed, lead, gap)
        t = np.array([o.t for o in batch], dtype=np.float64)
        with self._lock:
            self._check_times(batch)
            if not replay:
                self._check_clock(batch, t, vouched)
                if self.journal is not None:
                    self.journal.append(batch)  # committed before anything is applied
                if self.clock is not None:
                    self.clock.accepted()
            if self.max_skew_s is not None:
                hole = stream_gap(self._now, t, self.max_skew_s)
                self._last_gap = hole if hole is not None else self._last_gap
            self._counts.append(batch, states)
            now = max(self._now if self._now is not None else -math.inf, float(t.max()))
            if self._now is None or now > self._now:
                self._now_arrived = time.monotonic()
            self._now = now
            self._counts.evict(self._now - self.window_s)
            self._version += 1
            if not replay:
                self._accepted_total += len(batch)
        return len(batch)

    def _check_clock(
        self, batch: Sequence[Observation], t: NDArray[np.float64], vouched: bool
    ) -> None:
        """``BatchError`` (reason ``clock``) when the clock rule refuses the batch; the batch is
        then kept as evidence, committed to the journal first (so a restart decides alike)."""
        if self.clock is None:
            return
        refused = self.clock.check(self._now, t, [o.agent_id for o in batch], vouched=vouched)
        if refused is None:
            return
        evidence = Evidence(tuple(o.agent_id for o in batch), t)
        if self.journal is not None:
            self.journal.append_refusal(evidence)
        self.clock.refused(evidence)
        c = self.clock_refusals
        self.clock_refusals = ClockRefusals(c.count + 1, time.monotonic(), refused.message)
        raise BatchError(refused.index, "t", refused.message, "clock")

    def _check_times(self, batch: Sequence[Observation]) -> None:
        last: dict[str, float] = {}
        for i, o in enumerate(batch):
            prev = last.get(o.agent_id)
            if prev is None and o.agent_id in self._tracks:
                prev = self._tracks[o.agent_id].t[-1]
            if prev is not None and not o.t > prev:
                raise BatchError(
                    i,
                    "t",
                    f"{o.t:g} is not after the previous sample ({prev:g}) of {o.agent_id!r}",
                    "time_order",
                )
            last[o.agent_id] = o.t

    # ---- reading -------------------------------------------------------------------------------

    def snapshot(self) -> StoreSnapshot:
        """A consistent copy of the counts (O(N n m), no history scan)."""
        with self._lock:
            ids = tuple(self._tracks)
            tracks = [self._tracks[k] for k in ids]
            Q = (
                np.stack([tr.Q for tr in tracks])
                if tracks
                else np.zeros((0, self._n, self._m), np.int64)
            )
            samples = np.array([len(tr.t) for tr in tracks], dtype=np.int64)
            last_t = np.array([tr.t[-1] for tr in tracks], dtype=np.float64)
            first_t = np.array([tr.t[0] for tr in tracks], dtype=np.float64)
            start = min((tr.t[0] for tr in tracks), default=None)
            snap = StoreSnapshot(
                version=self._version,
                window_start=start,
                window_end=self._now,
                end_arrived=self._now_arrived,
                D=self._counts.D.reshape(self._n, self._m, self._n).copy(),
                agent_ids=ids,
                Q=Q,
                samples=samples,
                last_t=last_t,
                first_t=first_t,
                n_samples=self._counts.n_samples,
                n_transitions=self._counts.n_transitions,
                accepted_total=self._accepted_total,
                last_gap=self._last_gap,
                taken_at=dt.datetime.now(dt.UTC),
            )
        for arr in (snap.D, snap.Q, snap.samples, snap.last_t, snap.first_t):
            arr.setflags(write=False)
        return snap

    def snapshot_clock(self) -> float | None:
        """The stream's clock [s] (None before the first accepted sample), without a copy."""
        with self._lock:
            return self._now

    def positions(self) -> list[AgentPosition]:
        """Every agent in the window whose stream carries positions: its newest position (O(N))."""
        with self._lock:
            items = [(k, tr.where) for k, tr in self._tracks.items() if tr.where is not None]
        return [AgentPosition(k, *w) for k, w in items if w is not None]

    def agent_samples(self, agent_id: str) -> list[tuple[float, int, int, float, float]]:
        """The window's samples (t, state, lane, speed, accel) of one agent, oldest first."""
        with self._lock:
            tr = self._tracks.get(agent_id)
            if tr is None:
                return []
            return list(zip(tr.t, tr.state, tr.lane, tr.speed, tr.accel, strict=True))
