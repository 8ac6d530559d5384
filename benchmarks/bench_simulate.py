"""Speed of the SUMO scenario and the coverage of the MDP's bins by its observations.

Usage (from the repository root)::

    python3 benchmarks/bench_simulate.py                 # speed table, default scenario sizes
    python3 benchmarks/bench_simulate.py --coverage      # also bin histograms and state coverage
    python3 benchmarks/bench_simulate.py --seconds 600 --vehicles 40 80 160 --coverage
    python3 benchmarks/bench_simulate.py --seconds 300 --vehicles 100 1000 --sumocfg

``--sumocfg`` adds rows run through ``tas simulate --sumocfg``'s path (``SumocfgSimulation``,
SUMO's own driver models): the ring's network and drivers written as a ``.sumocfg``
(``sumo_scenarios.configs.write_ring``; ``vehicles`` on the ring) and the tests' two-way
motorway (``write_motorway``; ``vehicles`` inserted over the first 300 s, so fewer are in the
network at a time: see vehicles/step).

Each row is one run in a fresh child process (libsumo: one simulation per process). Speed-up is
simulated seconds (warm-up included) per wall-clock second of the simulation loop, measured in
the child; ``end-to-end`` also counts starting the child and moving the batches to the parent.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from observations.record import Observation
from solver.discretize import Discretization
from sumo_scenarios.config import ANOMALY_PROFILES, ScenarioConfig
from sumo_scenarios.drivers import sample_drivers
from sumo_scenarios.process import ScenarioCrashed, ScenarioProcess
from sumo_scenarios.simulation import SimulationStats
from sumo_scenarios.sumocfg import SumocfgConfig

_HEADER = (
    "| scenario | vehicles | step [s] | sim [s] | loop wall [s] | speed-up | end-to-end [s] "
    "| vehicles/step | lane changes | collisions | teleports |"
)


def run_one(
    config: ScenarioConfig | SumocfgConfig,
) -> tuple[list[Observation], SimulationStats, float]:
    t0 = time.perf_counter()
    obs: list[Observation] = []
    with ScenarioProcess(config, batch_seconds=60.0) as proc:
        for batch in proc:
            obs.extend(batch)
        stats = proc.stats()
    assert stats is not None  # the run finished (a crash raises ScenarioCrashed)
    return obs, stats, time.perf_counter() - t0


def _row(name: str, n: int, s: SimulationStats, wall: float) -> str:
    step = s.sim_seconds / s.steps if s.steps else float("nan")
    return (
        f"| {name} | {n} | {step:g} | {s.sim_seconds:g} | {s.wall_seconds:.2f} "
        f"| {s.speedup:.0f}x | {wall:.2f} | {s.vehicles_per_step:.1f} "
        f"| {s.lane_changes_executed}/{s.lane_changes_commanded} | {s.collisions} "
        f"| {s.teleports} |"
    )


def _run_row(name: str, n: int, config: ScenarioConfig | SumocfgConfig) -> None:
    try:
        _, s, wall = run_one(config)
    except ScenarioCrashed as exc:  # e.g. a ring too dense to insert every vehicle
        reason = str(exc).split("\n")[0].removeprefix("scenario process raised ")
        print(f"| {name} | {n} | {reason} |", flush=True)
        return
    print(_row(name, n, s, wall), flush=True)


def speed_table(base: ScenarioConfig, vehicles: list[int], steps: list[float]) -> None:
    print(_HEADER)
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in vehicles:
        for dt in steps:
            cfg = dataclasses.replace(base, n_vehicles=n, step_length_s=dt)
            _run_row("ring (IDM + MOBIL in Python)", n, cfg)


def sumocfg_rows(base: ScenarioConfig, vehicles: list[int]) -> None:
    """The same columns through the ``.sumocfg`` path (lane changes: SUMO's own, so none
    commanded)."""
    from sumo_scenarios.configs import write_motorway, write_ring

    for n in vehicles:
        with tempfile.TemporaryDirectory(prefix="bench-sumocfg-") as tmp:
            ring = write_ring(Path(tmp) / "ring", dataclasses.replace(base, n_vehicles=n))
            motorway = write_motorway(Path(tmp) / "motorway", n, seed=base.seed)
            for name, path in (
                ("ring .sumocfg (SUMO's LC2013)", ring),
                ("motorway .sumocfg", motorway),
            ):
                cfg = SumocfgConfig(sumocfg=str(path), seconds=base.warmup_s + base.seconds)
                _run_row(name, n, cfg)


def _hist(values: np.ndarray, cuts: tuple[float, ...], labels: list[str]) -> str:
    counts = np.bincount(np.digitize(values, cuts), minlength=len(cuts) + 1)
    share = counts / max(1, counts.sum())
    parts = zip(labels, counts, share, strict=True)
    return " | ".join(f"{lab}: {c} ({100 * p:.1f} %)" for lab, c, p in parts)


def coverage(config: ScenarioConfig) -> None:
    obs, _, _ = run_one(config)
    disc = Discretization()
    nan = float("nan")
    speed = np.array([o.speed for o in obs])
    lead = np.array([nan if o.leader_speed is None else o.leader_speed for o in obs])
    gap = np.array([nan if o.gap is None else o.gap for o in obs])
    accel = np.array([o.accel for o in obs], dtype=float)
    has = ~np.isnan(gap)
    n_agents = len({o.agent_id for o in obs})
    print(
        f"\n{len(obs)} observations, {n_agents} agents, mean speed {speed.mean():.2f} m/s, "
        f"leader within range {100 * has.mean():.1f} %"
    )
    print("speed  :", _hist(speed, disc.speed_cuts_mps, ["<27", "27..31", ">=31"]))
    print(
        "dv     :",
        _hist((lead - speed)[has], disc.dv_cuts_mps, ["<-4", "-4..4", ">=4"]),
        "(samples with a leader)",
    )
    print(
        "gap    :",
        _hist(gap[has], disc.gap_cuts_m, ["<50", "50..100", ">=100"]),
        "(samples with a leader)",
    )
    print("accel  :", _hist(accel, disc.accel_cuts_mps2, ["decel", "keep", "accel"]))
    states = disc.states(speed, lead, gap)
    counts = Counter(states.tolist())
    labels = disc.state_labels()
    print(
        f"states visited: {len(counts)} of {disc.n_states}; with >= 0.1 % of samples: "
        f"{sum(c >= 0.001 * len(obs) for c in counts.values())}"
    )
    print("| state | samples | share |")
    print("|---|---|---|")
    for s, c in sorted(counts.items(), key=lambda kv: -kv[1]):
        print(f"| {labels[s]} | {c} | {100 * c / len(obs):.2f} % |")
    by_agent: dict[str, set[int]] = {}
    for o, s in zip(obs, states.tolist(), strict=True):
        by_agent.setdefault(o.agent_id, set()).add(s)
    sizes = np.array([len(v) for v in by_agent.values()])
    print(
        f"states visited per agent: median {np.median(sizes):.0f}, min {sizes.min()}, "
        f"max {sizes.max()}"
    )


def by_kind(config: ScenarioConfig) -> None:
    """Per driver kind: gaps, speeds, lane changes (a mixed run, so all three kinds meet)."""
    cfg = dataclasses.replace(config, anomaly_profile="mixed", anomaly_rate=0.4)
    obs, _, _ = run_one(cfg)
    kind = {d.vehicle_id: d.kind for d in sample_drivers(cfg)}
    rows: dict[str, dict[str, list[float]]] = {}
    last_lane: dict[str, int] = {}
    changes: Counter[str] = Counter()
    for o in obs:
        r = rows.setdefault(kind[o.agent_id], {"gap": [], "speed": [], "n": []})
        r["speed"].append(o.speed)
        if o.gap is not None:
            r["gap"].append(o.gap)
        if o.agent_id in last_lane and last_lane[o.agent_id] != o.lane:
            changes[kind[o.agent_id]] += 1
        last_lane[o.agent_id] = o.lane
    hours = cfg.seconds / 3600.0
    print(f"\nmixed run, anomaly rate 0.4, {cfg.seconds:g} s, seed {cfg.seed}")
    print(
        "| kind | agents | median gap [m] | gap p10..p90 [m] | mean speed [m/s] "
        "| lane changes per agent-hour |"
    )
    print("|---|---|---|---|---|---|")
    for k in ("normal", "cautious", "aggressive"):
        agents = sum(1 for v in kind.values() if v == k)
        g, v = np.array(rows[k]["gap"]), np.array(rows[k]["speed"])
        p10, p50, p90 = np.percentile(g, [10, 50, 90])
        print(
            f"| {k} | {agents} | {p50:.1f} | {p10:.1f}..{p90:.1f} | {v.mean():.2f} "
            f"| {changes[k] / agents / hours:.1f} |"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--vehicles", type=int, nargs="+", default=[40, 80, 160])
    ap.add_argument("--steps", type=float, nargs="+", default=[0.5])
    ap.add_argument("--coverage", action="store_true", help="bin histograms of the default run")
    ap.add_argument("--sumocfg", action="store_true", help="also rows through --sumocfg's path")
    ap.add_argument(
        "--anomaly-profile",
        choices=ANOMALY_PROFILES,
        default="cautious",
        help="the anomalous drivers (cautious ones keep 20 m: a dense ring cannot insert them)",
    )
    args = ap.parse_args()
    base = ScenarioConfig(
        seconds=args.seconds, seed=args.seed, anomaly_rate=0.2, anomaly_profile=args.anomaly_profile
    )
    speed_table(base, args.vehicles, args.steps)
    if args.sumocfg:
        sumocfg_rows(base, args.vehicles)
    if args.coverage:
        coverage(base)
        by_kind(base)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
