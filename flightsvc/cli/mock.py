"""``flightsvc mock-autopilot``: the SITL-free vehicle, gimbal and GCS."""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    pass

log = logging.getLogger("flightsvc")


def _cmd_mock_autopilot(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
    from sim.mock_autopilot import Flavour, run_mock_autopilot

    cfg = closed_loop_mock_config(closed_loop_spec(seed=args.seed), Flavour.parse(args.flavour),
                                  gcs=args.gcs)
    if args.sysid is not None:
        cfg = dataclasses.replace(cfg, system_id=args.sysid)
    from flightsvc.errors import ConfigError
    from sim.mock_autopilot import parse_mock_link

    try:
        parse_mock_link(args.link)
    except ValueError as exc:
        raise ConfigError("link", str(exc)) from None
    log.info("mock autopilot (%s) on %s", args.flavour, args.link)
    mock = asyncio.run(run_mock_autopilot(cfg, args.link, duration_s=args.duration))
    counts = mock.recorder.counts()
    print("messages seen/sent: " + ", ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    return 0


def add_parser(sub: Any) -> None:
    """Adds the ``mock`` command group to the top-level subparsers."""
    mock = sub.add_parser("mock-autopilot",
                          help="SITL-free mock autopilot: vehicle, gimbal manager + device, optional GCS")
    mock.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot")
    mock.add_argument("--link", default="udpin://127.0.0.1:14550",
                      help="udpin://127.0.0.1:P (listen) or udpout://127.0.0.1:P (send first)")
    mock.add_argument("--gcs", action="store_true", help="also play a QGroundControl-like GCS")
    mock.add_argument("--sysid", type=int, help="autopilot system id (default 1)")
    mock.add_argument("--seed", type=int, default=7, help="closed-loop scene seed (vehicle placement)")
    mock.add_argument("--duration", type=float, help="stop after this many seconds")
    mock.set_defaults(func=_cmd_mock_autopilot)
