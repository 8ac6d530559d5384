"""One table: the one-piece interior point against the decomposition on threads and on Ray.

The program is the one ``tas serve`` solves (``service.solving.solve.detector_kwargs`` of the
default ``Settings``: ``solver.JointIRLDetector()`` on the partial program, P estimated from the
drivers' own transitions as the worker does), on the first N drivers of a long open-road run
(``benchmarks/scale_pool.py``: SUMO's own driver models, every driver distinct; identical
policies still merge into one block, the table says how many blocks remain). Per N:

- ``one piece (IPM)``: HiGHS's interior point with crossover on the whole program, cold, as
  ``solver.highs`` runs it below 100 blocks (``solver="ipm"``): on the drivers (``cold``), on
  the churned drivers with P held (``warm``'s program) and with P re-estimated (``refresh``'s);
  from 2000 drivers on only the first (its limit ``--ipm-limit``; it takes many minutes);
- ``service, threads`` and ``service, Ray``: the service's detector (``warm_start=True``,
  ``solver="auto"``: the decomposition, ``solver.decompose``, from 100 blocks on; the table's
  ``solver`` says which ran), its batches on this process's threads (one per core) or on the
  actors of the Ray cluster at ``--ray`` (one per CPU), fitting in turn
  ``cold`` (a fresh detector), ``warm`` (after 10 % churn: the oldest drivers leave, as many
  new ones arrive, P held from the fit before as the worker does between model refreshes),
  ``unchanged`` (the same inputs again: answered from the last fit), and on a fresh detector
  ``refresh`` (its cold fit, then the churned drivers with P re-estimated, as at a model
  refresh).

Every sequence runs in a fresh child process (one per method, size and repetition, in turn:
a burst of load on the machine hits every method), which first fits 100 other drivers once so
that imports and first use are not counted (the service pays them once, at start). Per fit:
wall seconds (median, min-max over ``--runs``), the rounds of the decomposition (the sampled
start's + the full ones), dual simplex pivots, HiGHS runs of subproblem batches, the peak
resident memory of the child from the warm-up's end through one detector's cold and warm fits
(for Ray: the driver, and the largest actor's peak),
and against the one-piece program of the same drivers: the relative objective gap, the largest
|R_0 - R_0^IPM| and the flags that differ. Rows go to ``out/bench_scale.json``.

    python3 -m benchmarks.bench_scale --sizes 500 1000 5000 --ray local
    python3 -m benchmarks.bench_scale --sizes 1000                   # threads only
    python3 -m benchmarks.bench_scale --live 180                     # the live sliding window
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scale_pool import Inputs, load_pool
from service.settings import Settings
from service.solving.solve import detector_kwargs
from solver import JointIRLDetector, SolveFailedError

ROOT = Path(__file__).resolve().parents[1]
JSON_OUT = ROOT / "out" / "bench_scale.json"
METHODS = ("ipm", "threads", "ray")
NAMES = {"ipm": "one piece (IPM)", "threads": "service, threads", "ray": "service, Ray"}
FITS = ("cold", "warm", "unchanged", "refresh")
Row = dict[str, Any]


def service_kwargs(time_limit_s: float) -> dict[str, Any]:
    """The worker's detector keyword arguments with the benchmark's time limit."""
    return {**detector_kwargs(Settings()), "time_limit_s": time_limit_s}


def fit(det: Any, inp: Inputs) -> dict[str, Any]:
    """One fit, timed: the measured numbers and the fitted values to compare."""
    t0 = time.perf_counter()
    try:
        det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    except SolveFailedError as e:
        return {"wall_s": time.perf_counter() - t0, "status": e.solve.status}
    wall = time.perf_counter() - t0
    s = det.solve_
    out: dict[str, Any] = {
        "wall_s": wall,
        "status": s.status,
        "solver": s.solver,
        "blocks": s.blocks,
        "objective": s.objective,
        "cached": s.cached,
        "r0": np.asarray(det.r0_).tolist(),
        "labels": np.asarray(det.labels_).tolist(),
        "iterations": s.iterations,
    }
    bs = getattr(det, "_benders", None)
    if s.solver == "benders" and bs is not None and bs.stats is not None and not s.cached:
        st, sm = bs.stats, bs.sample_stats
        out.update(
            sample_rounds=sm.rounds if sm else 0,
            full_rounds=st.rounds,
            pivots=st.subproblem_iterations + (sm.subproblem_iterations if sm else 0),
            calls=st.subproblem_calls + (sm.subproblem_calls if sm else 0),
        )
    return out


def _peak_mb(pids: list[int]) -> float:
    """The largest peak resident memory (VmHWM) of the processes ``pids`` [MB]."""
    best = 0.0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    best = max(best, float(line.split()[1]) / 1024)
        except OSError:
            pass
    return best


def _reset_peak() -> None:
    """Start this process's peak resident memory (VmHWM) again from its current size."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def child(N: int, method: str, time_limit: float, address: str | None) -> dict[str, Any]:
    """The sequence of one method at N drivers (module docstring), in this process."""
    pool = load_pool()
    base, churned = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, 0.1))
    held = replace(churned, P=base.P)
    kw = service_kwargs(time_limit)
    placement = None
    if method == "ray":
        from service.solving.cluster import connect

        assert address is not None
        placement = connect(address)
    first = pool.inputs(np.arange(len(pool) - 100, len(pool)))  # 100 drivers not among them
    fit(JointIRLDetector(**kw, placement=placement), first)  # imports and first use
    gc.collect()
    _reset_peak()
    out: dict[str, Any] = {}
    if method == "ipm":  # from 2000 drivers on the cold program only (minutes each)
        one = {**kw, "solver": "ipm", "warm_start": False}
        programs = (("cold", base), ("warm", held), ("refresh", churned))
        for name, inp in programs[: 1 if N >= 2000 else 3]:
            out[name] = fit(JointIRLDetector(**one), inp)
    else:
        _reset_peak()
        det = JointIRLDetector(**kw, placement=placement)
        for name, inp in (("cold", base), ("warm", held), ("unchanged", held)):
            out[name] = fit(det, inp)
        out["peak_mb"] = _peak_mb([os.getpid()])  # one detector, cold then warm
        del det
        gc.collect()
        fresh = JointIRLDetector(**kw, placement=placement)
        fit(fresh, base)
        out["refresh"] = fit(fresh, churned)
    out.setdefault("peak_mb", _peak_mb([os.getpid()]))
    if placement is not None:
        out["actor_peak_mb"] = _peak_mb(placement.pids())
        placement.close()
    out["load"] = os.getloadavg()[0]
    return out


