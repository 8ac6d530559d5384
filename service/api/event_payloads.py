"""The live page's event payloads: what ``service.api.events`` sends, built from published values.

Pure functions of the worker's ``WorkerState``, the store's positions and the discretisation;
the shapes are documented in ``docs/service.md`` ("The event stream").
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Any

from service.ingest.window_counts import AgentPosition
from service.solving.results import AgentResult, DetectionResult, SolveSummary, WorkerState
from solver.discretize import Discretization

TIMELINE = 120  # solves kept in the timeline
POSITION_FIELDS = ("agent_id", "x", "y", "pos", "lane", "speed", "score", "flagged")


def _clean(x: Any) -> Any:
    """JSON-safe: non-finite floats become null (the browser's JSON.parse has no NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def encode(event: str, data: Any, event_id: int | None = None) -> bytes:
    """One server-sent event: ``event:``, optional ``id:``, one ``data:`` line of JSON."""
    body = json.dumps(_clean(data), separators=(",", ":"), allow_nan=False)
    head = f"event: {event}\n" + ("" if event_id is None else f"id: {event_id}\n")
    return (head + f"data: {body}\n\n").encode()


def grid_axes(disc: Discretization) -> dict[str, Any]:
    """The state grid as the page draws it: three axes, each bin with its bounds and unit.
    State ``s = (i_speed * n_dv + i_dv) * n_gap + i_gap`` (``solver.discretize``)."""
    headway = disc.gap_mode == "headway"
    gap_cuts = disc.headway_cuts_s if headway else disc.gap_cuts_m

    def axis(key: str, name: str, unit: str, cuts: tuple[float, ...]) -> dict[str, Any]:
        edges: list[float | None] = [None, *cuts, None]
        return {
            "key": key,
            "name": name,
            "unit": unit,
            "cuts": list(cuts),
            "bins": [[lo, hi] for lo, hi in zip(edges[:-1], edges[1:], strict=True)],
        }

    axes = [
        axis("speed", "speed", "m/s", disc.speed_cuts_mps),
        axis("dv", "leader speed - speed", "m/s", disc.dv_cuts_mps),
        axis("gap", "time headway" if headway else "gap", "s" if headway else "m", gap_cuts),
    ]
    return {
        "axes": axes,
        "shape": [len(a["bins"]) for a in axes],
        "no_leader": "relative speed in the middle bin, gap in the top bin",
    }


def _agent(a: AgentResult, states: tuple[str, ...]) -> dict[str, Any]:
    """The agent object of /v1/agents less the per-state rewards, history as [t, score] pairs,
    and the explanation only for a flagged agent (the page shows no other; explanations are
    four fifths of the event with them all: 250 kB against 50 kB for 160 agents)."""
    d = a.to_dict(states)
    out = {k: d[k] for k in ("agent_id", "score", "distance", "flagged", "flagged_since")}
    out["history"] = [[h["t"], h["score"]] for h in d["history"]]
    out.update(samples=d["samples"], last_t=d["last_t"], slack=d["slack"])
    if a.flagged and d.get("explanation") is not None:
        out["explanation"] = d["explanation"]
    return out


def timeline_entry(st: WorkerState, wall_s: float) -> dict[str, Any]:
    """One solve of the timeline: what it cost and whether the answer went stale."""
    s: SolveSummary | None = st.last_solve
    res = st.result
    return {
        "n": st.solves,
        "wall": round(wall_s, 3),  # [s] unix time the broker saw the solve
        "window_end": None if res is None else res.window.end,
        "status": None if s is None else s.status,
        "seconds": None if s is None else round(s.seconds, 4),
        "warm_start": None if s is None else s.warm_start,
        "method": None if s is None else s.method,
        "solver": None if s is None else "" if s.info is None else s.info.solver,
        "agents": None if s is None else s.agents,
        "flagged": None if res is None else len(res.flagged()),
        "stale": st.stale,
        "reason": st.reason,
        "gap": None if st.stream_gap is None else list(st.stream_gap),  # [from, to] [s]
    }


def solve_payload(
    st: WorkerState, grid: dict[str, Any], timeline: Iterable[dict[str, Any]]
) -> dict[str, Any]:
    """The ``solve`` event: everything the page draws that changes with a solve."""
    res: DetectionResult | None = st.result
    body: dict[str, Any] = {
        "solves": st.solves,
        "stale": st.stale,
        "stale_reason": st.reason,
        "last_solve": None if st.last_solve is None else st.last_solve.to_dict(),
        "timeline": list(timeline),
        "grid": grid,
        "result": None,
    }
    if res is not None:
        ranked = [res.agents[i] for i in res.by_distance]  # largest score first
        body["result"] = {
            "solved_at": res.solved_at.isoformat(),
            "threshold": res.threshold,
            "metric": res.metric,
            "window": res.window.to_dict(),
            "solve": res.solve.to_dict(),
            "states": list(res.states),
            "r0": list(res.r0),
            "agents": [_agent(a, res.states) for a in ranked],
        }
    return body


def positions_payload(
    positions: list[AgentPosition], res: DetectionResult | None
) -> dict[str, Any]:
    """The ``positions`` event: rows in ``POSITION_FIELDS`` order (score/flag null when the
    agent is not in the last solve)."""
    rows = []
    for p in sorted(positions, key=lambda q: q.agent_id):
        a = None if res is None else res.agent(p.agent_id)
        score = None if a is None else round(a.score, 6)
        rows.append(
            [p.agent_id, p.x, p.y, p.pos, p.lane, p.speed, score, a is not None and a.flagged]
        )
    return {
        "t": max((p.t for p in positions), default=None),
        "fields": list(POSITION_FIELDS),
        "agents": rows,
    }


def road_of(net_file: str | None) -> dict[str, Any]:
    """The ``road`` event: the lanes of ``net_file`` (the embedded scenario's network), or no
    lanes (an external stream: the page draws where the vehicles have been)."""
    if net_file is None:
        return {"source": "stream", "lanes": []}
    from sumo_scenarios.routes import lane_shapes

    lanes = [
        {
            "id": ln.lane_id,
            "index": ln.index,
            "width": ln.width_m,
            "points": [[round(x, 2), round(y, 2)] for x, y in ln.points],
        }
        for ln in lane_shapes(net_file)
    ]
    return {"source": "scenario", "lanes": lanes}
