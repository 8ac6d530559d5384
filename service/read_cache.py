"""The read endpoints' bodies, serialised once per published answer instead of once per request.

The worker replaces its ``WorkerState`` as a whole at every publish, so the state object itself
is the cache key: the first read after a publish builds a ``ReadBodies`` (every agent object
serialised once, the reward and anomalies bodies whole), later reads of the same state join
bytes. What a route sends is byte for byte the JSON the route built before
(``service.app``; compact separators, ``allow_nan=False`` as FastAPI's ``JSONResponse``), and the
same dict validates against its ``service.schemas`` model (tested). Re-thresholded reads
(``?eps=``) change every agent's ``flagged`` and are built per request, as before.

Why (measured in ``benchmarks/bench_reads.py``): FastAPI validated and encoded every agent
object of every response through pydantic, per request; at a thousand agents that is tens of
milliseconds of CPU held under the GIL, and 200 clients queue behind it while a solve's
assembly competes for the same interpreter.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from typing import Any

from service.results import DetectionResult, WorkerState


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
    def build(cls, st: WorkerState) -> ReadBodies:
        res = st.result
        if res is None:
            raise ValueError("ReadBodies: the state has no result")
        parts = tuple(dumps(a.to_dict(res.states)) for a in res.agents)
        by_dist = [parts[i] for i in res.by_distance if res.agents[i].flagged]
        stale = _tail(_stale(st))
        anomalies = b'{"threshold":' + dumps(res.threshold) + b',"agents":['
        anomalies += b",".join(by_dist) + b"]" + stale
        return cls(
            state=st,
            reward=dumps(reward_body(st, res)),
            anomalies=anomalies,
            agent={a.agent_id: p for a, p in zip(res.agents, parts, strict=True)},
            parts=parts,
            flagged_idx=tuple(i for i, a in enumerate(res.agents) if a.flagged),
            unflagged_idx=tuple(i for i, a in enumerate(res.agents) if not a.flagged),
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


class ReadCache:
    """The bodies of the last state read; ``get`` never builds, ``build`` does (one at a time)."""

    def __init__(self) -> None:
        self._bodies: ReadBodies | None = None
        self._lock = threading.Lock()

    def get(self, st: WorkerState) -> ReadBodies | None:
        """The bodies of ``st`` when already built (no lock: one attribute read)."""
        b = self._bodies
        return b if b is not None and b.state is st else None

    def build(self, st: WorkerState) -> ReadBodies:
        """The bodies of ``st``, built once however many requests ask at the same time."""
        with self._lock:
            b = self._bodies
            if b is None or b.state is not st:
                b = self._bodies = ReadBodies.build(st)
            return b
