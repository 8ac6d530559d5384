"""Threshold rules for the IRL default's regret, measured on recorded families cells.

``tas reproduce families`` keeps, per cell, every driver's label and the default's signed regret
(``cells.jsonl``). This script re-thresholds those regrets with each rule of ``RULES`` (the
ranking is the detector's own: only the cut moves), chooses a rule by leave one source out and
by leave one family out on the ``--choose`` directories, and reports every rule, and the chosen
one, on the ``--report`` directories (cells no choice used):

    python3 -m experiments.families.thresholds --choose out/a out/b --report out/c out/d

Every rule sees the regrets alone (no labels), flags nobody at or below ``REGRET_FLOOR``, and
keeps the paper's |M^c| > |M| (the cluster below the cut holds the majority; where a split
leaves no majority below, the robust fence median + 3 MAD of the signed regrets decides, except
in the default, which first splits the part above the cut again):

- ``otsu (the default)``: ``threshold_regret`` (Otsu's split of the regrets clipped at 0,
  split again above the cut while the drivers above it are no minority);
- ``otsu, then the fence``: Otsu's split of the regrets clipped at 0, and the fence wherever
  that split leaves no majority below (no second split above the cut);
- ``otsu, log``: Otsu's split of log(regret + floor);
- ``min error``: Kittler and Illingworth's minimum-error split (two Gaussians of their own
  weights and spreads; Otsu's criterion assumes equal spreads, so a small and wide anomalous
  group draws its cut into that group, away from the valley between the two);
- ``min error, log``: the same on log(regret + floor);
- ``..., positive``: the four above on the regrets above the floor only (a clump of zero
  regrets is what no two-cluster criterion models);
- ``fence``: median + 3 x 1.4826 x MAD of the signed regrets alone.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection import metrics
from experiments.families.benchmark import DEFAULT
from experiments.families.report import choose_left_out
from solver.thresholds import REGRET_FLOOR, mad_fence, threshold_regret, two_cluster_split

FloatArray = NDArray[np.float64]
Rule = Callable[[FloatArray], float]


def min_error_split(y: FloatArray) -> float:
    """Kittler-Illingworth minimum-error threshold of a 1-D sample: the cut t that minimises
    P1 ln(s1 / P1) + P2 ln(s2 / P2) over the two groups {y <= t}, {y > t} (weights P, standard
    deviations s, each at least 1e-3 of the sample's range so that a group of equal values
    does not win by a zero spread)."""
    x = np.sort(np.asarray(y, dtype=np.float64))
    n = x.size
    if n < 3 or x[-1] - x[0] < 1e-12:
        return float(x[-1]) if n else 0.0
    floor = 1e-3 * (x[-1] - x[0])
    c, c2 = np.cumsum(x), np.cumsum(x * x)
    i = np.arange(1, n)
    m1, m2 = c[:-1] / i, (c[-1] - c[:-1]) / (n - i)
    v1 = np.maximum(c2[:-1] / i - m1**2, 0.0)
    v2 = np.maximum((c2[-1] - c2[:-1]) / (n - i) - m2**2, 0.0)
    s1, s2 = np.maximum(np.sqrt(v1), floor), np.maximum(np.sqrt(v2), floor)
    p1, p2 = i / n, (n - i) / n
    j = p1 * np.log(s1 / p1) + p2 * np.log(s2 / p2)
    j[x[:-1] == x[1:]] = np.inf  # no cut between equal values
    k = int(np.argmin(j))
    return float((x[k] + x[k + 1]) / 2)


def _with_majority(split: Callable[[FloatArray], float], log: bool, positive: bool = False) -> Rule:
    def rule(s: FloatArray) -> float:
        if s.size < 3:
            return float(max(REGRET_FLOOR, mad_fence(s))) if s.size else REGRET_FLOOR
        c = np.maximum(s, 0.0)
        v = c[c > REGRET_FLOOR] if positive else c
        if v.size < 3:
            return float(max(REGRET_FLOOR, mad_fence(s)))
        t = split(np.log(v + REGRET_FLOOR)) if log else split(v)
        if log:
            t = float(np.exp(t) - REGRET_FLOOR)
        if np.count_nonzero(c <= t) <= s.size / 2:
            t = mad_fence(s)
        return float(max(REGRET_FLOOR, t))

    return rule


def _otsu(y: FloatArray) -> float:
    return two_cluster_split(y)[0]


RULES: dict[str, Rule] = {
    "otsu (the default)": threshold_regret,
    # the default's first split alone: the fence wherever it leaves no majority below
    "otsu, then the fence": _with_majority(_otsu, log=False),
    "otsu, log": _with_majority(_otsu, log=True),
    "min error": _with_majority(min_error_split, log=False),
    "min error, log": _with_majority(min_error_split, log=True),
    "otsu, positive": _with_majority(_otsu, log=False, positive=True),
    "otsu, log, positive": _with_majority(_otsu, log=True, positive=True),
    "min error, positive": _with_majority(min_error_split, log=False, positive=True),
    "min error, log, positive": _with_majority(min_error_split, log=True, positive=True),
    "fence": lambda s: float(max(REGRET_FLOOR, mad_fence(s))) if s.size else REGRET_FLOOR,
}


def load_cells(dirs: list[Path]) -> list[dict[str, Any]]:
    """The IRL default's row of every cell in ``dirs`` (the last line of a cell wins)."""
    rows: dict[str, dict[str, Any]] = {}
    for d in dirs:
        for line in (d / "cells.jsonl").read_text(encoding="utf-8").splitlines():
            rec = json.loads(line)
            for r in rec["rows"]:
                if r["method"] == DEFAULT and "regret" in r:
                    rows[f"{d}|{rec['key']}"] = r
    return list(rows.values())


