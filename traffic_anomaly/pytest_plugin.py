"""The pytest fixture ``tas_service``: a ``Client`` of a fresh local ``tas serve`` per test.

Registered through the ``pytest11`` entry point of the package, so installing it is enough::

    def test_my_producer(tas_service):
        tas_service.post_observations(my_observations)
        reward = tas_service.wait_for_solve()

The marker ``@pytest.mark.tas_service(scenario=True, token="...", env={...})`` passes its
arguments to ``traffic_anomaly.local.LocalService`` (default: no embedded scenario, no token).
The service runs in a directory of pytest's temporary tree (its database and ``tas-serve.log``)
and is stopped after the test, passed or failed; a failed test's report ends with the log.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from traffic_anomaly.client import Client
from traffic_anomaly.local import LocalService

_SERVICE = pytest.StashKey[LocalService]()
LOG_TAIL_CHARS = 20_000  # of the service's output in a failed test's report


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "tas_service(scenario=False, token=None, env=None): how the tas_service fixture starts "
        "its local service (traffic_anomaly.local.LocalService's arguments)",
    )


@pytest.fixture
def tas_service(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Client]:
    """A ``Client`` of ``tas serve`` started for this test on a free port (stopped after it)."""
    marker = request.node.get_closest_marker("tas_service")
    kwargs: dict[str, Any] = dict(marker.kwargs) if marker is not None else {}
    service = LocalService(data_dir=tmp_path_factory.mktemp("tas-service"), **kwargs)
    request.node.stash[_SERVICE] = service
    with service as client:
        yield client


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    report: pytest.TestReport = outcome.get_result()  # type: ignore[attr-defined]
    service = item.stash.get(_SERVICE, None)
    if service is not None and report.failed and call.when == "call":
        report.sections.append(("tas serve log", service.log()[-LOG_TAIL_CHARS:]))
