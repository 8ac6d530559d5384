"""`tas import FORMAT PATH`: a recording (SUMO FCD, highD, NGSIM) to contract observations.

``-o FILE.jsonl`` writes them ('-': stdout), ``--labels FILE.json`` the recording's labels
(agent_id -> anomalous) where it has some, ``--post URL`` replays them into a running service in
batches of recorded time, at ``--pace`` times real time (default: as fast as the service takes
them), as producer ``--source NAME`` (default: a new name on every run). A bad row stops the
import with its file and line; every observation converted before it is written (and posted)
first.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from observations.formats import RECORDED_FORMATS, ImportOptions
from observations.jsonl import json_line
from observations.record import Observation
from observations.source import check_source_name, fresh_source


def add_recording_options(p: argparse.ArgumentParser) -> None:
    """The importers' options, shared by `tas import` and `tas detect --format`."""
    g = p.add_argument_group("recorded formats (docs/import.md)")
    g.add_argument(
        "--length",
        type=float,
        default=None,
        metavar="M",
        help="fcd: vehicle length [m] where no --vtypes entry gives one (default 5)",
    )
    g.add_argument(
        "--vtypes",
        default=None,
        metavar="FILE.rou.xml",
        help="fcd: route or additional file whose <vType length> give the lengths",
    )
    g.add_argument(
        "--anomalous-vtype",
        default=None,
        metavar="PATTERN",
        help="fcd: vehicles whose type matches this glob are labelled anomalous",
    )
    g.add_argument(
        "--lanes",
        type=int,
        default=None,
        metavar="N",
        help="ngsim: lanes of the section, Lane_ID 1..N (default: the largest)",
    )


def import_options(args: argparse.Namespace) -> ImportOptions:
    kw: dict[str, Any] = {
        "vtypes": args.vtypes,
        "anomalous_vtype": args.anomalous_vtype,
        "lanes": args.lanes,
    }
    if args.length is not None:
        kw["length_m"] = args.length
    return ImportOptions(**kw)


def read_labels(path: str) -> dict[str, bool]:
    """A labels file: a JSON object agent_id -> true when anomalous."""
    with open(path, encoding="utf-8") as fh:
        try:
            data = json.load(fh)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}:{e.lineno}: invalid JSON ({e.msg})") from None
    if not isinstance(data, dict) or not all(isinstance(v, bool) for v in data.values()):
        raise ValueError(f"{path}: expected a JSON object agent_id -> true/false")
    return {str(k): v for k, v in data.items()}


def add_parser(sub: Any) -> None:
    """Register `tas import`."""
    p: argparse.ArgumentParser = sub.add_parser(
        "import",
        help="convert a recording (SUMO FCD, highD, NGSIM) to observations",
        description="Convert a recording to the contract's observations: a .jsonl file and/or "
        "a replay into a running service.",
    )
    p.add_argument(
        "format",
        choices=RECORDED_FORMATS,
        metavar="FORMAT",
        help="fcd (SUMO --fcd-output), highd (XX_tracks.csv or its directory), "
        "ngsim (US-101 / I-80 trajectories)",
    )
    p.add_argument("path", metavar="PATH", help="the recording")
    p.add_argument("-o", "--out", metavar="FILE.jsonl", help="observations ('-': stdout)")
    p.add_argument("--labels", metavar="FILE.json", help="labels: agent_id -> anomalous")
    p.add_argument("--post", metavar="URL", help="replay into POST URL/v1/observations")
    p.add_argument("--token", help="bearer token for --post (default: env TAS_API_TOKEN)")
    p.add_argument(
        "--source",
        metavar="NAME",
        help="--post as producer NAME (default: FORMAT-<8 random hex digits>, a new producer "
        "on every run); the same NAME again starts its next run",
    )
    p.add_argument(
        "--pace",
        type=float,
        default=None,
        metavar="X",
        help="--post at X times real time (default: as fast as the service takes)",
    )
    p.add_argument(
        "--batch-seconds",
        type=float,
        default=1.0,
        metavar="S",
        help="recorded seconds per posted batch [s]",
    )
    p.add_argument("--quiet", action="store_true", help="no summary on stderr")
    add_recording_options(p)
    p.set_defaults(func=run)


