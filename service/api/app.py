"""The FastAPI app: ``create_app(settings)`` with a lifespan owning store, worker and scenario.

Routes are thin: they read the worker's published ``WorkerState`` (an immutable value swapped
atomically) or hand a validated batch to the store. The HTTP contract is ``shared/CONTRACT.md``
section 3.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import (
    FileResponse,
    JSONResponse,
    PlainTextResponse,
    Response,
)
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sse_starlette import EventSourceResponse

from observations.source import SOURCE_PATTERN
from service.api import event_payloads, events, schemas
from service.ingest import persist
from service.ingest.batches import BatchError
from service.ingest.feeder import ScenarioFeeder
from service.ingest.producers import SourceError, agent_key, check_source
from service.ingest.store import TrajectoryStore
from service.metrics import ServiceMetrics
from service.settings import Settings
from service.solving.read_cache import ReadBodies, Served, agents_body, anomalies_body, dumps
from service.solving.results import DetectionResult, WorkerState
from service.solving.worker import SolveWorker

log = logging.getLogger("tas.service")
STATIC_DIR = Path(__file__).parent / "static"  # the live page (GET /)
HEARTBEAT_S = 15.0  # [s] between comment lines on an event stream: proxies keep it open

_OBSERVATIONS_SCHEMA: dict[str, Any] = schemas.OBSERVATIONS_BODY
_BEARER = HTTPBearer(auto_error=False, description="TAS_API_TOKEN (POST endpoints only)")
# ?eps= re-thresholds the stored scores; finite, since JSON has no infinity
_Eps = Annotated[float | None, Query(ge=0.0, allow_inf_nan=False)]
_Source = Annotated[
    str | None,
    Query(
        pattern=SOURCE_PATTERN,
        description="the producer whose vehicle agent_id is (the agent's run: run, else the "
        "newest run of the producer that has the vehicle in the last solve)",
    ),
]
_Run = Annotated[int | None, Query(ge=1, le=2**62, description="with source: the run")]


def _error(status: int, loc: list[str | int], msg: str, kind: str) -> JSONResponse:
    return JSONResponse(
        status_code=status, content={"detail": [{"loc": loc, "msg": msg, "type": kind}]}
    )


CLOCK_DEGRADED_S = 60.0  # [s] of wall time: /healthz is degraded this long after a clock refusal


def _clock_refusing(store: TrajectoryStore) -> str | None:
    """Why ``/healthz`` is degraded while batches are refused for the clock; None when none
    was in the last ``CLOCK_DEGRADED_S`` seconds, or a batch was accepted after the latest
    (some producer is accepted: one that is refused does not make the service unhealthy)."""
    c = store.clock_refusals
    if c.last_wall_s is None:
        return None
    ago_s = time.monotonic() - c.last_wall_s
    accepted = store.accepted_wall_s
    if ago_s > CLOCK_DEGRADED_S or (accepted is not None and accepted > c.last_wall_s):
        return None
    return (
        f"observations refused for the clock ({c.count} batches since start, the latest "
        f"{ago_s:.0f} s ago): {c.last_message}"
    )


def _result_or_503(request: Request) -> tuple[WorkerState, DetectionResult, Served]:
    # one read of what the worker published: the state and its bodies belong together
    served: Served = request.app.state.worker.served
    st = served.state
    if st.result is None:
        raise HTTPException(status_code=503, detail="no solve has completed yet")
    return st, st.result, served


def _require_token(
    request: Request,
    _declared: Annotated[HTTPAuthorizationCredentials | None, Depends(_BEARER)],
) -> None:
    """401 unless the bearer token matches ``TAS_API_TOKEN`` (when set). ``_declared`` only
    puts the bearer scheme into the OpenAPI document; the header is checked here."""
    token = request.app.state.settings.api_token
    if token is None:
        return
    header = request.headers.get("authorization", "")
    scheme, _, given = header.partition(" ")
    ok = scheme.lower() == "bearer" and hmac.compare_digest(
        given.strip().encode(), token.get_secret_value().encode()
    )
    if not ok:
        request.app.state.metrics.rejected.labels(code="401").inc()
        raise HTTPException(
            status_code=401,
            detail="missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


async def _read_body(request: Request, limit: int) -> bytes | None:
    """The body, or None when it exceeds ``limit`` bytes (by Content-Length or while streaming)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        return None
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
    return b"".join(chunks)


