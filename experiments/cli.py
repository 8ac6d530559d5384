"""`tas reproduce case-a|case-b`: reproductions of the paper's case studies."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sumo_scenarios.config import ANOMALY_PROFILES


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "reproduce",
        help="reproduce the paper's case studies (tables, results.json, figures)",
        description="Reproduce the paper's case study A (known MDP) or B (SUMO highway).",
    )
    p.add_argument(
        "case",
        choices=["case-a", "case-b", "families"],
        help="which case study, or the detection benchmark over traffic families",
    )
    p.add_argument(
        "--runs",
        type=int,
        default=None,
        help="randomised runs per setting (default: the paper's 10)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    p.add_argument("--out", default=None, help="output directory (default: out/<case>)")
    p.add_argument("--quick", action="store_true", help="a reduced run that takes a few minutes")
    p.add_argument(
        "--anomaly-profile",
        choices=[*ANOMALY_PROFILES, "all"],
        default="all",
        help="case-b only: which anomalous drivers to simulate (default: cautious and aggressive)",
    )
    p.add_argument("--jobs", type=int, default=None, help="parallel processes (default: all cores)")
    p.add_argument(
        "--only",
        default=None,
        metavar="TEXT[,TEXT...]",
        help="case-b only: score only the ladder rungs whose name contains one of these texts "
        "(the default rung and the baselines always run), e.g. --only 'dwell' for a faster "
        "replication on another seed",
    )
    p.add_argument(
        "--sources",
        default=None,
        metavar="NAME[,NAME...]",
        help="families only: the traffic sources to run (ring, open-road, highway-env; "
        "default: all)",
    )
    p.add_argument(
        "--recordings",
        default=None,
        metavar="DIR",
        help="families only: keep each cell's recording in DIR and read it from there when "
        "it is kept (a detector variant added later then costs its solves, not the "
        "simulations; about 1.3 MB per cell, 280 MB for a full run). A kept recording is "
        "reused as it is: after a change to a simulator or to experiments.families.data, "
        "give a new DIR",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="families only: run the cells as tasks on a Ray cluster (local, auto or "
        "host:port; needs the ray extra); each cell is retried, then reported if it fails",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if args.ray is not None and args.case != "families":
        # case A's and B's programs are far below the decomposition's 100 blocks
        print(f"tas reproduce {args.case}: --ray runs the families benchmark only", file=sys.stderr)
        return 2
    if args.case == "case-a":
        from experiments.case_a import reproduce

        return reproduce.main(args)
    if args.case == "families":
        from experiments.families import benchmark

        return benchmark.main(args)
    from experiments.case_b import reproduce as case_b

    return case_b.main(args)
