"""Screen whole detection scores on the benchmark's recordings, without a solve of the program.

``python3 -m experiments.families.scores --seeds 0 --recordings REC`` takes every family at
every anomaly rate at the given cell seeds (``--quick``: the quick families), reads each cell's
recording from REC (recording it there first when it is missing, as ``tas reproduce families
--recordings REC`` does; the same cell has the same file), counts its drivers on the default
states (``detection.defaults.DEFAULT_PIPELINE``, the drivers the benchmark scores), and prints
each candidate's mean ROC AUC / F1 per family at its own label-free threshold, the means per
source, and which candidate leave one family out picks; ``--ceiling`` adds the supervised
ceiling of every family (``experiments.families.ceiling``) and the default's distance to the
detection targets (AUC within 0.05 of the ceiling, F1 0.75).

The candidates (``CANDIDATES``) are scored from the same counts as the detector:

- ``default``: ``JointIRLDetector()``'s own score and threshold (``solver.occupancy``: the
  robust chi-square of the headway and the share changing speed, plus the one-sided spread of
  actions; ``solver.thresholds.threshold_chi2``). It is the benchmark's "IRL default" row: the
  score needs no solve, so the flags are the same.
- ``without spread``: the same without the spread term.

The candidates that lost (whole-occupancy G-tests against three references, the R_i
departure's score statistic, the default on two other state designs) are measured in
docs/results.md, "Whole-occupancy scores, other states (not kept)", at the commit that had them.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.metrics import f1, roc_auc

FloatArray = NDArray[np.float64]
Scored = tuple[FloatArray, NDArray[np.bool_]]  # (ranking score, flags)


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


CANDIDATES: dict[str, Callable[[dict[str, Any]], Scored]] = {
    "default": _default,
    "without spread": _without_spread,
}


def cell_data(key: str, recordings: Path) -> dict[str, Any]:
    """A cell's labels ``y``, counts ``Q`` (N, n, m) on the default states (rare states dropped,
    as the detector sees them), ``active`` (N,) and the states' ``disc``."""
    from detection.defaults import DEFAULT_PIPELINE
    from detection.pipeline import agent_counts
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
    from experiments.families.ceiling import features

    return {
        "raw": np.array([features(t) for t in tracks], dtype=np.float64),
        "seed": int(seed),
        "family": fam,
        "source": family.source,
        "y": np.array([int(labels.get(t.agent_id, False)) for t in tracks], dtype=np.int64),
        "Q": Q,
        "active": Q.sum(axis=(1, 2)) > 0,
        "disc": DEFAULT_PIPELINE.disc,
    }


def screen(
    keys: list[str], recordings: Path, ceiling: bool = False
) -> dict[str, dict[str, list[tuple[float, float]]]]:
    """candidate -> family -> [(AUC, F1) per cell]; with ``ceiling`` also the supervised
    ceiling's AUC (``experiments.families.ceiling``) per cell."""
    out: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    for key in keys:
        cell = cell_data(key, recordings)
        y = cell["y"]
        if y.sum() in (0, y.size):
            continue
        for name, fn in CANDIDATES.items():
            s, flags = fn(cell)
            out[name][cell["family"]].append((roc_auc(y, s), f1(y, flags.astype(np.int64))))
        if ceiling:
            from experiments.families.ceiling import ceiling as supervised

            auc = supervised(cell["raw"], y, cell["seed"])
            out[CEILING][cell["family"]].append((auc, float("nan")))
    return out


CEILING = "supervised ceiling"  # AUC only: a classifier trained on the labels, not a detector


def distances(res: dict[str, dict[str, list[tuple[float, float]]]]) -> str:
    """Per family: the default's AUC and F1, the ceiling's AUC, and how far the default is from
    the targets (AUC within 0.05 of the ceiling; F1 0.75)."""
    fams = sorted(res[CEILING])
    lines = [
        "| family | ceiling AUC | default AUC | AUC to go | default F1 | F1 to go |",
        "|---|---|---|---|---|---|",
    ]
    rows = []
    for f in fams:
        c = float(np.mean([a for a, _ in res[CEILING][f]]))
        a, b = np.mean(res["default"][f], axis=0)
        rows.append(
            (c, float(a), max(c - 0.05 - float(a), 0.0), float(b), max(0.75 - float(b), 0.0))
        )
        lines.append(f"| {f} | " + " | ".join(f"{x:.2f}" for x in rows[-1]) + " |")
    m = np.mean(rows, axis=0)
    met = sum(r[2] == 0 for r in rows), sum(r[4] == 0 for r in rows)
    lines.append("| **mean** | " + " | ".join(f"{x:.2f}" for x in m) + " |")
    lines.append("")
    lines.append(f"AUC target met on {met[0]} of {len(rows)} families, F1 on {met[1]}")
    return "\n".join(lines)


def report(res: dict[str, dict[str, list[tuple[float, float]]]]) -> str:
    """The per-family table (mean AUC / F1 over a family's cells), by source, and leave one
    family out."""
    names = [n for n in res if n != CEILING]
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
    from experiments.families.features import leave_one_family_out

    lines.append("")
    lines.append(leave_one_family_out(mean, names, fams))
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
    p.add_argument(
        "--ceiling",
        action="store_true",
        help="also the supervised ceiling per family and the default's distance to the targets",
    )
    args = p.parse_args(argv)
    seeds = [int(s) for s in str(args.seeds).split(",")]
    res = screen(cell_keys(seeds, args.quick), args.recordings, args.ceiling)
    print(report(res))
    if args.ceiling:
        print()
        print(distances(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
