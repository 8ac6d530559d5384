"""Seconds per solve of the default detector from 100 to 5000 distinct SUMO drivers.

The program is the one ``tas serve`` solves (``service.solving.solve.detector_kwargs`` of the
default ``Settings``: ``solver.JointIRLDetector()`` on the partial program, P estimated from
the drivers' own transitions as the worker does), on the first N drivers of a long open-road
run (``benchmarks/scale_pool.py``: SUMO's own driver models, every driver distinct; identical
policies still merge into one block, the table says how many blocks remain). Per N:

- ``simplex`` / ``ipm``: cold one-piece dual simplex / interior point (IPX, with crossover, as
  ``solver.highs`` runs it);
- ``pdlp``: HiGHS's first-order PDLP on the same program (tolerances ``--pdlp-tol``), its
  objective gap to ``ipm``; one run per size (it takes a minute at 100 drivers);
- ``service cold``: a fresh detector as the worker builds it (``solver="auto"``: before
  8fa5fda the one-piece IPM; since then the Benders decomposition, ``solver.decompose``, from
  100 blocks on);
- ``service warm``: that detector re-solving after the oldest 10 % of the drivers left and as
  many new ones (not in the pool) arrived (one-piece: HighsSession's mapped basis and dual
  simplex; Benders: the cuts and bases kept by block fingerprint);
  ``ipm (churned)`` is the cold one-piece IPM of that same program, the reference;
- ``service warm, 10 % churn, model held``: the same re-solve with P held from the solve
  before, as the worker does between model refreshes (``service.solving.model_refresh``), against
  ``ipm (churned, model held)``;

Every row is checked against the one-piece IPM of the same drivers: relative objective gap,
max |R_0 - R_0^ipm|, flags that differ. Medians over ``--runs`` repetitions (``--runs-large``
from 2000 drivers on); every solve has the HiGHS time limit ``--time-limit``; a method that
did not finish is not repeated at that N and not run at larger N ("not run"). The service's
rows carry the solver it used (its default: ``solver="auto"``). The decomposition solves its
batches on one thread per core the process may use; ``--cores K`` pins the benchmark to K
cores (``os.sched_setaffinity``: a smaller machine, HiGHS included) and names the service's
rows by it. Rows go to
``out/bench_scale.json`` (merged with earlier invocations, so sizes can run one at a time) and
a log-log plot of all rows to ``docs/figures/scale.png``.

    python3 -m benchmarks.bench_scale --sizes 100 500 1000            # about 10 min
    python3 -m benchmarks.bench_scale --sizes 2000 --runs-large 1
    python3 -m benchmarks.bench_scale --sizes 5000 --runs-large 1 --methods ipm service pdlp
    python3 -m benchmarks.bench_scale --sizes 1000 --methods service --cores 1  # one thread
    python3 -m benchmarks.bench_scale --plot-only
    python3 -m benchmarks.bench_scale --live 180                        # the live sliding window
    python3 -m benchmarks.bench_scale --ray auto --sizes 1000 5000 --runs 2  # scale_ray.py
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scale_pool import Inputs, Pool, load_pool
from service.settings import Settings
from service.solving.solve import detector_kwargs
from solver import JointIRLDetector, SolveFailedError
from solver.decompose import available_cores
from solver.highs import _STATUS, HighsSession, _new_highs, _pass_model
from solver.program import LinearProgram
from solver.result import SolveInfo

ROOT = Path(__file__).resolve().parents[1]
JSON_OUT = ROOT / "out" / "bench_scale.json"
PNG_OUT = ROOT / "docs" / "figures" / "scale.png"
METHODS = ("simplex", "ipm", "pdlp", "service")
Row = dict[str, Any]


class PdlpSession(HighsSession):
    """HiGHS's PDLP on the one-piece program, in the detector's session slot (HighsSession
    offers simplex and IPM only; solver/ is not this benchmark's to change). Its point is
    returned whatever HiGHS's status, so the rows can show how far it is from the optimum."""

    def __init__(self, tol: float) -> None:
        super().__init__(warm=False)
        self.tol = tol

    def solve(
        self, lp: LinearProgram, *, solver: str = "auto", time_limit_s: float = 60.0, agents: int
    ) -> tuple[np.ndarray[Any, np.dtype[np.float64]] | None, SolveInfo]:
        h = _new_highs()
        t0 = time.perf_counter()
        _pass_model(h, lp)
        h.setOptionValue("solver", "pdlp")
        h.setOptionValue("kkt_tolerance", self.tol)  # HiGHS's advice for PDLP: 1e-4
        h.setOptionValue("time_limit", float(time_limit_s))
        h.run()
        name = str(h.getModelStatus()).rsplit(".", 1)[-1]
        info = h.getInfo()
        x = np.asarray(h.getSolution().col_value, dtype=np.float64)
        values = x if x.size == lp.A.shape[1] else None
        status = _STATUS.get(name, name.removeprefix("k").lower())
        return values, SolveInfo(
            status=status,
            seconds=time.perf_counter() - t0,
            iterations=int(info.pdlp_iteration_count),
            warm_start=False,
            method="lp",
            agents=agents,
            solver="pdlp",
            **lp.size(),
            objective=float(info.objective_function_value) if values is not None else None,
        )


def service_kwargs(time_limit_s: float) -> dict[str, Any]:
    """The worker's detector keyword arguments with the benchmark's time limit."""
    return {**detector_kwargs(Settings()), "time_limit_s": time_limit_s}


def fit(det: JointIRLDetector, inp: Inputs) -> dict[str, Any]:
    """One fit, timed; the measured numbers and the fitted values to compare."""
    t0 = time.perf_counter()
    try:
        det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    except SolveFailedError as e:
        return {
            "wall_s": time.perf_counter() - t0,
            "status": e.solve.status,
            "ok": False,
            "highs_s": e.solve.seconds,
            "assembly_s": e.solve.assembly_seconds,
            "solver": e.solve.solver,
        }
    s = det.solve_
    return {
        "wall_s": time.perf_counter() - t0,
        "status": s.status,
        "ok": s.status == "optimal",
        "highs_s": s.seconds,
        "assembly_s": s.assembly_seconds,
        "iterations": s.iterations,
        "warm": s.warm_start,
        "solver": s.solver,
        "blocks": s.blocks,
        "rows": s.rows,
        "nonzeros": s.nonzeros,
        "objective": s.objective,
        "r0": np.asarray(det.r0_).copy(),
        "labels": np.asarray(det.labels_).copy(),
    }


def compare(m: dict[str, Any], ref: dict[str, Any] | None) -> dict[str, Any]:
    """Objective gap, R_0 and flag differences of fit ``m`` against the IPM fit ``ref``."""
    if ref is None or "objective" not in ref or m.get("objective") is None:
        return {}
    gap = abs(m["objective"] - ref["objective"]) / max(1.0, abs(ref["objective"]))
    return {
        "obj_gap": gap,
        "r0_diff": float(np.max(np.abs(m["r0"] - ref["r0"]))),
        "flags_diff": int(np.sum(m["labels"] != ref["labels"])),
    }


def summarise(N: int, name: str, runs: list[dict[str, Any]], ref: list[Any]) -> Row:
    """The median row of ``runs`` (each compared with the IPM fit of the same repetition)."""
    ok = all(r["ok"] for r in runs)
    cmp = [compare(r, f) for r, f in zip(runs, ref[: len(runs)], strict=True)]
    row: Row = {
        "N": N,
        "method": name,
        "runs": len(runs),
        "finished": ok,
        "status": ",".join(sorted({r["status"] for r in runs})),
    }
    for k in ("wall_s", "highs_s", "assembly_s", "iterations"):
        vals = [r[k] for r in runs if k in r]
        if vals:
            row[k] = statistics.median(vals)
    for k in ("blocks", "rows", "nonzeros", "solver", "warm"):
        if k in runs[-1]:
            row[k] = runs[-1][k]
    for k in ("obj_gap", "r0_diff", "flags_diff"):
        vals = [c[k] for c in cmp if k in c]
        if vals:
            row[k] = max(vals)
    return row


def _reference(method: str) -> str:
    """The one-piece IPM row a method's fits are checked against (the same program)."""
    if "held" in method:
        return "ipm (churned, model held)"
    return "ipm (churned)" if "churn" in method else "ipm"


def bench_size(
    pool: Pool,
    N: int,
    runs: int,
    time_limit: float,
    methods: list[str],
    pdlp_tol: float,
    pinned: bool = False,
) -> list[Row]:
    base, churned = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, 0.1))
    kw = service_kwargs(time_limit)
    one_piece = {**kw, "warm_start": False}
    res: dict[str, list[dict[str, Any]]] = {}

    def add(name: str, m: dict[str, Any]) -> None:
        res.setdefault(name, []).append(m)
        print(f"  N={N} {name}: {m['status']} in {m['wall_s']:.2f} s", flush=True)

    for rep in range(runs):  # interleaved, so a burst of load on the machine hits every method
        add("ipm", fit(JointIRLDetector(**{**one_piece, "solver": "ipm"}), base))
        if "simplex" in methods and all(m["ok"] for m in res.get("simplex", [])):
            add("simplex", fit(JointIRLDetector(**{**one_piece, "solver": "simplex"}), base))
        if "pdlp" in methods and rep == 0:  # once: minutes where the others take seconds
            # solver "ipm" + warm_start: the fit goes through the session slot (never the
            # decomposition that "auto" may choose)
            det = JointIRLDetector(**{**kw, "solver": "ipm"})
            det._session = PdlpSession(pdlp_tol)  # noqa: SLF001 - the detector's own session slot
            add("pdlp", fit(det, base))
        if "service" in methods:
            svc = JointIRLDetector(**kw)
            add("service cold", fit(svc, base))
            add("service warm, 10 % churn", fit(svc, churned))
            add("ipm (churned)", fit(JointIRLDetector(**{**one_piece, "solver": "ipm"}), churned))
            # the worker holds P between refreshes (service.solving.model_refresh): the churned
            # drivers on the model of the drivers before, as a re-solve inside a refresh period
            # sees them
            held = replace(churned, P=base.P)
            svc = JointIRLDetector(**kw)
            fit(svc, base)  # the solve before (timed above as "service cold")
            add("service warm, 10 % churn, model held", fit(svc, held))
            ipm = JointIRLDetector(**{**one_piece, "solver": "ipm"})
            add("ipm (churned, model held)", fit(ipm, held))
    refs = {name: res[_reference(name)] for name in res}
    rows = [summarise(N, name, ms, refs[name]) for name, ms in res.items()]
    cores = available_cores()
    for r in rows:  # the service's method is named by what it used (its default changes)
        if r["method"].startswith("service") and r.get("solver"):
            r["method"] += f" ({r['solver']}{f', {cores} cores' if pinned else ''})"
        elif pinned:  # not to replace the rows measured on every core
            r["method"] += f" ({cores} cores)"
        r["cores"] = cores
    for r in rows:
        r["distinct_blocks"] = churned.distinct if "churn" in r["method"] else base.distinct
        r["time_limit_s"] = time_limit
        r["load"] = os.getloadavg()[0]
    return rows


