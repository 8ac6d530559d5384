"""``bench_scale.py --ray ADDRESS``: the service's decomposition on threads and on Ray.

Per N distinct drivers of the scale pool (``benchmarks/scale_pool.py``) and per backend, the
service's detector (``bench_scale.service_kwargs``: ``solver="auto"``, the decomposition from
100 blocks on) solves cold, then re-solves after 10 % churn with P held (as the worker does
between model refreshes). Backends: ``threads`` (the default: one thread per core) and ``ray`` (``solver.ray_batches.RayPlacement`` on the
cluster at ADDRESS, one actor per CPU; a new placement per cold solve, its actors started
before the clock). Per solve: wall time, rounds (the sample's and the arrivals' included),
the CPU seconds of the subproblems (the threads', or the actors') and of the master (the
work a projection to more cores divides, whatever else the machine runs), and the split of
the solve's time into master, subproblems (the critical path of solving:
per round the slowest worker's solving time for Ray) and transfer (the rest of the rounds'
wall time: shipping batches, y and the cuts, scheduling), each also per round, and the
batches shipped. Rows go to ``out/bench_scale_ray.json``; the table is printed.

    ray start --head --num-cpus 2 --block &      # a local cluster (its pid stops it)
    python3 -m benchmarks.bench_scale --ray auto --sizes 1000 5000 --runs 2
"""

from __future__ import annotations

import json
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scale_pool import Inputs, Pool
from solver import JointIRLDetector
from solver.decompose import BendersSolver, available_cores

JSON_OUT = Path(__file__).resolve().parents[1] / "out" / "bench_scale_ray.json"
BACKENDS = ("threads", "ray")
Row = dict[str, Any]


def _detector(kw: dict[str, Any], backend: str) -> tuple[JointIRLDetector, Any]:
    """A fresh service detector on ``backend`` and the placement it owns (None)."""
    if backend == "ray":
        from solver.ray_batches import RayPlacement

        placement = RayPlacement()  # its actors are up when this returns
        return JointIRLDetector(**kw, placement=placement), placement
    return JointIRLDetector(**kw), None


def _measure(det: JointIRLDetector, inp: Inputs) -> dict[str, Any]:
    t0 = time.perf_counter()
    det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    s = det.solve_
    stats = det._benders.stats if det._benders is not None else None  # noqa: SLF001
    return {
        "wall_s": time.perf_counter() - t0,
        "status": s.status,
        "solver": s.solver,
        "blocks": s.blocks,
        "rounds": s.rounds,
        "master_s": s.master_seconds,
        "sub_s": s.subproblem_seconds,
        "transfer_s": s.transfer_seconds,
        "sub_cpu_s": s.subproblem_cpu_seconds,
        "master_cpu_s": s.master_cpu_seconds,
        "shipped": stats.shipped_batches if stats is not None else 0,
        "objective": s.objective,
        "labels": np.asarray(det.labels_).copy(),
    }


def bench_ray(pool: Pool, N: int, runs: int, kw: dict[str, Any]) -> list[Row]:
    """The rows of N drivers: per backend and phase (cold, warm), medians over ``runs``."""
    base, churned = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, 0.1))
    held = replace(churned, P=base.P)
    got: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for _ in range(runs):  # interleaved: a burst of load hits every backend
        for backend in BACKENDS:
            det, placement = _detector(kw, backend)
            for phase, inp in (("cold", base), ("warm, 10 % churn", held)):
                m = _measure(det, inp)
                got.setdefault((backend, phase), []).append(m)
                print(
                    f"  N={N} {backend} {phase}: {m['status']} in {m['wall_s']:.2f} s "
                    f"({m['rounds']} rounds)",
                    flush=True,
                )
            if placement is not None:
                placement.close()
    return [_row(N, b, p, ms, got[("threads", p)]) for (b, p), ms in got.items()]


def _row(N: int, backend: str, phase: str, ms: list[dict[str, Any]], ref: list[Any]) -> Row:
    def med(k: str) -> float:
        return float(statistics.median(m[k] for m in ms))

    rounds = med("rounds")
    row: Row = {
        "N": N,
        "backend": backend,
        "phase": phase,
        "runs": len(ms),
        "status": ",".join(sorted({m["status"] for m in ms})),
        "solver": ms[-1]["solver"],
        "blocks": ms[-1]["blocks"],
        "rounds": rounds,
        "load": os.getloadavg()[0],
    }
    for k in ("wall_s", "master_s", "sub_s", "transfer_s", "shipped", "sub_cpu_s", "master_cpu_s"):
        row[k] = med(k)
    for k in ("master_s", "sub_s", "transfer_s"):
        row[k.replace("_s", "_per_round_s")] = row[k] / max(rounds, 1.0)
    gaps = [
        abs(m["objective"] - r["objective"]) / max(1.0, abs(r["objective"]))
        for m, r in zip(ms, ref, strict=True)
    ]
    row["obj_gap"] = max(gaps)
    diffs = [int(np.sum(m["labels"] != r["labels"])) for m, r in zip(ms, ref, strict=True)]
    row["flags_diff"] = max(diffs)
    return row


def _cpu(r: Row) -> str:
    """CPU seconds in the subproblems / the master; the worker processes' are not counted
    (only this process's share), so none is shown for them."""
    if r["backend"] == "processes":
        return f"- / {r['master_cpu_s']:.1f}"
    return f"{r['sub_cpu_s']:.1f} / {r['master_cpu_s']:.1f}"


def table(rows: list[Row]) -> str:
    head = (
        "| N | backend | solve | wall [s] | rounds | master [s] | subproblems [s] | "
        "transfer [s] | per round m / s / t [ms] | CPU sub / master [s] | shipped | "
        "vs threads | obj gap | flags diff |"
    )
    out = [head, "|" + "---|" * 14]
    wall = {(r["N"], r["phase"]): r["wall_s"] for r in rows if r["backend"] == "threads"}
    for r in sorted(rows, key=lambda r: (r["N"], r["phase"], BACKENDS.index(r["backend"]))):
        phases = ("master_per_round_s", "sub_per_round_s", "transfer_per_round_s")
        per = " / ".join(f"{1e3 * r[k]:.0f}" for k in phases)
        rel = r["wall_s"] / wall[(r["N"], r["phase"])] - 1.0
        out.append(
            f"| {r['N']} | {r['backend']} | {r['phase']} | {r['wall_s']:.2f} | {r['rounds']:.0f} | "
            f"{r['master_s']:.2f} | {r['sub_s']:.2f} | {r['transfer_s']:.2f} | {per} | "
            f"{_cpu(r)} | "
            f"{r['shipped']:.0f} | {100 * rel:+.0f} % | {r['obj_gap']:.1e} | {r['flags_diff']} |"
        )
    return "\n".join(out)


def run(pool: Pool, sizes: list[int], runs: int, kw: dict[str, Any], address: str) -> None:
    """Join the cluster at ``address``, measure every size, save and print the rows."""
    from service.solving.cluster import join

    join(address)
    rows: dict[str, Row] = json.loads(JSON_OUT.read_text()) if JSON_OUT.exists() else {}
    for N in sizes:
        for r in bench_ray(pool, N, runs, kw):
            rows[f"{N}|{r['backend']}|{r['phase']}"] = r
        JSON_OUT.parent.mkdir(parents=True, exist_ok=True)
        JSON_OUT.write_text(json.dumps(rows, indent=1))
    print(
        f"\nload average {', '.join(f'{x:.1f}' for x in os.getloadavg())} on "
        f"{os.cpu_count()} cores (shared)\n"
    )
    print(table(list(rows.values())))