def f1_of(row: dict[str, Any], rule: Rule) -> float:
    reg = np.array([np.nan if v is None else v for v in row["regret"]], dtype=np.float64)
    ok = np.isfinite(reg)
    flags = np.zeros(reg.size, dtype=np.int64)
    if ok.any():
        flags[ok] = reg[ok] > rule(reg[ok])
    return metrics.f1(np.array(row["y"], dtype=np.int64), flags)


def family_means(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per rule, per family: mean F1 over the family's cells (rates and seeds)."""
    out: dict[str, dict[str, float]] = {}
    for name, rule in RULES.items():
        per: dict[str, list[float]] = {}
        for r in rows:
            per.setdefault(r["family"], []).append(f1_of(r, rule))
        out[name] = {f: float(np.mean(v)) for f, v in per.items()}
    return out


def _source(family: str) -> str:
    return next(s for s in ("open-road", "highway-env", "ring") if family.startswith(s))


def by_source(means: dict[str, float]) -> dict[str, float]:
    groups: dict[str, list[float]] = {}
    for f, v in means.items():
        groups.setdefault(_source(f), []).append(v)
    return {s: float(np.mean(v)) for s, v in sorted(groups.items())}


def table(title: str, rows: list[dict[str, Any]]) -> tuple[str, dict[str, dict[str, float]]]:
    fm = family_means(rows)
    sources = sorted({_source(r["family"]) for r in rows})
    lines = [
        f"{title} ({len(rows)} cells, {len(next(iter(fm.values())))} families): mean F1",
        "",
        "| rule | " + " | ".join(sources) + " | all families | f1 ceiling |",
        "|---|" + "---|" * (len(sources) + 2),
    ]
    ceiling = float(np.mean([r["f1_best"] for r in rows]))
    for name, means in fm.items():
        src = by_source(means)
        lines.append(
            f"| {name} | "
            + " | ".join(f"{src[s]:.3f}" for s in sources)
            + f" | {np.mean(list(means.values())):.3f} | {ceiling:.3f} |"
        )
    return "\n".join(lines), fm


def leave_one_out(
    fm: dict[str, dict[str, float]], group: Callable[[str], str] = _source
) -> list[tuple[str, str, float]]:
    """Leave one group out over the rules' per-family means ``fm``, ``group`` naming each
    family's group (its source, or the family itself): (held-out group, the rule with the best
    mean F1 on the other groups' families, that rule's mean F1 on the held-out group's)."""
    if len({group(f) for means in fm.values() for f in means}) < 2:
        return []
    return [
        (held, best, float(np.mean([v for f, v in fm[best].items() if group(f) == held])))
        for held, best in choose_left_out(fm, group)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--choose", nargs="+", type=Path, required=True)
    ap.add_argument("--report", nargs="*", type=Path, default=[])
    args = ap.parse_args()
    text, fm = table("choice cells", load_cells(args.choose))
    print(text, "\n")
    folds = leave_one_out(fm)
    if folds:
        print("| held out | chosen on the other sources | F1 held out |\n|---|---|---|")
        for held, best, f1 in folds:
            print(f"| {held} | {best} | {f1:.3f} |")
    folds = leave_one_out(fm, lambda f: f)
    if folds:
        chosen = Counter(best for _, best, _ in folds)
        print(
            f"\nLeave one family out ({len(folds)} folds): held-out F1 "
            f"{np.mean([f1 for *_, f1 in folds]):.3f} averaged over the families; chosen: "
            + ", ".join(f"{name} in {k}" for name, k in chosen.most_common())
        )
        usual = chosen.most_common(1)[0][0]
        for held, best, f1 in folds:
            if best != usual:
                print(f"  {held}: {best} ({f1:.3f})")
    if args.report:
        text, _ = table("\nreport cells", load_cells(args.report))
        print(text)


if __name__ == "__main__":
    main()
