"""Case study A's outputs: the equivalence-class experiment, table.md, results.json, figures."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from experiments.case_a import report as rep
from experiments.case_a.config import ABLATIONS, CaseAConfig
from experiments.case_a.data import (
    NORMAL_MEAN,
    ceiling_replications,
    equivalence_classes,
    majority_policy_odds,
    policy_label,
    reward_grid,
)
from experiments.case_a.runs import RunResult, milp_slack_penalty

MAIN_METHODS = (
    "eps=0.01",
    "eps=0.1",
    "eps=0.5",
    "auto",
    "auto or slack",
    "contamination",
    "MILP",
    "MILP, slack per absolute unit",
)


def equivalence_experiment(cfg: CaseAConfig) -> dict[str, Any]:
    """Distinct optimal policies of grid and uniform rewards for each gamma; Fig. 3's data."""
    grid = reward_grid(cfg.grid_points)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3]))
    uniform = rng.uniform(0.0, 1.0, size=(cfg.grid_points**4, 4))
    rows = []
    fig3 = None
    for g in cfg.equivalence_gammas:
        eg, eu = equivalence_classes(grid, g), equivalence_classes(uniform, g)
        rows.append(
            {
                "gamma": g,
                "grid_rewards": int(grid.shape[0]),
                "grid_pi": eg.n_classes,
                "grid_untied": eg.n_classes_untied,
                "grid_with_ties": eg.n_classes_with_ties,
                "grid_tied_rewards": int(eg.tied.sum()),
                "uniform_pi": eu.n_classes,
            }
        )
        if g == cfg.gamma or fig3 is None:
            fig3 = eg
    # the data's ceiling needs no detector either: computed here, before the fits
    return {"rows": rows, "fig3": fig3, "ceiling_md": [_ceiling_table(cfg), _ceiling_spread(cfg)]}


def _fig3(eq: dict[str, Any], cfg: CaseAConfig, out: Path) -> Path:
    from experiments.plotting import plot_equivalence_classes

    e = eq["fig3"]
    labels = {int(c): policy_label(int(c)) for c in np.unique(e.codes)}
    return plot_equivalence_classes(
        e.rewards,
        e.codes,
        labels,
        out / "fig3_equivalence_classes.png",
        title=f"Equivalence classes: {e.n_classes} optimal policies among "
        f"{e.rewards.shape[0]} non-trivial grid rewards (gamma = {e.gamma:g})",
    )


def _fig4_and_hist(cfg: CaseAConfig, main: list[RunResult], out: Path) -> list[Path]:
    from experiments.plotting import plot_learned_rewards, plot_score_histogram

    paths = []
    pick = [r for r in main if r.rewards is not None]
    pick70 = [r for r in pick if r.task.n_normal == 70] or pick
    if pick70:
        r = pick70[0]
        assert r.rewards is not None and r.r0 is not None and r.flagged_auto is not None
        paths.append(
            plot_learned_rewards(
                r.rewards,
                r.r0,
                r.flagged_auto,
                r.anomalous,
                out / "fig4_learned_rewards.png",
                true_rewards=r.rewards_true,
                true_center=np.asarray(NORMAL_MEAN),
                title=f"True (top), learned (bottom) rewards, |M^c| = {r.task.n_normal}, automatic "
                f"threshold (lam = {cfg.lam:g}, gamma = {cfg.gamma:g}, sigma = {cfg.sigma:g})",
            )
        )
    raw = np.concatenate([r.d_paper for r in pick])
    sc = np.concatenate([r.scores for r in pick])
    truth = np.concatenate([r.anomalous for r in pick])
    paths.append(
        plot_score_histogram(
            raw,
            truth,
            {f"eps={e:g}": e for e in cfg.eps},
            out / "scores_l1.png",
            xlabel="||R_0 - R_i||_1, rewards rescaled so that R_0 spans [0, 1]",
            title="All main runs, LP relaxation",
        )
    )
    autos = [r.thresholds["auto"] for r in pick]
    paths.append(
        plot_score_histogram(
            sc,
            truth,
            {"auto (median over runs)": float(np.median(autos))},
            out / "scores_normalised.png",
            title="All main runs, LP relaxation",
        )
    )
    return paths