def load_rows() -> dict[str, Row]:
    if JSON_OUT.exists():
        data: dict[str, Row] = json.loads(JSON_OUT.read_text())
        return data
    return {}


def save_rows(rows: dict[str, Row]) -> None:
    JSON_OUT.parent.mkdir(parents=True, exist_ok=True)
    JSON_OUT.write_text(json.dumps(rows, indent=1, sort_keys=True) + "\n")


def _cell(r: Row, key: str, fmt: str) -> str:
    return "-" if r.get(key) is None else format(r[key], fmt)


def table(rows: list[Row]) -> str:
    head = (
        "| drivers | blocks | method | solver | runs | wall s (median) | HiGHS s | assembly s | "
        "iterations | status | obj. gap vs IPM | max dR_0 | flags differ |"
    )
    lines = [head, "|" + "---|" * 13]
    for r in sorted(rows, key=lambda r: (r["N"], r["method"])):
        if not r.get("finished") and r.get("status") == "not run":
            wall = f"not run ({r.get('note', '')})"
        elif not r.get("finished") and "time_limit" in r["status"]:
            wall = f"did not finish ({r['time_limit_s']:g} s limit)"
        elif not r.get("finished"):
            wall = f"failed ({r['status']}) after {r.get('wall_s', 0.0):.2f}"
        else:
            wall = _cell(r, "wall_s", ".2f")
        lines.append(
            f"| {r['N']} | {r.get('blocks', r.get('distinct_blocks', '-'))} | {r['method']} "
            f"| {r.get('solver', '-')}{' warm' if r.get('warm') else ''} | {r.get('runs', 0)} "
            f"| {wall} | {_cell(r, 'highs_s', '.2f')} "
            f"| {_cell(r, 'assembly_s', '.2f')} | {_cell(r, 'iterations', '.0f')} "
            f"| {r['status']} | {_cell(r, 'obj_gap', '.1e')} | {_cell(r, 'r0_diff', '.1e')} "
            f"| {_cell(r, 'flags_diff', 'd')} |"
        )
    return "\n".join(lines)


