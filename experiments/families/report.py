"""Output of the families benchmark: results.json, table.md (per family, per source, overall,
leave one source out and leave one family out) and families.png."""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# a row of a kept cells.jsonl without one of them (``f1_best``) counts as NaN in the means
METRICS = ("auc", "accuracy", "f1", "f1_best")


def _mean(xs: list[float]) -> float:
    a = np.asarray([x for x in xs if x == x], dtype=np.float64)  # AUC is NaN without both classes
    return float(a.mean()) if a.size else float("nan")


def per_rate(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean over seeds of each (family, method, rate): the results.json rows."""
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["family"], r["method"], r["anomaly_rate"])].append(r)
    out = []
    for (family, method, rate), rs in sorted(groups.items()):
        out.append(
            {
                "family": family,
                "source": rs[0]["source"],
                "kind": rs[0]["kind"],
                "method": method,
                "anomaly_rate": rate,
                **{k: round(_mean([r.get(k, float("nan")) for r in rs]), 4) for k in METRICS},
                "seeds": len(rs),
                "agents": round(_mean([r["agents"] for r in rs]), 1),
            }
        )
    return out


def per_family(rate_rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float]]:
    """(family, method) -> metrics averaged over the rates."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rate_rows:
        groups[(r["family"], r["method"])].append(r)
    return {k: {m: _mean([r[m] for r in rs]) for m in METRICS} for k, rs in groups.items()}


def choose_left_out(
    f1: dict[str, dict[str, float]], group: Callable[[str], str]
) -> list[tuple[str, str]]:
    """The choice of leave one group out, over per-family mean F1s ``f1`` (candidate -> family
    -> F1) with ``group`` naming each family's group: for each group in turn, (that group, the
    candidate with the best mean F1 on the families of the other groups)."""
    groups = sorted({group(f) for means in f1.values() for f in means})
    out = []
    for held in groups:

        def outside(c: str, held: str = held) -> float:
            return _mean([v for f, v in f1[c].items() if group(f) != held])

        out.append((held, max(f1, key=outside)))
    return out


def leave_one_out(
    rate_rows: list[dict[str, Any]], candidates: list[str], by: str = "source"
) -> list[dict[str, Any]]:
    """Leave one group out, ``by`` "source" or "family" (``choose_left_out``), with the chosen
    candidate's F1 where it was chosen and its F1 and AUC on the left-out group's families."""
    fam = per_family(rate_rows)
    group = {r["family"]: r[by] for r in rate_rows}
    f1 = {c: {f: v["f1"] for (f, m), v in fam.items() if m == c} for c in candidates}

    def score(c: str, held: str, inside: bool, metric: str) -> float:
        return _mean(
            [v[metric] for (f, m), v in fam.items() if m == c and (group[f] == held) == inside]
        )

    return [
        {
            "held_out": held,
            "chosen": chosen,
            "f1_chosen_on": score(chosen, held, False, "f1"),
            "f1": score(chosen, held, True, "f1"),
            "auc": score(chosen, held, True, "auc"),
        }
        for held, chosen in choose_left_out(f1, group.__getitem__)
    ]


def markdown(rate_rows: list[dict[str, Any]], command: str, seconds: float) -> str:
    fam = per_family(rate_rows)
    families = sorted({f for f, _ in fam}, key=lambda f: (f.split("/")[0], f))
    methods = sorted({m for _, m in fam}, key=_method_order)
    lines = [
        f"Command: `{command}` ({seconds:.0f} s). Cells: F1 (AUC), averaged over the anomaly "
        "rates 10-40 % and the seeds; F1 at each method's own label-free threshold.",
        "",
        "| family | " + " | ".join(methods) + " |",
        "|---" * (len(methods) + 1) + "|",
    ]
    for f in families:
        cells = [_fmt(fam.get((f, m))) for m in methods]
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    source = {r["family"]: r["source"] for r in rate_rows}
    by_source = _groups(families, source.__getitem__)
    for label, groups in (("source", by_source), ("kind", _groups(families, _kind))):
        for g, fs in sorted(groups.items()):
            cells = [_fmt(_avg([fam[(f, m)] for f in fs if (f, m) in fam])) for m in methods]
            lines.append(f"| **{label} {g}** | " + " | ".join(cells) + " |")
    cells = [_fmt(_avg([fam[(f, m)] for f in families if (f, m) in fam])) for m in methods]
    lines.append("| **all families** | " + " | ".join(cells) + " |")
    lines += [
        "",
        "F1 at the best threshold for each ranking (a ceiling on what any threshold rule "
        "could reach, not a result; chosen with the labels), against the F1 at the method's "
        "own threshold:",
        "",
        "| group | " + " | ".join(methods) + " |",
        "|---" * (len(methods) + 1) + "|",
    ]
    rows = [(f"source {g}", fs) for g, fs in sorted(by_source.items())]
    for g, fs in [*rows, ("all families", families)]:
        vs = [_avg([fam[(f, m)] for f in fs if (f, m) in fam]) for m in methods]
        cells = ["-" if v is None else f"{v['f1_best']:.2f} (own {v['f1']:.2f})" for v in vs]
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "By anomaly rate: F1 (AUC) over the families of each source at that rate:",
        "",
        "| source | rate | " + " | ".join(methods) + " |",
        "|---" * (len(methods) + 2) + "|",
    ]
    for g, fs in [*rows, ("all families", families)]:
        for rate in sorted({r["anomaly_rate"] for r in rate_rows}):
            vs = [
                _avg(
                    [
                        r
                        for r in rate_rows
                        if r["method"] == m and r["anomaly_rate"] == rate and r["family"] in fs
                    ]
                )
                for m in methods
            ]
            lines.append(
                f"| {g.removeprefix('source ')} | {rate:.0%} | "
                + " | ".join(_fmt(v) for v in vs)
                + " |"
            )
    irl = [m for m in methods if m.startswith("IRL")]
    if len(irl) > 1:
        lines += [
            "",
            "Leave one source out (choose among the IRL variants on the other sources):",
            "",
            "| held out | chosen | F1 where chosen | F1 held out | AUC held out |",
            "|---|---|---|---|---|",
        ]
        for r in leave_one_out(rate_rows, irl):
            lines.append(
                f"| {r['held_out']} | {r['chosen']} | {r['f1_chosen_on']:.2f} | "
                f"{r['f1']:.2f} | {r['auc']:.2f} |"
            )
        folds = leave_one_out(rate_rows, irl, by="family")
        chosen = Counter(r["chosen"] for r in folds)
        lines += [
            "",
            "Leave one family out (choose on the other families, report on the one "
            f"left out; {len(folds)} folds): held-out F1 (AUC) "
            f"{_mean([r['f1'] for r in folds]):.2f} ({_mean([r['auc'] for r in folds]):.2f}) "
            "averaged over the families; chosen: "
            + ", ".join(f"{m} in {k}" for m, k in chosen.most_common())
            + ".",
        ]
        usual = chosen.most_common(1)[0][0]
        changed = [r for r in folds if r["chosen"] != usual]
        if changed:
            lines += ["", "| held out | chosen | F1 held out | AUC held out |", "|---|---|---|---|"]
            lines += [
                f"| {r['held_out']} | {r['chosen']} | {r['f1']:.2f} | {r['auc']:.2f} |"
                for r in changed
            ]
    return "\n".join(lines) + "\n"


