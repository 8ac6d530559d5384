"""The Python face of traffic-anomaly-service: detection in one call, a client for the HTTP
service, and a local service for tests (docs/python.md).

- ``detect(observations)`` (``traffic_anomaly.offline``): a path, a pandas DataFrame or an
  iterable of observation objects in, the ``tas detect`` result out (``DetectionResult``).
- ``Client(url, token=None)`` and ``AsyncClient`` (``traffic_anomaly.client``): typed methods
  for every endpoint of the HTTP API; errors as exceptions carrying the service's message
  (``traffic_anomaly.errors``).
- ``LocalService`` (``traffic_anomaly.local``): ``tas serve`` on a free port in its own data
  directory, as a context manager; the pytest fixture ``tas_service``
  (``traffic_anomaly.pytest_plugin``, registered when the package is installed).

Names load on first use: importing the package (or its client) loads neither the detector
(numpy, scipy, HiGHS) nor pandas.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from traffic_anomaly.client import AsyncClient, Client
    from traffic_anomaly.errors import (
        InvalidRequest,
        NotFound,
        NotSolved,
        PayloadTooLarge,
        ServiceError,
        Unauthorized,
        Unreachable,
    )
    from traffic_anomaly.local import LocalService, LocalServiceError
    from traffic_anomaly.offline import DetectionResult, detect
    from traffic_anomaly.records import InputError
    from traffic_anomaly.responses import Agent, Agents, Health, Reward, Scenario, Solve, Window

_WHERE = {
    "detect": "offline",
    "DetectionResult": "offline",
    "InputError": "records",
    "Client": "client",
    "AsyncClient": "client",
    "ServiceError": "errors",
    "Unauthorized": "errors",
    "NotFound": "errors",
    "PayloadTooLarge": "errors",
    "InvalidRequest": "errors",
    "NotSolved": "errors",
    "Unreachable": "errors",
    "Agent": "responses",
    "Agents": "responses",
    "Health": "responses",
    "Reward": "responses",
    "Scenario": "responses",
    "Solve": "responses",
    "Window": "responses",
    "LocalService": "local",
    "LocalServiceError": "local",
}
__all__ = [
    "Agent",
    "Agents",
    "AsyncClient",
    "Client",
    "DetectionResult",
    "Health",
    "InputError",
    "InvalidRequest",
    "LocalService",
    "LocalServiceError",
    "NotFound",
    "NotSolved",
    "PayloadTooLarge",
    "Reward",
    "Scenario",
    "ServiceError",
    "Solve",
    "Unauthorized",
    "Unreachable",
    "Window",
    "detect",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'traffic_anomaly' has no attribute {name!r}")
    return getattr(importlib.import_module(f"traffic_anomaly.{module}"), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
