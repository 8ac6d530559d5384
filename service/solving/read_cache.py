"""The read endpoints' bodies, serialised once per published answer, before it is served.

The worker replaces its ``WorkerState`` as a whole at every publish and builds that state's
``ReadBodies`` (every agent object serialised once, the reward and anomalies bodies whole)
*before* the swap: what it publishes is one ``Served`` value, the state and its bodies
together, so a reader gets both from one attribute read and never sees an answer with another
answer's bodies, and no read pays for the serialisation. A publish that keeps the same result
(a failed or stopped solve, a window without data: only the stale fields change) reuses the
agent objects already serialised. What a route sends is byte for byte the JSON FastAPI would
build from the same dict (``service.api.app``; compact separators, ``allow_nan=False`` as FastAPI's
``JSONResponse``), and the same dict validates against its ``service.api.schemas`` model (tested).
Re-thresholded reads (``?eps=``) change every agent's ``flagged`` and are built per request.

Why (measured in ``benchmarks/bench_reads.py``): FastAPI validated and encoded every agent
object of every response through pydantic, per request; at a thousand agents that is tens of
milliseconds of CPU held under the GIL, and 200 clients queue behind it while a solve's
assembly competes for the same interpreter. Built on the first read after a publish instead,
the 1-4 requests that arrive in that moment wait 80-160 ms for the 1500-2000 agent objects.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from typing import Any

from service.solving.results import DetectionResult, WorkerState

log = logging.getLogger("tas.service.read_cache")
# A thread serialising in pure Python loses the GIL to a waiting thread only every switch
# interval (5 ms), and a request needs it several times in the server's event loop: built in
# one go next to the reads (40-70 ms at 1500-2000 agents) the requests of that moment take
# 20-47 ms. The worker's build sleeps every PAUSE_EVERY agents (about 1 ms of work) instead.
PAUSE_EVERY = 32
PUBLISH_PAUSE_S = 0.0002  # [s]


def dumps(obj: Any) -> bytes:
    """JSON as FastAPI's ``JSONResponse`` renders it."""
    return json.dumps(
        obj, ensure_ascii=False, allow_nan=False, indent=None, separators=(",", ":")
    ).encode("utf-8")


def _stale(st: WorkerState) -> dict[str, Any]:
    return {"stale": st.stale, "stale_reason": st.reason}


def reward_body(st: WorkerState, res: DetectionResult) -> dict[str, Any]:
    """``GET /v1/reward``."""
    return {
        "states": list(res.states),
        "r0": list(res.r0),
        "solved_at": res.solved_at.isoformat(),
        "window": res.window.to_dict(),
        "solve": res.solve.to_dict(),
        "threshold": res.threshold,
        "metric": res.metric,
        **_stale(st),
    }


def agents_body(
    st: WorkerState,
    res: DetectionResult,
    flagged: bool | None,
    eps: float | None,
    limit: int,
    offset: int,
) -> dict[str, Any]:
    """``GET /v1/agents`` built from scratch (the path of ``?eps=``)."""
    items = [a.to_dict(res.states, eps) for a in res.agents]
    if flagged is not None:
        items = [a for a in items if a["flagged"] is flagged]
    return {
        "threshold": res.threshold if eps is None else eps,
        "total": len(items),
        "agents": items[offset : offset + limit],
        **_stale(st),
    }


def anomalies_body(st: WorkerState, res: DetectionResult, eps: float | None) -> dict[str, Any]:
    """``GET /v1/anomalies`` built from scratch (the path of ``?eps=``)."""
    return {
        "threshold": res.threshold if eps is None else eps,
        "agents": [a.to_dict(res.states, eps) for a in res.flagged(eps)],
        **_stale(st),
    }


def _tail(d: dict[str, Any]) -> bytes:
    """``,"k":v,...}``: the keys after the agent list, as ``dumps`` writes them."""
    return b"," + dumps(d)[1:] if d else b"}"