def _groups(families: list[str], pick: Callable[[str], str]) -> dict[str, list[str]]:
    """The families of each group ``pick`` names (a source, a kind), in their order."""
    out: dict[str, list[str]] = defaultdict(list)
    for f in families:
        out[pick(f)].append(f)
    return out


def _kind(f: str) -> str:
    return f.split("/")[1]


def _method_order(m: str) -> tuple[int, str]:
    return (0 if m.startswith("IRL") else 1 if m.startswith("paper") else 2, m)


def _avg(vs: list[dict[str, float]]) -> dict[str, float] | None:
    return {k: _mean([v[k] for v in vs]) for k in METRICS} if vs else None


def _fmt(v: dict[str, float] | None) -> str:
    return "-" if v is None else f"{v['f1']:.2f} ({v['auc']:.2f})"


def figure(rate_rows: list[dict[str, Any]], path: Path) -> Path:
    """Mean F1 per family (bars) for every method."""
    from experiments.plotting import _pyplot

    plt = _pyplot()
    fam = per_family(rate_rows)
    families = sorted({f for f, _ in fam}, key=lambda f: (f.split("/")[0], f))
    methods = sorted({m for _, m in fam}, key=_method_order)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.45 * len(families) * len(methods) / 3), 4.5))
    w = 0.8 / max(len(methods), 1)
    x = np.arange(len(families))
    for k, m in enumerate(methods):
        ax.bar(x + k * w, [fam.get((f, m), {"f1": 0.0})["f1"] for f in families], w, label=m)
    ax.set_xticks(x + 0.4 - w / 2, families, rotation=70, ha="right", fontsize=7)
    ax.set_ylabel("F1 (mean over rates 10-40 %)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_outputs(rows: list[dict[str, Any]], out: Path, *, command: str, seconds: float) -> None:
    rate_rows = per_rate(rows)
    (out / "results.json").write_text(json.dumps(rate_rows, indent=1) + "\n", encoding="utf-8")
    (out / "table.md").write_text(markdown(rate_rows, command, seconds), encoding="utf-8")
    figure(rate_rows, out / "families.png")
