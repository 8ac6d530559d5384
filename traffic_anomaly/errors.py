"""The service's refusals as exceptions, each carrying the service's own message.

Every error is a ``ServiceError`` with the request (``method``, ``path``), the HTTP ``status``
(None when the service could not be reached) and the service's ``detail``, verbatim: a string
(401, 404, 503) or the list of ``{"loc", "msg", "type"}`` items that name what was wrong (413,
422). The message reads ``POST /v1/observations: HTTP 422: observations[3].gap: ...``.
"""

from __future__ import annotations

import json
from typing import Any


class ServiceError(Exception):
    """The service refused a request, failed, or could not be reached."""

    def __init__(
        self, method: str, path: str, status: int | None, detail: Any, note: str = ""
    ) -> None:
        self.method = method
        self.path = path
        self.status = status
        self.detail = detail
        where = "unreachable" if status is None else f"HTTP {status}"
        super().__init__(f"{method} {path}: {where}: {describe(detail)}{note}")


class Unauthorized(ServiceError):
    """401: the service has a token (``TAS_API_TOKEN``) and the request's was missing or wrong."""


class NotFound(ServiceError):
    """404: e.g. an agent that is not in the last solve."""


class PayloadTooLarge(ServiceError):
    """413: a single observation's body exceeds ``TAS_MAX_BODY_BYTES`` (larger batches are
    split by the client)."""


class InvalidRequest(ServiceError):
    """422: an invalid observation or parameter; ``errors`` are the service's items, each
    naming the place (``loc``) and what is wrong (``msg``). ``accepted``: the observations of
    the same ``post_observations`` call accepted before the refused batch."""

    def __init__(
        self, method: str, path: str, status: int | None, detail: Any, note: str = ""
    ) -> None:
        super().__init__(method, path, status, detail, note)
        self.accepted = 0

    @property
    def errors(self) -> list[dict[str, Any]]:
        d = self.detail
        return [e for e in d if isinstance(e, dict)] if isinstance(d, list) else []


class NotSolved(ServiceError):
    """503 on a read: no solve has completed yet."""


class Unreachable(ServiceError):
    """No answer: the connection failed or timed out (after the client's retries)."""


_BY_STATUS: dict[int, type[ServiceError]] = {
    401: Unauthorized,
    404: NotFound,
    413: PayloadTooLarge,
    422: InvalidRequest,
    503: NotSolved,
}


def describe(detail: Any) -> str:
    """The service's detail in one line: ``observations[3].gap: must be ...`` per item."""
    if isinstance(detail, list):
        parts = []
        for e in detail:
            if isinstance(e, dict) and "msg" in e:
                parts.append(f"{_place(e.get('loc', []))}: {e['msg']}")
            else:
                parts.append(str(e))
        return "; ".join(parts)
    return str(detail)


def _place(loc: list[Any]) -> str:
    """``["body", "observations", 3, "gap"]`` as ``observations[3].gap``."""
    out = ""
    for part in loc[1:] if loc[:1] == ["body"] else loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "body"


def error_for(method: str, path: str, status: int, text: str) -> ServiceError:
    """The exception of an error answer: the class of its status, the service's ``detail``
    (the body itself when it is not the API's JSON error)."""
    try:
        body = json.loads(text)
        detail = body["detail"] if isinstance(body, dict) and "detail" in body else body
    except ValueError:
        detail = text[:500]
    if status == 503 and method != "GET":  # a POST's 503: not stored, retried, then given up
        return ServiceError(method, path, status, detail)
    return _BY_STATUS.get(status, ServiceError)(method, path, status, detail)
