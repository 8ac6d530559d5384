"""Ingest throughput with and without durable persistence (``service/ingest/persist.py``).

Synthetic traffic (``--agents`` vehicles sampled once per simulated second, speeds and gaps
rounded to 0.01 as a SUMO feed sends them) goes

- straight into a ``TrajectoryStore`` (``add`` of validated observations): in memory only (also
  as a named producer's batches, keyed ``NAME:RUN:ID``: ``service.ingest.producers``), with
  the service's journal (one packed row per batch, WAL, ``synchronous=FULL`` and ``NORMAL``),
  and with a row-per-observation journal (``executemany``, the format not kept) for comparison;
- over HTTP: ``tas serve --no-scenario`` in a child process on a loopback port, one client
  posting pre-serialised JSON bodies one after the other (JSON parsing, validation, the store
  and the commit included), with ``--no-persist`` and with persistence on;
- a commit of one observation with ``synchronous=FULL`` and ``NORMAL`` (the fsync's price);
- and the start of ``tas serve``: the time to rebuild a window from the database.

Prints observations per second (all timed batches: their observations over the sum of their
times) and the median and p90 milliseconds per batch, for the best of ``--repeat`` runs of each
row (other jobs on the machine slow single runs down; the load average is printed too).

    python benchmarks/bench_ingest.py                   # about a minute
    python benchmarks/bench_ingest.py --batches 20 --agents 500
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from observations.record import Observation
from service.ingest.batches import Journal
from service.ingest.persist import ObservationLog, Synchronous
from service.ingest.store import TrajectoryStore
from solver.discretize import Discretization


def traffic(agents: int, n: int, seed: int = 0) -> list[Observation]:
    """``n`` observations of ``agents`` vehicles, time-major (every vehicle at t, then t+1...)."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(22.0, 34.0, agents)
    gap = rng.uniform(10.0, 150.0, agents)
    out: list[Observation] = []
    t = 0.0
    while len(out) < n:
        acc = rng.normal(0.0, 0.5, agents)
        lane = rng.integers(0, 3, agents)
        for k in range(agents):
            has = gap[k] < 140.0
            out.append(
                Observation(
                    f"veh{k}",
                    t,
                    round(float(speed[k]), 2),
                    int(lane[k]),
                    round(float(acc[k]), 2),
                    f"veh{k + 1}" if has else None,
                    round(float(speed[k] + 1.0), 2) if has else None,
                    round(float(gap[k]), 2) if has else None,
                )
            )
        speed = np.clip(speed + acc, 15.0, 40.0)
        gap = np.clip(gap + rng.normal(0.0, 3.0, agents), 2.0, 160.0)
        t += 1.0
    return out[:n]


