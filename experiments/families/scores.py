"""Screen whole detection scores on the benchmark's recordings, without a solve of the program.

``python3 -m experiments.families.scores --seeds 0 --recordings REC`` takes every family at
every anomaly rate at the given cell seeds (``--quick``: the quick families), reads each cell's
recording from REC (recording it there first when it is missing, as ``tas reproduce families
--recordings REC`` does; the same cell has the same file), counts its drivers on the default
states (``detection.defaults.DEFAULT_PIPELINE``, the drivers the benchmark scores), and prints
each candidate's mean ROC AUC / F1 per family at its own label-free threshold, the means per
source, and which candidate leave one family out picks.

The candidates (``CANDIDATES``) are scored from the same counts as the detector:

- ``default``: ``JointIRLDetector()``'s own score and threshold (``solver.occupancy``: the
  robust chi-square of the headway and the share changing speed, plus the one-sided spread of
  actions; ``solver.thresholds.threshold_chi2``). It is the benchmark's "IRL default" row: the
  score needs no solve, so the flags are the same.
- ``without spread``: the same without the spread term.
- ``default on gap states`` / ``default on paper's states``: the default's score on counts made
  on other states: relative speed x the gap in metres (cut at 5, 10, 20, 35, 50, 75, 100 m),
  and the paper's 27 (speed x relative speed x gap cut at 50, 100 m), where its headway feature
  reads the gap.
- ``G-test, all drivers`` / ``G-test, 40 % trimmed`` / ``G-test, larger of 2 groups``: each
  driver's whole state-action table as a deviance against a reference table, its actions given
  its states (``solver.soft_policy.action_deviance``) plus where it dwells, calibrated by its
  degrees of freedom and a dispersion fitted on the drivers (the median of G / dof), flagged
  above the chi-square law's 99 % quantile. The reference: the pooled counts of every driver;
  of the 60 % least deviant (three rounds); of the larger group of a two-group classification
  EM on the drivers' tables (the majority by mass).
- ``R_i departure``: the score statistic of ``solver.soft_policy.individual_rewards`` against
  the soft reward of the drivers the default does not flag (P estimated from the recording),
  thresholded as the default is.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.metrics import f1, roc_auc

FloatArray = NDArray[np.float64]
Scored = tuple[FloatArray, NDArray[np.bool_]]  # (ranking score, flags)
TRIM_KEEP = 0.6  # the G-test's trimmed reference keeps the 60 % least deviant drivers
FLAG_P = 0.01  # the G-tests flag a driver whose calibrated deviance has p < 0.01


def _default(cell: dict[str, Any]) -> Scored:
    from solver.occupancy import SPREAD, occupancy_features, robust_chi2
    from solver.thresholds import threshold_chi2

    Q, act = cell["Q"], cell["active"]
    feats = occupancy_features(Q, cell["disc"])
    fit = robust_chi2(feats.Z[act], one_sided=SPREAD)
    d2 = np.zeros(len(Q))
    d2[act] = fit.d2
    return d2, d2 > threshold_chi2(fit.d2, fit.dof)


def _without_spread(cell: dict[str, Any]) -> Scored:
    from solver.occupancy import SPREAD, occupancy_features, robust_chi2
    from solver.thresholds import threshold_chi2

    Q, act = cell["Q"], cell["active"]
    Z = occupancy_features(Q, cell["disc"]).Z[:, :SPREAD]
    fit = robust_chi2(Z[act])
    d2 = np.zeros(len(Q))
    d2[act] = fit.d2
    return d2, d2 > threshold_chi2(fit.d2, fit.dof)


def _deviance(Q: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each driver's G (actions given states plus dwelling) against the pooled table of the
    drivers weighted by w, and its degrees of freedom."""
    from scipy.special import xlogy

    C = np.einsum("i,isa->sa", w, Q)
    glob = (Q.sum(axis=(0, 1)) + 0.5) / (float(Q.sum()) + 0.5 * Q.shape[2])
    pi = (C + glob[None, :]) / (C.sum(axis=1, keepdims=True) + 1.0)  # one pseudo-sample
    Cs = C.sum(axis=1)
    d = (Cs + 0.5) / (Cs.sum() + 0.5 * Cs.size)
    n_s = Q.sum(axis=2)
    own = Q / np.maximum(n_s[:, :, None], 1.0)
    g_act = 2.0 * (xlogy(Q, own) - Q * np.log(pi)[None]).sum(axis=(1, 2))
    dwell = n_s / np.maximum(n_s.sum(axis=1, keepdims=True), 1.0)
    g_dw = 2.0 * (xlogy(n_s, dwell) - n_s * np.log(d)[None]).sum(axis=1)
    seen = (n_s > 0).sum(axis=1)
    dof = seen * (Q.shape[2] - 1) + np.maximum(seen - 1, 1)
    return np.maximum(g_act + g_dw, 0.0), dof.astype(np.float64)


