"""Speed of the joint IRL program: assembly and HiGHS solve versus the number of agents.

Usage (from the repository root)::

    python3 benchmarks/bench_solver.py                       # default table, a few minutes
    python3 benchmarks/bench_solver.py --agents 50 200 --time-limit 30
    python3 benchmarks/bench_solver.py --agents 1000 2000 --no-unmerged --time-limit 300
    python3 benchmarks/bench_solver.py --thresholds          # compare threshold rules instead
    python3 benchmarks/bench_solver.py --coupling            # unvisited="free" / "mean" / "all"
    python3 benchmarks/bench_solver.py --margins             # case A: which margins beta fit
    python3 benchmarks/bench_solver.py --sumo 1 2 3          # unvisited= on SUMO runs

Synthetic data shaped like case study B: 27 states, 6 actions, a random model P whose every
(s, a) row reaches 4 next states; 80 % normal agents that share one reward's optimal policy and
visit one of 20 state patterns (a discretised highway makes normal drivers coincide), 20 %
anomalous agents with uniform random rewards and random visited sets (about 40 % of the
states). Partial program (P_relax with the paper's unvisited="mean" rows, L-infinity
distance), LP relaxation: the detectors are ``JointIRLDetector.paper``.

Rows: ``cold`` solves from scratch; ``warm`` re-solves after 1 % of the agents were replaced,
starting from the previous basis (``JointIRLDetector(warm_start=True)``, solver "auto": the
first fit by interior point, the re-solve by dual simplex), and is compared with the cold
interior-point solve of that same changed set (``cold*``). A warm re-solve is capped at 3x
the time the last cold solve took, then falls back to a cold solve (its row then lacks
"warm"). ``--steady`` instead re-solves 5 times, replacing 1 % of the agents each time.
Every solve has the time limit given; a row that hit it says ``time_limit``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.metrics import accuracy_f1, f1_columns
from experiments.case_a.data import paper_mdp
from solver import PAPER, Formulation, JointIRLDetector, SolveFailedError, policy_iteration

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Data:
    P: NDArray[np.float64]
    policies: IntArray  # (N, n), -1 at unvisited states
    spare: IntArray  # extra agents used to replace 1 % for the warm start


def random_model(
    rng: np.random.Generator, m: int = 6, n: int = 27, k: int = 4
) -> NDArray[np.float64]:
    P = np.zeros((m, n, n))
    for a in range(m):
        for s in range(n):
            P[a, s, rng.choice(n, size=k, replace=False)] = rng.random(k) + 0.1
    out: NDArray[np.float64] = P / P.sum(axis=2, keepdims=True)
    return out


def make_agents(
    rng: np.random.Generator,
    P: NDArray[np.float64],
    N: int,
    *,
    gamma: float = 0.9,
    patterns: int = 20,
    visit_prob: float = 0.4,
) -> IntArray:
    n = P.shape[1]
    n_anom = N // 5
    normal_pi, _ = policy_iteration(P, rng.random(n), gamma)
    pattern_sets = rng.random((patterns, n)) < visit_prob
    normal_vis = pattern_sets[rng.integers(0, patterns, N - n_anom)]
    anom_pi = np.array([policy_iteration(P, rng.random(n), gamma)[0] for _ in range(n_anom)])
    anom_vis = rng.random((n_anom, n)) < visit_prob
    pis = np.vstack([np.broadcast_to(normal_pi, (N - n_anom, n)), anom_pi.reshape(-1, n)])
    vis = np.vstack([normal_vis, anom_vis])
    vis[np.arange(N), rng.integers(0, n, N)] = True
    return np.where(vis, pis, -1).astype(np.int64)


def make_data(seed: int, N: int) -> Data:
    rng = np.random.default_rng(seed)
    P = random_model(rng)
    spare = max(1, N // 100)
    allp = make_agents(rng, P, N + spare)
    order = rng.permutation(N + spare)
    return Data(P=P, policies=allp[order[:N]], spare=allp[order[N:]])


def row(
    N: int, label: str, merge: bool, det: JointIRLDetector | None, wall: float, err: str = ""
) -> str:
    if det is None:
        m = "yes" if merge else "no"
        return f"| {N} | {label} | {m} | - | - | - | - | - | {wall:.2f} | {err} |"
    s = det.solve_
    return (
        f"| {N} | {label} | {'yes' if merge else 'no'} | {s.solver} | {s.blocks} | {s.rows} "
        f"| {s.nonzeros} | {s.assembly_seconds:.2f} | {s.seconds:.2f} | {s.status}, "
        f"{s.iterations} it{', warm' if s.warm_start else ''} |"
    )


def fit(
    det: JointIRLDetector, data: Data, pis: IntArray
) -> tuple[JointIRLDetector | None, float, str]:
    t0 = time.perf_counter()
    try:
        det.fit(data.P, pis)
    except SolveFailedError as e:
        return None, time.perf_counter() - t0, e.solve.status
    return det, time.perf_counter() - t0, ""


def bench(N: int, seed: int, time_limit: float, merges: list[bool], solvers: list[str]) -> None:
    data = make_data(seed, N)
    k = data.spare.shape[0]
    changed = np.vstack([data.policies[k:], data.spare])  # the first k agents left, k arrived
    for merge in merges:
        for solver in solvers:
            kw = dict(
                formulation=Formulation(merge_identical=merge),
                time_limit_s=time_limit,
                problem="partial",
            )
            det, wall, err = fit(JointIRLDetector.paper(solver=solver, **kw), data, data.policies)
            print(row(N, f"cold {solver}", merge, det, wall, err), flush=True)
        # warm start as the service runs it (solver="auto": interior point + crossover cold,
        # then dual simplex from the carried basis) vs a cold solve of the changed set
        warm = JointIRLDetector.paper(solver="auto", warm_start=True, **kw)
        first, wall, err = fit(warm, data, data.policies)
        if first is None:
            print(row(N, "warm (first fit)", merge, None, wall, err), flush=True)
            continue
        det, wall, err = fit(warm, data, changed)
        print(row(N, f"warm, {k} replaced", merge, det, wall, err), flush=True)
        det, wall, err = fit(JointIRLDetector.paper(solver="ipm", **kw), data, changed)
        print(row(N, "cold* ipm", merge, det, wall, err), flush=True)


# the paper's case study A model, P[a, s, s2]
CASE_A_P = paper_mdp()


def rewards(
    rng: np.random.Generator, base: NDArray[np.float64], N: int, n_anom: int, spread: float
) -> NDArray[np.float64]:
    normal = np.clip(base + spread * rng.standard_normal((N - n_anom, base.size)), 0.0, 1.0)
    return np.vstack([normal, rng.random((n_anom, base.size))])


def trajectory_policies(
    rng: np.random.Generator,
    P: NDArray[np.float64],
    R: NDArray[np.float64],
    steps: int,
    gamma: float = 0.9,
) -> IntArray:
    """Each agent's optimal policy on the states one trajectory of ``steps`` visits."""
    n = P.shape[1]
    out = np.full((R.shape[0], n), -1, dtype=np.int64)
    for i, r in enumerate(R):
        pi, _ = policy_iteration(P, r, gamma)
        s = int(rng.integers(n))
        for _ in range(steps):
            out[i, s] = pi[s]
            s = int(rng.choice(n, p=P[pi[s], s]))
    return out


