"""``flightsvc fuzz``: coverage-guided MAVLink fuzzing (atheris), the file-reader robustness sweep and
the live flood of hostile datagrams at a running service."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from flightsvc.cli._args import size_wh


def _cmd_fuzz_mavlink(args: argparse.Namespace) -> int:
    from flightsvc.lab.fuzz.campaign import CAMPAIGN_TARGETS, campaign_table, replay, run_campaign

    targets = CAMPAIGN_TARGETS if args.target == "all" else (args.target,)
    if args.replay is not None:
        if len(targets) != 1:
            raise SystemExit("--replay FILE needs --target NAME")
        replay(targets[0], Path(args.replay))
        print(f"{args.replay}: no invariant broken, no exception")
        return 0
    out = Path(args.out)
    results = run_campaign(out, seconds=args.seconds, targets=targets, seed=args.seed,
                           niceness=args.nice)
    print(campaign_table(results))
    for r in results:
        for path, error in zip(r.crashes, r.errors or ("?",) * len(r.crashes), strict=False):
            print(f"crash in {r.target}: {error} -> {path}")
    print(f"corpora, crashes, logs and summary.json in {out}")
    return 1 if any(r.crashes for r in results) else 0


def _cmd_fuzz_files(args: argparse.Namespace) -> int:
    from flightsvc.lab.fuzz.files import READERS, outcome_table, sweep

    names = tuple(READERS) if args.reader == "all" else (args.reader,)
    if not set(names) <= set(READERS):
        raise SystemExit(f"unknown reader {args.reader!r} (known: {', '.join(READERS)})")
    report = sweep(Path(args.work), readers=names, seed=args.seed, variants=args.variants,
                   timeout_s=args.timeout)
    print(outcome_table(report))
    for line in report.problems():
        print(line)
    return 1 if report.problems() else 0


def _cmd_fuzz_live(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.lab.fuzz.live import LiveFuzzConfig, LiveFuzzError, run_live_fuzz

    width, height = args.size
    try:
        cfg = LiveFuzzConfig(
            datagrams=args.datagrams, rate_hz=args.rate, seconds=args.seconds, phase_s=args.phase,
            seed=args.seed, flood_nice=args.nice, width=width, height=height, fps=args.fps,
            events=args.events, tracker=args.tracker, flavour=args.flavour, allow_list=args.allow_list,
            log=Path(args.log) if args.log else None)
    except ValueError as exc:
        raise SystemExit(f"fuzz live: {exc}") from None
    mock_log = logging.getLogger("sim.mock_autopilot")
    level = mock_log.level
    if not args.verbose:  # the mock's gimbal manager logs every change of control the flood causes
        mock_log.setLevel(logging.WARNING)
    try:
        report = asyncio.run(run_live_fuzz(cfg, progress=print))
    except LiveFuzzError as exc:
        raise SystemExit(f"fuzz live: {exc}") from None
    finally:
        mock_log.setLevel(level)
    print("\n".join(report.lines()))
    if args.json:
        report.write_json(Path(args.json))
        print(f"report in {args.json}")
    return 0 if report.ok else 1


def add_parser(sub: Any) -> None:
    """Adds the ``fuzz`` command group to the top-level subparsers."""
    fuzz = sub.add_parser("fuzz", help="fuzz the MAVLink code (atheris), the file readers and a live service")
    fsub = fuzz.add_subparsers(dest="fuzz_command", required=True, metavar="WHAT")
    mav = fsub.add_parser("mavlink", help="atheris campaign on the codec, camera and gimbal harnesses")
    mav.add_argument("--seconds", type=float, default=600.0, help="total time, shared by the targets")
    mav.add_argument("--target", choices=["all", "codec", "camera", "gimbal", "mixed"], default="all")
    mav.add_argument("--out", default="fuzz_out", help="corpora, crash files, logs, summary.json")
    mav.add_argument("--seed", type=int, default=1, help="libFuzzer -seed")
    mav.add_argument("--nice", type=int, default=15, help="niceness of the fuzzer processes")
    mav.add_argument("--replay", metavar="FILE", help="run one input (a crash file) and exit")
    mav.set_defaults(func=_cmd_fuzz_mavlink)
    files = fsub.add_parser("files", help="truncated, bit-flipped and wrong-typed inputs per file reader")
    files.add_argument("--reader", default="all", help="one reader name (e.g. 'tlog', 'AEDAT4'), or all")
    files.add_argument("--variants", type=int, default=64, help="bit-flipped and cut variants per file")
    files.add_argument("--seed", type=int, default=0)
    files.add_argument("--timeout", type=float, default=10.0, help="seconds one read may take")
    files.add_argument("--work", default="fuzz_files", help="directory for the generated inputs")
    files.set_defaults(func=_cmd_fuzz_files)
    live = fsub.add_parser("live", help="hostile datagrams at a running service while a GCS tracks "
                                        "a target: crashes, exceptions, status rate and ACK latency")
    live.add_argument("--datagrams", type=int, default=100_000, help="hostile datagrams to send")
    live.add_argument("--rate", type=float, default=4_000.0, help="datagrams per second")
    live.add_argument("--seconds", type=float, default=120.0, help="cap on the flood's duration")
    live.add_argument("--phase", type=float, default=10.0, help="seconds measured before and after")
    live.add_argument("--seed", type=int, default=0, help="seed of the hostile datagrams")
    live.add_argument("--nice", type=int, default=10, help="niceness of the flooder process")
    live.add_argument("--size", type=size_wh, default=(320, 240), metavar="WxH",
                      help="synthetic camera image size (default 320x240)")
    live.add_argument("--fps", type=float, default=15.0, help="synthetic camera frame rate")
    live.add_argument("--events", action="store_true", help="also simulate the event camera")
    live.add_argument("--tracker", default="fusion", help="the service's tracker")
    live.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot",
                      help="the mock autopilot's flavour")
    live.add_argument("--allow-list", action="store_true",
                      help="run the service with --allow-sysid of the GCS (hostile commands refused)")
    live.add_argument("--log", metavar="FILE", help="keep the service's log there")
    live.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    live.set_defaults(func=_cmd_fuzz_live)