def _grid_table(cfg: CaseAConfig, results: list[RunResult], method: str) -> str:
    rows = []
    for g in cfg.sensitivity_gammas:
        cells = []
        for s in cfg.sensitivity_sigmas:
            if (g, s) == (cfg.gamma, cfg.sigma):
                sel = [r for r in results if r.task.kind == "main"]
            else:
                sel = [
                    r
                    for r in results
                    if r.task.kind == "sensitivity" and r.task.gamma == g and r.task.sigma == s
                ]
            a = rep.average(sel, method)
            cells.append(f"{rep.fmt(a.accuracy)} / {rep.fmt(a.f1)}")
        rows.append([f"gamma = {g:g}", *cells])
    return rep.markdown_table(
        [f"{method}: accuracy / F1", *(f"sigma = {s:g}" for s in cfg.sensitivity_sigmas)], rows
    )


def _ceiling_table(cfg: CaseAConfig) -> str:
    rows = []
    for g in cfg.sensitivity_gammas:
        cells = []
        for s in cfg.sensitivity_sigmas:
            rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 5]))
            odds = majority_policy_odds(g, s, rng, samples=cfg.ceiling_samples)
            acc, f1 = np.mean([odds.expected_score(k) for k in cfg.settings], axis=0)
            cells.append(
                f"{rep.fmt(acc)} / {rep.fmt(f1)} (p {odds.p_anomalous:.3f}, q {odds.q_normal:.3f})"
            )
        rows.append([f"gamma = {g:g}", *cells])
    header = ["expected ceiling", *(f"sigma = {s:g}" for s in cfg.sensitivity_sigmas)]
    return rep.markdown_table(header, rows)


