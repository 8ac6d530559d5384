"""How well a reward's soft policy predicts the majority's actions, on held-out drivers.

On each SUMO ring recording (``tas simulate``, 20 % anomalous of one profile) the project's
default detector (``detection.result.detect_tracks`` with ``DEFAULT_PIPELINE``) gives P, the
LP's R_0 and shared action costs. The reference group is the labelled-normal drivers; their
pooled counts (n, m) are split by driver into two halves, one to fit, one to evaluate (and the
other way round; the table gives the mean of both). With ``--heldout`` recordings (another
seed, the same profile) the fit on every normal driver of the first is also evaluated on
the normal drivers of the second. Rows, as log-likelihood per held-out sample [nats]:

- ``LP R_0``: the soft policy of beta (R_0(s) - c_a), beta fitted on the fitting half;
- ``soft, <costs>``: ``solver.soft_policy.fit_soft_reward`` from the LP's reward, with action
  costs shared by all states, per relative-speed bin, per headway bin or per state;
- ``pooled``: the fitting half's pooled policy, (Q(s, a) + alpha) / (n(s) + m alpha);
- ``uniform``: 1 / m.

``params`` counts the parameters fitted to the counts (the LP's row: beta alone; the soft
rewards: the visited states' R, the unvisited states' offset and the costs; the pooled policy:
m - 1 per visited state), ``R != 0`` the states where the reward is nonzero of those the
fitting drivers visit (in the halves, both ways), ``fit s`` the seconds to fit.

    python3 -m tas.cli simulate --seconds 600 --seed 5 --vehicles 160 --out /tmp/ring.jsonl \\
        --labels /tmp/ring_labels.json --quiet      # and --anomaly-profile aggressive, erratic
    python3 -m benchmarks.soft_reward --runs /tmp/ring.jsonl:/tmp/ring_labels.json \\
        --heldout /tmp/ring6.jsonl:/tmp/ring6_labels.json   # ring6: the same with --seed 6
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from detection.defaults import DEFAULT_PIPELINE
from detection.fitting import Detection
from detection.pipeline import agent_counts, fit_model
from detection.result import detect_tracks
from detection.tracks import read_tracks
from solver.discretize import Discretization
from solver.soft_policy import (
    action_rewards,
    fit_soft_reward,
    fit_temperature,
    log_likelihood,
    soft_fixed_point,
)

FloatArray = NDArray[np.float64]
ALPHA = 0.5  # the pooled policy's Dirichlet prior per action


@dataclass(frozen=True)
class Run:
    """A recording: P, the LP's reward, gamma, and the normal drivers' counts (K, n, m)."""

    name: str
    P: FloatArray
    r0: FloatArray
    costs: FloatArray
    gamma: float
    normal: NDArray[np.int64]
    disc: Discretization


def load(spec: str) -> Run:
    """Run the default detector on ``obs.jsonl:labels.json``."""
    obs, lab = spec.split(":")
    labels = json.loads(Path(lab).read_text())
    tracks = read_tracks(obs)
    cfg = DEFAULT_PIPELINE
    det: Detection = detect_tracks(tracks, fit_model(tracks, cfg), cfg)
    d = det.detector
    normal = np.array([not labels[a] for a in det.agent_ids])
    return Run(
        Path(obs).stem,
        det.P,
        np.asarray(d.r0_),
        np.asarray(d.action_costs_),
        float(d.gamma),
        det.counts[normal],
        cfg.disc,
    )


def counts_of(tracks_spec: str, run: Run) -> NDArray[np.int64]:
    """The normal drivers' counts (K, n, m) of another recording, on ``run``'s states."""
    obs, lab = tracks_spec.split(":")
    labels = json.loads(Path(lab).read_text())
    data = agent_counts(read_tracks(obs), DEFAULT_PIPELINE)
    keep = np.array([not labels[a] for a in data.agent_ids])
    out: NDArray[np.int64] = data.Q[keep]
    return out


def groupings(disc: Discretization) -> dict[str, NDArray[np.int64] | None]:
    """The cost groups measured: shared, per relative-speed bin, per headway bin, per state."""
    n = disc.n_states
    _, n_dv, n_gap = disc.shape
    s = np.arange(n)
    return {
        "shared": None,
        "per dv bin": (s // n_gap) % n_dv,
        "per headway bin": s % n_gap,
        "per state": s,
    }


def per_sample(counts: FloatArray, pi: FloatArray) -> float:
    return log_likelihood(counts, pi) / float(counts.sum())


Row = tuple[float, int, str, float]  # held-out LL per sample, params, R != 0, fit seconds


def rows(run: Run, fit: FloatArray, test: FloatArray, l2: float) -> dict[str, Row]:
    """Per row: (held-out log-likelihood per sample, free parameters, "k/v": the reward is
    nonzero on k of the v states the fitting drivers visit, seconds to fit)."""
    m, n, _ = run.P.shape
    vis = fit.sum(axis=1) > 0
    v = int(vis.sum())

    def nonzero(R: FloatArray) -> str:
        return f"{int(np.sum(np.abs(R[vis]) > 1e-9))}/{v}"

    out: dict[str, Row] = {}
    t0 = time.perf_counter()
    beta = fit_temperature(run.P, fit, run.gamma, run.r0, run.costs)
    _, _, pi, _ = soft_fixed_point(run.P, beta * action_rewards(run.r0, run.costs, m), run.gamma)
    out["LP R_0 (beta fitted)"] = (
        per_sample(test, pi),
        1,
        nonzero(run.r0),
        time.perf_counter() - t0,
    )
    for name, groups in groupings(run.disc).items():
        t0 = time.perf_counter()
        sr = fit_soft_reward(run.P, fit, run.gamma, run.r0, run.costs, cost_groups=groups, l2=l2)
        G = 1 if groups is None else int(groups.max()) + 1
        k = v + int(v < n) + G * (m - 1)
        out[f"soft, costs {name}"] = (
            per_sample(test, sr.policy),
            k,
            nonzero(sr.r0),
            time.perf_counter() - t0,
        )
    pooled = (fit + ALPHA) / (fit.sum(axis=1, keepdims=True) + m * ALPHA)
    out["pooled (Dirichlet 0.5)"] = (per_sample(test, pooled), v * (m - 1), "-", 0.0)
    out["uniform"] = (per_sample(test, np.full((n, m), 1.0 / m)), 0, "-", 0.0)
    return out


def halves(run: Run, seed: int, l2: float) -> dict[str, Row]:
    """``rows`` on the two halves of the normal drivers (each way), averaged."""
    order = np.random.default_rng(seed).permutation(len(run.normal))
    a, b = order[: len(order) // 2], order[len(order) // 2 :]
    A = run.normal[a].sum(axis=0).astype(np.float64)
    B = run.normal[b].sum(axis=0).astype(np.float64)
    one, two = rows(run, A, B, l2), rows(run, B, A, l2)
    return {
        k: ((one[k][0] + two[k][0]) / 2, one[k][1], f"{one[k][2]}, {two[k][2]}", one[k][3])
        for k in one
    }


def table(title: str, res: dict[str, Row]) -> None:
    pooled = res["pooled (Dirichlet 0.5)"][0]
    print(f"\n{title}")
    print(
        f"{'row':<28} {'LL/sample':>10} {'- pooled':>9} {'params':>7} {'R != 0':>12} {'fit s':>6}"
    )
    for k, (ll, p, nz, sec) in res.items():
        print(f"{k:<28} {ll:10.4f} {ll - pooled:9.4f} {p:7d} {nz:>12} {sec:6.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", required=True, help="obs.jsonl:labels.json")
    ap.add_argument("--heldout", nargs="*", default=[], help="obs:labels of another seed, per run")
    ap.add_argument("--seed", type=int, default=0, help="the split of the drivers in halves")
    ap.add_argument("--l2", type=float, default=1e-2, help="fit_soft_reward's pull to the LP")
    args = ap.parse_args()
    for i, spec in enumerate(args.runs):
        run = load(spec)
        vis = run.normal.sum(axis=(0, 2)) > 0
        print(
            f"\n== {run.name}: {len(run.normal)} normal drivers, {int(vis.sum())} of "
            f"{vis.size} states visited, gamma {run.gamma}"
        )
        table(
            "halves (fit one, evaluate the other; mean of both ways)",
            halves(run, args.seed, args.l2),
        )
        if i < len(args.heldout):
            test = counts_of(args.heldout[i], run).sum(axis=0).astype(np.float64)
            fit = run.normal.sum(axis=0).astype(np.float64)
            table(
                f"held-out seed ({Path(args.heldout[i].split(':')[0]).stem})",
                rows(run, fit, test, args.l2),
            )


if __name__ == "__main__":
    main()
