"""Latency of the read endpoints under 200 concurrent clients, idle and while a solve runs.

``tas serve --no-scenario`` runs in a child process on a loopback port with the durable store
on (``TAS_DATA_DIR`` a temporary directory), a window long enough to hold every posted driver
(``TAS_WINDOW__LENGTH_S``), no periodic solves (``TAS_SOLVER__PERIOD_S=3600``: the solves
are the benchmark's own ``POST /v1/solve``) and a HiGHS time limit of ``--time-limit``. It gets
the first ``--seconds`` of the open-road pool (``benchmarks/scale_pool.py``: about 1.4 drivers
per second of road enter) in batches of 5000 and a first solve. Then a load client in a SECOND
process (``--client``: plain asyncio streams, one keep-alive HTTP/1.1 connection per client,
``--clients`` of them, each sending one request every 1 / ``--rate`` seconds, alternating
``GET /v1/anomalies`` and ``GET /v1/agents/{id}`` of a random agent of the answer; an httpx
client was the bottleneck itself at 200 connections) runs twice:

- idle: no solve;
- during a solve: the next ``--churn-seconds`` of traffic are posted (new drivers enter, the
  oldest stay: the window is long) and ``POST /v1/solve`` runs the service's re-solve while
  the clients read; only requests sent while the solve ran are counted in that row. With
  ``--solves K`` this is done K times in one load run (the next slice of traffic posted, a
  second's pause, the next re-solve) and the row pools the requests of the K solves: at 200
  requests/s a 5 s solve gives about 500 requests per endpoint, so one solve's p99 is its
  5th-slowest request, and a few runs of one solve differ by 2-3x.

Latency is measured by the client from send to the last byte (its own event loop included);
both processes share the machine's 2 cores with each other (and with other jobs: the load
average is printed).

    python3 -m benchmarks.bench_reads        # 1346 drivers; 3-6 minutes (the solves' length)
    python3 -m benchmarks.bench_reads --solves 4 --max-seconds 60   # 4 re-solves pooled
    python3 -m benchmarks.bench_reads --seconds 600 --clients 50
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from benchmarks.scale_pool import load_pool

PROJECT = re.compile(
    r"[(/](solver|service|detection|sumo_scenarios)/"
)  # py-spy's "f (pkg/mod.py:n)"
Record = tuple[float, float, str, int]  # (sent at [s, wall clock], latency [s], endpoint, status)


# ---- the load client (the second process) ------------------------------------------------------


async def _get(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, host: str, path: str
) -> int:
    """One keep-alive HTTP/1.1 GET on an open connection; the status (body read, dropped)."""
    writer.write(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
    head = await reader.readuntil(b"\r\n\r\n")
    status = int(head[9:12])
    length = 0
    for line in head.split(b"\r\n")[1:]:
        if line[:15].lower() == b"content-length:":
            length = int(line[15:])
    await reader.readexactly(length)
    return status


async def _one_client(
    url: str, ids: list[str], rate: float, until: float, out: list[Record], k: int
) -> None:
    """One client on its own connection: a request every 1 / rate s (or at once when late)."""
    rng = random.Random(k)
    host = url.split("//", 1)[1]
    name, port = host.rsplit(":", 1)
    await asyncio.sleep(rng.random() / rate)  # spread the clients over one period
    reader, writer = await asyncio.open_connection(name, int(port))
    nxt = time.monotonic()
    flip = k % 2 == 0
    try:
        while time.monotonic() < until:
            flip = not flip
            path = "/v1/anomalies" if flip else f"/v1/agents/{rng.choice(ids)}"
            sent, t0 = time.time(), time.perf_counter()
            try:
                code = await asyncio.wait_for(_get(reader, writer, host, path), 60.0)
            except (OSError, asyncio.IncompleteReadError, TimeoutError):
                code = 0
                writer.close()
                reader, writer = await asyncio.open_connection(name, int(port))
            out.append((sent, time.perf_counter() - t0, path.split("/")[2], code))
            nxt += 1.0 / rate
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
    finally:
        writer.close()


async def _client_main(
    url: str, ids: list[str], clients: int, rate: float, seconds: float
) -> list[Record]:
    out: list[Record] = []
    until = time.monotonic() + seconds
    await asyncio.gather(*(_one_client(url, ids, rate, until, out, k) for k in range(clients)))
    return out


def run_client(args: argparse.Namespace) -> None:
    ids = json.loads(Path(args.ids).read_text())
    recs = asyncio.run(_client_main(args.url, ids, args.clients, args.rate, args.duration))
    Path(args.out).write_text(json.dumps(recs))


# ---- the benchmark (the server's parent) -------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_ready(c: httpx.Client, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"tas serve exited with {proc.returncode}")
        try:
            c.get("/healthz")
            return
        except httpx.TransportError:
            time.sleep(0.2)
    raise SystemExit("tas serve did not start")


def _post(c: httpx.Client, obs: list[Any], size: int) -> tuple[int, float]:
    """Post ``obs`` in batches of ``size``; (observations, seconds)."""
    t0 = time.perf_counter()
    for k in range(0, len(obs), size):
        body = json.dumps({"observations": [o.to_dict() for o in obs[k : k + size]]}).encode()
        r = c.post("/v1/observations", content=body, headers={"Content-Type": "application/json"})
        if r.status_code != 202:
            raise SystemExit(f"POST /v1/observations: {r.status_code}: {r.text[:300]}")
    return len(obs), time.perf_counter() - t0


def _load(
    url: str, ids_file: Path, args: argparse.Namespace, seconds: float
) -> tuple[subprocess.Popen[bytes], Path]:
    out = ids_file.with_name(f"records-{time.monotonic_ns()}.json")
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.bench_reads",
        "--client",
        "--url",
        url,
        "--ids",
        str(ids_file),
        "--clients",
        str(args.clients),
        "--rate",
        str(args.rate),
        "--duration",
        str(seconds),
        "--out",
        str(out),
    ]
    return subprocess.Popen(cmd), out


def _records(client: tuple[subprocess.Popen[bytes], Path]) -> list[Record]:
    proc, out = client
    if proc.wait(600) != 0:
        raise SystemExit("the load client failed")
    return [(float(a), float(b), str(c), int(d)) for a, b, c, d in json.loads(out.read_text())]


def _profile(pid: int, out: str | None) -> subprocess.Popen[bytes] | None:
    """py-spy sampling the server's threads that hold the GIL (``--gil``), collapsed stacks."""
    if out is None:
        return None
    cmd = [
        "py-spy",
        "record",
        "--pid",
        str(pid),
        "--gil",
        "--threads",
        "--format",
        "raw",
        "--rate",
        "200",
        "--output",
        out,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def gil_summary(path: str, top: int = 12) -> str:
    """Share of the GIL-holding samples per thread, innermost project frame and frame."""
    by_thread: dict[str, int] = {}
    by_frame: dict[str, int] = {}
    by_leaf: dict[str, int] = {}
    total = 0
    for line in Path(path).read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        k = int(count)
        frames = stack.split(";")
        total += k
        by_thread[frames[0]] = by_thread.get(frames[0], 0) + k
        mine = [f for f in frames[1:] if PROJECT.search(f)]
        leaf = mine[-1] if mine else frames[-1]
        by_frame[leaf] = by_frame.get(leaf, 0) + k
        by_leaf[frames[-1]] = by_leaf.get(frames[-1], 0) + k
    out = [f"GIL-holding samples during the solve: {total}"]
    named = (("thread", by_thread), ("innermost project frame", by_frame), ("frame", by_leaf))
    for name, d in named:
        out.append(f"by {name}:")
        for key, k in sorted(d.items(), key=lambda x: -x[1])[:top]:
            out.append(f"  {100 * k / max(total, 1):5.1f} %  {key}")
    return "\n".join(out)


def _stats(name: str, recs: list[Record], span_s: float) -> dict[str, Any]:
    row: dict[str, Any] = {
        "phase": name,
        "requests": len(recs),
        "span_s": span_s,
        "rps": len(recs) / span_s if span_s > 0 else 0.0,
        "errors": sum(1 for r in recs if r[3] != 200),
    }
    for ep in ("anomalies", "agents"):
        ms = sorted(1e3 * r[1] for r in recs if r[2] == ep)
        if ms:
            row[ep] = {
                "n": len(ms),
                "p50": statistics.median(ms),
                "p99": ms[min(len(ms) - 1, int(0.99 * len(ms)))],
                "max": ms[-1],
            }
    return row


def _slowest(recs: list[Record], t0: float, t1: float, share: float = 0.02) -> str:
    """When the slowest ``share`` of the requests were sent, in seconds since the solve began:
    where in the solve the tail comes from."""
    worst = sorted(recs, key=lambda r: -r[1])[: max(1, int(share * len(recs)))]
    at = ", ".join(f"+{r[0] - t0:.2f} s: {1e3 * r[1]:.0f} ms" for r in sorted(worst))
    return f"slowest {len(worst)} requests of the solve's {t1 - t0:.2f} s, sent at {at}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=900.0, help="road seconds posted first")
    ap.add_argument("--churn-seconds", type=float, default=120.0)
    ap.add_argument("--solves", type=int, default=1, help="re-solves under load, pooled")
    ap.add_argument("--clients", type=int, default=200)
    ap.add_argument("--rate", type=float, default=1.0, help="requests per client per second")
    ap.add_argument("--idle-seconds", type=float, default=20.0)
    ap.add_argument("--max-seconds", type=float, default=240.0, help="longest load run")
    ap.add_argument("--time-limit", type=float, default=300.0, help="TAS_SOLVER__TIME_LIMIT_S")
    ap.add_argument("--no-persist", action="store_true")
    ap.add_argument("--profile", help="py-spy the server's GIL holders during the solve to FILE")
    ap.add_argument("--json", default="out/bench_reads.json")
    ap.add_argument("--client", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--url", help=argparse.SUPPRESS)
    ap.add_argument("--ids", help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        run_client(args)
        return
    pool = load_pool()
    first = pool.observations(args.seconds)
    churn = pool.observations(args.seconds + args.solves * args.churn_seconds)
    slices = [
        [o for o in churn if 0 <= o.t - args.seconds - k * args.churn_seconds < args.churn_seconds]
        for k in range(args.solves)
    ]
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as d:
        env = dict(
            os.environ,
            TAS_DATA_DIR=d,
            TAS_SOLVER__PERIOD_S="3600",
            TAS_WINDOW__LENGTH_S=str(args.seconds + args.solves * args.churn_seconds + 60),
            TAS_SOLVER__TIME_LIMIT_S=str(args.time_limit),
        )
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
        ] + (["--no-persist"] if args.no_persist else [])
        server = subprocess.Popen(cmd, env=env)
        try:
            with httpx.Client(base_url=url, timeout=args.time_limit + 120) as c:
                _wait_ready(c, server)
                n, secs = _post(c, first, 5000)
                print(
                    f"posted {n:,} observations in {secs:.1f} s ({n / secs:,.0f}/s, "
                    f"batches of 5000, {'memory only' if args.no_persist else 'durable'})"
                )
                s = c.post("/v1/solve").json()
                print(
                    f"first solve: {s['status']}, {s['agents']} agents, {s['blocks']} blocks, "
                    f"{s['seconds']:.1f} s ({s['solver']})",
                    flush=True,
                )
                ids = [
                    a["agent_id"]
                    for a in c.get("/v1/agents", params={"limit": 100000}).json()["agents"]
                ]
                flagged = len(c.get("/v1/anomalies").json()["agents"])
                sizes = (
                    len(c.get("/v1/anomalies").content),
                    len(c.get(f"/v1/agents/{ids[0]}").content),
                )
                print(f"{flagged} flagged; /v1/anomalies {sizes[0]:,} bytes, an agent {sizes[1]:,}")
                ids_file = Path(d) / "ids.json"
                ids_file.write_text(json.dumps(ids))
                t0 = time.time()
                recs = _records(_load(url, ids_file, args, args.idle_seconds))
                rows.append(
                    _stats("idle", [r for r in recs if r[0] > t0 + 1.0], args.idle_seconds - 1.0)
                )
                n, secs = _post(c, slices[0], 5000)
                proc = _load(url, ids_file, args, args.max_seconds)
                time.sleep(2.0)
                spans: list[tuple[float, float]] = []
                spy = _profile(server.pid, args.profile)
                for k in range(args.solves):
                    if k:
                        n, secs = _post(c, slices[k], 5000)
                        time.sleep(1.0)
                    t0 = time.time()
                    s = c.post("/v1/solve").json()
                    spans.append((t0, time.time()))
                    print(
                        f"re-solve after {n:,} more observations: {s['status']}, "
                        f"{s['agents']} agents, {s['blocks']} blocks, {s['seconds']:.1f} s "
                        f"({s['solver']}{', warm' if s['warm_start'] else ''})",
                        flush=True,
                    )
                if spy is not None:
                    spy.send_signal(signal.SIGINT)  # py-spy writes its file on SIGINT
                    spy.wait(60)
                recs = _records(proc)
                during = [r for r in recs if any(a <= r[0] <= b for a, b in spans)]
                rows.append(_stats("during a solve", during, sum(b - a for a, b in spans)))
                for a, b in spans:
                    print(_slowest([r for r in recs if a <= r[0] <= b], a, b))
        finally:
            server.terminate()
            server.wait(60)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"\n{args.clients} clients x {args.rate:g} request/s each, second process on loopback; "
        f"load average {load} on {os.cpu_count()} cores\n"
    )
    print("| phase | endpoint | requests | p50 ms | p99 ms | max ms | requests/s (all) | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        for ep in ("anomalies", "agents"):
            if ep in r:
                e = r[ep]
                name = "GET /v1/anomalies" if ep == "anomalies" else "GET /v1/agents/{id}"
                print(
                    f"| {r['phase']} | {name} | {e['n']} | {e['p50']:.1f} | {e['p99']:.1f} | "
                    f"{e['max']:.1f} | {r['rps']:.0f} | {r['errors']} |"
                )
    if args.profile and Path(args.profile).exists():
        print("\n" + gil_summary(args.profile))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"rows": rows, "load": load}, indent=1) + "\n")


if __name__ == "__main__":
    main()