def plot(rows: list[Row]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    for name in sorted({r["method"] for r in rows}):
        pts = sorted(
            (r for r in rows if r["method"] == name and "wall_s" in r), key=lambda r: r["N"]
        )
        done = [(r["N"], r["wall_s"]) for r in pts if r["finished"]]
        dnf = [
            (r["N"], r["time_limit_s"])
            for r in pts
            if not r["finished"] and "time_limit" in r["status"]
        ]
        (line,) = (
            ax.plot(*zip(*done, strict=True), marker="o", label=name) if done else ax.plot([], [])
        )
        if dnf:
            ax.plot(*zip(*dnf, strict=True), marker="x", ls="none", color=line.get_color(), ms=9)
    ax.axhline(5.0, color="grey", ls=":", lw=1)
    ax.text(110, 5.3, "5 s (period; 5000-driver target)", color="grey", fontsize=8)
    ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax.text(110, 1.07, "1 s (1000-driver target)", color="grey", fontsize=8)
    ax.set(
        xlim=(70, 7000),
        xscale="log",
        yscale="log",
        xlabel="distinct drivers (open road, SUMO)",
        ylabel="seconds per solve (wall, median)",
        title="Default detector: seconds per solve (x: time limit; failed solves omitted)",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    PNG_OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(PNG_OUT, dpi=120)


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


def _dnf_before(rows: dict[str, Row], method: str, N: int) -> int | None:
    """The smallest N' < N at which ``method`` did not finish (then it is not run at N)."""
    bad = [
        r["N"]
        for r in rows.values()
        if r.get("method") == method
        and r["N"] < N
        and not r["finished"]
        and r["status"] != "not run"
    ]
    return min(bad) if bad else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000])
    ap.add_argument("--runs", type=int, default=3, help="repetitions below 2000 drivers (3)")
    ap.add_argument("--runs-large", type=int, default=1, help="repetitions from 2000 on (1)")
    ap.add_argument("--time-limit", type=float, default=120.0, help="HiGHS limit per solve [s]")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--pdlp-tol", type=float, default=1e-4, help="PDLP's kkt_tolerance (1e-4)")
    ap.add_argument("--plot-only", action="store_true")
    ap.add_argument("--cores", type=int, default=0, help="pin to this many cores (0: all)")
    ap.add_argument("--live", type=float, default=0.0, help="wall seconds of the live window")
    ap.add_argument(
        "--live-skip",
        type=float,
        default=60.0,
        help="wall seconds not counted while the window fills (60)",
    )
    ap.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="the decomposition on threads, processes and the Ray cluster at ADDRESS "
        "(benchmarks/scale_ray.py) instead of the methods",
    )
    args = ap.parse_args()
    if args.ray is not None:
        from benchmarks.scale_ray import run

        run(load_pool(), args.sizes, args.runs, service_kwargs(args.time_limit), args.ray)
        return
    if args.cores:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])
    rows = load_rows()
    if args.live:
        rows["live"] = live_window(args.live, args.live_skip)
        save_rows(rows)
        print(live_table(rows["live"]))
        return
    if not args.plot_only:
        pool = load_pool()
        for N in args.sizes:
            methods = list(args.methods)
            for m in ("simplex", "pdlp"):
                first = _dnf_before(rows, m, N)
                if m in methods and first is not None:
                    methods.remove(m)
                    rows[f"{N}|{m}"] = {
                        "N": N,
                        "method": m,
                        "finished": False,
                        "status": "not run",
                        "runs": 0,
                        "note": f"did not finish at {first}",
                        "time_limit_s": args.time_limit,
                    }
            runs = args.runs if N < 2000 else args.runs_large
            got = bench_size(
                pool, N, runs, args.time_limit, methods, args.pdlp_tol, bool(args.cores)
            )
            for r in got:
                rows[f"{N}|{r['method']}"] = r
            save_rows(rows)
    scale = [r for r in rows.values() if "N" in r]
    if "live" in rows:
        print(live_table(rows["live"]))
    print(
        f"\nload average {', '.join(f'{x:.1f}' for x in os.getloadavg())} on "
        f"{os.cpu_count()} cores (shared); HiGHS time limit per solve as in each row\n"
    )
    print(table(scale))
    plot(scale)
    print(f"\nrows: {JSON_OUT.relative_to(ROOT)}; plot: {PNG_OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
