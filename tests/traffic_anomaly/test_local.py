"""LocalService: a service that cannot start says why; one that does not stop is killed."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from traffic_anomaly import LocalService, LocalServiceError

pytestmark = pytest.mark.integration


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_a_service_that_cannot_start_names_the_reason(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="env: settings are TAS_.* variables, got HOME"):
        LocalService(env={"HOME": "/"})
    bad = LocalService(env={"TAS_WINDOW__LENGTH_S": "-1"}, data_dir=tmp_path)
    with pytest.raises(LocalServiceError, match=r"(?s)exited with status 2.*TAS_WINDOW__LENGTH_S"):
        bad.start()
    assert bad.process is None


def test_a_service_that_does_not_stop_is_killed(tmp_path: Path) -> None:
    service = LocalService(stop_timeout_s=1.0, data_dir=tmp_path)
    client = service.start()
    assert client.health().status == "ok"
    assert service.process is not None
    pid = service.process.pid
    os.kill(pid, signal.SIGSTOP)  # deaf to the SIGINT that stops it
    assert service.stop() == -signal.SIGKILL
    assert not _alive(pid) and service.process is None
