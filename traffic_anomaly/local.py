"""``LocalService``: ``tas serve`` on a free loopback port, in its own data directory, for tests.

``with LocalService() as client:`` starts the service (``--no-scenario`` unless
``scenario=True``) with this interpreter, waits until ``/healthz`` answers, hands back a
``Client`` and, on leaving, even when the body raised, stops it: SIGINT (the graceful shutdown
that ends the scenario's SUMO child), then SIGKILL to its whole process group after
``stop_timeout_s``. The service reads none of the caller's ``TAS_*`` variables: its settings are
``env`` (``{"TAS_SOLVER__PERIOD_S": "1"}``), so a test runs the same in every shell. Its output
goes to ``tas-serve.log`` in the data directory.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import IO

from traffic_anomaly.client import Client
from traffic_anomaly.errors import Unreachable

LOG_NAME = "tas-serve.log"
PORT_ATTEMPTS = 3  # a port found free may be taken before the service binds it: try another


class LocalServiceError(RuntimeError):
    """The service exited or did not answer in time; the message ends with its output."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port of ``host`` nobody listens on now."""
    with socket.socket() as s:
        s.bind((host, 0))
        port: int = s.getsockname()[1]
        return port


class LocalService:
    """``tas serve`` in a child process; ``start()`` returns its ``Client``, ``stop()`` ends it.

    ``scenario``: with the embedded SUMO scenario streaming into it (default: external ingest
    only); ``token``: the service's ``TAS_API_TOKEN`` (the client sends it); ``env``: further
    settings; ``data_dir``: the database and the log (default: a temporary directory removed
    on ``stop``). Attributes once started: ``url``, ``port``, ``process``, ``log_path``,
    ``client``."""

    def __init__(
        self,
        *,
        scenario: bool = False,
        token: str | None = None,
        env: Mapping[str, str] | None = None,
        data_dir: str | os.PathLike[str] | None = None,
        start_timeout_s: float = 120.0,
        stop_timeout_s: float = 30.0,
    ) -> None:
        self.scenario = scenario
        self.token = token
        self.env = dict(env or {})
        bad = sorted(k for k in self.env if not k.startswith("TAS_"))
        if bad:
            raise ValueError(f"env: settings are TAS_* variables, got {', '.join(bad)}")
        self._own_dir = data_dir is None
        self.data_dir = (
            Path(tempfile.mkdtemp(prefix="tas-service-")) if data_dir is None else Path(data_dir)
        )
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.process: subprocess.Popen[bytes] | None = None
        self.port: int | None = None
        self._client: Client | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        if self.port is None:
            raise RuntimeError("the service is not started")
        return f"http://127.0.0.1:{self.port}"

    @property
    def client(self) -> Client:
        if self._client is None:
            raise RuntimeError("the service is not started")
        return self._client

    @property
    def log_path(self) -> Path:
        return self.data_dir / LOG_NAME

    def log(self) -> str:
        """The service's output so far."""
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def _environment(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
        env.update(self.env)
        env["TAS_DATA_DIR"] = str(self.data_dir)
        if self.token is not None:
            env["TAS_API_TOKEN"] = self.token
        return env

    def _spawn(self, port: int) -> subprocess.Popen[bytes]:
        cmd = [sys.executable, "-m", "tas.cli", "serve", "--port", str(port)]
        if not self.scenario:
            cmd.append("--no-scenario")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop)
        return subprocess.Popen(
            cmd,
            env=self._environment(),
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stop() reaches the SUMO child too
        )

    def start(self) -> Client:
        """Start the service and wait until it answers; raises ``LocalServiceError`` with its
        output when it exits or does not answer within ``start_timeout_s``."""
        if self.process is not None:
            raise RuntimeError("the service is already started")
        for attempt in range(PORT_ATTEMPTS):
            self.port = free_port()
            self.process = self._spawn(self.port)
            self._client = Client(self.url, self.token)
            try:
                self._wait_until_up()
                return self._client
            except LocalServiceError as e:
                taken = "address already in use" in str(e).lower()
                self.stop(keep_dir=True)
                if not taken or attempt == PORT_ATTEMPTS - 1:
                    if self._own_dir:
                        shutil.rmtree(self.data_dir, ignore_errors=True)
                    raise
        raise AssertionError("unreachable")

    def _wait_until_up(self) -> None:
        assert self.process is not None and self._client is not None
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            code = self.process.poll()
            if code is not None:
                raise LocalServiceError(f"tas serve exited with status {code}:\n{self.log()}")
            try:
                self._client.health()
                return
            except Unreachable:
                pass
            if time.monotonic() > deadline:
                raise LocalServiceError(
                    f"tas serve did not answer within {self.start_timeout_s:g} s:\n{self.log()}"
                )
            time.sleep(0.1)

    def stop(self, *, keep_dir: bool = False) -> int | None:
        """Stop the service (SIGINT, then SIGKILL to its process group after
        ``stop_timeout_s``); returns its exit status (None when it was not started)."""
        proc, self.process = self.process, None
        if self._client is not None:
            self._client.close()
        code = None
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=self.stop_timeout_s)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
            code = proc.returncode
            # whatever of its group outlived it (a scenario child after a kill)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
        if self._log is not None:
            self._log.close()
            self._log = None
        if self._own_dir and not keep_dir:
            shutil.rmtree(self.data_dir, ignore_errors=True)
        return code

    def __enter__(self) -> Client:
        return self.start()

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
