"""Live detection quality: `tas serve` with its defaults, polled against its scenario's labels.

Starts ``tas serve`` (embedded SUMO scenario, every setting at its default unless given with
``--env NAME=VALUE``) on a free loopback port, with a fresh ``TAS_DATA_DIR`` (a temporary
directory: out of the box means no observation database from an earlier run, which ``tas
serve`` would otherwise load into its window at start), then every ``--poll`` wall seconds for
``--minutes`` reads ``GET /v1/agents`` and ``GET /v1/scenario`` (the scenario's ground truth) and
prints one row per poll: simulated window end, agents, flagged, anomalous, F1 of the flags, AUC of
the averaged score, and flag persistence (share of the agents present in both this poll and the
previous one whose flag did not change). The summary counts the polls from ``--from-min`` on
(default 3 minutes) with F1 >= 0.75 and persistence >= 0.95 (the targets of the detection issue)
and prints the detection delay that ``/metrics`` exports.

    python benchmarks/bench_live.py                       # 8 minutes, polls every 15 s
    python benchmarks/bench_live.py --minutes 4 --env TAS_SCENARIO__SEED=5
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

import httpx

from experiments.baselines import roc_auc


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def f1(flagged: set[str], truth: set[str]) -> float:
    tp = len(flagged & truth)
    return 2 * tp / (len(flagged) + len(truth)) if flagged or truth else 1.0


def _wait_ready(c: httpx.Client, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"tas serve exited with {proc.returncode}")
        try:
            if c.get("/healthz").status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise SystemExit("tas serve did not answer /healthz in time")


def poll(c: httpx.Client) -> dict[str, Any] | None:
    r = c.get("/v1/agents", params={"limit": 100_000})
    if r.status_code == 503:
        return None
    r.raise_for_status()
    labels = c.get("/v1/scenario").json().get("labels", {})
    agents = r.json()["agents"]
    return {"agents": agents, "labels": labels}


def delays(c: httpx.Client) -> dict[str, float]:
    text = c.get("/metrics").text
    out = {}
    for key in ("p50", "p90"):
        m = re.search(rf'^tas_detection_delay_seconds\{{quantile="{key}"\}} (\S+)$', text, re.M)
        if m:
            out[key] = float(m.group(1))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--minutes", type=float, default=8.0, help="wall minutes to watch")
    ap.add_argument("--poll", type=float, default=15.0, help="wall seconds between polls")
    ap.add_argument("--from-min", type=float, default=3.0, help="polls counted from this minute")
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                    help="a setting for tas serve (repeatable)")  # fmt: skip
    args = ap.parse_args()
    data_dir = tempfile.TemporaryDirectory(prefix="bench-live-")
    env = {**os.environ, "TAS_DATA_DIR": data_dir.name, **dict(e.split("=", 1) for e in args.env)}
    port = _free_port()
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--port", str(port), "--log-level", "warning"]
    proc = subprocess.Popen(cmd, env=env)
    rows: list[dict[str, Any]] = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as c:
            _wait_ready(c, proc, 120.0)
            t0 = time.monotonic()
            prev: dict[str, bool] | None = None
            print(
                "| wall min | window end [s] | agents | flagged | anomalous | F1 | AUC | persist |"
            )
            print("|---|---|---|---|---|---|---|---|")
            while time.monotonic() - t0 < args.minutes * 60:
                time.sleep(args.poll)
                got = poll(c)
                if got is None:
                    continue
                agents, labels = got["agents"], got["labels"]
                flags = {a["agent_id"]: bool(a["flagged"]) for a in agents}
                truth = {a for a in flags if labels.get(a)}
                common = [a for a in flags if prev is not None and a in prev]
                persist = (sum(flags[a] == prev[a] for a in common) / len(common)
                           if prev is not None and common else float("nan"))  # fmt: skip
                row = {
                    "min": (time.monotonic() - t0) / 60, "agents": len(flags),
                    "flagged": sum(flags.values()), "anomalous": len(truth),
                    "f1": f1({a for a, v in flags.items() if v}, truth),
                    "auc": roc_auc([bool(labels.get(a["agent_id"])) for a in agents],
                                   [a.get("score", a["distance"]) for a in agents]),
                    "persist": persist,
                    "end": max((a["last_t"] for a in agents), default=float("nan")),
                }  # fmt: skip
                rows.append(row)
                prev = flags
                print(f"| {row['min']:.1f} | {row['end']:.0f} | {row['agents']} | {row['flagged']} "
                      f"| {row['anomalous']} | {row['f1']:.2f} | {row['auc']:.2f} "
                      f"| {row['persist']:.3f} |", flush=True)  # fmt: skip
            d = delays(c)
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
        data_dir.cleanup()
    late = [r for r in rows if r["min"] >= args.from_min]
    if not late:
        print("no poll after --from-min")
        return 1
    ok_f1 = sum(r["f1"] >= 0.75 for r in late)
    per = [r["persist"] for r in late if r["persist"] == r["persist"]]
    ok_p = sum(p >= 0.95 for p in per)
    print(
        f"\npolls from minute {args.from_min:g}: {len(late)}; F1 >= 0.75 on {ok_f1} "
        f"({ok_f1 / len(late):.0%}), median F1 {statistics.median(r['f1'] for r in late):.2f}, "
        f"median AUC {statistics.median(r['auc'] for r in late):.2f}; persistence >= 0.95 on "
        f"{ok_p} of {len(per)}, mean {statistics.fmean(per) if per else float('nan'):.3f}"
    )
    print(
        f"detection delay (simulated s, /metrics): p50 {d.get('p50', float('nan')):.0f}, "
        f"p90 {d.get('p90', float('nan')):.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
