"""The tas_service fixture as a user meets it: a test file of their own, pytest run on it, nothing
but the installed plugin; the services it started are gone afterwards, also after a test that
raised."""

from __future__ import annotations

import importlib.metadata
import socket
import tomllib
from pathlib import Path

import pytest
from short_run import Run

from traffic_anomaly import pytest_plugin

pytestmark = [pytest.mark.integration, pytest.mark.sumo]
ROOT = Path(__file__).resolve().parents[2]
PLUGIN = "traffic_anomaly.pytest_plugin"

USER_TESTS = """
import json
from pathlib import Path

import pytest

OBSERVATIONS = {observations!r}
SEEN = Path({seen!r})


def note(url):
    with SEEN.open("a") as fh:
        fh.write(url + "\\n")


@pytest.mark.tas_service(env={{"TAS_SOLVER__PERIOD_S": "1"}})
def test_my_producer(tas_service):
    note(tas_service.url)
    with open(OBSERVATIONS) as fh:
        observations = [json.loads(line) for line in fh]
    assert tas_service.post_observations(observations, source="my-producer") == len(observations)
    reward = tas_service.wait_for_solve()
    assert reward.solve.status == "optimal"
    flagged = tas_service.anomalies()
    # a named producer's vehicles are answered as NAME:RUN:ID
    assert flagged.ids and set(flagged.ids) <= {{
        "my-producer:1:" + o["agent_id"] for o in observations
    }}


def test_a_body_that_raises(tas_service):
    note(tas_service.url)
    assert tas_service.health().status == "ok"
    raise RuntimeError("the body fails")
"""


def _serving(port: int) -> list[int]:
    """Processes whose command line is a `serve` on ``port``."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"serve" in args and str(port).encode() in args:
            found.append(int(d.name))
    return found


def _installed() -> bool:
    return any(ep.value == PLUGIN for ep in importlib.metadata.entry_points(group="pytest11"))


def test_the_entry_point_is_the_plugin() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    # named as its module: `-p traffic_anomaly.pytest_plugin` and the entry point are one plugin
    assert project["entry-points"]["pytest11"] == {PLUGIN: PLUGIN}
    assert pytest_plugin.__name__ == PLUGIN and callable(pytest_plugin.tas_service)


def test_a_users_tests_with_the_fixture(pytester: pytest.Pytester, short_run: Run) -> None:
    seen = pytester.path / "seen.txt"
    pytester.makepyfile(
        test_user=USER_TESTS.format(observations=str(short_run.path), seen=str(seen))
    )
    # installed (pip install), the entry point loads the plugin; from a checkout, -p does
    args = [] if _installed() else ["-p", PLUGIN]
    result = pytester.runpytest_subprocess(*args, timeout=300)
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*RuntimeError: the body fails*", "*tas serve log*"])
    urls = seen.read_text(encoding="utf-8").split()
    assert len(urls) == 2 and len(set(urls)) == 2  # a service of its own for each test
    # (a socket, not httpx: pytester drops the modules first imported during this test)
    for url in urls:
        port = int(url.rsplit(":", 1)[1])
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", port), timeout=5.0).close()
        assert _serving(port) == []
