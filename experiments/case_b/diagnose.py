"""Why the policy-based detector is weak on the SUMO ring: where the evidence is.

``python -m experiments.case_b.diagnose [--seed S] [--seconds T]`` runs one test simulation per
anomaly profile (rate 0.4, the case-B test setting) and prints, for the paper's discretisation:

- the states both groups visit at least 50 times, and on how many of them the pooled argmax
  action (eq. (3) over the whole group) of the normal drivers differs from the anomalous ones';
- the ROC AUC of a policy-only signal: per agent, the number of its visited states where its
  argmax action differs from the majority of the agents visiting that state;
- the ROC AUC of the agent's state occupancy: its median gap and its share of samples in the
  state the normal drivers occupy most.

``--regret`` screens the detection measures on pools like the protocol's (50 agents, 10 to
40 % anomalous, two test runs, the transition model from 100 training trajectories): per
detector configuration (``REGRET_SCREEN``) the mean ROC AUC of its scores, the mean F1 at the
best threshold (an oracle) and at its automatic threshold. ``--family S`` uses the SUMO runs of
``tas reproduce case-b --seed S`` (training run and the first two test runs); a few minutes;
``--match TEXT`` keeps the configurations whose name contains TEXT.

``--candidates`` also prints, for each candidate state/action design (``CANDIDATES``), the
policy-only AUC and the shared states with a different group action, to screen a design in
seconds before a ``tas reproduce case-b --quick`` run.

An AUC of 0.5 is chance. The joint IRL program sees only the policies (argmax actions on visited
states), so where the policy-only AUC is near 0.5 no choice of eps can give a high F1.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from detection.metrics import best_f1, f1, roc_auc
from detection.pipeline import PipelineConfig, agent_counts
from detection.tracks import AgentTrack
from experiments.case_b.data import SimSpec, run_simulations
from solver.discretize import Discretization

# Headway cuts from the driver profiles (sumo_scenarios/config.py), not from any evaluation pool:
# IDM's desired time headway s0/v + T at 15..30 m/s is 0.73..0.77 s (aggressive), 1.57..1.63 s
# (normal), 2.17..2.83 s (cautious); the cuts 1.1 s and 1.9 s lie between the groups.
HEADWAY = Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9))
CANDIDATES: dict[str, PipelineConfig] = {
    "paper (27 states, 6 actions), 1 sample": PipelineConfig(),
    "paper, 5 samples (default)": PipelineConfig(min_state_samples=5),
    "headway 1.1/1.9 s, 5 samples": PipelineConfig(disc=HEADWAY, min_state_samples=5),
    "headway 1.1/1.9 s, 1 sample": PipelineConfig(disc=HEADWAY),
    "headway + accel +-0.2, dv +-1, 5 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway",
            headway_cuts_s=(1.1, 1.9),
            dv_cuts_mps=(-1.0, 1.0),
            accel_cuts_mps2=(-0.2, 0.2),
        ),
        min_state_samples=5,
    ),
    "headway + accel +-0.2, 5 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway", headway_cuts_s=(1.1, 1.9), accel_cuts_mps2=(-0.2, 0.2)
        ),
        min_state_samples=5,
    ),
    "headway 1.1/1.9/3 s, 5 samples": PipelineConfig(
        disc=Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9, 3.0)), min_state_samples=5
    ),
    "headway 1.1/1.9/3 s + accel +-0.2, 5 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway", headway_cuts_s=(1.1, 1.9, 3.0), accel_cuts_mps2=(-0.2, 0.2)
        ),
        min_state_samples=5,
    ),
    "headway 1.1/1.9/3 s + accel +-0.2, 2 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway", headway_cuts_s=(1.1, 1.9, 3.0), accel_cuts_mps2=(-0.2, 0.2)
        ),
        min_state_samples=2,
    ),
    "paper, first 3 s of each stay, 5 samples": PipelineConfig(min_state_samples=5, entry_window=3),
    "paper, first 3 s of each stay, 2 samples": PipelineConfig(min_state_samples=2, entry_window=3),
    "headway, first 3 s of each stay, 5 samples": PipelineConfig(
        disc=HEADWAY, min_state_samples=5, entry_window=3
    ),
    "headway, first 3 s of each stay, 2 samples": PipelineConfig(
        disc=HEADWAY, min_state_samples=2, entry_window=3
    ),
    "headway + accel +-0.2, first 3 s, 2 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway", headway_cuts_s=(1.1, 1.9), accel_cuts_mps2=(-0.2, 0.2)
        ),
        min_state_samples=2,
        entry_window=3,
    ),
    "headway 1.1/1.9/2.6 s, first 3 s, 5 samples": PipelineConfig(
        disc=Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9, 2.6)),
        min_state_samples=5,
        entry_window=3,
    ),
    "headway 1.1/1.9/2.6/3.5 s, first 3 s, 5 samples": PipelineConfig(
        disc=Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9, 2.6, 3.5)),
        min_state_samples=5,
        entry_window=3,
    ),
    "headway 1.1/1.9 s, first 2 s, 3 samples": PipelineConfig(
        disc=HEADWAY, min_state_samples=3, entry_window=2
    ),
    "headway 1.1/1.9 s, first 5 s, 5 samples": PipelineConfig(
        disc=HEADWAY, min_state_samples=5, entry_window=5
    ),
    "headway + dv +-1, first 3 s, 5 samples": PipelineConfig(
        disc=Discretization(gap_mode="headway", headway_cuts_s=(1.1, 1.9), dv_cuts_mps=(-1.0, 1.0)),
        min_state_samples=5,
        entry_window=3,
    ),
    "headway + dv +-1 + accel +-0.2, first 3 s, 5 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway",
            headway_cuts_s=(1.1, 1.9),
            dv_cuts_mps=(-1.0, 1.0),
            accel_cuts_mps2=(-0.2, 0.2),
        ),
        min_state_samples=5,
        entry_window=3,
    ),
    "headway + dv +-1 + accel +-0.2, 5 samples": PipelineConfig(
        disc=Discretization(
            gap_mode="headway",
            headway_cuts_s=(1.1, 1.9),
            dv_cuts_mps=(-1.0, 1.0),
            accel_cuts_mps2=(-0.2, 0.2),
        ),
        min_state_samples=5,
    ),
    "paper + accel +-0.2, dv +-1, 5 samples": PipelineConfig(
        disc=Discretization(dv_cuts_mps=(-1.0, 1.0), accel_cuts_mps2=(-0.2, 0.2)),
        min_state_samples=5,
    ),
}


REGRET_SCREEN: dict[str, dict[str, object]] = {
    "solver.PAPER (the paper's distance)": {},
    "+ action costs (distance)": {"action_cost": True},
    "+ action costs, regret": {"action_cost": True, "score": "regret"},
    "+ action costs, regret, margin 0.01": {"action_cost": True, "score": "regret", "beta": 0.01},
    "+ action costs, regret, margin 0.01, unvisited all": {
        "action_cost": True,
        "score": "regret",
        "beta": 0.01,
        "unvisited": "all",
    },
    **{
        f"+ ..., unvisited all, majority dwelling term {w:g}": {
            "action_cost": True,
            "score": "regret",
            "beta": 0.01,
            "unvisited": "all",
            "dwell_weight": w,
            "reference": False,
        }
        for w in (100.0, 300.0, 1000.0)
    },
    **{
        f"+ ..., unvisited all, training dwelling, term {w:g}{' (default)' if w == 1000 else ''}": {
            "action_cost": True,
            "score": "regret",
            "beta": 0.01,
            "unvisited": "all",
            "dwell_weight": w,
        }
        for w in (300.0, 1000.0)
    },
}
"""Detector settings per screened configuration; ``"reference": False`` drops the training
dwelling from the model (the majority's dwelling is then estimated from the pool)."""


def regret_screen(seed: int, jobs: int, match: str = "") -> None:
    """Print the ``--regret`` table (see the module docstring) for the configurations whose
    name contains ``match``."""
    from detection.pipeline import fit_model
    from detection.result import detect_tracks
    from solver import PAPER

    cfg = PipelineConfig(min_state_samples=5)
    print("| configuration | profile | AUC | best-threshold F1 | automatic-threshold F1 |")
    print("|---|---|---|---|---|")
    for prof in ("cautious", "aggressive"):
        base = seed * 1000 + (0 if prof == "cautious" else 500)
        specs = [SimSpec(base + 1, 600.0, 0.2, prof, 105, f"{prof[0]}t")]
        specs += [SimSpec(base + 11 + k, 600.0, 0.4, prof, 105, f"{prof[0]}{k}v") for k in (0, 1)]
        sims = run_simulations(specs, jobs=jobs)
        rng = np.random.default_rng([seed, 17])
        train = [sims[0].tracks[k] for k in rng.choice(len(sims[0].tracks), 100, replace=False)]
        model = fit_model(train, cfg)
        pools = []
        for sim in sims[1:]:
            y = sim.anomalous
            for rate in (0.1, 0.2, 0.3, 0.4):
                na = int(round(50 * rate))
                sel = np.concatenate(
                    [
                        rng.choice(np.flatnonzero(y), na, replace=False),
                        rng.choice(np.flatnonzero(~y), 50 - na, replace=False),
                    ]
                )
                pools.append(([sim.tracks[j] for j in sel], y[sel]))
        for name, kw in REGRET_SCREEN.items():
            if match not in name:
                continue
            aucs, best, auto = [], [], []
            settings = {k: v for k, v in kw.items() if k != "reference"}
            used = model if kw.get("reference", True) else replace(model, dwelling=None)
            for tracks, y in pools:
                det = detect_tracks(tracks, used, cfg, {**PAPER, **settings})
                lab = dict(zip([t.agent_id for t in tracks], y.tolist(), strict=True))
                yy = np.array([lab[a] for a in det.agent_ids], dtype=bool)
                sc = np.asarray(det.detector.scores_, dtype=np.float64)
                if kw.get("score") == "regret":
                    sc = np.asarray(det.detector.regret_, dtype=np.float64)
                aucs.append(roc_auc(yy, sc))
                best.append(best_f1(yy, sc))
                auto.append(f1(yy, det.detector.labels_ == 1))
            print(
                f"| {name} | {prof} | {np.mean(aucs):.2f} | {np.mean(best):.2f} | "
                f"{np.mean(auto):.2f} |"
            )


def policy_disagreement(Q: NDArray[np.int64]) -> NDArray[np.float64]:
    """Per agent: visited states where its argmax action differs from the visitors' majority."""
    vis = Q.sum(axis=2) > 0  # (N, n)
    pi = np.where(vis, Q.argmax(axis=2), -1)
    out = np.zeros(Q.shape[0])
    for s in range(Q.shape[1]):
        acts = pi[vis[:, s], s]
        if acts.size:
            out += vis[:, s] & (pi[:, s] != np.bincount(acts).argmax())
    return out


def diagnose(
    tracks: list[AgentTrack], anomalous: NDArray[np.bool_], cfg: PipelineConfig
) -> dict[str, float]:
    data = agent_counts(tracks, cfg)
    keep = np.array([t.agent_id in set(data.agent_ids) for t in tracks])
    y = anomalous[keep]
    Q = data.Q
    qn, qa = Q[~y].sum(axis=0), Q[y].sum(axis=0)  # (n, m) pooled counts per group
    shared = (qn.sum(axis=1) >= 50) & (qa.sum(axis=1) >= 50)
    differ = shared & (qn.argmax(axis=1) != qa.argmax(axis=1))
    gaps = np.array(
        [
            np.nanmedian(np.where(np.isnan(t.gap_m), 150.0, t.gap_m))
            for t, k in zip(tracks, keep, strict=True)
            if k
        ]
    )
    top = int(qn.sum(axis=1).argmax())
    share_top = Q[:, top].sum(axis=1) / np.maximum(Q.sum(axis=(1, 2)), 1)
    return {
        "shared_states": float(shared.sum()),
        "shared_states_with_different_action": float(differ.sum()),
        "auc_policy_disagreement": roc_auc(y, policy_disagreement(Q)),
        "auc_median_gap": roc_auc(y, gaps),
        "auc_share_of_normal_top_state": roc_auc(y, -share_top),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--seconds", type=float, default=600.0)
    p.add_argument("--candidates", action="store_true", help="also screen CANDIDATES")
    p.add_argument(
        "--regret",
        action="store_true",
        help="only the detection-measure screen (REGRET_SCREEN) on the runs of --family",
    )
    p.add_argument(
        "--family",
        type=int,
        default=0,
        help="--regret: the SUMO runs of `tas reproduce case-b --seed FAMILY`",
    )
    p.add_argument(
        "--match", default="", help="--regret: only the configurations whose name contains this"
    )
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args(argv)
    if a.regret:
        regret_screen(a.family, a.jobs, a.match)
        return 0
    specs = [
        SimSpec(a.seed + off, a.seconds, 0.4, prof, 105, f"{prof[0]}x")
        for prof, off in (("cautious", 0), ("aggressive", 500))
    ]
    sims = run_simulations(specs, jobs=2)
    cfg = PipelineConfig()
    print(
        "| profile | shared states | with a different group action | AUC policy disagreement "
        "| AUC median gap | AUC share of the normal drivers' top state |"
    )
    print("|---|---|---|---|---|---|")
    for r in sims:
        d = diagnose(r.tracks, r.anomalous, cfg)
        print(
            f"| {r.spec.anomaly_profile} (seed {r.spec.seed}) | {d['shared_states']:.0f} | "
            f"{d['shared_states_with_different_action']:.0f} | "
            f"{d['auc_policy_disagreement']:.2f} | {d['auc_median_gap']:.2f} | "
            f"{d['auc_share_of_normal_top_state']:.2f} |"
        )
    if a.candidates:
        print()
        print(
            "| candidate | profile | states | shared states | with a different group action "
            "| AUC policy disagreement |"
        )
        print("|---|---|---|---|---|---|")
        for name, c in CANDIDATES.items():
            for r in sims:
                d = diagnose(r.tracks, r.anomalous, c)
                print(
                    f"| {name} | {r.spec.anomaly_profile} | {c.disc.n_states} | "
                    f"{d['shared_states']:.0f} | "
                    f"{d['shared_states_with_different_action']:.0f} | "
                    f"{d['auc_policy_disagreement']:.2f} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