_INT_DIGITS = 400  # an integer literal longer than this is parsed as a float (inf beyond 1e308)


def _parse_int(literal: str) -> int | float:
    # Python refuses int() of more than 4300 digits with a ValueError; every numeric field is
    # bounded far below 10^400, so such a literal becomes a float the field's check refuses
    return int(literal) if len(literal) <= _INT_DIGITS else float(literal)


def _parse_json(raw: bytes) -> Any:
    """The body as JSON; ``ValueError`` (JSONDecodeError, UnicodeDecodeError) or RecursionError
    (nesting deeper than the interpreter's stack) when it is not."""
    return json.loads(raw, parse_int=_parse_int)


def _agent_key(
    store: TrajectoryStore,
    res: DetectionResult,
    agent_id: str,
    source: str | None,
    run: int | None,
) -> str:
    """The window's agent that ``/v1/agents/{agent_id}`` names: ``agent_id`` itself, or with
    ``source`` that producer's vehicle in run ``run`` (default: its newest run in ``res``)."""
    if source is None:
        return agent_id
    if run is not None:
        return agent_key(source, run, agent_id)
    current = store.run_of(source)
    for k in range(0 if current is None else current.run, 0, -1):
        if res.agent(key := agent_key(source, k, agent_id)) is not None:
            return key
    return agent_key(source, 1, agent_id)  # not in the last solve: the 404 names it


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; the lifespan starts the worker (and the scenario unless disabled)."""
    cfg = settings if settings is not None else Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        disc = cfg.window.discretization()
        metrics = ServiceMetrics()
        # every accepted batch is committed here before the 202
        db = persist.open_log(cfg.data_dir) if cfg.persist else None
        store = TrajectoryStore(
            disc,
            cfg.window.length_s,
            max_agents=cfg.window.max_agents,
            max_agent_samples=cfg.window.max_agent_samples,
            max_skew_s=cfg.window.max_skew_s,
            clock_quorum=cfg.window.clock_quorum,
            journal=db,
        )
        pruner = (
            None if db is None else persist.Pruner(db, persist.RETENTION_WINDOWS * store.window_s)
        )
        metrics.watch_store(store)  # what the window's caps drop
        worker = SolveWorker(store, cfg, metrics)
        feeder = ScenarioFeeder(store, cfg.scenario, metrics) if cfg.scenario.enabled else None
        app.state.settings, app.state.metrics = cfg, metrics
        app.state.store, app.state.worker, app.state.feeder = store, worker, feeder
        net_file = cfg.scenario.config().net_file if cfg.scenario.enabled else None
        broker = events.EventBroker(
            lambda: worker.state,
            store.positions,
            event_payloads.grid_axes(disc),
            event_payloads.road_of(net_file),
        )
        app.state.events = broker
        metrics.watch_events(broker)
        try:
            if db is not None and pruner is not None:
                persist.restore(store, db)  # the window as it was, before anything else writes
                pruner.start()
            worker.start()
            worker.join_cluster()  # an unreachable --ray address stops the start here
            if feeder is not None:
                feeder.start()
            broker.start()
            yield
        finally:
            await broker.stop()
            if feeder is not None:
                feeder.stop()
            # HiGHS keeps its time limit: wait for a running solve rather than let the
            # interpreter exit under a native solver thread (that aborts the process)
            if not worker.stop(timeout_s=cfg.solver.time_limit_s + 10.0):
                log.warning("a solve was still running at shutdown")
            if pruner is not None:
                pruner.stop()
            if db is not None:
                db.close()

    app = FastAPI(
        title="traffic-anomaly-service",
        description="Reward-based detection of anomalous drivers (joint outlier-robust IRL).",
        version="0.1.0",
        lifespan=lifespan,
    )
    _add_routes(app)
    _add_page_routes(app)
    return app


def _add_page_routes(app: FastAPI) -> None:
    """The live page and its event stream (not in the OpenAPI document: a page and a stream)."""
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/v1/events", include_in_schema=False)
    async def event_stream(request: Request) -> EventSourceResponse:
        """Server-sent events: road, solve, positions (docs/service.md, "The live page")."""
        return EventSourceResponse(
            events.stream(request.app.state.events),
            ping=HEARTBEAT_S,
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )


def _add_routes(app: FastAPI) -> None:
    # healthz is async: it never needs a thread (reads never wait on solves or parsing)
    @app.get("/healthz", response_model=schemas.Health, response_model_exclude_unset=True)
    async def healthz(request: Request) -> dict[str, Any]:
        st: WorkerState = request.app.state.worker.state
        reasons = []
        feeder: ScenarioFeeder | None = request.app.state.feeder
        if feeder is not None and feeder.failure is not None:
            reasons.append(feeder.failure)
        if st.stale and st.reason:
            reasons.append(st.reason)
        clock = _clock_refusing(request.app.state.store)
        if clock is not None:
            reasons.append(clock)
        cluster = request.app.state.worker.cluster_problem
        if cluster is not None:
            reasons.append(cluster)
        body: dict[str, Any] = {"status": "degraded" if reasons else "ok"}
        if reasons:
            body["reason"] = "; ".join(reasons)
        body["solved"] = st.result is not None
        return body

    # the read bodies are serialised by the worker before it publishes an answer
    # (service.solving.read_cache); a request joins bytes instead of validating every agent object
    # through pydantic
    async def bodies(served: Served) -> ReadBodies:
        b = served.bodies
        # None only for an answer without a JSON body: built here to fail as it did before
        return b if b is not None else await run_in_threadpool(ReadBodies.build, served.state)

    def _json(body: bytes) -> Response:
        return Response(body, media_type="application/json")

    @app.get("/v1/reward", response_model=schemas.Reward, responses=schemas.responses(503))
    async def reward(request: Request) -> Response:
        _, _, served = _result_or_503(request)
        return _json((await bodies(served)).reward)

    @app.get("/v1/agents", response_model=schemas.AgentPage, responses=schemas.responses(503))
    async def agents(
        request: Request,
        flagged: bool | None = None,
        eps: _Eps = None,
        limit: Annotated[int, Query(ge=1, le=100_000)] = 1000,
        offset: Annotated[int, Query(ge=0)] = 0,
    ) -> Response:
        st, res, served = _result_or_503(request)
        if eps is None:
            return _json((await bodies(served)).agents_page(flagged, limit, offset))
        body = await run_in_threadpool(agents_body, st, res, flagged, eps, limit, offset)
        return _json(await run_in_threadpool(dumps, body))

    @app.get(
        "/v1/agents/{agent_id}", response_model=schemas.Agent, responses=schemas.responses(404, 503)
    )
    async def agent(
        request: Request,
        agent_id: str,
        eps: _Eps = None,
        source: _Source = None,
        run: _Run = None,
    ) -> Response:
        """One agent: ``agent_id`` as the answers name it (``NAME:RUN:ID`` for a named
        producer's), or the vehicle's own id with ``?source=NAME`` (and ``&run=K``)."""
        if run is not None and source is None:
            return _error(422, ["query", "run"], "run needs source", "missing")
        st, res, served = _result_or_503(request)
        key = _agent_key(request.app.state.store, res, agent_id, source, run)
        a = res.agent(key)
        if a is None:
            of = "" if source is None else f" of producer {source!r}"
            raise HTTPException(
                status_code=404, detail=f"agent {agent_id!r}{of} is not in the last solve"
            )
        if eps is None:
            return _json((await bodies(served)).agent[key])
        return _json(dumps(a.to_dict(res.states, eps)))

    @app.get("/v1/anomalies", response_model=schemas.Anomalies, responses=schemas.responses(503))
    async def anomalies(request: Request, eps: _Eps = None) -> Response:
        st, res, served = _result_or_503(request)
        if eps is None:
            return _json((await bodies(served)).anomalies)
        body = await run_in_threadpool(anomalies_body, st, res, eps)
        return _json(await run_in_threadpool(dumps, body))

    @app.post(
        "/v1/observations",
        status_code=202,
        openapi_extra=_OBSERVATIONS_SCHEMA,
        dependencies=[Depends(_require_token)],
        response_model=schemas.Accepted,
        responses=schemas.responses(401, 413, 422),
    )
    async def observations(request: Request) -> Response:
        metrics: ServiceMetrics = request.app.state.metrics
        limit = request.app.state.settings.max_body_bytes
        raw = await _read_body(request, limit)
        if raw is None:
            metrics.rejected.labels(code="413").inc()
            return _error(413, ["body"], f"body larger than {limit} bytes", "too_large")
        try:  # in a thread: a body of megabytes takes a while and the event loop must not wait
            body = await run_in_threadpool(_parse_json, raw)
        except (ValueError, RecursionError) as e:
            metrics.rejected.labels(code="422").inc()
            metrics.refused.labels(reason="json").inc()
            return _error(422, ["body"], f"invalid JSON: {str(e)[:200]}", "json_invalid")
        if not isinstance(body, dict) or not isinstance(body.get("observations"), list):
            metrics.rejected.labels(code="422").inc()
            metrics.refused.labels(reason="json").inc()
            return _error(
                422, ["body", "observations"], 'body must be {"observations": [...]}', "missing"
            )
        try:
            source = check_source(body.get("source"))
        except SourceError as e:
            metrics.rejected.labels(code="422").inc()
            metrics.refused.labels(reason="field").inc()
            return _error(422, ["body", "source"], e.message, "value_error")
        store: TrajectoryStore = request.app.state.store
        try:
            n = await run_in_threadpool(store.add_dicts, body["observations"], source)
        except BatchError as e:
            metrics.rejected.labels(code="422").inc()
            metrics.refused.labels(reason=e.reason).inc()
            return _error(422, ["body", "observations", e.index, e.field], e.message, "value_error")
        except persist.PersistError as e:  # not committed, so not stored: the client may retry
            log.error("%s", e)
            metrics.rejected.labels(code="503").inc()
            return _error(503, ["body"], str(e), "not_persisted")
        metrics.observe_ingest(n, "http")
        return JSONResponse(status_code=202, content={"accepted": n})

    @app.post(
        "/v1/solve",
        dependencies=[Depends(_require_token)],
        response_model=schemas.Solve,
        responses=schemas.responses(401),
    )
    async def solve(request: Request) -> dict[str, Any]:
        """Solve now; concurrent calls share one solve (``SolveWorker.request_solve``)."""
        worker: SolveWorker = request.app.state.worker
        summary = await asyncio.wrap_future(worker.request_solve())
        return summary.to_dict()

    @app.get("/v1/scenario", response_model=schemas.Scenario, response_model_exclude_unset=True)
    def scenario(request: Request) -> dict[str, Any]:
        """The embedded scenario: settings, runs, failure, and its ground truth (evaluation)."""
        feeder: ScenarioFeeder | None = request.app.state.feeder
        if feeder is None:
            return {"enabled": False}
        return {
            "enabled": True,
            "settings": feeder.settings.model_dump(),
            "runs_started": feeder.runs + 1,
            "failure": feeder.failure,
            "labels": feeder.labels(),
        }

    @app.get("/metrics", response_class=PlainTextResponse)
    def metrics(request: Request) -> Response:
        m: ServiceMetrics = request.app.state.metrics
        feeder: ScenarioFeeder | None = request.app.state.feeder
        if feeder is not None:  # labels known: how long anomalous drivers went unflagged
            m.observe_delays(request.app.state.worker.flags.delays(feeder.labels()))
        return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)
