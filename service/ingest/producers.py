"""Producers and their runs: who sent a batch, and which of its runs the batch belongs to.

A batch may name its producer (``source``: 1-64 letters, digits, ``.``, ``_``, ``-``, starting
with a letter or digit; ``observations.source``). Batches without a name are one unnamed
stream, whose agents are keyed by their ``agent_id`` as sent. A named producer's samples belong
to one of its *runs*, numbered from 1: vehicle ``veh0`` of run 2 of producer ``cam-a`` is the
window's agent ``cam-a:2:veh0`` (``agent_key``; ``leader_id`` likewise), and its times are the
producer's plus the run's ``offset_s``. So two producers' vehicles never mix, and neither do two
runs of one producer.

A batch opens its producer's next run (``plan``) when

- the producer has no run yet, or none of its current run's agents is left in the window;
- the producer's clock went back: at least ``quorum`` distinct agents of the batch (or every
  agent the run has in the window, when it has fewer) have a ``t`` not after their previous
  sample in the run (a producer restarted: a simulation from ``t = 0``, a recording replayed);
- the caller says so (``fresh``: the embedded scenario starting its next simulation).

Fewer agents going back is a fault of those agents, not a restart: the batch is refused (422,
``time_order``) naming the first, as for the unnamed stream. A new run keeps the producer's times
when they start after the window's clock, and its first run also when they start within
``max_skew_s`` behind it (producers that share a clock keep it); otherwise its times are moved
so that its earliest sample lies ``RUN_GAP_S`` (at most half the skew) after the clock: time
never goes back in the window, and a restarted producer's samples are not older than its
previous run's.

Not thread-safe: the store's lock guards every call (``service.ingest.store.TrajectoryStore``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from observations.record import Observation
from observations.source import SOURCE_MAX, SOURCE_RULE, is_source
from service.ingest.batches import BatchError
from service.ingest.window_counts import Track

# an agent key of a named producer: NAME:RUN:ID (the id may hold anything, ':' too)
_KEY = re.compile(rf"^([A-Za-z0-9][A-Za-z0-9._-]{{0,{SOURCE_MAX - 1}}}):([1-9][0-9]*):(.+)$", re.S)
EMBEDDED = "scenario"  # the embedded scenario's producer name (reserved for it)
RUN_GAP_S = 10.0  # [s] between the clock and a placed run's first sample (at most skew / 2)


class SourceError(ValueError):
    """The batch's ``source`` is not a producer name (HTTP 422 naming ``source``)."""

    def __init__(self, message: str) -> None:
        super().__init__(f"source: {message}")
        self.message = message


@dataclass(frozen=True)
class ProducerRun:
    """A producer's run: its number (from 1) and the offset [s] added to the producer's times."""

    source: str
    run: int
    offset_s: float = 0.0


def check_source(source: object) -> str | None:
    """The batch's producer name, None for the unnamed stream; ``SourceError`` when it is not a
    name of the documented alphabet and length, or is the embedded scenario's."""
    if source is None:
        return None
    if not is_source(source):
        raise SourceError(f"must be {SOURCE_RULE}; got {source!r:.80}")
    assert isinstance(source, str)
    if source == EMBEDDED:
        raise SourceError(f"{EMBEDDED!r} is the embedded scenario's name")
    return source


def agent_key(source: str, run: int, agent_id: str) -> str:
    """The window's agent of ``agent_id`` in run ``run`` of producer ``source``."""
    return f"{source}:{run}:{agent_id}"


def split_key(key: str) -> tuple[str | None, int | None, str]:
    """(producer, run, agent_id as sent) of a window's agent; (None, None, key) when unnamed."""
    m = _KEY.match(key) if ":" in key else None
    return (None, None, key) if m is None else (m.group(1), int(m.group(2)), m.group(3))


