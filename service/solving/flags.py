"""Flags that hold from one solve to the next: evidence accumulated across windows, hysteresis.

Consecutive windows share almost all of their data, yet the automatic threshold of one solve can
move a lot (measured on commit 57ac35f at 105 vehicles: the flagged set swung between 5 and 22
vehicles, mean Jaccard of consecutive flagged sets 0.35, while the ranking stayed at AUC 0.93).
So the service does not flag on one solve's numbers alone:

- every agent's score is an exponential moving average over the solves it took part in, in
  simulated time: ``score <- score + a (raw - score)`` with ``a = 1 - exp(-dt / TAU_S)``, ``dt``
  the traffic time since the previous solve (its first solve: the raw score). In traffic time,
  not per solve, so the memory is the same whatever the solve period, the stream's pace or the
  time a solve takes (with a weight per solve, solves every 4 s instead of 5 s had made it a
  fifth shorter);
- the threshold is the same average of the solves' own thresholds;
- an agent becomes flagged when its averaged score exceeds the averaged threshold, and stops
  being flagged only when it falls below ``(1 - BAND)`` times it (hysteresis).

On a service's first solve both averages equal the raw numbers and nobody was flagged before, so
the flags are exactly those of ``tas detect`` on the same data. An agent that leaves the window
is forgotten. ``FlagTracker`` also keeps each agent's recent score history and, for the
detection delay, the simulation time of its first sample and of its first flag.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# time constant of the moving averages [simulated s]: at the scenario's pace (a solve every 5 s
# of wall time, 10x: 50 s of traffic) the newest solve weighs 0.3, as the per-solve weight did
TAU_S = 140.0
BAND = 0.25  # a flagged agent stays flagged down to (1 - BAND) x the threshold
HISTORY = 20  # solves of score history kept per agent


@dataclass
class _Agent:
    score: float
    flagged: bool
    first_t: float  # [s] simulation time of the first sample seen
    flagged_since: float | None = None  # [s] window end of the solve that raised the flag
    first_flag_t: float | None = None  # [s] window end of the first solve that flagged it
    history: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=HISTORY))


@dataclass(frozen=True)
class Flags:
    """One solve's stable flags, in the order of the agents given to ``update``."""

    threshold: float  # the averaged threshold
    scores: NDArray[np.float64]  # (N,) averaged scores
    flagged: NDArray[np.bool_]  # (N,)
    flagged_since: list[float | None]  # (N,) [s]
    history: list[tuple[tuple[float, float], ...]]  # (N,) (window end [s], raw score)


class FlagTracker:
    """Averaged scores, averaged threshold and hysteresis over the solves (thread-safe)."""

    def __init__(self, tau_s: float = TAU_S, band: float = BAND) -> None:
        if not 0.0 <= tau_s < math.inf:
            raise ValueError(f"tau_s: must lie in [0, inf), got {tau_s}")
        if not 0.0 <= band < 1.0:
            raise ValueError(f"band: must lie in [0, 1), got {band}")
        self.tau_s, self.band = float(tau_s), band
        self._agents: dict[str, _Agent] = {}
        self._threshold: float | None = None
        self._t_end: float | None = None  # window end of the previous solve [s]
        self._lock = threading.Lock()

    def weight(self, dt_s: float) -> float:
        """The newest solve's weight after ``dt_s`` simulated seconds (1 with ``tau_s`` 0, or
        when time went back: a new stream starts afresh)."""
        if self.tau_s == 0.0 or dt_s < 0.0:
            return 1.0
        return 1.0 - math.exp(-dt_s / self.tau_s)

    def update(
        self,
        agent_ids: list[str],
        raw: NDArray[np.float64],
        threshold: float,
        t_end: float,
        first_t: NDArray[np.float64],
    ) -> Flags:
        """Fold one solve in: its agents, raw scores (N,), threshold, window end [s] and the
        agents' oldest sample times (N,) [s]; agents not given are forgotten."""
        with self._lock:
            a = 1.0 if self._t_end is None else self.weight(t_end - self._t_end)
            self._t_end = t_end
            prev = self._threshold
            if prev is None or not (np.isfinite(prev) and np.isfinite(threshold)):
                thr = float(threshold)
            else:
                thr = prev + a * (threshold - prev)
            self._threshold = thr
            agents: dict[str, _Agent] = {}
            scores = np.empty(len(agent_ids))
            flagged = np.zeros(len(agent_ids), dtype=bool)
            since: list[float | None] = []
            hist: list[tuple[tuple[float, float], ...]] = []
            for k, aid in enumerate(agent_ids):
                x = float(raw[k])
                st = self._agents.get(aid)
                if st is None:
                    st = _Agent(x, False, float(first_t[k]))
                else:
                    st.score += a * (x - st.score)
                    st.first_t = min(st.first_t, float(first_t[k]))
                bar = thr * (1.0 - self.band) if st.flagged else thr
                now = bool(st.score > bar)
                if now and not st.flagged:
                    st.flagged_since = t_end
                    if st.first_flag_t is None:
                        st.first_flag_t = t_end
                elif not now:
                    st.flagged_since = None
                st.flagged = now
                st.history.append((t_end, x))
                agents[aid] = st
                scores[k], flagged[k] = st.score, now
                since.append(st.flagged_since)
                hist.append(tuple(st.history))
            self._agents = agents
            return Flags(thr, scores, flagged, since, hist)

    def delays(self, labels: dict[str, bool]) -> list[float]:
        """Detection delays [s] (first flag minus first sample) of the anomalous agents in the
        window that have been flagged; ``labels`` maps agent id -> anomalous."""
        with self._lock:
            return [
                st.first_flag_t - st.first_t
                for aid, st in self._agents.items()
                if labels.get(aid) and st.first_flag_t is not None
            ]
