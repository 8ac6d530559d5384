"""The windowed trajectory store: the last W seconds of every agent, with counts kept incrementally.

Per agent the store keeps its time-ordered samples with ``t >= now - W``, where *now* is the
newest sample time seen (simulation time). Each sample k remembers the transition it starts
(s_k, a_k, s_{k+1}); that transition is counted when sample k+1 arrives (the lane part and, without
``accel``, the acceleration of a_k need it) and uncounted when sample k leaves the window. So the
transition counts ``D`` (n, m, n) and every agent's action counts ``Q_i`` (n, m) always equal a
recount of the window from scratch (``solver.discretize``), and a solve never rescans history.

A batch is validated entirely before anything is applied: a bad item raises ``BatchError`` naming
its index and field and leaves the store untouched. One lock serialises writers and snapshots, so
readers only ever see whole batches.

*The stream's clock* is the newest accepted sample time (``window_end``); only accepted data moves
it. With ``max_skew_s`` set, ``service.clock.ClockRule`` decides whether a batch may move it: a
sample more than ``max_skew_s`` ahead of the clock, or the first into an empty store, needs
``clock_quorum`` distinct agents near its time, so one stray ``t`` can neither evict the window
nor start it, and a stream that resumes after a gap is accepted.

With a ``journal`` (``service.persist.ObservationLog``) every valid batch is committed to it
under the lock, before it is applied, so the journal holds exactly the accepted batches in the
order the store applied them; ``restore`` replays them at start. A batch refused for the clock
is committed to it as evidence (the rule's only other state), so a restart decides alike.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from observations.record import Observation, ObservationError, observation_from_dict
from service.clock import DEFAULT_QUORUM, ClockRule, Evidence, stream_gap
from solver.discretize import Discretization

IntArray = NDArray[np.int64]
log = logging.getLogger("tas.service.store")


class Journal(Protocol):
    """Where accepted batches are made durable before they are applied (``ObservationLog``),
    and the batches refused for the clock are kept as the clock rule's evidence."""

    def append(self, batch: Sequence[Observation]) -> None: ...

    def append_refusal(self, evidence: Evidence) -> None: ...


REASONS = ("field", "time_order", "clock")  # why a batch was refused (metrics label)


class BatchError(ValueError):
    """Item ``index`` of a batch is invalid in ``field``; nothing of the batch was stored.
    ``reason``: one of ``REASONS``."""

    def __init__(self, index: int, field: str, message: str, reason: str = "field") -> None:
        super().__init__(f"observations[{index}].{field}: {message}")
        self.index = index
        self.field = field
        self.message = message
        self.reason = reason


@dataclass(frozen=True)
class ClockRefusals:
    """Batches refused for the clock: how many since start, and the latest (for ``/healthz``)."""

    count: int = 0
    last_wall_s: float | None = None  # time.monotonic() of the latest
    last_message: str = ""


def validate_batch(items: Sequence[Any]) -> list[Observation]:
    """Parse every item with the contract's validation; ``BatchError`` at the first bad one."""
    out: list[Observation] = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise BatchError(i, "observation", "must be a JSON object")
        try:
            out.append(observation_from_dict(item))
        except ObservationError as e:
            raise BatchError(i, e.field, e.message) from None
    return out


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

    @property
    def n_agents(self) -> int:
        return len(self.agent_ids)


@dataclass(frozen=True)
class AgentPosition:
    """An agent's newest sample that carried a position (``x``/``y`` or ``pos``), for the page."""

    agent_id: str
    t: float  # [s] time of that sample
    lane: int
    speed: float  # [m/s]
    x: float | None  # [m] in the road's plane
    y: float | None  # [m]
    pos: float | None  # [m] along the road


