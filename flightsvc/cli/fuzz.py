"""``flightsvc fuzz``: coverage-guided MAVLink fuzzing (atheris) and the file-reader robustness sweep."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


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


def add_parser(sub: Any) -> None:
    """Adds the ``fuzz`` command group to the top-level subparsers."""
    fuzz = sub.add_parser("fuzz", help="fuzz the MAVLink code (atheris) and the file readers")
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
