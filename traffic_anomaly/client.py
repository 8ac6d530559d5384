"""``Client(url, token=None)``: the HTTP API (``shared/CONTRACT.md`` section 3) from Python.

One method per endpoint, each returning a typed answer (``traffic_anomaly.responses``) or
raising a ``traffic_anomaly.errors.ServiceError`` that carries the service's message (401
``Unauthorized``, 404 ``NotFound``, 422 ``InvalidRequest``, 503 ``NotSolved``, ...).
``post_observations`` sends batches and retries what may pass later (a failed connection, a
timeout, 429, 5xx) with exponential backoff, honouring ``Retry-After``; a 413 splits the batch
in two. ``wait_for_solve`` polls ``GET /v1/reward`` until an answer holds what was posted.
``AsyncClient`` has the same methods as coroutines.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import os
import time
from collections.abc import Iterable, Mapping
from types import TracebackType
from typing import Any, Self

import httpx

from observations.record import Observation
from traffic_anomaly import calls
from traffic_anomaly.calls import Call, Mark
from traffic_anomaly.errors import (
    InvalidRequest,
    NotSolved,
    ServiceError,
    Unreachable,
    error_for,
)
from traffic_anomaly.responses import Agent, Agents, Health, Reward, Scenario, Solve

Observations = Iterable[Observation | Mapping[str, Any]] | Any  # Any: a pandas DataFrame
TOKEN_ENV = "TAS_API_TOKEN"


def token_from_env(token: str | None = None) -> str | None:
    """``token``, or else the environment's ``TAS_API_TOKEN`` (unset or empty: none): the rule
    of the posting tools' ``--token``. ``Client`` itself reads no environment."""
    return token if token is not None else os.environ.get(TOKEN_ENV) or None


class _Base:
    def __init__(
        self,
        url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        retries: int = 6,
        backoff_s: float = 0.5,
    ) -> None:
        if retries < 0 or backoff_s < 0:
            raise ValueError("retries and backoff_s must be >= 0")
        self.url = url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s
        self.retries = retries
        self.backoff_s = backoff_s
        self.accepted = 0  # observations the service accepted from this client
        # when this client's last batch was accepted: wait_for_solve() waits for a window
        # read after it
        self.posted_at: dt.datetime | None = None

    def _headers(self, call: Call) -> dict[str, str]:
        h = {"Accept": "application/json"}
        if call.body is not None:
            h["Content-Type"] = "application/json"
        if self.token is not None:
            h["Authorization"] = f"Bearer {self.token}"
        return h

    @staticmethod
    def _checked(call: Call, r: httpx.Response) -> httpx.Response:
        if r.status_code >= 400:
            raise error_for(call.method, call.path, r.status_code, r.text)
        return r

    @staticmethod
    def _unreachable(call: Call, e: httpx.TransportError, note: str = "") -> Unreachable:
        return Unreachable(call.method, call.path, None, f"{type(e).__name__}: {e}", note)

    def _accepted(self, r: httpx.Response, n: int) -> int:
        got = int(r.json().get("accepted", n))
        self.accepted += got
        self.posted_at = dt.datetime.now(dt.UTC)
        return got

    @staticmethod
    def _refused(call: Call, r: httpx.Response, offset: int, accepted: int) -> ServiceError:
        e = error_for(call.method, call.path, r.status_code, r.text)
        if isinstance(e, InvalidRequest):
            note = calls.item_note(e.detail, offset, accepted)
            e = InvalidRequest(call.method, call.path, r.status_code, e.detail, note)
            e.accepted = accepted
        return e

    @staticmethod
    def _timed_out(after: Mark, timeout_s: float, latest: Reward | None) -> TimeoutError:
        seen = "no answer yet" if latest is None else f"latest solved at {latest.solved_at}"
        return TimeoutError(
            f"no answer newer than {after} within {timeout_s:g} s ({seen}); the service "
            "solves every TAS_SOLVER__PERIOD_S seconds when new observations came in, and "
            "POST /v1/solve (solve()) solves now"
        )


