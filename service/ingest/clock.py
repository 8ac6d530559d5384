"""The stream's clock: the newest accepted sample time, and the rule that lets a batch move it.

The clock (``now``) is the newest ``t`` the store accepted. A batch's samples are taken in time
order; a sample may lie at most ``max_skew_s`` after the clock as advanced by the accepted data
and the batch's earlier samples. A sample further ahead, or the first sample into an empty store
(no clock yet), is a *jump*, and a jump is believed only on evidence: at least ``quorum``
distinct agents with a sample within ``max_skew_s`` of the new time, counted over the batch and
the batches refused for the clock since the last accepted one (the *evidence*). So one stray
sample, or a few from one agent, never moves the clock, also as the first data into an empty
store, while traffic that resumes after a gap of any length is accepted as soon as ``quorum``
of its agents have been seen: in its first batch, or over a few refused one-agent batches.

The decision is a pure function of the clock, the evidence and the batch: no wall time enters
it, so a replay at any pace meets the same decisions, and a restart that rebuilds the clock
from the accepted batches and the evidence from its table (``service.ingest.persist``) decides as
the process that wrote them would.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
DEFAULT_QUORUM = 3  # distinct agents that make a jump of the clock believed
EVIDENCE_BATCHES = 16  # refused batches kept as evidence (the newest; cleared by an acceptance)


@dataclass(frozen=True)
class Refused:
    """A batch refused for the clock: ``index`` names its first sample that jumps unconfirmed."""

    index: int
    message: str


@dataclass(frozen=True)
class Evidence:
    """The agents and times [s] of one batch refused for the clock (parallel, unsorted)."""

    agent_ids: tuple[str, ...]
    t: FloatArray  # (n,)

    def agents_near(self, t0: float, span_s: float) -> set[str]:
        near = np.flatnonzero(np.abs(self.t - t0) <= span_s)
        return {self.agent_ids[int(k)] for k in near}


def stream_gap(now: float | None, t: FloatArray, max_skew_s: float) -> tuple[float, float] | None:
    """The widest hole (from, to) [s] longer than ``max_skew_s`` that an accepted batch of times
    ``t`` (n,) made the clock jump from ``now``; None when it made none (or set the first)."""
    if now is None or t.size == 0:
        return None
    ts = np.sort(t)
    before = np.maximum(np.concatenate(([now], ts[:-1])), now)  # the clock when ts[k] is taken
    k = int(np.argmax(ts - before))
    return (float(before[k]), float(ts[k])) if ts[k] - before[k] > max_skew_s else None


class ClockRule:
    """Decides whether a batch may move the clock (not thread-safe: the store's lock holds)."""

    def __init__(self, max_skew_s: float, quorum: int) -> None:
        if not max_skew_s > 0:
            raise ValueError("max_skew_s must be > 0")
        if quorum < 1:
            raise ValueError("quorum must be >= 1")
        self.max_skew_s = float(max_skew_s)
        self.quorum = int(quorum)
        self.evidence: deque[Evidence] = deque(maxlen=EVIDENCE_BATCHES)

    def check(
        self, now: float | None, t: FloatArray, agent_ids: Sequence[str], *, vouched: bool = False
    ) -> Refused | None:
        """None when the batch (times ``t``, agents ``agent_ids``, both (n,)) may be accepted at
        clock ``now``; else the first sample, in time order, whose jump lacks the quorum.
        ``vouched``: the service's own scenario, whose times need no quorum (a run into an empty
        store may have fewer vehicles than the quorum)."""
        if vouched:
            return None
        order = np.argsort(t, kind="stable")
        ts = t[order]
        before = np.empty_like(ts)  # the clock when ts[k] is taken
        before[0] = np.nan if now is None else now
        before[1:] = ts[:-1] if now is None else np.maximum(ts[:-1], now)
        jumps = np.flatnonzero(~(ts - before <= self.max_skew_s))  # NaN (no clock) is a jump
        span = self.max_skew_s
        for k in jumps.tolist():
            t0 = float(ts[k])
            lo = int(np.searchsorted(ts, t0 - span, side="left"))
            hi = int(np.searchsorted(ts, t0 + span, side="right"))
            agents = {agent_ids[int(i)] for i in order[lo:hi]}
            for e in self.evidence:
                agents |= e.agents_near(t0, span)
            if len(agents) < self.quorum:
                return Refused(int(order[k]), self._message(t0, now, before[k], len(agents)))
        return None

    def _message(self, t0: float, now: float | None, clock: float, agents: int) -> str:
        where = (
            "the store is empty (no clock yet)"
            if now is None and np.isnan(clock)
            else f"it lies more than {self.max_skew_s:g} s ahead of the stream's clock "
            f"({clock:g} s: the newest t accepted or earlier in this batch)"
        )
        return (
            f"{t0:g} starts a new time but {where}, and only {agents} distinct agent(s) have a "
            f"sample within {self.max_skew_s:g} s of it, here or in the batches refused since "
            f"the last accepted one; {self.quorum} are needed "
            "(TAS_WINDOW__CLOCK_QUORUM, TAS_WINDOW__MAX_SKEW_S)"
        )

    def refused(self, e: Evidence) -> None:
        """Keep a batch refused for the clock as evidence for the next jump."""
        self.evidence.append(e)

    def accepted(self) -> None:
        """A batch was accepted: the evidence starts over."""
        self.evidence.clear()

    def restore(self, evidence: Iterable[Evidence]) -> None:
        """The evidence as stored (oldest first), at start."""
        self.evidence.clear()
        self.evidence.extend(evidence)
