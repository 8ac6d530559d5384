"""`tas serve` stops promptly on SIGINT and SIGTERM while a client holds /v1/events open."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import httpx
import pytest

from traffic_anomaly.local import LocalService

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_open_event_stream_does_not_hold_the_shutdown(
    sig: signal.Signals, tmp_path: Path
) -> None:
    service = LocalService(data_dir=tmp_path)
    service.start()
    try:
        assert service.process is not None
        received, ended = threading.Event(), threading.Event()

        def client() -> None:
            try:
                with httpx.stream("GET", f"{service.url}/v1/events", timeout=None) as r:
                    for chunk in r.iter_raw():
                        if b"event: road" in chunk:
                            received.set()
            except httpx.HTTPError:
                pass
            ended.set()

        threading.Thread(target=client, daemon=True).start()
        assert received.wait(10.0), "no road event"
        t0 = time.monotonic()
        service.process.send_signal(sig)
        # the stream's own bound is 60 s: an exit within 10 s means the shutdown ended it
        # (measured: 0.4-1.0 s)
        code = service.process.wait(timeout=10.0)
        assert time.monotonic() - t0 < 10.0
        # uvicorn shuts down gracefully, then re-raises SIGTERM (exit status -15) by design
        assert code in (0, -signal.SIGTERM), service.log()
        assert "Application shutdown complete" in service.log(), service.log()
        assert ended.wait(5.0), "the client's stream did not end"
    finally:
        service.stop()