class Client(_Base):
    """A synchronous client of a running service at ``url`` (e.g. ``http://127.0.0.1:8000``);
    ``token``: the service's ``TAS_API_TOKEN``, sent as a bearer token. A context manager."""

    def __init__(
        self,
        url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        retries: int = 6,
        backoff_s: float = 0.5,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(url, token, timeout_s=timeout_s, retries=retries, backoff_s=backoff_s)
        self._http = httpx.Client(base_url=self.url, timeout=timeout_s, transport=transport)

    def _send(self, call: Call, timeout_s: float | None = None) -> httpx.Response:
        try:
            return self._http.request(
                call.method,
                call.path,
                params=call.params,
                content=call.body,
                headers=self._headers(call),
                timeout=self.timeout_s if timeout_s is None else timeout_s,
            )
        except httpx.TransportError as e:
            raise self._unreachable(call, e) from e

    def _json(self, call: Call, timeout_s: float | None = None) -> Any:
        return self._checked(call, self._send(call, timeout_s)).json()

    def health(self) -> Health:
        """``GET /healthz``."""
        return Health.of(self._json(Call("GET", "/healthz")))

    def reward(self) -> Reward:
        """``GET /v1/reward``: R_0, the window, the solve (``NotSolved`` before the first)."""
        return Reward.of(self._json(Call("GET", "/v1/reward")))

    def agents(
        self,
        *,
        flagged: bool | None = None,
        eps: float | None = None,
        limit: int | None = None,
        offset: int | None = None,
    ) -> Agents:
        """``GET /v1/agents``: every agent of the last solve (``flagged``: only those; ``eps``:
        re-thresholded; ``limit``/``offset``: a page, the service's default limit 1000)."""
        return Agents.of(self._json(calls.agents(flagged, eps, limit, offset)))

    def agent(
        self,
        agent_id: str,
        *,
        eps: float | None = None,
        source: str | None = None,
        run: int | None = None,
    ) -> Agent:
        """``GET /v1/agents/{agent_id}`` (``NotFound`` when it is not in the last solve): the
        window's agent id (``NAME:RUN:ID`` for a named producer's vehicle), or a producer's
        vehicle id with ``source`` (its newest run in the last solve, or ``run``)."""
        return Agent.of(self._json(calls.agent(agent_id, eps, source, run)))

    def anomalies(self, *, eps: float | None = None) -> Agents:
        """``GET /v1/anomalies``: the flagged agents, largest score first."""
        return Agents.of(self._json(calls.anomalies(eps)))

    def scenario(self) -> Scenario:
        """``GET /v1/scenario``: the embedded scenario's settings and ground truth."""
        return Scenario.of(self._json(Call("GET", "/v1/scenario")))

    def metrics(self) -> str:
        """``GET /metrics``: the Prometheus text."""
        call = Call("GET", "/metrics")
        return self._checked(call, self._send(call)).text

    def solve(self, *, timeout_s: float = calls.SOLVE_TIMEOUT_S) -> Solve:
        """``POST /v1/solve``: solve now on everything accepted, wait for it, its summary."""
        return Solve.of(self._json(Call("POST", "/v1/solve"), timeout_s))

    def post_observations(
        self,
        observations: Observations,
        *,
        source: str | None = None,
        batch_size: int = calls.BATCH_SIZE,
    ) -> int:
        """``POST /v1/observations`` of ``Observation`` values, objects with the contract's
        fields or a pandas DataFrame's rows, in batches of ``batch_size``, named ``source`` when
        given; returns how many the service accepted. A refused batch raises (``InvalidRequest``
        naming the observation among those given, with ``accepted``: the count before it);
        the batches before it stay accepted, none of the refused one is stored."""
        total, offset = 0, 0
        for batch in calls.batches(observations, batch_size):
            total += self._post(batch, source, offset, total)
            offset += len(batch)
        return total

    def _post(self, batch: list[dict[str, Any]], source: str | None, offset: int, done: int) -> int:
        call = calls.post(batch, source)
        r = self._attempts(call)
        if r.status_code == 413 and len(batch) > 1:
            half = len(batch) // 2
            first = self._post(batch[:half], source, offset, done)
            return first + self._post(batch[half:], source, offset + half, done + first)
        if r.status_code >= 400:
            raise self._refused(call, r, offset, done)
        return self._accepted(r, len(batch))

    def _attempts(self, call: Call) -> httpx.Response:
        delay = self.backoff_s
        last: ServiceError | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(delay)
                delay = min(2.0 * delay, calls.MAX_BACKOFF_S)
            try:
                r = self._send(call)
            except Unreachable as e:
                last = e
                continue
            if not calls.transient(r.status_code):
                return r
            last = self._refused(call, r, 0, 0)
            delay = calls.next_delay(delay, r.headers.get("Retry-After"))
        assert last is not None
        raise type(last)(
            last.method, last.path, last.status, last.detail, f" ({self.retries + 1} attempts)"
        )

    def wait_for_solve(
        self, after: Mark = None, *, timeout_s: float = 120.0, poll_s: float = 0.25
    ) -> Reward:
        """The first answer newer than ``after``: a ``Reward`` you hold (the next one after
        it), or a time (an answer whose window the service read after it, so it holds every
        observation accepted before). Default: this client's last accepted batch, or any
        answer when it posted none. ``TimeoutError`` after ``timeout_s``."""
        after = self.posted_at if after is None else after
        deadline = time.monotonic() + timeout_s
        latest = None
        while True:
            try:
                latest = self.reward()
            except NotSolved:
                pass
            if latest is not None and calls.is_newer(latest, after):
                return latest
            if time.monotonic() >= deadline:
                raise self._timed_out(after, timeout_s, latest)
            time.sleep(poll_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class AsyncClient(_Base):
    """``Client``'s methods as coroutines (``httpx.AsyncClient``); ``async with`` closes it."""

    def __init__(
        self,
        url: str,
        token: str | None = None,
        *,
        timeout_s: float = 30.0,
        retries: int = 6,
        backoff_s: float = 0.5,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        super().__init__(url, token, timeout_s=timeout_s, retries=retries, backoff_s=backoff_s)
        self._http = httpx.AsyncClient(base_url=self.url, timeout=timeout_s, transport=transport)

    async def _send(self, call: Call, timeout_s: float | None = None) -> httpx.Response:
        try:
            return await self._http.request(
                call.method,
                call.path,
                params=call.params,
                content=call.body,
                headers=self._headers(call),
                timeout=self.timeout_s if timeout_s is None else timeout_s,
            )
        except httpx.TransportError as e:
            raise self._unreachable(call, e) from e

    async def _json(self, call: Call, timeout_s: float | None = None) -> Any:
        return self._checked(call, await self._send(call, timeout_s)).json()

    async def health(self) -> Health:
        return Health.of(await self._json(Call("GET", "/healthz")))

    async def reward(self) -> Reward:
        return Reward.of(await self._json(Call("GET", "/v1/reward")))

    async def agents(
        self,
        *,
        flagged: bool | None = None,
        eps: float | None = None,
        limit: int | None = None,
        offset: int | None = None,
    ) -> Agents:
        return Agents.of(await self._json(calls.agents(flagged, eps, limit, offset)))

    async def agent(
        self,
        agent_id: str,
        *,
        eps: float | None = None,
        source: str | None = None,
        run: int | None = None,
    ) -> Agent:
        return Agent.of(await self._json(calls.agent(agent_id, eps, source, run)))

    async def anomalies(self, *, eps: float | None = None) -> Agents:
        return Agents.of(await self._json(calls.anomalies(eps)))

    async def scenario(self) -> Scenario:
        return Scenario.of(await self._json(Call("GET", "/v1/scenario")))

    async def metrics(self) -> str:
        call = Call("GET", "/metrics")
        return self._checked(call, await self._send(call)).text

    async def solve(self, *, timeout_s: float = calls.SOLVE_TIMEOUT_S) -> Solve:
        return Solve.of(await self._json(Call("POST", "/v1/solve"), timeout_s))

    async def post_observations(
        self,
        observations: Observations,
        *,
        source: str | None = None,
        batch_size: int = calls.BATCH_SIZE,
    ) -> int:
        total, offset = 0, 0
        for batch in calls.batches(observations, batch_size):
            total += await self._post(batch, source, offset, total)
            offset += len(batch)
        return total

    async def _post(
        self, batch: list[dict[str, Any]], source: str | None, offset: int, done: int
    ) -> int:
        call = calls.post(batch, source)
        r = await self._attempts(call)
        if r.status_code == 413 and len(batch) > 1:
            half = len(batch) // 2
            first = await self._post(batch[:half], source, offset, done)
            return first + await self._post(batch[half:], source, offset + half, done + first)
        if r.status_code >= 400:
            raise self._refused(call, r, offset, done)
        return self._accepted(r, len(batch))

    async def _attempts(self, call: Call) -> httpx.Response:
        delay = self.backoff_s
        last: ServiceError | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, calls.MAX_BACKOFF_S)
            try:
                r = await self._send(call)
            except Unreachable as e:
                last = e
                continue
            if not calls.transient(r.status_code):
                return r
            last = self._refused(call, r, 0, 0)
            delay = calls.next_delay(delay, r.headers.get("Retry-After"))
        assert last is not None
        raise type(last)(
            last.method, last.path, last.status, last.detail, f" ({self.retries + 1} attempts)"
        )

    async def wait_for_solve(
        self, after: Mark = None, *, timeout_s: float = 120.0, poll_s: float = 0.25
    ) -> Reward:
        after = self.posted_at if after is None else after
        deadline = time.monotonic() + timeout_s
        latest = None
        while True:
            try:
                latest = await self.reward()
            except NotSolved:
                pass
            if latest is not None and calls.is_newer(latest, after):
                return latest
            if time.monotonic() >= deadline:
                raise self._timed_out(after, timeout_s, latest)
            await asyncio.sleep(poll_s)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()
