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

A batch may name its producer (``source``): its agents are then keyed by producer, run and id,
and a producer whose clock goes back opens a new run (``service.ingest.producers``); batches
without a name are one unnamed stream, keyed by ``agent_id`` as sent.

With a ``journal`` (``service.ingest.persist.ObservationLog``) every valid batch is committed to it
under the lock, before it is applied, so the journal holds exactly the accepted batches in the
order the store applied them (agents keyed, times placed), and the run a batch opens in the same
transaction; ``restore`` replays them at start. A batch refused for the clock is committed to it
as evidence (the rule's only other state), so a restart decides alike.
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
from service.ingest.producers import ProducerRun, Window, check_unnamed, keyed, plan, split_key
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
        self.quorum = int(clock_quorum)  # also the agents going back that make a producer restart
        self._producers: dict[str, ProducerRun] = {}  # every producer's current run
        self._agent_run: dict[str, tuple[str, int]] = {}  # a named agent -> (producer, run)
        self._run_agents: dict[tuple[str, int], int] = {}  # (producer, run) -> agents in window
        self.accepted_wall_s: float | None = None  # time.monotonic() of the latest acceptance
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

    def add_dicts(self, items: Sequence[Any], source: str | None = None) -> int:
        """Validate and store a batch of JSON objects (of producer ``source``, None: the unnamed
        stream); returns how many were accepted."""
        return self.add(validate_batch(items), source=source)

    def add(
        self,
        batch: Sequence[Observation],
        *,
        source: str | None = None,
        vouched: bool = False,
        fresh: bool = False,
    ) -> int:
        """Store a batch all-or-nothing; raises ``BatchError`` when a sample goes back in time or
        the clock rule refuses it, and the journal's error when it cannot commit. ``source``:
        the producer's name (None: the unnamed stream). ``vouched``: the embedded scenario's
        batches, whose jumps need no quorum; ``fresh``: the batch opens the producer's next
        run (the embedded scenario's first batch of a simulation)."""
        if source is None and batch:
            check_unnamed(batch)
        return self._add(batch, replay=False, source=source, vouched=vouched, fresh=fresh)

    def restore(
        self,
        batches: Iterable[Sequence[Observation]],
        evidence: Iterable[Evidence] = (),
        producers: Iterable[ProducerRun] = (),
    ) -> tuple[int, int]:
        """Replay journaled batches (oldest first) through the same checks and discretisation,
        without the skew bound and without journaling them again. Returns (samples, batches
        skipped); a batch that fails the time checks is skipped with a warning. ``evidence``:
        the journal's batches refused for the clock since the last accepted one; ``producers``:
        every producer's current run."""
        with self._lock:
            self._producers.update((r.source, r) for r in producers)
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

    def _add(
        self,
        sent: Sequence[Observation],
        *,
        replay: bool,
        source: str | None = None,
        vouched: bool = False,
        fresh: bool = False,
    ) -> int:
        if not sent:
            return 0
        nan = math.nan  # the None test inline: no function call per sample
        speed = np.array([o.speed for o in sent], dtype=np.float64)
        lead = np.array(
            [nan if o.leader_speed is None else o.leader_speed for o in sent], np.float64
        )
        gap = np.array([nan if o.gap is None else o.gap for o in sent], dtype=np.float64)
        states = self.disc.states(speed, lead, gap)
        t = np.array([o.t for o in sent], dtype=np.float64)
        with self._lock:
            run, opened, batch = None, False, sent
            if source is not None:
                run, opened = plan(self._producers, source, sent, self._view(), fresh=fresh)
                batch = keyed(sent, run)
                t = t + run.offset_s
            self._check_times(batch, sent, run)
            if not replay:
                self._check_clock(batch, t, vouched)
                if self.journal is not None:  # committed before anything is applied
                    self.journal.append(batch, run if opened else None)
                if self.clock is not None:
                    self.clock.accepted()
                self.accepted_wall_s = time.monotonic()
            if run is not None and opened:
                self._producers[run.source] = run
            if self.max_skew_s is not None:
                hole = stream_gap(self._now, t, self.max_skew_s)
                self._last_gap = hole if hole is not None else self._last_gap
            self._count_new_agents(batch, run)
            self._counts.append(batch, states)
            now = max(self._now if self._now is not None else -math.inf, float(t.max()))
            if self._now is None or now > self._now:
                self._now_arrived = time.monotonic()
            self._now = now
            self._forget(self._counts.evict(self._now - self.window_s))
            self._version += 1
            if not replay:
                self._accepted_total += len(batch)
        return len(batch)

    def _view(self) -> Window:
        return Window(self._tracks, self._run_agents, self._now, self.max_skew_s, self.quorum)

    def _count_new_agents(self, batch: Sequence[Observation], run: ProducerRun | None) -> None:
        """Note the producer and run of every agent the batch brings into the window (on replay
        read from the agent key, for producers the journal knows)."""
        tracks, owner = self._tracks, self._agent_run
        for o in batch:
            key = o.agent_id
            if key in tracks or key in owner:
                continue
            if run is not None:
                of: tuple[str, int] | None = (run.source, run.run)
            else:
                src, k, _ = split_key(key)
                known = None if src is None else self._producers.get(src)
                of = None if known is None or k is None or k > known.run else (known.source, k)
            if of is not None:
                owner[key] = of
                self._run_agents[of] = self._run_agents.get(of, 0) + 1

    def _forget(self, gone: list[str]) -> None:
        """The agents that left the window leave their run's count."""
        for key in gone:
            of = self._agent_run.pop(key, None)
            if of is None:
                continue
            left = self._run_agents[of] - 1
            if left:
                self._run_agents[of] = left
            else:
                del self._run_agents[of]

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

    def _check_times(
        self, batch: Sequence[Observation], sent: Sequence[Observation], run: ProducerRun | None
    ) -> None:
        """``BatchError`` (``time_order``) at the first sample of ``batch`` (as keyed) not after
        its agent's previous one, named as ``sent``."""
        last: dict[str, float] = {}
        for i, o in enumerate(batch):
            prev = last.get(o.agent_id)
            if prev is None and o.agent_id in self._tracks:
                prev = self._tracks[o.agent_id].t[-1]
            if prev is not None and not o.t > prev:
                s, dt = sent[i], 0.0 if run is None else run.offset_s
                of = "" if run is None else f" (producer {run.source!r}, run {run.run})"
                raise BatchError(
                    i,
                    "t",
                    f"{s.t:g} is not after the previous sample ({prev - dt:g}) of "
                    f"{s.agent_id!r}{of}",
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

    def run_of(self, source: str) -> ProducerRun | None:
        """Producer ``source``'s current run; None when it has posted nothing accepted."""
        with self._lock:
            return self._producers.get(source)

    def producer_counts(self) -> tuple[int, int]:
        """(producers, runs) with an agent in the window; the unnamed stream counts as one
        producer with one run."""
        with self._lock:
            runs = len(self._run_agents)
            producers = len({src for src, _ in self._run_agents})
            unnamed = len(self._tracks) > len(self._agent_run)
        return producers + unnamed, runs + unnamed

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
