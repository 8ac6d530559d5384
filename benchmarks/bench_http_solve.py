"""Seconds of ``POST /v1/solve`` on thousands of open-road drivers posted to ``tas serve``.

``tas serve --no-scenario`` runs in a child process on a loopback port (memory only, a window
long enough to hold every posted driver, no periodic solves: the solves are the benchmark's
own), as in ``benchmarks/bench_reads.py``. It gets the first ``--seconds`` of the open-road
pool (``benchmarks/scale_pool.py``: SUMO's own drivers, about 1.3 enter per second of road)
in batches of 5000. Then, timed by the client from request to answer:

- ``cold``: the first ``POST /v1/solve`` (a fresh detector in the fit's child process);
- ``unchanged``: the same request again, nothing posted in between;
- ``warm``: after the next ``--more-seconds`` of traffic (new drivers enter; below the model
  refresh period ``TAS_SOLVER__MODEL_REFRESH_S``, so P is held as between refreshes);
- ``unchanged after warm``: once more with nothing posted.

Per solve: the client's seconds, the server's own (``seconds`` of the summary), agents,
blocks, rounds, solver, whether it was warm or answered from the last fit (``cached``).

    python3 -m benchmarks.bench_http_solve                    # about 4700 drivers
    python3 -m benchmarks.bench_http_solve --seconds 900      # about 1200
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import httpx

from benchmarks.bench_reads import _free_port, _post, _wait_ready
from benchmarks.scale_pool import load_pool


def _solve(c: httpx.Client, name: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    r = c.post("/v1/solve")
    wall = time.perf_counter() - t0
    if r.status_code != 200:
        raise SystemExit(f"POST /v1/solve: {r.status_code}: {r.text[:300]}")
    s = r.json()
    row = {"solve": name, "client_s": wall, **s}
    print(
        f"{name}: {s['status']} in {wall:.2f} s (server {s['seconds']:.2f} s), "
        f"{s['agents']} agents, {s.get('blocks')} blocks, {s.get('rounds')} rounds, "
        f"{s.get('solver')}{', warm' if s.get('warm_start') else ''}"
        f"{', cached' if s.get('cached') else ''}; master {s.get('master_seconds', 0):.2f} s, "
        f"subproblems {s.get('subproblem_seconds', 0):.2f} s",
        flush=True,
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3570.0, help="road seconds posted first")
    ap.add_argument("--more-seconds", type=float, default=250.0, help="posted before 'warm'")
    ap.add_argument("--time-limit", type=float, default=120.0, help="TAS_SOLVER__TIME_LIMIT_S")
    args = ap.parse_args()
    pool = load_pool()
    upto = pool.observations(args.seconds + args.more_seconds)
    first = [o for o in upto if o.t < args.seconds]
    more = [o for o in upto if o.t >= args.seconds]
    port = _free_port()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        env = dict(
            os.environ,
            TAS_DATA_DIR=d,
            TAS_SOLVER__PERIOD_S="3600",
            TAS_WINDOW__LENGTH_S=str(args.seconds + args.more_seconds + 60),
            TAS_WINDOW__MAX_AGENTS="100000",
            TAS_SOLVER__TIME_LIMIT_S=str(args.time_limit),
        )
        cmd = [sys.executable, "-m", "tas.cli", "serve", "--no-scenario", "--no-persist"]
        cmd += ["--port", str(port), "--log-level", "warning"]
        server = subprocess.Popen(cmd, env=env)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=600.0) as c:
                _wait_ready(c, server)
                n, secs = _post(c, first, 5000)
                print(f"posted {n:,} observations in {secs:.1f} s", flush=True)
                rows.append(_solve(c, "cold"))
                rows.append(_solve(c, "unchanged"))
                n, secs = _post(c, more, 5000)
                print(f"posted {n:,} more observations ({args.more_seconds:g} s of road)")
                rows.append(_solve(c, "warm"))
                rows.append(_solve(c, "unchanged after warm"))
        finally:
            server.terminate()
            server.wait(60)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"\nload average {load} on {os.cpu_count()} cores (shared)\n")
    print("| solve | agents | blocks | rounds | client [s] | server [s] | warm | cached |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['solve']} | {r['agents']} | {r.get('blocks')} | {r.get('rounds')} | "
            f"{r['client_s']:.2f} | {r['seconds']:.2f} | {r.get('warm_start')} | "
            f"{r.get('cached')} |"
        )


if __name__ == "__main__":
    main()
