"""``tas simulate``: the headless SUMO scenario (options as in ``shared/CONTRACT.md``)."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from sumo_scenarios.config import ANOMALY_PROFILES, ScenarioConfig


def add_parser(sub: Any) -> None:
    """Register ``simulate`` on the ``tas`` sub-parsers."""
    d = ScenarioConfig()
    p = sub.add_parser(
        "simulate",
        help="run the headless SUMO scenario (observations as JSONL, labels as JSON)",
        description="Runs the three-lane IDM/MOBIL ring-road scenario in a child process and "
        "writes one observation per vehicle per sample period.",
    )
    p.add_argument(
        "--seconds", type=float, default=d.seconds, help="recorded simulated seconds [s]"
    )
    p.add_argument("--seed", type=int, default=d.seed, help="random seed (same seed, same output)")
    p.add_argument("--anomaly-rate", type=float, default=d.anomaly_rate,
                   help="fraction of anomalous drivers in [0, 1]")  # fmt: skip
    p.add_argument("--anomaly-profile", choices=ANOMALY_PROFILES, default=d.anomaly_profile,
                   help="kind of anomalous drivers")  # fmt: skip
    p.add_argument("--out", metavar="FILE.jsonl", help="observations as JSON lines ('-': stdout)")
    p.add_argument("--labels", metavar="FILE.json", help="ground truth: agent_id -> anomalous")
    p.add_argument("--post", metavar="URL", help="stream batches to POST URL/v1/observations")
    p.add_argument("--token", help="bearer token for --post (default: env TAS_API_TOKEN)")
    p.add_argument("--vehicles", type=int, default=d.n_vehicles, help="vehicles on the ring")
    p.add_argument("--step-length", type=float, default=d.step_length_s, help="SUMO step [s]")
    p.add_argument("--sample-period", type=float, default=d.sample_period_s,
                   help="one observation per vehicle every this [s]")  # fmt: skip
    p.add_argument("--warmup", type=float, default=d.warmup_s, help="unrecorded warm-up [s]")
    p.add_argument("--batch-seconds", type=float, default=10.0,
                   help="simulated seconds per batch (queue and POST) [s]")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace) -> ScenarioConfig:
    return ScenarioConfig(
        seconds=args.seconds,
        seed=args.seed,
        anomaly_rate=args.anomaly_rate,
        anomaly_profile=args.anomaly_profile,
        n_vehicles=args.vehicles,
        step_length_s=args.step_length,
        sample_period_s=args.sample_period,
        lane_change_period_s=max(args.sample_period, args.step_length),
        warmup_s=args.warmup,
    )


def run(args: argparse.Namespace) -> int:
    """Run ``tas simulate``; returns the exit code."""
    try:
        config = _config(args)
    except ValueError as exc:
        print(f"tas simulate: {exc}", file=sys.stderr)
        return 2
    if not (args.out or args.post):
        print("tas simulate: give --out FILE.jsonl (or '-') and/or --post URL", file=sys.stderr)
        return 2
    from sumo_scenarios.post import ObservationPoster, PostError
    from sumo_scenarios.process import ScenarioCrashed
    from sumo_scenarios.run import simulate_to_files, stream, write_labels

    progress = not args.quiet and sys.stderr.isatty()
    poster = ObservationPoster(args.post, token=args.token) if args.post else None
    try:
        on_batch = poster.post if poster is not None else None
        if args.out:
            stats = simulate_to_files(
                config, args.out, args.labels, progress=progress, on_batch=on_batch,
                batch_seconds=args.batch_seconds,
            )  # fmt: skip
        else:
            if args.labels:
                write_labels(config, args.labels)
            assert on_batch is not None
            stats = stream(config, on_batch, batch_seconds=args.batch_seconds, progress=progress)
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ScenarioCrashed, PostError, OSError) as exc:
        print(f"tas simulate: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tas simulate: interrupted", file=sys.stderr)
        return 130
    finally:
        if poster is not None:
            poster.close()
    if not args.quiet and stats is not None:
        posted = f", {poster.accepted} accepted by {args.post}" if poster is not None else ""
        print(
            f"tas simulate: {stats.sim_seconds:g} s simulated in {stats.wall_seconds:.2f} s "
            f"({stats.speedup:.0f}x real time), {stats.vehicles_per_step:.1f} vehicles/step, "
            f"{stats.lane_changes_executed} lane changes "
            f"({stats.lane_changes_commanded} commanded), "
            f"{stats.collisions} collisions, {stats.teleports} teleports{posted}",
            file=sys.stderr,
        )
    return 0