def _agent_parts(res: DetectionResult, pause_s: float | None) -> tuple[bytes, ...]:
    """Every agent's object serialised, in the result's order; pausing every ``PAUSE_EVERY``
    agents when ``pause_s`` is given."""
    if pause_s is None:
        return tuple(dumps(a.to_dict(res.states)) for a in res.agents)
    parts: list[bytes] = []
    for k in range(0, len(res.agents), PAUSE_EVERY):
        parts.extend(dumps(a.to_dict(res.states)) for a in res.agents[k : k + PAUSE_EVERY])
        time.sleep(pause_s)
    return tuple(parts)


@dataclass(frozen=True)
class ReadBodies:
    """One published state's response bodies (at the fitted threshold)."""

    state: WorkerState
    reward: bytes
    anomalies: bytes
    agent: dict[str, bytes]  # agent_id -> its object
    parts: tuple[bytes, ...]  # every agent's object, in the result's (id) order
    flagged_idx: tuple[int, ...]  # positions in ``parts`` of flagged agents, id order
    unflagged_idx: tuple[int, ...]
    stale: bytes  # the stale fields as the tail of an object

    @classmethod
    def build(
        cls, st: WorkerState, prev: ReadBodies | None = None, *, pause_s: float | None = None
    ) -> ReadBodies:
        """The bodies of ``st``; the agent objects of ``prev`` when it holds the same result.

        With ``pause_s`` the building thread sleeps that long every ``PAUSE_EVERY`` agents
        (``Served.then``: the worker's thread, next to the server's)."""
        res = st.result
        if res is None:
            raise ValueError("ReadBodies: the state has no result")
        if prev is not None and prev.state.result is res:  # only the stale fields changed
            parts, agent = prev.parts, prev.agent
            flagged_idx, unflagged_idx = prev.flagged_idx, prev.unflagged_idx
        else:
            parts = _agent_parts(res, pause_s)
            agent = {a.agent_id: p for a, p in zip(res.agents, parts, strict=True)}
            flagged_idx = tuple(i for i, a in enumerate(res.agents) if a.flagged)
            unflagged_idx = tuple(i for i, a in enumerate(res.agents) if not a.flagged)
        by_dist = [parts[i] for i in res.by_distance if res.agents[i].flagged]
        stale = _tail(_stale(st))
        anomalies = b'{"threshold":' + dumps(res.threshold) + b',"agents":['
        anomalies += b",".join(by_dist) + b"]" + stale
        return cls(
            state=st,
            reward=dumps(reward_body(st, res)),
            anomalies=anomalies,
            agent=agent,
            parts=parts,
            flagged_idx=flagged_idx,
            unflagged_idx=unflagged_idx,
            stale=stale,
        )

    def agents_page(self, flagged: bool | None, limit: int, offset: int) -> bytes:
        """``GET /v1/agents`` at the fitted threshold."""
        assert self.state.result is not None
        if flagged is None:
            page = self.parts[offset : offset + limit]
            total = len(self.parts)
        else:
            idx = self.flagged_idx if flagged else self.unflagged_idx
            page = tuple(self.parts[i] for i in idx[offset : offset + limit])
            total = len(idx)
        head = b'{"threshold":' + dumps(self.state.result.threshold)
        return (
            head
            + b',"total":'
            + dumps(total)
            + b',"agents":['
            + b",".join(page)
            + b"]"
            + (self.stale)
        )


@dataclass(frozen=True)
class Served:
    """What the worker publishes: a state and its read bodies, swapped as one value."""

    state: WorkerState = field(default_factory=WorkerState)
    bodies: ReadBodies | None = None  # None when the state has no result or no JSON (below)

    def then(self, st: WorkerState) -> Served:
        """``st`` served next, its bodies built now (reusing this one's for the same result)."""
        if st.result is None:
            return Served(st)
        try:
            return Served(st, ReadBodies.build(st, self.bodies, pause_s=PUBLISH_PAUSE_S))
        except ValueError:  # a non-finite number: the reads fail as they did (500), not the solve
            log.exception("the answer has no JSON body; the reads will fail")
            return Served(st)
