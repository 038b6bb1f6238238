"""``flightsvc sim``: render suites, record a synthetic flight, preview a sequence."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import size_wh

if TYPE_CHECKING:
    pass

log = logging.getLogger("flightsvc")


def _cmd_sim_export(args: argparse.Namespace) -> int:
    from flightsvc.lab.simexport import export_suite

    t0 = time.perf_counter()
    stats = export_suite(args.suite, Path(args.out_dir), workers=args.workers,
                         progress=not args.quiet, well_exposed=args.well_exposed)
    elapsed = time.perf_counter() - t0
    total_events = sum(s.events for s in stats)
    for s in stats:
        print(f"  {s.name:<32} {s.frames:5d} frames {s.events:10,d} events  {s.seconds:6.1f} s")
    print(f"suite {args.suite}: {len(stats)} sequences, {total_events:,} events, "
          f"{elapsed:.1f} s → {args.out_dir}")
    return 0


def _cmd_sim_record(args: argparse.Namespace) -> int:
    from flightsvc.lab.simexport import record_synthetic_flight

    w, h = args.size
    stat = record_synthetic_flight(Path(args.out_dir), width=w, height=h, fps=args.fps,
                                   duration_s=args.duration, events=args.events, seed=args.seed,
                                   esim_substeps=args.esim_substeps, progress=not args.quiet)
    print(f"recorded {stat.frames} frames ({w}x{h} @ {args.fps:g} fps, target in view on "
          f"{stat.visible_frames}), {stat.events:,} events in {stat.seconds:.1f} s → {stat.path}")
    return 0


def _cmd_sim_preview(args: argparse.Namespace) -> int:
    from flightsvc.io.sequence import open_sequence
    from flightsvc.lab.viz import write_contact_sheet

    seq = open_sequence(args.seq_dir)
    out = Path(args.out) if args.out else Path(args.seq_dir) / "preview.png"
    write_contact_sheet(seq, out, columns=args.columns)
    print(f"preview → {out}")
    return 0


SUITE_NAMES = ("smoke", "hdr-dev", "hdr-val", "hdr-check", "hdr-shift", "hdr-train", "longterm-dev",
               "longterm-check")
"""The named suites, for the help text (``sim.suite_names()`` is the source; a test keeps them equal;
importing ``sim`` here would slow every command's start)."""


def _suite(name: str) -> str:
    from sim import suite_names

    if name not in suite_names():
        raise argparse.ArgumentTypeError(f"no suite {name!r}; the suites are {', '.join(suite_names())}")
    return name


def add_parser(sub: Any) -> None:
    """Adds the ``sim`` command group to the top-level subparsers."""
    sim = sub.add_parser("sim", help="synthetic drone scenes")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    exp = sim_sub.add_parser("export", help="render a named suite to canonical sequence dirs")
    exp.add_argument("--suite", required=True, type=_suite, help=f"suite name: {', '.join(SUITE_NAMES)}")
    exp.add_argument("out_dir", metavar="OUT_DIR")
    exp.add_argument("--workers", type=int, default=2, help="parallel render processes (default 2)")
    exp.add_argument("--well-exposed", dest="well_exposed", action="store_true",
                     help="write the noise-free well-exposed rendering as the frames (same events and "
                          "truth): the upper bound of any exposure repair")
    exp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    exp.set_defaults(func=_cmd_sim_export)
    rec = sim_sub.add_parser(
        "record", help="render a synthetic flight (the closed-loop scene, the gimbal following the "
                       "target) with every frame, not in real time, as a recording for replays "
                       "and `bench service --source replay`")
    rec.add_argument("out_dir", metavar="OUT_DIR", help="recording directory (must not hold one)")
    rec.add_argument("--size", type=size_wh, default=(640, 480), metavar="WxH",
                     help="frame size (default 640x480)")
    rec.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    rec.add_argument("--duration", type=float, default=28.0,
                     help="flight seconds (default 28: a 20 s bench window and its lead-in)")
    rec.add_argument("--events", action=argparse.BooleanOptionalAction, default=True,
                     help="simulate the event camera too (default: on)")
    rec.add_argument("--seed", type=int, default=7, help="closed-loop scene seed (default 7)")
    rec.add_argument("--esim-substeps", dest="esim_substeps", type=int,
                     help="event simulator sub-steps per frame (default: the live camera's, "
                          "ceil(120 / fps))")
    rec.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    rec.set_defaults(func=_cmd_sim_record)
    prev = sim_sub.add_parser("preview", help="contact-sheet PNG of a sequence (frames, events, GT)")
    prev.add_argument("seq_dir", metavar="SEQ_DIR")
    prev.add_argument("--out", help="PNG path (default SEQ_DIR/preview.png)")
    prev.add_argument("--columns", type=int, default=6)
    prev.set_defaults(func=_cmd_sim_preview)
