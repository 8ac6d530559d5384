"""``tas simulate``: the headless SUMO scenario (options as in ``shared/CONTRACT.md``)."""

from __future__ import annotations

import argparse
import functools
import os
import sys
from typing import Any

from sumo_scenarios.config import ANOMALY_PROFILES, ScenarioConfig
from sumo_scenarios.sumocfg import SumocfgConfig


def add_parser(sub: Any) -> None:
    """Register ``simulate`` on the ``tas`` sub-parsers."""
    d = ScenarioConfig()
    p = sub.add_parser(
        "simulate",
        help="run the headless SUMO scenario (observations as JSONL, labels as JSON)",
        description="Runs the three-lane IDM/MOBIL ring-road scenario, or a SUMO configuration "
        "of your own (--sumocfg), in a child process and writes one observation per vehicle "
        "per sample period.",
    )
    p.add_argument(
        "--sumocfg",
        metavar="FILE",
        help="run this SUMO configuration (.sumocfg) instead of the ring",
    )
    p.add_argument(
        "--anomalous-vtype",
        metavar="PATTERN",
        help="with --sumocfg: vehicles whose vType id matches this glob (e.g. "
        "'aggr*') are the anomalous ones of --labels",
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=None,
        help=f"recorded simulated seconds [s] (ring: {d.seconds:g}; --sumocfg: until "
        "the configuration ends)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help=f"random seed, same seed same output (ring: {d.seed}; --sumocfg: the "
        "configuration's own)",
    )
    p.add_argument(
        "--anomaly-rate",
        type=float,
        default=None,
        help=f"ring: fraction of anomalous drivers in [0, 1] ({d.anomaly_rate:g})",
    )
    p.add_argument(
        "--anomaly-profile",
        choices=ANOMALY_PROFILES,
        default=None,
        help=f"ring: kind of anomalous drivers ({d.anomaly_profile})",
    )
    p.add_argument("--out", metavar="FILE.jsonl", help="observations as JSON lines ('-': stdout)")
    p.add_argument("--labels", metavar="FILE.json", help="ground truth: agent_id -> anomalous")
    p.add_argument("--post", metavar="URL", help="stream batches to POST URL/v1/observations")
    p.add_argument("--token", help="bearer token for --post (default: env TAS_API_TOKEN)")
    p.add_argument(
        "--source",
        metavar="NAME",
        help="--post as producer NAME (default: sim-<8 random hex digits>, a new producer on "
        "every run); the same NAME again starts its next run",
    )
    p.add_argument(
        "--vehicles", type=int, default=None, help=f"ring: vehicles on the ring ({d.n_vehicles})"
    )
    p.add_argument(
        "--step-length",
        type=float,
        default=None,
        help=f"SUMO step [s] (ring: {d.step_length_s:g}; --sumocfg: the configuration's)",
    )
    p.add_argument(
        "--sample-period",
        type=float,
        default=None,
        help=f"one observation per vehicle every this [s] ({d.sample_period_s:g})",
    )
    p.add_argument(
        "--warmup",
        type=float,
        default=None,
        help=f"unrecorded warm-up [s] (ring: {d.warmup_s:g}; --sumocfg: 0)",
    )
    p.add_argument(
        "--batch-seconds",
        type=float,
        default=10.0,
        help="simulated seconds per batch (queue and POST) [s]",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=run)


_RING_ONLY = ("anomaly_rate", "anomaly_profile", "vehicles")


def _given(args: argparse.Namespace, **names: str) -> dict[str, Any]:
    """The options given on the command line, under the config's field names."""
    return {
        field: getattr(args, opt) for field, opt in names.items() if getattr(args, opt) is not None
    }


def _config(args: argparse.Namespace) -> ScenarioConfig | SumocfgConfig:
    common = _given(
        args,
        seconds="seconds",
        seed="seed",
        sample_period_s="sample_period",
        warmup_s="warmup",
        step_length_s="step_length",
    )
    if args.sumocfg is not None:
        ring_only = [f"--{o.replace('_', '-')}" for o in _RING_ONLY if getattr(args, o) is not None]
        if ring_only:
            raise ValueError(f"{', '.join(ring_only)}: options of the ring, not of --sumocfg")
        return SumocfgConfig(sumocfg=args.sumocfg, anomalous_vtype=args.anomalous_vtype, **common)
    if args.anomalous_vtype is not None:
        raise ValueError("--anomalous-vtype needs --sumocfg (the ring labels its own drivers)")
    ring = _given(
        args, anomaly_rate="anomaly_rate", anomaly_profile="anomaly_profile", n_vehicles="vehicles"
    )
    period = common.get("sample_period_s", ScenarioConfig.sample_period_s)
    step = common.get("step_length_s", ScenarioConfig.step_length_s)
    return ScenarioConfig(**common, **ring, lane_change_period_s=max(period, step))


def run(args: argparse.Namespace) -> int:
    """Run ``tas simulate``; returns the exit code."""
    try:
        config = _config(args)
    except ValueError as exc:
        print(f"tas simulate: {exc}", file=sys.stderr)
        return 2
    if args.labels and isinstance(config, SumocfgConfig) and config.anomalous_vtype is None:
        print(
            "tas simulate: --labels with --sumocfg needs --anomalous-vtype PATTERN", file=sys.stderr
        )
        return 2
    if not (args.out or args.post):
        print("tas simulate: give --out FILE.jsonl (or '-') and/or --post URL", file=sys.stderr)
        return 2
    try:
        source = _source(args.source, "sim")
    except ValueError as exc:
        print(f"tas simulate: --source: {exc}", file=sys.stderr)
        return 2
    from sumo_scenarios.process import ScenarioCrashed
    from sumo_scenarios.run import simulate_to_files, stream, write_labels
    from traffic_anomaly.client import Client, token_from_env
    from traffic_anomaly.errors import ServiceError

    progress = not args.quiet and sys.stderr.isatty()
    # the one path to the service: traffic_anomaly's client (batches, retries, 413 splits)
    client = Client(args.post, token_from_env(args.token)) if args.post else None
    try:
        on_batch = (
            functools.partial(client.post_observations, source=source)
            if client is not None
            else None
        )
        if args.out:
            stats = simulate_to_files(
                config,
                args.out,
                args.labels,
                progress=progress,
                on_batch=on_batch,
                batch_seconds=args.batch_seconds,
            )
        else:
            assert on_batch is not None
            labels: dict[str, bool] = {}
            stats = stream(
                config, on_batch, batch_seconds=args.batch_seconds, progress=progress, labels=labels
            )
            if args.labels:
                write_labels(labels, args.labels)
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except ServiceError as exc:
        print(f"tas simulate: {args.post}: {exc}", file=sys.stderr)
        return 1
    except (ScenarioCrashed, OSError) as exc:
        print(f"tas simulate: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tas simulate: interrupted", file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    if not args.quiet and stats is not None:
        posted = (
            f", {client.accepted} accepted by {args.post} from source {source}"
            if client is not None
            else ""
        )
        print(
            f"tas simulate: {stats.sim_seconds:g} s simulated in {stats.wall_seconds:.2f} s "
            f"({stats.speedup:.0f}x real time), {stats.vehicles_per_step:.1f} vehicles/step, "
            f"{stats.lane_changes_executed} lane changes "
            f"({_decided_by(config, stats.lane_changes_commanded)}), "
            f"{stats.collisions} collisions, {stats.teleports} teleports{posted}",
            file=sys.stderr,
        )
    return 0


def _source(given: str | None, prefix: str) -> str:
    """The producer name ``--source`` gives, or a fresh one (``prefix-`` and random hex)."""
    from observations.source import check_source_name, fresh_source

    return fresh_source(prefix) if given is None else check_source_name(given)


def _decided_by(config: ScenarioConfig | SumocfgConfig, commanded: int) -> str:
    if isinstance(config, SumocfgConfig):
        return "SUMO's own, counted between samples on the same edge"
    return f"{commanded} commanded"
