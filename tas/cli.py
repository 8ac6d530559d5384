"""`tas`: the command line of the contract (``shared/CONTRACT.md`` section 2).

Each command lives with the package that owns it and registers itself through ``add_parser``;
those modules keep heavy imports (libsumo, highspy, FastAPI) inside their run functions so that
``tas --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    from experiments import cli as experiments_cli
    from service import cli as service_cli
    from sumo_scenarios import cli as sumo_cli
    from tas import detect as detect_cli
    from tas import importing as import_cli

    parser = argparse.ArgumentParser(
        prog="tas",
        description="traffic-anomaly-service: reward-based detection of anomalous drivers.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    service_cli.add_parser(sub)
    sumo_cli.add_parser(sub)
    detect_cli.add_parsers(sub)
    import_cli.add_parser(sub)
    experiments_cli.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