def _fail(msg: str, code: int = 2) -> int:
    print(f"tas import: error: {msg}", file=sys.stderr)
    return code


def _written(
    obs: Iterator[Observation], out: IO[str] | None, count: list[int]
) -> Iterator[Observation]:
    for o in obs:
        if out is not None:
            out.write(json_line(o) + "\n")
        count[0] += 1
        yield o


def _pump(
    args: argparse.Namespace, obs: Iterator[Observation], out: IO[str] | None, count: list[int]
) -> int:
    """Write and post everything; returns the number the service accepted (0 without --post)."""
    stream = _written(obs, out, count)
    if args.post is None:
        for _ in stream:
            pass
        return 0
    from observations.replay import paced_batches
    from traffic_anomaly.client import Client, token_from_env

    # the one path to the service: traffic_anomaly's client (batches, retries, 413 splits)
    with Client(args.post, token_from_env(args.token)) as client:
        for batch in paced_batches(stream, batch_seconds=args.batch_seconds, pace=args.pace):
            client.post_observations(batch, source=args.source)
        return client.accepted


def run(args: argparse.Namespace) -> int:
    """Run `tas import`; returns the exit code."""
    from observations.formats import read_recording
    from observations.recorded import RecordingError
    from traffic_anomaly.errors import ServiceError

    if not (args.out or args.post):
        return _fail("give -o FILE.jsonl (or '-') and/or --post URL")
    if args.pace is not None and not args.pace > 0:
        return _fail(f"--pace must be > 0, got {args.pace:g}")
    if args.post:
        try:
            args.source = (
                fresh_source(args.format) if args.source is None else check_source_name(args.source)
            )
        except ValueError as e:
            return _fail(f"--source: {e}")
    t0 = time.perf_counter()
    labels: dict[str, bool] = {}
    count = [0]
    to_stdout = args.out == "-"
    try:
        obs = read_recording(args.format, args.path, import_options(args), labels)
        with _output(args.out) as out:
            accepted = _pump(args, obs, out, count)
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except FileNotFoundError as e:
        return _fail(f"{e.filename}: {e.strerror}")
    except (RecordingError, ServiceError, ValueError, OSError) as e:
        where = "on stdout" if to_stdout else f"in {args.out}"
        kept = f"; the {count[0]} observations before it are {where}" if args.out else ""
        _write_labels(args, labels)
        what = f"{args.post}: {e}" if isinstance(e, ServiceError) else str(e)
        return _fail(f"{what}{kept}", 1)
    _write_labels(args, labels)
    if not args.quiet:
        agents = len(labels) if labels else None
        posted = f", {accepted} accepted by {args.post} from source {args.source}"
        posted = posted if args.post else ""
        where = f" to {args.out}" if args.out and not to_stdout else ""
        who = f" ({agents} labelled agents)" if agents else ""
        print(
            f"tas import: {count[0]} observations{who} written{where}{posted} "
            f"in {time.perf_counter() - t0:.1f} s",
            file=sys.stderr,
        )
    return 0


def _output(path: str | None) -> contextlib.AbstractContextManager[IO[str] | None]:
    """The output file: none (``--post`` only), stdout ('-') or a file to write."""
    if path is None or path == "-":
        return contextlib.nullcontext(None if path is None else sys.stdout)
    return open(path, "w", encoding="utf-8")


def _write_labels(args: argparse.Namespace, labels: dict[str, bool]) -> None:
    if args.labels is None:
        return
    if not labels:
        print(
            f"tas import: {args.path} carries no labels; {args.labels} not written", file=sys.stderr
        )
        return
    Path(args.labels).write_text(json.dumps(labels, indent=1) + "\n", encoding="utf-8")
