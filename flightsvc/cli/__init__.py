"""The ``flightsvc`` command line: one module per command group (parse, then call).

Subcommands import their heavy dependencies lazily."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence as SequenceABC

from flightsvc.cli import bench, config, demo, evaluate, fuzz, mock, run, sim, train
from flightsvc.cli._logging import setup_logging
from flightsvc.errors import FlightsvcError

log = logging.getLogger("flightsvc")

__all__ = ["main"]

def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightsvc",
        description="Flight-side event+frame tracking service for drones (MAVLink camera component).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--log-json", action="store_true", help="logs as JSON lines")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    for group in (demo, run, config, mock, evaluate, bench, train, sim, fuzz):
        group.add_parser(sub)
    return parser


def main(argv: SequenceABC[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    setup_logging(logging.DEBUG if args.verbose else logging.INFO, args.log_json)
    try:
        return int(args.func(args))
    except FlightsvcError as exc:
        log.error("%s", exc)  # noqa: TRY400 - expected user-facing error, no traceback
        return 2
    except KeyboardInterrupt:
        return 130