def check_unnamed(batch: Sequence[Observation]) -> None:
    """``BatchError`` naming the first ``agent_id`` of an unnamed batch that has the form of a
    named producer's agent key (it would be taken for one of that producer's agents)."""
    for i, o in enumerate(batch):
        if ":" in o.agent_id and _KEY.match(o.agent_id):
            raise BatchError(
                i,
                "agent_id",
                f"{o.agent_id!r:.140} has the form NAME:RUN:ID of a named producer's agent; "
                'send it with {"source": NAME} or use another id',
            )


def keyed(batch: Sequence[Observation], run: ProducerRun) -> list[Observation]:
    """The batch as the window keeps it: ids as agent keys of ``run``, times moved by its
    offset."""
    p, dt = f"{run.source}:{run.run}:", run.offset_s
    # the constructor with positional fields: a third of the time of dataclasses.replace
    return [
        Observation(
            p + o.agent_id,
            o.t + dt,
            o.speed,
            o.lane,
            o.accel,
            None if o.leader_id is None else p + o.leader_id,
            o.leader_speed,
            o.gap,
            o.x,
            o.y,
            o.pos,
        )
        for o in batch
    ]


@dataclass(frozen=True)
class Window:
    """What ``plan`` reads of the window (the store's, under its lock)."""

    tracks: Mapping[str, Track]  # agent key -> its samples in the window
    run_agents: Mapping[tuple[str, int], int]  # (producer, run) -> its agents in the window
    now: float | None  # [s] the stream's clock; None before the first sample
    max_skew_s: float | None
    quorum: int


def plan(
    runs: Mapping[str, ProducerRun],
    source: str,
    batch: Sequence[Observation],
    w: Window,
    *,
    fresh: bool = False,
) -> tuple[ProducerRun, bool]:
    """The run a batch of ``source`` belongs to, and whether the batch opens it; ``BatchError``
    (``time_order``) when fewer agents than the quorum go back inside the current run."""
    cur = runs.get(source)
    alive = 0 if cur is None else w.run_agents.get((source, cur.run), 0)
    if cur is not None and not fresh and alive:
        back = _going_back(cur, batch, w.tracks)
        if not back:
            return cur, False
        if len(back) < min(w.quorum, alive):
            i, prev = next(iter(back.values()))
            o = batch[i]
            raise BatchError(
                i,
                "t",
                f"{o.t:g} is not after the previous sample ({prev - cur.offset_s:g}) of "
                f"{o.agent_id!r} (producer {source!r}, run {cur.run}); a restart of the producer "
                f"is a batch in which {min(w.quorum, alive)} of its agents go back "
                "(TAS_WINDOW__CLOCK_QUORUM)",
                "time_order",
            )
    number = 1 if cur is None else cur.run + 1
    return ProducerRun(source, number, _offset(batch, w, first=cur is None)), True


def _going_back(
    cur: ProducerRun, batch: Sequence[Observation], tracks: Mapping[str, Track]
) -> dict[str, tuple[int, float]]:
    """The batch's agents whose ``t`` is not after their previous sample in run ``cur``: agent
    -> (index of its first such sample, that previous sample's window time [s])."""
    prefix, dt = f"{cur.source}:{cur.run}:", cur.offset_s
    first: dict[str, int] = {}  # each agent's first sample in the batch (later ones: the
    for i, o in enumerate(batch):  # store's own time-order check within the batch)
        first.setdefault(o.agent_id, i)
    out: dict[str, tuple[int, float]] = {}
    for agent, i in first.items():
        tr = tracks.get(prefix + agent)
        if tr is not None and not batch[i].t + dt > tr.t[-1]:
            out[agent] = (i, tr.t[-1])
    return out


def _offset(batch: Sequence[Observation], w: Window, *, first: bool) -> float:
    """A new run's offset [s]: 0 when its times fit the window's clock, else the one that puts
    its earliest sample ``gap`` after the clock."""
    t0 = min(o.t for o in batch)
    if w.now is None or t0 > w.now:
        return 0.0
    skew = w.max_skew_s
    if first and skew is not None and t0 >= w.now - skew:
        return 0.0
    gap = RUN_GAP_S if skew is None else min(RUN_GAP_S, skew / 2)
    return w.now + gap - t0
