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
    python benchmarks/bench_live.py --matrix --minutes 6   # every profile at 105 and 160 vehicles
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

from detection.metrics import f1, roc_auc


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


PROFILES = ("cautious", "aggressive", "erratic", "mixed")
DENSITIES = (105, 160)  # vehicles on the ring


def watch(args: argparse.Namespace, extra_env: dict[str, str], quiet: bool) -> dict[str, Any]:
    """One ``tas serve`` watched for ``--minutes``; its summary (``rows``: the polls)."""
    data_dir = tempfile.TemporaryDirectory(prefix="bench-live-")
    env = {**os.environ, "TAS_DATA_DIR": data_dir.name, **extra_env}
    port = _free_port()
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--port", str(port), "--log-level", "warning"]
    proc = subprocess.Popen(cmd, env=env)
    rows: list[dict[str, Any]] = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as c:
            _wait_ready(c, proc, 120.0)
            t0 = time.monotonic()
            prev: dict[str, bool] | None = None
            if not quiet:
                print(
                    "| wall min | window end [s] | agents | flagged | anomalous | F1 | AUC "
                    "| persist |\n|---|---|---|---|---|---|---|---|"
                )
            while time.monotonic() - t0 < args.minutes * 60:
                time.sleep(args.poll)
                got = poll(c)
                if got is None:
                    continue
                row = _row(got, prev, (time.monotonic() - t0) / 60)
                prev = {a["agent_id"]: bool(a["flagged"]) for a in got["agents"]}
                rows.append(row)
                if not quiet:
                    print(
                        f"| {row['min']:.1f} | {row['end']:.0f} | {row['agents']} "
                        f"| {row['flagged']} | {row['anomalous']} | {row['f1']:.2f} "
                        f"| {row['auc']:.2f} | {row['persist']:.3f} |",
                        flush=True,
                    )
            d = delays(c)
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
        data_dir.cleanup()
    return {"rows": rows, "delays": d}


def _poll_f1(flags: dict[str, bool], truth: set[str]) -> float:
    """F1 of one poll's flags; 1 when there is nothing to find and nothing is flagged (a
    perfect poll, where F1 itself has no true positive to count)."""
    if not truth and not any(flags.values()):
        return 1.0
    return f1([a in truth for a in flags], list(flags.values()))


def _row(got: dict[str, Any], prev: dict[str, bool] | None, minute: float) -> dict[str, Any]:
    agents, labels = got["agents"], got["labels"]
    flags = {a["agent_id"]: bool(a["flagged"]) for a in agents}
    truth = {a for a in flags if labels.get(a)}
    common = [a for a in flags if prev is not None and a in prev]
    persist = (
        sum(flags[a] == prev[a] for a in common) / len(common)
        if prev is not None and common
        else float("nan")
    )
    return {
        "min": minute,
        "agents": len(flags),
        "flagged": sum(flags.values()),
        "anomalous": len(truth),
        "f1": _poll_f1(flags, truth),
        "auc": roc_auc(
            [bool(labels.get(a["agent_id"])) for a in agents],
            [a.get("score", a["distance"]) for a in agents],
        ),
        "persist": persist,
        "end": max((a["last_t"] for a in agents), default=float("nan")),
    }


def summary(rows: list[dict[str, Any]], from_min: float) -> dict[str, float] | None:
    """Polls from ``from_min`` on: count, share with F1 >= 0.75, median F1 and AUC, share and
    mean of the persistence."""
    late = [r for r in rows if r["min"] >= from_min]
    if not late:
        return None
    per = [r["persist"] for r in late if r["persist"] == r["persist"]]
    return {
        "polls": len(late),
        "f1_ok": sum(r["f1"] >= 0.75 for r in late) / len(late),
        "f1": statistics.median(r["f1"] for r in late),
        "auc": statistics.median(r["auc"] for r in late),
        "persist_ok": sum(p >= 0.95 for p in per) / len(per) if per else float("nan"),
        "persist": statistics.fmean(per) if per else float("nan"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--minutes", type=float, default=8.0, help="wall minutes to watch")
    ap.add_argument("--poll", type=float, default=15.0, help="wall seconds between polls")
    ap.add_argument("--from-min", type=float, default=3.0, help="polls counted from this minute")
    ap.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a setting for tas serve (repeatable)",
    )
    ap.add_argument(
        "--matrix",
        action="store_true",
        help="every anomaly profile at 105 and 160 vehicles, one row each",
    )
    args = ap.parse_args()
    env = dict(e.split("=", 1) for e in args.env)
    if args.matrix:
        print(
            "| profile | vehicles | polls | F1 >= 0.75 | median F1 | median AUC "
            "| persistence >= 0.95 | mean persistence |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for profile in PROFILES:
            for n in DENSITIES:
                run_env = {
                    **env,
                    "TAS_SCENARIO__ANOMALY_PROFILE": profile,
                    "TAS_SCENARIO__N_VEHICLES": str(n),
                }
                s = summary(watch(args, run_env, quiet=True)["rows"], args.from_min)
                if s is None:
                    print(f"| {profile} | {n} | 0 | | | | | |", flush=True)
                    continue
                print(
                    f"| {profile} | {n} | {s['polls']} | {s['f1_ok']:.0%} | {s['f1']:.2f} "
                    f"| {s['auc']:.2f} | {s['persist_ok']:.0%} | {s['persist']:.3f} |",
                    flush=True,
                )
        return 0
    got = watch(args, env, quiet=False)
    rows, d = got["rows"], got["delays"]
    s = summary(rows, args.from_min)
    if s is None:
        print("no poll after --from-min")
        return 1
    print(
        f"\npolls from minute {args.from_min:g}: {s['polls']}; F1 >= 0.75 on {s['f1_ok']:.0%}, "
        f"median F1 {s['f1']:.2f}, median AUC {s['auc']:.2f}; persistence >= 0.95 on "
        f"{s['persist_ok']:.0%}, mean {s['persist']:.3f}"
    )
    print(
        f"detection delay (simulated s, /metrics): p50 {d.get('p50', float('nan')):.0f}, "
        f"p90 {d.get('p90', float('nan')):.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
