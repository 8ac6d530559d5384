"""`tas serve` stops promptly on SIGINT and SIGTERM while a client holds /v1/events open."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.integration


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_open_event_stream_does_not_hold_the_shutdown(
    sig: signal.Signals, tmp_path: Path
) -> None:
    port = _free_port()
    env = dict(os.environ, TAS_DATA_DIR=str(tmp_path))
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--no-scenario", "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/healthz", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        received, ended = threading.Event(), threading.Event()

        def client() -> None:
            try:
                with httpx.stream("GET", f"{url}/v1/events", timeout=None) as r:
                    for chunk in r.iter_raw():
                        if b"event: road" in chunk:
                            received.set()
            except httpx.HTTPError:
                pass
            ended.set()

        threading.Thread(target=client, daemon=True).start()
        assert received.wait(10.0), "no road event"
        t0 = time.monotonic()
        proc.send_signal(sig)
        # the stream's own bound is 60 s: an exit within 10 s means the shutdown ended it
        # (measured: 0.4-1.0 s)
        _, err = proc.communicate(timeout=10.0)
        assert time.monotonic() - t0 < 10.0
        # uvicorn shuts down gracefully, then re-raises SIGTERM (exit status -15) by design
        assert proc.returncode in (0, -signal.SIGTERM), err
        assert b"Application shutdown complete" in err, err
        assert ended.wait(5.0), "the client's stream did not end"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