class RowJournal:
    """The format not kept: one SQLite row per observation, ``executemany`` in one transaction."""

    def __init__(self, path: Path) -> None:
        self.conn = sqlite3.connect(path, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=FULL")
        self.conn.execute(
            "CREATE TABLE obs (t REAL, agent_id TEXT, speed REAL, accel REAL, lane INTEGER, "
            "leader_id TEXT, leader_speed REAL, gap REAL)"
        )

    def append(self, batch: Sequence[Observation], opened: object = None) -> None:
        rows = [
            (o.t, o.agent_id, o.speed, o.accel, o.lane, o.leader_id, o.leader_speed, o.gap)
            for o in batch
        ]
        self.conn.execute("BEGIN IMMEDIATE")
        self.conn.executemany("INSERT INTO obs VALUES (?,?,?,?,?,?,?,?)", rows)
        self.conn.execute("COMMIT")


def _stats(seconds: list[float], size: int) -> tuple[float, float, float]:
    """(observations/s over all timed batches, median ms per batch, p90 ms per batch)."""
    ms = sorted(1e3 * s for s in seconds)
    return size * len(ms) / sum(seconds), statistics.median(ms), ms[int(0.9 * (len(ms) - 1))]


def bench_store(
    obs: list[Observation],
    size: int,
    journal: Callable[[Path], Journal | None],
    source: str | None = None,
) -> tuple[float, float, float]:
    with tempfile.TemporaryDirectory() as d:
        j = journal(Path(d) / "db.sqlite3")
        store = TrajectoryStore(Discretization(), 300.0, max_skew_s=60.0, journal=j)
        times = []
        for k in range(0, len(obs) - size + 1, size):
            t0 = time.perf_counter()
            store.add(obs[k : k + size], source=source)
            times.append(time.perf_counter() - t0)
        if isinstance(j, ObservationLog):
            j.close()
        elif isinstance(j, RowJournal):
            j.conn.close()
    return _stats(times[1:], size)  # the first batch creates every agent


def bench_restore(obs: list[Observation], size: int) -> tuple[int, float]:
    """Seconds to rebuild a window of all of ``obs`` from the database (the start of tas serve)."""
    with tempfile.TemporaryDirectory() as d:
        db = ObservationLog(Path(d) / "db.sqlite3")
        for k in range(0, len(obs), size):
            db.append(obs[k : k + size])
        store = TrajectoryStore(Discretization(), 1e6, max_skew_s=60.0)
        t0 = time.perf_counter()
        n, _ = store.restore(db.batches(store.window_s))
        seconds = time.perf_counter() - t0
        db.close()
    return n, seconds


def bench_commit(synchronous: Synchronous, commits: int = 200) -> float:
    """Median milliseconds of committing a batch of one observation (the per-commit price)."""
    with tempfile.TemporaryDirectory() as d:
        db = ObservationLog(Path(d) / "db.sqlite3", synchronous=synchronous)
        times = []
        for k in range(commits):
            t0 = time.perf_counter()
            db.append([Observation("a", float(k), 30.0, 0)])
            times.append(time.perf_counter() - t0)
        db.close()
    return 1e3 * statistics.median(times)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_http(bodies: list[bytes], size: int, persist: bool) -> tuple[float, float, float]:
    port = _free_port()
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, TAS_DATA_DIR=d, TAS_SOLVER__PERIOD_S="3600")
        cmd = [
            sys.executable,
            "-m",
            "tas.cli",
            "serve",
            "--no-scenario",
            "--port",
            str(port),
            "--log-level",
            "warning",
        ] + ([] if persist else ["--no-persist"])
        proc = subprocess.Popen(cmd, env=env)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as c:
                deadline = time.monotonic() + 60.0
                while True:
                    try:
                        c.get("/healthz")
                        break
                    except httpx.TransportError:
                        if time.monotonic() > deadline or proc.poll() is not None:
                            raise SystemExit("tas serve did not start") from None
                        time.sleep(0.2)
                headers = {"Content-Type": "application/json"}
                times = []
                for body in bodies:
                    t0 = time.perf_counter()
                    r = c.post("/v1/observations", content=body, headers=headers)
                    times.append(time.perf_counter() - t0)
                    if r.status_code != 202:
                        raise SystemExit(f"{r.status_code}: {r.text[:300]}")
            if persist:
                assert (Path(d) / "tas-observations.sqlite3").exists()
        finally:
            proc.terminate()
            proc.wait(30.0)
    return _stats(times[1:], size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--agents", type=int, default=1000, help="vehicles (default 1000)")
    ap.add_argument("--batches", type=int, default=40, help="batches per row (default 40)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per row, the best kept (3)")
    args = ap.parse_args()

    def best(run: Callable[..., tuple[float, float, float]], *a: Any) -> tuple[float, float, float]:
        return max((run(*a) for _ in range(args.repeat)), key=lambda r: r[0])

    rows: list[tuple[str, int, tuple[float, float, float]]] = []
    for size in (1000, 5000):
        obs = traffic(args.agents, size * (args.batches + 1))
        store_rows: list[tuple[str, Callable[[Path], Journal | None]]] = [
            ("store, memory only", lambda p: None),
            ("store + SQLite (packed, FULL)", lambda p: ObservationLog(p)),
            ("store + SQLite (packed, NORMAL)", lambda p: ObservationLog(p, synchronous="NORMAL")),
            ("store + SQLite (row per obs, FULL)", RowJournal),
        ]
        for name, journal in store_rows:
            rows.append((name, size, best(bench_store, obs, size, journal)))
            print(*rows[-1], file=sys.stderr)
        named = best(bench_store, obs, size, lambda p: None, "bench")
        rows.append(("store, memory only, a named producer", size, named))
        print(*rows[-1], file=sys.stderr)
        bodies = [
            json.dumps({"observations": [o.to_dict() for o in obs[k : k + size]]}).encode()
            for k in range(0, len(obs), size)
        ]
        for persist in (False, True):
            name = f"HTTP, {'persistence on (FULL)' if persist else '--no-persist'}"
            rows.append((name, size, best(bench_http, bodies, size, persist)))
            print(*rows[-1], file=sys.stderr)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"\n{args.agents} agents, {args.batches} batches per row (the first one not timed), best "
        f"of {args.repeat} runs; load average {load} on {os.cpu_count()} cores\n"
    )
    print("| path | batch | observations/s | ms per batch (median) | ms p90 |")
    print("|---|---|---|---|---|")
    for name, size, (rate, p50, p90) in sorted(rows, key=lambda r: (r[0].startswith("HTTP"), r[1])):
        print(f"| {name} | {size} | {rate:,.0f} | {p50:.1f} | {p90:.1f} |")
    print()
    for sync in ("FULL", "NORMAL"):
        ms = min(bench_commit(sync) for _ in range(args.repeat))
        print(f"committing a batch of 1 observation, synchronous={sync}: {ms:.2f} ms (median)")
    n, seconds = min((bench_restore(obs, 5000) for _ in range(args.repeat)), key=lambda r: r[1])
    print(f"rebuilding a window of {n:,} observations at start: {seconds:.2f} s")


if __name__ == "__main__":
    main()
