"""``flightsvc config show``: the effective configuration."""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Any

from flightsvc.cli.run import add_run_options, run_config

if TYPE_CHECKING:
    pass

log = logging.getLogger("flightsvc")


def _cmd_config_show(args: argparse.Namespace) -> int:
    from flightsvc.config import dump_toml

    print(dump_toml(run_config(args)), end="")
    return 0


def add_parser(sub: Any) -> None:
    """Adds the ``config`` command group to the top-level subparsers."""
    config = sub.add_parser("config", help="configuration")
    config_sub = config.add_subparsers(dest="config_command", required=True, metavar="CONFIG")
    show = config_sub.add_parser("show", help="print the effective config (file + flags) as TOML")
    add_run_options(show)
    show.set_defaults(func=_cmd_config_show)