@dataclass
class _Track:
    """One agent's window: parallel deques, one entry per sample."""

    Q: IntArray  # (n, m)
    t: deque[float] = field(default_factory=deque)
    state: deque[int] = field(default_factory=deque)
    lane: deque[int] = field(default_factory=deque)
    speed: deque[float] = field(default_factory=deque)
    accel: deque[float] = field(default_factory=deque)  # NaN where the sample had none
    # flat index (s * m + a) * n + s2 of the transition this sample starts; -1 while unknown/none
    trans: deque[int] = field(default_factory=deque)
    Qf: IntArray = field(init=False)  # (n * m,) a flat view of Q
    # newest sample with a position: (t, lane, speed, x, y, pos); kept while the track lives
    where: tuple[float, int, float, float | None, float | None, float | None] | None = None

    def __post_init__(self) -> None:
        self.Qf = self.Q.reshape(-1)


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
        self.max_agents = int(max_agents)
        self.max_agent_samples = int(max_agent_samples)  # per agent, oldest dropped first
        self.dropped_samples = 0  # samples dropped by the per-agent cap
        self.dropped_agents = 0  # agents dropped by the agent cap
        self.max_skew_s = max_skew_s  # None: any t ahead of the clock is accepted
        self.clock = None if max_skew_s is None else ClockRule(max_skew_s, clock_quorum)
        self.clock_refusals = ClockRefusals()
        self.journal = journal
        self._n = discretization.n_states
        self._m = discretization.n_actions
        self._D = np.zeros(self._n * self._m * self._n, dtype=np.int64)  # flat (n, m, n)
        self._tracks: dict[str, _Track] = {}
        self._now: float | None = None
        self._now_arrived: float | None = None  # time.monotonic() when _now last advanced
        self._last_gap: tuple[float, float] | None = None  # StoreSnapshot.last_gap
        self._version = 0
        self._n_samples = 0
        self._n_transitions = 0
        self._accepted_total = 0
        self._lock = threading.Lock()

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
            self._append(batch, states)
            now = max(self._now if self._now is not None else -math.inf, float(t.max()))
            if self._now is None or now > self._now:
                self._now_arrived = time.monotonic()
            self._now = now
            self._evict()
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

    def _append(self, batch: Sequence[Observation], states: IntArray) -> None:
        """Append samples; count the transitions (k, k+1) that the new samples complete."""
        # transitions the batch completes: (track, index of k, s_k, accel_k, lane change, s_k+1)
        # (indices are stable here: nothing is evicted before the batch is fully appended)
        pend_track: list[_Track] = []
        pend_idx: list[int] = []
        pend_s: list[int] = []
        pend_acc: list[float] = []
        pend_change: list[bool] = []
        pend_s2: list[int] = []
        tracks, max_step_s, isnan = self._tracks, self.disc.max_step_s, math.isnan  # hot loop
        for o, s in zip(batch, states.tolist(), strict=True):
            tr = tracks.get(o.agent_id)
            if tr is None:
                tr = _Track(Q=np.zeros((self._n, self._m), dtype=np.int64))
                tracks[o.agent_id] = tr
            elif (dt := o.t - tr.t[-1]) <= max_step_s:
                acc = tr.accel[-1]
                if isnan(acc):
                    acc = (o.speed - tr.speed[-1]) / dt
                pend_track.append(tr)
                pend_idx.append(len(tr.t) - 1)
                pend_s.append(tr.state[-1])
                pend_acc.append(acc)
                pend_change.append(o.lane != tr.lane[-1])
                pend_s2.append(s)
            tr.t.append(o.t)
            tr.state.append(s)
            tr.lane.append(o.lane)
            tr.speed.append(o.speed)
            tr.accel.append(math.nan if o.accel is None else o.accel)
            tr.trans.append(-1)
            if o.x is not None or o.pos is not None:
                tr.where = (o.t, o.lane, o.speed, o.x, o.y, o.pos)
        self._n_samples += len(batch)
        if not pend_track:
            return
        a = self.disc.actions(np.array(pend_acc), np.array(pend_change, dtype=bool))
        sa = np.array(pend_s, dtype=np.int64) * self._m + a  # flat (s, a) into Q_i
        flat = sa * self._n + np.array(pend_s2, dtype=np.int64)  # flat (s, a, s2) into D
        np.add.at(self._D, flat, 1)
        self._n_transitions += len(pend_track)
        for tr, idx, k_sa, k_flat in zip(
            pend_track, pend_idx, sa.tolist(), flat.tolist(), strict=True
        ):
            tr.trans[idx] = k_flat
            tr.Qf[k_sa] += 1

    def _evict(self) -> None:
        assert self._now is not None
        cutoff = self._now - self.window_s
        gone: list[str] = []
        for agent, tr in self._tracks.items():
            while tr.t and tr.t[0] < cutoff:
                self._pop_oldest(tr)
            while len(tr.t) > self.max_agent_samples:
                self._pop_oldest(tr)
                self.dropped_samples += 1
            if not tr.t:
                gone.append(agent)
        for agent in gone:
            del self._tracks[agent]
        if len(self._tracks) > self.max_agents:
            by_age = sorted(self._tracks, key=lambda k: self._tracks[k].t[-1])
            for agent in by_age[: len(self._tracks) - self.max_agents]:
                tr = self._tracks.pop(agent)
                self.dropped_agents += 1
                while tr.t:
                    self._pop_oldest(tr)

    def _pop_oldest(self, tr: _Track) -> None:
        tr.t.popleft()
        tr.state.popleft()
        tr.lane.popleft()
        tr.speed.popleft()
        tr.accel.popleft()
        flat = tr.trans.popleft()
        self._n_samples -= 1
        if flat >= 0:
            self._D[flat] -= 1
            tr.Qf[flat // self._n] -= 1
            self._n_transitions -= 1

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
                D=self._D.reshape(self._n, self._m, self._n).copy(),
                agent_ids=ids,
                Q=Q,
                samples=samples,
                last_t=last_t,
                first_t=first_t,
                n_samples=self._n_samples,
                n_transitions=self._n_transitions,
                accepted_total=self._accepted_total,
                last_gap=self._last_gap,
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
