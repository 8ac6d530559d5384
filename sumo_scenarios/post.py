"""Streaming observations into a running service: batched ``POST {url}/v1/observations``.

Transient failures (connection errors, timeouts, 429, 5xx) are retried with exponential backoff
(honouring ``Retry-After``); a 413 splits the batch in two; any other 4xx (401 wrong token,
422 invalid item) is an error that names the status and the service's answer. With ``source``
every batch names its producer (``{"source": NAME, "observations": [...]}``), so the service
keeps this stream's vehicles apart from every other producer's and starts a new run of it when
its time goes back (a restart).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import httpx

from observations.record import Observation

TOKEN_ENV = "TAS_API_TOKEN"


class PostError(RuntimeError):
    """The service refused observations or stayed unreachable."""


class ObservationPoster:
    """Posts batches of observations; context manager owning an ``httpx.Client``."""

    def __init__(
        self,
        url: str,
        *,
        token: str | None = None,
        source: str | None = None,
        max_retries: int = 6,
        backoff_s: float = 0.5,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.endpoint = url.rstrip("/") + "/v1/observations"
        self.source = source  # the producer's name in every batch; None: the unnamed stream
        token = token if token is not None else os.environ.get(TOKEN_ENV) or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._client = httpx.Client(headers=headers, timeout=timeout_s, transport=transport)
        self.max_retries = max_retries
        self.backoff_s = backoff_s
        self._sleep = sleep
        self.accepted = 0  # observations the service accepted so far
        self.requests = 0

    def post(self, observations: Sequence[Observation]) -> int:
        """Post one batch (split on 413); returns the number the service accepted."""
        if not observations:
            return 0
        body: dict[str, Any] = {"observations": [o.to_dict() for o in observations]}
        if self.source is not None:
            body["source"] = self.source
        response = self._send(body)
        if response.status_code == 413 and len(observations) > 1:
            half = len(observations) // 2
            return self.post(observations[:half]) + self.post(observations[half:])
        if response.status_code != 202:
            raise PostError(
                f"POST {self.endpoint}: HTTP {response.status_code}: {response.text[:500]}"
            )
        n = int(response.json().get("accepted", len(observations)))
        self.accepted += n
        return n

    def _send(self, body: dict[str, Any]) -> httpx.Response:
        delay = self.backoff_s
        last = ""
        for attempt in range(self.max_retries + 1):
            if attempt:
                self._sleep(delay)
                delay = min(delay * 2.0, 30.0)
            try:
                self.requests += 1
                response = self._client.post(self.endpoint, json=body)
            except httpx.TransportError as exc:  # connection refused, reset, timeout
                last = f"{type(exc).__name__}: {exc}"
                continue
            if response.status_code == 429 or response.status_code >= 500:
                last = f"HTTP {response.status_code}: {response.text[:200]}"
                retry_after = response.headers.get("Retry-After", "")
                if retry_after.replace(".", "", 1).isdigit():
                    delay = max(delay, min(float(retry_after), 60.0))
                continue
            return response
        raise PostError(
            f"POST {self.endpoint} failed after {self.max_retries + 1} attempts: {last}"
        )

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> ObservationPoster:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