def _calibrated(G: FloatArray, dof: FloatArray) -> Scored:
    """(z, flags): G / phi against chi-square(dof), phi the drivers' median G / dof."""
    from scipy.stats import chi2, norm

    phi = max(float(np.median(G / dof)), 1e-9)
    p = chi2.sf(G / phi, dof)
    return norm.isf(np.clip(p, 1e-300, 1.0)), p < FLAG_P


def _g_all(cell: dict[str, Any]) -> Scored:
    return _calibrated(*_deviance(cell["Q"], np.ones(len(cell["Q"]))))


def _g_trimmed(cell: dict[str, Any]) -> Scored:
    Q = cell["Q"]
    w = np.ones(len(Q))
    for _ in range(3):
        z, _ = _calibrated(*_deviance(Q, w))
        w = (z <= np.quantile(z, TRIM_KEEP)).astype(np.float64)
    return _calibrated(*_deviance(Q, w))


def _g_mixture(cell: dict[str, Any]) -> Scored:
    Q = cell["Q"]
    z, _ = _calibrated(*_deviance(Q, np.ones(len(Q))))
    group = (z <= np.quantile(z, TRIM_KEEP)).astype(np.int64)  # start: core against the rest
    for _ in range(30):
        ll = []
        for k in (0, 1):
            if not (group == k).any():
                ll.append(np.full(len(Q), -np.inf))
                continue
            C = Q[group == k].sum(axis=0) + 0.5
            pi = C / C.sum(axis=1, keepdims=True)
            d = C.sum(axis=1) / C.sum()
            ll.append((Q * np.log(pi)[None]).sum(axis=(1, 2)) + Q.sum(axis=2) @ np.log(d))
        new = np.argmax(np.stack(ll), axis=0)
        if np.array_equal(new, group):
            break
        group = new
    big = int(np.bincount(group, minlength=2).argmax())
    return _calibrated(*_deviance(Q, (group == big).astype(np.float64)))


def _departure(cell: dict[str, Any]) -> Scored:
    from solver.soft_policy import fit_soft_reward, individual_rewards
    from solver.thresholds import threshold_chi2

    Q, act = cell["Q"], cell["active"]
    _, flags = _default(cell)
    ref = act & ~flags
    soft = fit_soft_reward(cell["P"], Q[ref].sum(axis=0), 0.9)
    S = individual_rewards(cell["P"], Q, 0.9, soft).score
    return S, S > threshold_chi2(S[act], int((Q.sum(axis=(0, 2)) > 0).sum()))


def _on_states(name: str) -> Callable[[dict[str, Any]], Scored]:
    """The default's score on other states (``STATES``): the counts remade on them."""

    def fn(cell: dict[str, Any]) -> Scored:
        Q = cell["other"][name]
        return _default({**cell, "Q": Q, "active": Q.sum(axis=(1, 2)) > 0, "disc": STATES[name]})

    return fn


def _states() -> dict[str, Any]:
    from solver.discretize import Discretization

    return {
        # the gap in metres instead of the time headway (a jam distance reads in metres)
        "gap states": Discretization(
            speed_cuts_mps=(), gap_cuts_m=(5.0, 10.0, 20.0, 35.0, 50.0, 75.0, 100.0)
        ),
        "paper's states": Discretization(),  # speed x relative speed x gap (50, 100 m)
    }


STATES = _states()
CANDIDATES: dict[str, Callable[[dict[str, Any]], Scored]] = {
    "default": _default,
    "without spread": _without_spread,
    **{f"default on {k}": _on_states(k) for k in STATES},
    "G-test, all drivers": _g_all,
    "G-test, 40 % trimmed": _g_trimmed,
    "G-test, larger of 2 groups": _g_mixture,
    "R_i departure": _departure,
}


