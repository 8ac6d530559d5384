"""What each endpoint of the HTTP API sends, and the rules both clients share: batching, the
retry policy, and when an answer is new enough for ``wait_for_solve``."""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from observations.record import Observation
from traffic_anomaly.records import frame_records, is_dataframe
from traffic_anomaly.responses import Reward

OBSERVATIONS = "/v1/observations"
BATCH_SIZE = 5000  # observations per POST: about 1 MB of JSON, the order of the body limit
SOLVE_TIMEOUT_S = 600.0  # [s] POST /v1/solve waits for the solve (TAS_SOLVER__TIME_LIMIT_S)
MAX_BACKOFF_S = 30.0  # [s] between two attempts at most
MAX_RETRY_AFTER_S = 60.0  # [s] a Retry-After header honoured up to this


@dataclass(frozen=True)
class Call:
    """One request: method, path, query parameters, JSON body (bytes)."""

    method: str
    path: str
    params: dict[str, Any] | None = None
    body: bytes | None = None


def _query(**params: Any) -> dict[str, Any] | None:
    out = {k: (str(v).lower() if isinstance(v, bool) else v) for k, v in params.items()}
    return {k: v for k, v in out.items() if v is not None} or None


def agents(flagged: bool | None, eps: float | None, limit: int | None, offset: int | None) -> Call:
    return Call("GET", "/v1/agents", _query(flagged=flagged, eps=eps, limit=limit, offset=offset))


def agent(
    agent_id: str, eps: float | None, source: str | None = None, run: int | None = None
) -> Call:
    from urllib.parse import quote

    query = _query(eps=eps, source=source, run=run)
    return Call("GET", f"/v1/agents/{quote(agent_id, safe='')}", query)


def anomalies(eps: float | None) -> Call:
    return Call("GET", "/v1/anomalies", _query(eps=eps))


def _plain(v: Any) -> Any:
    """A numpy scalar (pandas' cells) as its Python value, for JSON."""
    item = getattr(v, "item", None)
    if callable(item):
        return item()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def post(batch: list[dict[str, Any]], source: str | None) -> Call:
    """``POST /v1/observations`` of one batch, named by its producer when ``source`` is given."""
    body: dict[str, Any] = {"observations": batch}
    if source is not None:
        body = {"source": source, **body}
    text = json.dumps(body, default=_plain, allow_nan=False, separators=(",", ":"))
    return Call("POST", OBSERVATIONS, body=text.encode("utf-8"))


def batches(
    observations: Iterable[Observation | Mapping[str, Any]] | Any, size: int
) -> Iterator[list[dict[str, Any]]]:
    """The observations (``Observation`` values, objects, or the rows of a pandas DataFrame
    with the contract's columns) as JSON objects, ``size`` at a time."""
    if size < 1:
        raise ValueError(f"batch_size must be >= 1, got {size}")
    if is_dataframe(observations):
        observations = (d for _, d in frame_records(observations))
    batch: list[dict[str, Any]] = []
    for o in observations:
        batch.append(o.to_dict() if isinstance(o, Observation) else dict(o))
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch


def transient(status: int) -> bool:
    """An answer worth another attempt: too many requests, or the service failing for now."""
    return status == 429 or status >= 500


def next_delay(delay: float, retry_after: str | None) -> float:
    """The wait before the next attempt: ``delay``, or the service's Retry-After when longer."""
    if retry_after and retry_after.replace(".", "", 1).isdigit():
        return max(delay, min(float(retry_after), MAX_RETRY_AFTER_S))
    return delay


def item_note(detail: Any, offset: int, accepted: int) -> str:
    """Where a refused batch's first bad item lies among the observations of the call."""
    if isinstance(detail, list) and detail and isinstance(detail[0], dict):
        loc = detail[0].get("loc", [])
        if len(loc) >= 3 and loc[:2] == ["body", "observations"] and isinstance(loc[2], int):
            return (
                f" (observation {offset + loc[2]} of those given; the {accepted} before its "
                "batch were accepted)"
            )
    return f" (the {accepted} observations before this batch were accepted)" if accepted else ""


Mark = dt.datetime | Reward | None


def is_newer(answer: Reward, after: Mark) -> bool:
    """Whether ``answer`` is what ``wait_for_solve(after)`` waits for: any answer (None), one
    solved after the ``Reward`` given, or one whose window the service read after the time given
    (a naive time is local), so that it holds everything accepted before that time."""
    if after is None:
        return True
    if isinstance(after, Reward):
        return answer.solved_at > after.solved_at
    read = answer.window.taken_at or answer.solved_at
    return read > (after if after.tzinfo is not None else after.astimezone())