def _run_child(N: int, method: str, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.bench_scale", "--child", str(N), method]
    cmd += ["--time-limit", str(args.time_limit)]
    if args.ipm_limit is not None:
        cmd += ["--ipm-limit", str(args.ipm_limit)]
    if args.ray:
        cmd += ["--ray", args.ray]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    got: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    walls = ", ".join(f"{k} {v['wall_s']:.2f}" for k, v in got.items() if isinstance(v, dict))
    print(f"  N={N} {method}: {walls} s ({time.perf_counter() - t0:.0f} s in all)", flush=True)
    return got


def _compare(m: dict[str, Any], ref: dict[str, Any] | None) -> dict[str, Any]:
    if ref is None or m.get("objective") is None or ref.get("objective") is None:
        return {}
    return {
        "obj_gap": abs(m["objective"] - ref["objective"]) / max(1.0, abs(ref["objective"])),
        "r0_diff": float(np.max(np.abs(np.array(m["r0"]) - np.array(ref["r0"])))),
        "flags_diff": int(np.sum(np.array(m["labels"]) != np.array(ref["labels"]))),
    }


def rows_of(N: int, runs: dict[str, list[dict[str, Any]]]) -> list[Row]:
    """The table's rows at N: per method and fit, medians over the repetitions, each fit
    compared with the one-piece fit of the same program in the same repetition."""
    out: list[Row] = []
    refs = runs.get("ipm", [])
    for method, seqs in runs.items():
        for name in FITS:
            ms = [s[name] for s in seqs if name in s]
            if not ms:
                continue
            ref_name = "warm" if name == "unchanged" else name
            cmp = [_compare(m, r.get(ref_name)) for m, r in zip(ms, refs, strict=False)]
            walls = [m["wall_s"] for m in ms]
            row: Row = {
                "N": N,
                "method": method,
                "fit": name,
                "runs": len(ms),
                "status": ",".join(sorted({m["status"] for m in ms})),
                "wall_s": statistics.median(walls),
                "wall_min_s": min(walls),
                "wall_max_s": max(walls),
                "blocks": ms[-1].get("blocks"),
                "solver": ms[-1].get("solver"),
                "cached": all(m.get("cached") for m in ms),
                "peak_mb": max(s["peak_mb"] for s in seqs),
                "actor_peak_mb": max(s.get("actor_peak_mb", 0.0) for s in seqs),
                "load": max(s["load"] for s in seqs),
            }
            for k in ("sample_rounds", "full_rounds", "pivots", "calls", "iterations"):
                vals = [m[k] for m in ms if k in m]
                if vals:
                    row[k] = statistics.median(vals)
            for k in ("obj_gap", "r0_diff", "flags_diff"):
                vals = [c[k] for c in cmp if k in c]
                if vals:
                    row[k] = max(vals)
            out.append(row)
    return out


def _fmt(r: Row, key: str, spec: str) -> str:
    return "-" if r.get(key) is None else format(r[key], spec)


def table(rows: list[Row]) -> str:
    head = (
        "| drivers | blocks | method | fit | solver | wall [s] median (min-max) | vs threads | "
        "rounds (sample + full) | pivots | HiGHS runs | peak memory [MB] | objective gap | "
        "max dR_0 | flags differ |"
    )
    lines = [head, "|" + "---|" * 14]
    wall = {(r["N"], r["fit"]): r["wall_s"] for r in rows if r["method"] == "threads"}
    order = {m: i for i, m in enumerate(METHODS)}
    for r in sorted(rows, key=lambda r: (r["N"], FITS.index(r["fit"]), order[r["method"]])):
        if r["status"] != "optimal":
            w = f"{r['status']} after {r['wall_s']:.1f}"
        else:
            w = f"{r['wall_s']:.2f} ({r['wall_min_s']:.2f}-{r['wall_max_s']:.2f})"
        ref = wall.get((r["N"], r["fit"]))
        rel = "-" if r["method"] == "threads" or not ref else f"{r['wall_s'] / ref:.2f}x"
        rounds = "-"
        if "full_rounds" in r:
            rounds = f"{r['sample_rounds']:.0f} + {r['full_rounds']:.0f}"
        elif r["cached"]:
            rounds = "0 (cached)"
        mem = f"{r['peak_mb']:.0f}"
        if r["method"] == "ray":
            mem += f" + actor {r['actor_peak_mb']:.0f}"
        lines.append(
            f"| {r['N']} | {_fmt(r, 'blocks', 'd')} | {NAMES[r['method']]} | {r['fit']} "
            f"| {r.get('solver', '-')} | {w} "
            f"| {rel} | {rounds} | {_fmt(r, 'pivots', '.0f')} | {_fmt(r, 'calls', '.0f')} "
            f"| {mem} | {_fmt(r, 'obj_gap', '.1e')} | {_fmt(r, 'r0_diff', '.1e')} "
            f"| {_fmt(r, 'flags_diff', 'd')} |"
        )
    return "\n".join(lines)


def live_window(seconds: float, skip_s: float) -> Row:
    """The service's worker loop on the embedded scenario's default window, watched at 20 Hz.

    Store, worker and feeder are built as ``service.api.app`` builds them from the default
    ``Settings`` (160 vehicles on the ring, speedup 10, 5 s batches, 300 s window, 5 s period),
    without HTTP and without the journal. Recorded: the wall time at which each new stream clock
    value (the window's end) first appeared in the store, and each published solve. Staleness
    of an answer = publish time - arrival of its window's end; served age = now - arrival of
    the served answer's window end, sampled at every poll.
    """
    from service.ingest.feeder import ScenarioFeeder
    from service.ingest.store import TrajectoryStore
    from service.solving.worker import SolveWorker

    cfg = Settings()
    w = cfg.window
    store = TrajectoryStore(
        w.discretization(),
        w.length_s,
        max_agents=w.max_agents,
        max_agent_samples=w.max_agent_samples,
        max_skew_s=w.max_skew_s,
    )
    worker, feeder = SolveWorker(store, cfg), ScenarioFeeder(store, cfg.scenario)
    arrived: dict[float, float] = {}
    solves: list[dict[str, Any]] = []
    ages: list[float] = []
    seen = 0
    t0 = time.monotonic()
    feeder.start()
    worker.start()
    try:
        while (now := time.monotonic()) - t0 < seconds:
            end = store.snapshot().window_end
            if end is not None and end not in arrived:
                arrived[end] = now
            st = worker.state
            if st.solves > seen and st.last_solve is not None and st.result is not None:
                seen = st.solves
                res, s = st.result, st.last_solve
                lag = now - arrived.get(res.window.end or 0.0, now)
                solves.append(
                    {
                        "t": now - t0,
                        "seconds": s.seconds,
                        "status": s.status,
                        "warm": s.warm_start,
                        "agents": s.agents,
                        "blocks": s.info.blocks if s.info else 0,
                        "solver": s.info.solver if s.info else "",
                        "lag_s": lag,
                    }
                )
            if st.result is not None and now - t0 >= skip_s:
                ages.append(now - arrived.get(st.result.window.end or 0.0, now))
            time.sleep(0.05)
    finally:
        feeder.stop()
        worker.stop(timeout_s=cfg.solver.time_limit_s + 10.0)
    counted = [x for x in solves if x["t"] >= skip_s]
    secs = sorted(x["seconds"] for x in counted) or [float("nan")]
    lags = sorted(x["lag_s"] for x in counted) or [float("nan")]
    return {
        "wall_s": seconds,
        "skip_s": skip_s,
        "period_s": cfg.solver.period_s,
        "solves": len(counted),
        "solve_s_median": statistics.median(secs),
        "solve_s_max": secs[-1],
        "over_period": sum(x > cfg.solver.period_s for x in secs),
        "lag_s_median": statistics.median(lags),
        "lag_s_max": lags[-1],
        "age_s_median": statistics.median(ages) if ages else None,
        "age_s_max": max(ages) if ages else None,
        "agents": [x["agents"] for x in counted],
        "blocks": [x["blocks"] for x in counted],
        "solvers": sorted({f"{x['solver']}{' warm' if x['warm'] else ''}" for x in counted}),
        "statuses": sorted({x["status"] for x in counted}),
        "load": os.getloadavg()[0],
        "trace": solves,
    }


def live_table(r: Row) -> str:
    ag = r["agents"] or [0]
    return "\n".join(
        [
            f"live window: {r['wall_s']:g} s wall, the first {r['skip_s']:g} s not counted; "
            f"period {r['period_s']:g} s; agents in the program {min(ag)}-{max(ag)}, "
            f"blocks {min(r['blocks'] or [0])}-{max(r['blocks'] or [0])}; "
            f"solvers {', '.join(r['solvers'])}; statuses {', '.join(r['statuses'])}; "
            f"load average {r['load']:.1f}",
            "",
            "| solves | s per re-solve (median / max) | over the period | staleness when published "
            "(median / max) | age of the served answer (median / max) |",
            "|---|---|---|---|---|",
            f"| {r['solves']} | {r['solve_s_median']:.2f} / {r['solve_s_max']:.2f} | "
            f"{r['over_period']} | {r['lag_s_median']:.2f} / {r['lag_s_max']:.2f} s | "
            f"{r['age_s_median'] or float('nan'):.2f} / {r['age_s_max'] or float('nan'):.2f} s |",
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 5000])
    ap.add_argument("--runs", type=int, default=3, help="repetitions below 2000 drivers (3)")
    ap.add_argument("--runs-large", type=int, default=2, help="repetitions from 2000 on (2)")
    ap.add_argument("--time-limit", type=float, default=120.0, help="HiGHS limit per solve [s]")
    ap.add_argument(
        "--ipm-limit", type=float, default=None, help="the one piece's limit [s] (--time-limit)"
    )
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="local, auto or host:port")
    ap.add_argument("--live", type=float, default=0.0, help="wall seconds of the live window")
    ap.add_argument(
        "--live-skip",
        type=float,
        default=60.0,
        help="wall seconds not counted while the window fills (60)",
    )
    ap.add_argument("--child", nargs=2, metavar=("N", "METHOD"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        N, method = int(args.child[0]), args.child[1]
        limit = args.time_limit
        if method == "ipm" and args.ipm_limit is not None:
            limit = args.ipm_limit
        print(json.dumps(child(N, method, limit, args.ray)))
        return
    if args.live:
        got = live_window(args.live, args.live_skip)
        JSON_OUT.parent.mkdir(parents=True, exist_ok=True)
        (JSON_OUT.parent / "bench_scale_live.json").write_text(json.dumps(got, indent=1))
        print(live_table(got))
        return
    methods = [m for m in args.methods if m != "ray" or args.ray]
    rows: list[Row] = []
    for N in args.sizes:
        runs: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
        for _ in range(args.runs if N < 2000 else args.runs_large):
            for m in methods:  # in turn: a burst of load hits every method
                if m == "ipm" and runs["ipm"]:
                    continue  # once per size: the reference, and minutes at 1000 drivers
                runs[m].append(_run_child(N, m, args))
        rows.extend(rows_of(N, runs))
        JSON_OUT.parent.mkdir(parents=True, exist_ok=True)
        JSON_OUT.write_text(json.dumps(rows, indent=1) + "\n")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"\nload average {load} on {os.cpu_count()} cores (shared)\n")
    print(table(rows))
    print(f"\nrows: {JSON_OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