def _ceiling_spread(cfg: CaseAConfig) -> str:
    """How far the paper's design (runs x 4 settings) moves the ceiling from seed to seed."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 7]))
    reps = ceiling_replications(
        cfg.gamma,
        cfg.sigma,
        rng,
        replications=cfg.ceiling_replications,
        runs=cfg.runs,
        settings=cfg.settings,
    )
    ta, tf = rep.TARGET
    lo, mid, hi = np.percentile(reps, [5, 50, 95], axis=0)
    hit = float(np.mean((reps[:, 0] >= ta) & (reps[:, 1] >= tf)))
    return (
        f"Seed-to-seed spread of that ceiling (the oracle that flags exactly the agents whose "
        f"policy no normal agent has) over {cfg.ceiling_replications} replications of the "
        f"design ({cfg.runs} runs x {len(cfg.settings)} settings, gamma = {cfg.gamma:g}, "
        f"sigma = {cfg.sigma:g}): accuracy median {mid[0]:.3f} [5 %: {lo[0]:.3f}, 95 %: "
        f"{hi[0]:.3f}], F1 median {mid[1]:.3f} [{lo[1]:.3f}, {hi[1]:.3f}]; the ceiling "
        f"meets the target (accuracy >= {ta}, F1 >= {tf}) in {100 * hit:.0f} % of them."
    )


def _ablation(results: list[RunResult]) -> tuple[str, list[dict[str, Any]]]:
    rows, json_rows = [], []
    for name, _ in ABLATIONS:
        sel = (
            [r for r in results if r.task.kind == "main"]
            if name == ABLATIONS[0][0]
            else [r for r in results if r.task.kind == "ablation" and r.task.config == name]
        )
        auto, e01 = rep.average(sel, "auto"), rep.average(sel, "eps=0.1")
        solve = rep.solve_summary(sel, "lp")
        failed = sum(1 for r in sel if "error" in r.solve.get("lp", {}))
        rows.append(
            [
                name,
                rep.fmt(auto.accuracy),
                rep.fmt(auto.f1),
                rep.fmt(e01.accuracy),
                rep.fmt(e01.f1),
                f"{failed}/{len(sel)}",
                solve.get("positive_slack_agents", 0),
                rep.fmt(solve["mean_seconds"]) if solve.get("mean_seconds") else "-",
            ]
        )
        for a in (auto, e01):
            json_rows += rep.result_rows([a], "ablation", config=name, failed_fits=failed)
    header = [
        "configuration",
        "auto acc",
        "auto F1",
        "eps=0.1 acc",
        "eps=0.1 F1",
        "failed fits",
        "agents with slack > 0",
        "mean fit s",
    ]
    return rep.markdown_table(header, rows), json_rows


def write_outputs(
    cfg: CaseAConfig,
    results: list[RunResult],
    eq: dict[str, Any],
    out: Path,
    *,
    elapsed_s: float,
    jobs: int,
) -> dict[str, Any]:
    """Write table.md, results.json and the figures; return a short summary."""
    main = [r for r in results if r.task.kind == "main"]
    cols = rep.baselines(main) + [rep.average(main, m) for m in MAIN_METHODS]
    lo_raw, hi_raw, best_raw = rep.sweep_threshold(
        main, np.round(np.arange(0.0, 2.0001, 0.005), 3), use="raw"
    )
    lo_norm, hi_norm, best_norm = rep.sweep_threshold(
        main, np.round(np.arange(0.0, 1.0001, 0.0025), 4), use="scores"
    )
    from dataclasses import replace

    best_raw = replace(best_raw, method=f"best eps in [{lo_raw:g}, {hi_raw:g}] (oracle)")
    best_norm = replace(
        best_norm, method=f"best normalised eps in [{lo_norm:g}, {hi_norm:g}] (oracle)"
    )
    ceiling = rep.average(main, "oracle ceiling")
    normalised = [rep.average(main, f"normalised eps={e:g}") for e in cfg.eps]
    normalised += [rep.average(main, f"unscaled eps={e:g}") for e in cfg.eps]
    normalised.append(rep.average(main, "MILP x"))
    normalised.append(rep.average(main, "MILP, slack per absolute unit x"))
    ablation_md, ablation_json = _ablation(results)
    lp, milp = rep.solve_summary(main, "lp"), rep.solve_summary(main, "milp")
    milp_strong = rep.solve_summary(main, "milp_strong")
    fixed = [c for c in cols if c.method.startswith("eps=")]
    top = max((c.f1, c.accuracy) for c in fixed)
    target_best = [c for c in fixed if (c.f1, c.accuracy) == top]
    auto = next(c for c in cols if c.method == "auto")
    md = _table_md(
        cfg,
        cols + [best_raw, ceiling],
        normalised + [best_norm, auto],
        eq,
        ablation_md,
        results,
        lp,
        {"MILP": milp, "MILP, slack per absolute unit": milp_strong},
        elapsed_s,
        jobs,
        target_best,
        auto,
    )
    (out / "table.md").write_text(md)
    rows = (
        rep.result_rows(cols + [best_raw, ceiling], "table_i", gamma=cfg.gamma, sigma=cfg.sigma)
        + rep.result_rows(normalised + [best_norm], "normalised_eps")
        + ablation_json
    )
    (out / "results.json").write_text(json.dumps(rows, indent=2) + "\n")
    figs = [_fig3(eq, cfg, out), *_fig4_and_hist(cfg, main, out)]
    return {
        "out": str(out),
        "figures": [p.name for p in figs],
        "seconds": round(elapsed_s, 1),
        "auto": {"accuracy": auto.accuracy, "f1": auto.f1},
        "config": {k: v for k, v in asdict(cfg).items() if not isinstance(v, tuple)},
    }


def _table_md(
    cfg: CaseAConfig,
    table1: list[rep.Averaged],
    normalised: list[rep.Averaged],
    eq: dict[str, Any],
    ablation_md: str,
    results: list[RunResult],
    lp: dict[str, Any],
    milps: dict[str, dict[str, Any]],
    elapsed_s: float,
    jobs: int,
    best: list[rep.Averaged],
    auto: rep.Averaged,
) -> str:
    ta, tf = rep.TARGET
    eq_rows = [
        [
            r["gamma"],
            r["grid_pi"],
            r["grid_untied"],
            r["grid_with_ties"],
            r["grid_tied_rewards"],
            r["uniform_pi"],
        ]
        for r in eq["rows"]
    ]
    parts = [
        "# Case study A: reproduction of the paper's Table I",
        f"gamma = {cfg.gamma:g}, normal spread sigma = {cfg.sigma:g}, lam = {cfg.lam:g}, "
        f"{cfg.runs} runs per |M^c| in {list(cfg.settings)}, seed {cfg.seed}, N = 100; "
        f"LP relaxation unless stated; {elapsed_s:.0f} s with {jobs} processes (everything but "
        "writing this file and the figures).",
        "## Table I (eps on ||R_0 - R_i||_1, rewards rescaled so that R_0 spans [0, 1])",
        rep.table_i(table1),
        f"Target (the paper's eps = 0.1 row): accuracy >= {ta}, F1 >= {tf}. Best fixed eps "
        f"here: {', '.join(b.method for b in best)} with {rep.fmt(best[0].accuracy)} / "
        f"{rep.fmt(best[0].f1)}; automatic "
        f"threshold: {rep.fmt(auto.accuracy)} / {rep.fmt(auto.f1)} "
        f"({auto.accuracy - ta:+.3f} accuracy, {auto.f1 - tf:+.3f} F1 against the target); "
        f"the automatic threshold equals the policy-only ceiling in "
        f"{lp.get('auto_at_ceiling_runs', 0)} of {lp.get('fits', 0)} runs.",
        "## Per |M^c| setting",
        rep.per_setting_table(table1),
        "## Other distance scales, and the MILP's own indicator",
        "normalised eps: the paper's eps values on the detector's `scores_` (= d / n, so "
        "normalised eps e means paper eps 4e); unscaled eps: on ||R_0 - R_i||_1 of the "
        "rewards as learned (their scale is set by beta); MILP x: flagged when x_i > 0.5 in the "
        "exact MILP.",
        rep.table_i(normalised, with_paper=False),
        "## Sensitivity to gamma and sigma (automatic threshold)",
        _grid_table(cfg, results, "auto"),
        "## Sensitivity to gamma and sigma (eps = 0.1 on ||R_0 - R_i||_1)",
        _grid_table(cfg, results, "eps=0.1"),
        "## The ceiling set by the data (no detector involved)",
        "Expected accuracy / F1 of the rule 'flag every agent whose policy differs from the "
        f"policy of the normal mean (0.1, 0, 0.2, 1)', from {cfg.ceiling_samples} draws of each "
        "reward "
        "distribution (averaged over the four |M^c|); p = probability that a uniform "
        "(anomalous) reward yields that policy, q = the same for a normal reward. No detector "
        "that sees only policies can flag an anomaly whose policy is the normal one.",
        *eq["ceiling_md"],
        "## Ablation: what each of the solver's fixes buys",
        ablation_md,
        "## Solves",
        f"LP: {json.dumps(lp)}",
        *(
            f"{name} (time limit {cfg.milp_time_limit_s:g} s): {json.dumps(info)}"
            for name, info in milps.items()
        ),
        "'MILP' uses the detector's default slack_penalty (slack in units of beta, priced at "
        "100 times the cost of flagging); 'MILP, slack per absolute unit' uses the earlier "
        f"price, 1000 per absolute unit (slack_penalty = {milp_slack_penalty(cfg.lam):g} in "
        "today's units): explaining an anomalous agent by R_0 needs a margin slack of the "
        "order of beta, so at that price the exact MILP prefers paying slack to flagging.",
        "## Equivalence classes (Fig. 3; the paper reports 24 of 256)",
        rep.markdown_table(
            [
                "gamma",
                "grid: policy iteration",
                "grid: untied rewards only",
                "grid: every tied optimum",
                "grid rewards with ties",
                f"{cfg.grid_points}^4 uniform rewards",
            ],
            eq_rows,
        ),
    ]
    return "\n\n".join(parts) + "\n"
