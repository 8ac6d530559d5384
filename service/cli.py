"""`tas serve`: the HTTP service, by default with the embedded SUMO scenario streaming into it."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "serve",
        help="run the HTTP service (embedded SUMO scenario unless --no-scenario)",
        description=(
            "Run the HTTP API (shared/CONTRACT.md section 3). Settings come from TAS_* environment "
            "variables (docs/service.md); the options below override them."
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument(
        "--no-scenario", action="store_true", help="no embedded scenario: external ingest only"
    )
    p.add_argument(
        "--no-persist",
        action="store_true",
        help="keep observations in memory only (no database; a throwaway run)",
    )
    p.add_argument(
        "--data-dir", default=None, help="directory of the observation database (TAS_DATA_DIR)"
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the embedded scenario")
    p.add_argument(
        "--speedup",
        type=float,
        default=None,
        help="simulated seconds per wall second of the embedded scenario (0: unpaced)",
    )
    p.add_argument(
        "--sumocfg",
        default=None,
        metavar="FILE",
        help="run this SUMO configuration instead of the ring (TAS_SCENARIO__SUMOCFG)",
    )
    p.add_argument(
        "--anomalous-vtype",
        default=None,
        metavar="PATTERN",
        help="with --sumocfg: vType ids (glob) of the anomalous vehicles, the labels of "
        "/v1/scenario (TAS_SCENARIO__ANOMALOUS_VTYPE)",
    )
    p.add_argument(
        "--window", type=float, default=None, help="window length [s of simulation time]"
    )
    p.add_argument("--period", type=float, default=None, help="seconds between background solves")
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default=None)
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="solve the decomposition's subproblems on a Ray cluster (TAS_SOLVER__RAY_ADDRESS): "
        "local (an instance owned by the service), auto (the one `ray start` made here) or "
        "host:port; needs the ray extra",
    )
    p.set_defaults(func=run)


def _settings(args: argparse.Namespace) -> Any:
    """The environment's settings with the command line's overrides (validated again)."""
    from service.settings import Settings

    base = Settings()
    data = base.model_dump()
    data["api_token"] = base.api_token
    if args.no_scenario:
        data["scenario"]["enabled"] = False
    if args.no_persist:
        data["persist"] = False
    if args.data_dir is not None:
        data["data_dir"] = args.data_dir
    if args.seed is not None:
        data["scenario"]["seed"] = args.seed
    if args.speedup is not None:
        data["scenario"]["speedup"] = args.speedup
    if args.sumocfg is not None:
        data["scenario"]["sumocfg"] = args.sumocfg
    if args.anomalous_vtype is not None:
        data["scenario"]["anomalous_vtype"] = args.anomalous_vtype
    if args.window is not None:
        data["window"]["length_s"] = args.window
    if args.period is not None:
        data["solver"]["period_s"] = args.period
    if args.log_level is not None:
        data["log_level"] = args.log_level
    if args.ray is not None:
        data["solver"]["ray_address"] = args.ray
    return Settings.model_validate(data)


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    from pydantic import ValidationError

    from service.settings import describe

    try:
        settings = _settings(args)
    except ValidationError as e:  # before uvicorn: nothing has started yet
        lines = "".join(f"\n  {line}" for line in describe(e))
        print(f"tas serve: invalid settings:{lines}", file=sys.stderr)
        return 2
    if settings.solver.dwelling_model is not None:  # fail here, not in the app's startup
        from service.solving.solve import reference_dwelling

        states = tuple(settings.window.discretization().state_labels())
        try:
            reference_dwelling(settings.solver.dwelling_model, states)
        except ValueError as e:
            print(f"tas serve: {e}", file=sys.stderr)
            return 2
    if settings.solver.ray_address is not None:  # an unusable cluster stops here, naming it
        problem = _cluster_problem(settings.solver.ray_address)
        if problem is not None:
            print(f"tas serve: {problem}", file=sys.stderr)
            return 2
    if settings.persist:  # a data dir that cannot hold the database stops here, naming it
        from service.ingest.persist import PersistError, open_log

        try:
            open_log(settings.data_dir).close()
        except PersistError as e:
            print(f"tas serve: {e}", file=sys.stderr)
            return 2
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    import uvicorn  # only now: invalid settings exit without importing the app

    from service.api.app import create_app

    _tune_gc()
    # uvicorn turns SIGINT/SIGTERM into a graceful shutdown: the lifespan's finally stops the
    # feeder (terminating the SUMO child) and the worker.
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level=settings.log_level)
    return 0


def _cluster_problem(address: str) -> str | None:
    """Why the Ray cluster at ``address`` cannot be used, or None. Ray is not installed, or
    (not for ``local``, which starts its own) the cluster does not answer a join made in a
    short-lived subprocess: the API process never imports Ray; the fit process joins."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("ray") is None:
        return f"--ray {address}: Ray is not installed (pip install -e '.[ray]')"
    if address == "local":
        return None
    code = (
        "import sys\nfrom service.solving.cluster import ClusterError, join\n"
        "try:\n    join(sys.argv[1])\nexcept ClusterError as e:\n    print(e)\n    sys.exit(2)"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, address], capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        return f"the Ray cluster at {address!r} did not answer within 120 s"
    if out.returncode == 0:
        return None
    lines = (out.stdout or out.stderr).strip().splitlines()
    return lines[-1] if lines else f"the Ray cluster at {address!r} cannot be reached"


def _tune_gc() -> None:
    """Ingest allocates a dict and an Observation per sample; with the default thresholds the
    collector rescans the whole heap (numpy, scipy, FastAPI, the window) many times per batch.
    Freezing what is loaded at start and collecting the young generation every 50,000
    allocations instead of 700 raised POST /v1/observations (batches of 5000, persistence on)
    by 5-50 % and cut the slowest batch from about 300 ms to 130-200 ms
    (benchmarks/bench_ingest.py, docs/service.md "Measured")."""
    import gc

    gc.freeze()
    gc.set_threshold(50_000, 20, 10)
