"""`tas serve --ray local` flags as the embedded default does; without Ray, nothing imports it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture(scope="module")
def observations() -> list[dict[str, Any]]:
    obs, _ = fleet(60, 12, 150, np.random.default_rng(7))
    return [o.to_dict() for o in obs]


@contextmanager
def _serve(args: list[str], env: dict[str, str]) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """`tas serve --no-scenario --no-persist ARGS` on a free port, until /healthz answers."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "tas.cli",
        "serve",
        "--no-scenario",
        "--no-persist",
        "--port",
        str(port),
        *args,
    ]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if httpx.get(f"{url}/healthz", timeout=5.0).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.5)
        yield url, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=60.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()


def _flags(url: str, observations: list[dict[str, Any]]) -> tuple[list[str], dict[str, Any]]:
    """Post the observations, solve, and read the anomalies' ids and the solve summary."""
    with httpx.Client(base_url=url, timeout=120.0) as c:
        for i in range(0, len(observations), 2000):
            r = c.post("/v1/observations", json={"observations": observations[i : i + 2000]})
            assert r.status_code == 202, r.text
        summary = c.post("/v1/solve").json()
        assert summary["status"] == "optimal", summary
        flagged = [a["agent_id"] for a in c.get("/v1/anomalies").json()["agents"]]
        assert c.get("/healthz").json()["status"] == "ok"
        summary["metrics"] = c.get("/metrics").text
    return sorted(flagged), summary


def test_serve_on_a_local_ray_cluster_flags_as_the_embedded_default(
    observations: list[dict[str, Any]],
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
    with _serve([], env) as (url, _):
        expected, here = _flags(url, observations)
    ray_env = dict(env, TAS_SOLVER__METHOD="benders")  # decomposed at this size too
    with _serve(["--ray", "local"], ray_env) as (url, _):
        got, there = _flags(url, observations)
    assert here["backend"] == "" and there["backend"] == "ray" and there["cpus"] > 0
    assert there["rounds"] > 0 and there["transfer_seconds"] > 0
    assert 'tas_solver_backend{backend="ray"} 1.0' in there["metrics"]
    assert "tas_last_solve_phase_seconds" in there["metrics"]
    assert expected and got == expected


def _without_ray(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """An environment where ``import ray`` fails as if not installed, and leaves a mark."""
    fake = tmp_path / "fake" / "ray"
    fake.mkdir(parents=True)
    mark = tmp_path / "ray-imported"
    (fake / "__init__.py").write_text(
        f"open({str(mark)!r}, 'a').close()\nraise ImportError('ray is not installed here')\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
    env["PYTHONPATH"] = os.pathsep.join([str(fake.parent), env.get("PYTHONPATH", "")])
    return env, mark


def test_without_the_extra_serve_solves_and_nothing_imports_ray(
    observations: list[dict[str, Any]], tmp_path: Path
) -> None:
    env, mark = _without_ray(tmp_path)
    with _serve([], env) as (url, _):
        flagged, summary = _flags(url, observations)
    assert summary["backend"] == "" and flagged
    assert not mark.exists(), "something imported ray (the service or its fit process)"


def test_serve_with_ray_but_without_the_extra_stops_naming_the_address(tmp_path: Path) -> None:
    env, _ = _without_ray(tmp_path)
    with _serve(["--ray", "local"], env) as (_, proc):
        out, _ = proc.communicate(timeout=60.0)
    assert proc.returncode != 0
    assert "--ray local: Ray is not installed" in out, out


def test_serve_with_an_unreachable_cluster_stops_naming_the_address() -> None:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
    cmd = [
        sys.executable,
        "-m",
        "tas.cli",
        "serve",
        "--no-scenario",
        "--no-persist",
        "--port",
        "0",
        "--ray",
        f"127.0.0.1:{port}",
    ]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert f"tas serve: the Ray cluster at '127.0.0.1:{port}' cannot be reached" in out.stderr
