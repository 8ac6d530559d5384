"""The window's samples per agent, with the counts D and Q_i kept incrementally.

Each sample k remembers the transition it starts (s_k, a_k, s_{k+1}); that transition is counted
when sample k+1 arrives (the lane part and, without ``accel``, the acceleration of a_k need it)
and uncounted when sample k leaves the window. So the transition counts ``D`` (n, m, n) and every
agent's action counts ``Q_i`` (n, m) always equal a recount of the window from scratch
(``solver.discretize``). Not thread-safe: the store's lock guards every call
(``service.ingest.store.TrajectoryStore``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from observations.record import Observation
from solver.discretize import Discretization

IntArray = NDArray[np.int64]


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
class Track:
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


class WindowCounts:
    """Every agent's track, ``D`` (flat (n, m, n)) and the caps on agents and samples."""

    def __init__(self, disc: Discretization, max_agents: int, max_agent_samples: int) -> None:
        self.disc = disc
        self.max_agents = int(max_agents)
        self.max_agent_samples = int(max_agent_samples)  # per agent, oldest dropped first
        self.dropped_samples = 0  # samples dropped by the per-agent cap
        self.dropped_agents = 0  # agents dropped by the agent cap
        self._n = disc.n_states
        self._m = disc.n_actions
        self.D = np.zeros(self._n * self._m * self._n, dtype=np.int64)  # flat (n, m, n)
        self.tracks: dict[str, Track] = {}
        self.n_samples = 0
        self.n_transitions = 0

    def append(self, batch: Sequence[Observation], states: IntArray) -> None:
        """Append samples; count the transitions (k, k+1) that the new samples complete."""
        # transitions the batch completes: (track, index of k, s_k, accel_k, lane change, s_k+1)
        # (indices are stable here: nothing is evicted before the batch is fully appended)
        pend_track: list[Track] = []
        pend_idx: list[int] = []
        pend_s: list[int] = []
        pend_acc: list[float] = []
        pend_change: list[bool] = []
        pend_s2: list[int] = []
        tracks, max_step_s, isnan = self.tracks, self.disc.max_step_s, math.isnan  # hot loop
        for o, s in zip(batch, states.tolist(), strict=True):
            tr = tracks.get(o.agent_id)
            if tr is None:
                tr = Track(Q=np.zeros((self._n, self._m), dtype=np.int64))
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
        self.n_samples += len(batch)
        if not pend_track:
            return
        a = self.disc.actions(np.array(pend_acc), np.array(pend_change, dtype=bool))
        sa = np.array(pend_s, dtype=np.int64) * self._m + a  # flat (s, a) into Q_i
        flat = sa * self._n + np.array(pend_s2, dtype=np.int64)  # flat (s, a, s2) into D
        np.add.at(self.D, flat, 1)
        self.n_transitions += len(pend_track)
        for tr, idx, k_sa, k_flat in zip(
            pend_track, pend_idx, sa.tolist(), flat.tolist(), strict=True
        ):
            tr.trans[idx] = k_flat
            tr.Qf[k_sa] += 1

    def evict(self, cutoff: float) -> list[str]:
        """Drop the samples older than ``cutoff`` [s], then what the caps do not hold; returns
        the agents that left the window."""
        gone: list[str] = []
        for agent, tr in self.tracks.items():
            while tr.t and tr.t[0] < cutoff:
                self._pop_oldest(tr)
            while len(tr.t) > self.max_agent_samples:
                self._pop_oldest(tr)
                self.dropped_samples += 1
            if not tr.t:
                gone.append(agent)
        for agent in gone:
            del self.tracks[agent]
        if len(self.tracks) > self.max_agents:
            by_age = sorted(self.tracks, key=lambda k: self.tracks[k].t[-1])
            for agent in by_age[: len(self.tracks) - self.max_agents]:
                tr = self.tracks.pop(agent)
                self.dropped_agents += 1
                gone.append(agent)
                while tr.t:
                    self._pop_oldest(tr)
        return gone

    def _pop_oldest(self, tr: Track) -> None:
        tr.t.popleft()
        tr.state.popleft()
        tr.lane.popleft()
        tr.speed.popleft()
        tr.accel.popleft()
        flat = tr.trans.popleft()
        self.n_samples -= 1
        if flat >= 0:
            self.D[flat] -= 1
            tr.Qf[flat // self._n] -= 1
            self.n_transitions -= 1