def cell_data(key: str, recordings: Path) -> dict[str, Any]:
    """A cell's labels ``y``, counts ``Q`` (N, n, m) on the default states (rare states dropped,
    as the detector sees them), ``active`` (N,), P and the states' ``disc``."""
    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import agent_counts, fit_model
    from detection.tracks import tracks_from_observations
    from experiments.families.benchmark import MIN_SAMPLES, Cell, recorded
    from experiments.families.data import all_families, quick_families

    fam, seed, rate = key.split("|")
    family = next(f for f in all_families() + quick_families() if f.name == fam)
    obs, labels = recorded(Cell(family, int(seed), float(rate)), recordings)
    tracks = [t for t in tracks_from_observations(obs) if len(t) >= MIN_SAMPLES]
    data = agent_counts(tracks, DEFAULT_PIPELINE)
    pos = {a: k for k, a in enumerate(data.agent_ids)}
    n, m = DEFAULT_PIPELINE.disc.n_states, DEFAULT_PIPELINE.disc.n_actions
    Q = np.zeros((len(tracks), n, m))
    for k, t in enumerate(tracks):  # a driver the detector does not score keeps no counts
        if t.agent_id in pos:
            Q[k] = data.Q[pos[t.agent_id]]
    other = {}
    for name, disc in STATES.items():
        cfg = replace(DEFAULT_PIPELINE, disc=disc)
        d = agent_counts(tracks, cfg)
        at = {a: k for k, a in enumerate(d.agent_ids)}
        Qo = np.zeros((len(tracks), disc.n_states, disc.n_actions))
        for k, t in enumerate(tracks):
            if t.agent_id in at:
                Qo[k] = d.Q[at[t.agent_id]]
        other[name] = Qo
    return {
        "other": other,
        "family": fam,
        "source": family.source,
        "y": np.array([int(labels.get(t.agent_id, False)) for t in tracks], dtype=np.int64),
        "Q": Q,
        "active": Q.sum(axis=(1, 2)) > 0,
        "P": fit_model(tracks, DEFAULT_PIPELINE).P(),
        "disc": DEFAULT_PIPELINE.disc,
    }


def screen(keys: list[str], recordings: Path) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """candidate -> family -> [(AUC, F1) per cell]."""
    out: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    for key in keys:
        cell = cell_data(key, recordings)
        y = cell["y"]
        if y.sum() in (0, y.size):
            continue
        for name, fn in CANDIDATES.items():
            s, flags = fn(cell)
            out[name][cell["family"]].append((roc_auc(y, s), f1(y, flags.astype(np.int64))))
    return out


def report(res: dict[str, dict[str, list[tuple[float, float]]]]) -> str:
    """The per-family table (mean AUC / F1 over a family's cells), by source, and leave one
    family out."""
    names = list(res)
    fams = sorted({f for d in res.values() for f in d})
    mean = {n: {f: np.mean(res[n][f], axis=0) for f in fams} for n in names}
    lines = ["| family | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for f in fams:
        vals = [f"{mean[n][f][0]:.2f} / {mean[n][f][1]:.2f}" for n in names]
        lines.append(f"| {f} | " + " | ".join(vals) + " |")
    groups = {"mean": fams}
    for src in ("ring", "open-road", "highway-env"):
        groups[src] = [f for f in fams if f.startswith(src)]
    for label, members in groups.items():
        if not members:
            continue
        ms = [np.mean([mean[n][f] for f in members], axis=0) for n in names]
        lines.append(
            f"| **{label}** | " + " | ".join(f"{m[0]:.2f} / {m[1]:.2f}" for m in ms) + " |"
        )
    picks: dict[str, int] = defaultdict(int)
    held = []
    for f in fams:
        best = max(names, key=lambda n: np.mean([mean[n][g][1] for g in fams if g != f]))
        picks[best] += 1
        held.append(mean[best][f][1])
    lines.append("")
    lines.append(
        f"leave one family out ({len(fams)} families): held-out F1 {np.mean(held):.2f}; "
        + ", ".join(f"{n} picked {k}x" for n, k in picks.items())
    )
    return "\n".join(lines)


def cell_keys(seeds: list[int], quick: bool) -> list[str]:
    from experiments.families.benchmark import Cell
    from experiments.families.data import RATES, all_families, quick_families

    fams = quick_families() if quick else all_families()
    return [Cell(f, s, r).key for s in seeds for f in fams for r in RATES]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m experiments.families.scores", description=__doc__)
    p.add_argument("--seeds", required=True, help="cell seeds, comma-separated (e.g. 0 or 900)")
    p.add_argument(
        "--recordings", type=Path, required=True, help="kept recordings (written if missing)"
    )
    p.add_argument("--quick", action="store_true", help="the quick families only")
    args = p.parse_args(argv)
    seeds = [int(s) for s in str(args.seeds).split(",")]
    print(report(screen(cell_keys(seeds, args.quick), args.recordings)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