def score_sets(seed: int) -> dict[str, list[tuple[NDArray[np.float64], IntArray]]]:
    """(scores, labels) of fitted default detectors on three data families."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[tuple[NDArray[np.float64], IntArray]]] = {
        "case A": [],
        "full": [],
        "trajectory": [],
    }
    mean = np.array([0.1, 0.0, 0.2, 1.0])
    for n_normal in (90, 80, 70, 60):
        for _ in range(5):
            R = rewards(rng, mean, 100, 100 - n_normal, 0.1)
            pis = np.array([policy_iteration(CASE_A_P, r, 0.9)[0] for r in R])
            y = (np.arange(100) >= n_normal).astype(np.int64)
            out["case A"].append((JointIRLDetector.paper().fit(CASE_A_P, pis).scores_, y))
    for rate in (0.1, 0.2, 0.3, 0.4):
        for _ in range(3):
            n_anom = int(50 * rate)
            y = (np.arange(50) >= 50 - n_anom).astype(np.int64)
            P = random_model(rng)
            R = rewards(rng, rng.random(27), 50, n_anom, 0.05)
            pis = np.array([policy_iteration(P, r, 0.9)[0] for r in R])
            out["full"].append((JointIRLDetector.paper().fit(P, pis).scores_, y))
            P = random_model(rng, k=3)
            pis = trajectory_policies(rng, P, rewards(rng, rng.random(27), 50, n_anom, 0.05), 60)
            out["trajectory"].append((JointIRLDetector.paper().fit(P, pis).scores_, y))
    return out


def threshold_table(seed: int) -> None:
    """Accuracy / F1 of threshold rules on the scores of ``score_sets``."""
    from solver.thresholds import mad_fence as fence
    from solver.thresholds import threshold_auto, two_cluster_split

    def mad_fence(s: NDArray[np.float64], floor: float) -> float:
        return max(floor, fence(s, 3.0))

    def one_split(s: NDArray[np.float64], floor: float) -> float:
        t, sep = two_cluster_split(np.log(s + floor))
        return max(floor, float(np.exp(t) - floor)) if sep >= 3 else mad_fence(s, floor)

    rules: dict[str, Callable[[NDArray[np.float64]], float]] = {
        "auto (default: recursive split, floor 0.2)": threshold_auto,
        "recursive split, floor 0.1": lambda s: threshold_auto(s, floor=0.1),
        "recursive split, floor 0.05": lambda s: threshold_auto(s, floor=0.05),
        "one log split, floor 0.05": lambda s: one_split(s, 0.05),
        "median + 3 MAD, floor 0.05": lambda s: mad_fence(s, 0.05),
        "eps = 0.1": lambda s: 0.1,
        "eps = 0.2": lambda s: 0.2,
        "eps = 0.5": lambda s: 0.5,
    }
    sets = score_sets(seed)
    print("| rule | " + " | ".join(f"{k} (acc / F1)" for k in sets) + " |")
    print("|---" * (len(sets) + 1) + "|")
    for name, rule in rules.items():
        cells = []
        for runs in sets.values():
            m = np.array([accuracy_f1(y, (s > rule(s)).astype(np.int64)) for s, y in runs])
            cells.append(f"{m[:, 0].mean():.3f} / {m[:, 1].mean():.3f}")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


def coupling_table(seed: int, runs: int = 3) -> None:
    """Detection with each treatment of the unvisited states (partial form)."""
    rng = np.random.default_rng(seed)
    rows: dict[tuple[str, str], list[list[float]]] = {}
    for family in ("trajectory", "random visits"):
        for rate in (0.1, 0.2, 0.3, 0.4):
            for _ in range(runs):
                n_anom = int(50 * rate)
                y = (np.arange(50) >= 50 - n_anom).astype(np.int64)
                if family == "trajectory":
                    P = random_model(rng, k=3)
                    R = rewards(rng, rng.random(27), 50, n_anom, 0.05)
                    pis = trajectory_policies(rng, P, R, 60)
                else:
                    P = random_model(rng)
                    R = rewards(rng, rng.random(27), 50, n_anom, 0.05)
                    pis = np.array([policy_iteration(P, r, 0.9)[0] for r in R])
                    pis[rng.random(pis.shape) >= 0.4] = -1  # each state visited w.p. 0.4
                for on in ("free", "mean", "all"):
                    det = JointIRLDetector.paper(unvisited=on).fit(P, pis)
                    best = max(
                        (
                            accuracy_f1(y, (det.scores_ > t).astype(np.int64))
                            for t in np.r_[0.0, np.unique(det.scores_)]
                        ),
                        key=lambda a: a[1],
                    )
                    rows.setdefault((family, on), []).append(
                        [*accuracy_f1(y, det.labels_), *best, det.solve_.seconds, det.solve_.rows]
                    )
    print("| data | unvisited | auto acc / F1 | best-eps acc / F1 | solve [s] | rows |")
    print("|---|---|---|---|---|---|")
    for (family, on), v in rows.items():
        m = np.array(v).mean(axis=0)
        print(
            f"| {family} | {on} | {m[0]:.3f} / {m[1]:.3f} | {m[2]:.3f} / {m[3]:.3f} "
            f"| {m[4]:.2f} | {m[5]:.0f} |",
            flush=True,
        )


def margin_table(seed: int, samples: int = 3000) -> None:
    """Case A: the distinct optimal policies of random rewards, and the slack a single-agent
    fit needs at each margin beta (slack = beta minus the largest margin a reward in [0, 1]
    achieves for that policy; 0 = explainable)."""
    rng = np.random.default_rng(seed)
    pis = np.array([policy_iteration(CASE_A_P, r, 0.9)[0] for r in rng.random((samples, 4))])
    policies, counts = np.unique(pis, axis=0, return_counts=True)
    betas = (0.001, 0.01, 0.05)
    print(
        f"| policy | rewards (of {samples}) | "
        + " | ".join(f"slack at beta={b:g}" for b in betas)
        + " |"
    )
    print("|---" * (2 + len(betas)) + "|")
    for pi, c in zip(policies, counts, strict=True):
        slack = [JointIRLDetector.paper(beta=b).fit(CASE_A_P, pi[None, :]).slack_[0] for b in betas]
        print(f"| {pi.tolist()} | {c} | " + " | ".join(f"{x:.4f}" for x in slack) + " |")


def steady_table(seed: int, agents: list[int], steps: int = 5) -> None:
    """A service-like sequence: re-solve ``steps`` times, 1 % of the agents replaced each time,
    with a warm session (solver "auto") and with cold interior-point solves."""
    print("| agents | step | warm session [s] | iterations | warm | cold ipm [s] | iterations |")
    print("|---|---|---|---|---|---|---|")
    for N in agents:
        data = make_data(seed, N)
        extra = make_agents(np.random.default_rng(seed + 1), data.P, steps * max(1, N // 100))
        pis = data.policies
        warm = JointIRLDetector.paper(warm_start=True, problem="partial")
        for step in range(steps):
            cold = JointIRLDetector.paper(problem="partial").fit(data.P, pis)
            warm.fit(data.P, pis)
            w, c = warm.solve_, cold.solve_
            print(
                f"| {N} | {step} | {w.seconds:.2f} | {w.iterations} | {w.warm_start} "
                f"| {c.seconds:.2f} | {c.iterations} |",
                flush=True,
            )
            k = max(1, N // 100)
            pis = np.vstack([pis[k:], extra[step * k : (step + 1) * k]])


def disagreement(tracks: Any, labels: dict[str, bool]) -> str:
    """How often an agent's policy (eq. 3) differs from the normal agents' most common action,
    over the states it visited; mean over normal and over anomalous agents."""
    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import agent_counts, policies_of

    data = agent_counts(tracks, DEFAULT_PIPELINE)
    pis, vis = policies_of(data.Q)
    y = np.array([bool(labels[a]) for a in data.agent_ids])
    m = int(pis.max()) + 1
    counts = np.stack([((pis == a) & vis & ~y[:, None]).sum(axis=0) for a in range(m)])
    majority = counts.argmax(axis=0)  # (n,) the normal agents' most common action per state
    differs = np.where(vis, pis != majority[None, :], False).sum(axis=1) / np.maximum(
        vis.sum(axis=1), 1
    )
    return f"{differs[~y].mean():.3f} / {differs[y].mean():.3f}"


def sumo_table(seeds: list[int], seconds: float = 600.0, rate: float = 0.2) -> None:
    """Detection on real SUMO runs (``tas simulate``, default scenario) for each ``unvisited``
    setting, through the same pipeline as ``tas detect`` (model estimated from the run)."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import fit_model
    from detection.result import detect_tracks
    from detection.tracks import read_tracks

    print(
        "| seed | agents | unvisited | auto acc / F1 | best-eps F1 | solve [s] "
        "| disagreement normal / anomalous |"
    )
    print("|---|---|---|---|---|---|---|")
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            obs, lab = Path(tmp) / "obs.jsonl", Path(tmp) / "labels.json"
            cmd = [
                sys.executable,
                "-m",
                "tas.cli",
                "simulate",
                "--seconds",
                f"{seconds:g}",
                "--seed",
                str(seed),
                "--anomaly-rate",
                f"{rate:g}",
                "--out",
                str(obs),
                "--labels",
                str(lab),
                "--quiet",
            ]
            subprocess.run(cmd, check=True, capture_output=True)
            labels = json.loads(lab.read_text())
            tracks = read_tracks(obs)
        model = fit_model(tracks, DEFAULT_PIPELINE)
        for mode in ("free", "mean", "all"):
            # the paper's configuration (the distance), as docs/solver.md measured it; the
            # project default would measure the regret instead
            det = detect_tracks(tracks, model, DEFAULT_PIPELINE, {**PAPER, "unvisited": mode})
            d = det.detector
            y = np.array([int(labels[a]) for a in det.agent_ids], dtype=np.int64)
            acc, f1 = accuracy_f1(y, d.labels_)
            cuts = np.r_[0.0, np.unique(d.scores_)]
            best = float(f1_columns(y, np.asarray(d.scores_)[:, None] > cuts[None, :]).max())
            print(
                f"| {seed} | {y.size} | {mode} | {acc:.3f} / {f1:.3f} | {best:.3f} "
                f"| {d.solve_.seconds:.2f} | {disagreement(tracks, labels)} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[50, 200, 500])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=30.0, help="per solve [s]")
    ap.add_argument(
        "--unmerged-max",
        type=int,
        default=200,
        help="largest N also solved without merging identical agents",
    )
    ap.add_argument("--no-unmerged", action="store_true")
    ap.add_argument("--solvers", nargs="+", default=["simplex", "ipm"])
    ap.add_argument(
        "--thresholds",
        action="store_true",
        help="print the threshold-rule comparison instead of the speed table",
    )
    ap.add_argument(
        "--coupling",
        action="store_true",
        help="print detection for each unvisited= setting instead of the speed table",
    )
    ap.add_argument("--margins", action="store_true", help="print the case-A margin table instead")
    ap.add_argument(
        "--steady",
        action="store_true",
        help="print repeated warm re-solves (1 %% replaced each) vs cold instead",
    )
    ap.add_argument(
        "--sumo",
        type=int,
        nargs="*",
        default=None,
        metavar="SEED",
        help="print detection on SUMO runs with these seeds instead",
    )
    args = ap.parse_args()
    if args.sumo is not None:
        sumo_table(args.sumo or [1, 2, 3])
        return
    if args.margins:
        margin_table(args.seed)
        return
    if args.steady:
        steady_table(args.seed, args.agents)
        return
    if args.thresholds:
        threshold_table(args.seed)
        return
    if args.coupling:
        coupling_table(args.seed)
        return
    print(
        "| agents | run | merged | HiGHS | blocks | rows | nonzeros | assembly [s] "
        "| solve [s] | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for N in args.agents:
        merges = [True] if args.no_unmerged or N > args.unmerged_max else [True, False]
        bench(N, args.seed, args.time_limit, merges, args.solvers)


if __name__ == "__main__":
    main()
