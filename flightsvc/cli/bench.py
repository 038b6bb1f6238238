"""``flightsvc bench``: event-simulator, tracker, whole-service, video-cost and video-latency
benchmarks."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import key_value, positive_float, size_wh, tracker_spec

if TYPE_CHECKING:
    pass

log = logging.getLogger("flightsvc")


def _cmd_bench_esim(args: argparse.Namespace) -> int:
    from flightsvc.lab.bench import bench_esim

    for size in args.size or ["346x260", "640x480"]:
        w, h = (int(v) for v in size.lower().split("x"))
        result = bench_esim(args.scene, width=w, height=h, frames=args.frames, repeats=args.repeats)
        print("\n".join(result.lines()))
    return 0


def _cmd_bench_service(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.lab.bench_service import BenchError, ServiceBenchConfig, run_service_bench

    replay = args.source == "replay"
    if replay != (args.input is not None):
        raise BenchError("--input DIR is the recording of --source replay (and only of it)")
    if replay and (args.size is not None or args.fps is not None or args.seed is not None):
        raise BenchError("--size, --fps and --seed come from the recording with --source replay")
    w, h = args.size or (640, 480)
    cfg = ServiceBenchConfig(seconds=args.seconds, width=w, height=h, fps=args.fps or 30.0,
                             events=args.events, tracker=args.tracker, flavour=args.flavour,
                             seed=args.seed if args.seed is not None else 7,
                             command_hz=args.command_hz, status_hz=args.status_hz,
                             source_options=tuple(args.option or ()), source=args.source,
                             input=Path(args.input) if replay else None,
                             profile=Path(args.profile) if args.profile else None,
                             record=Path(args.record) if args.record else None,
                             tracker_period_ms=args.tracker_period_ms)

    def progress(line: str) -> None:
        if not args.quiet:
            print(line, flush=True)

    report = asyncio.run(run_service_bench(cfg, progress))
    print("\n".join(report.lines()))
    if args.json:
        report.write_json(Path(args.json))
        print(f"report → {args.json}")
    return 0


def _cmd_bench_video(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.lab.bench_video import VideoBenchConfig, run_video_bench

    w, h = args.size or (640, 480)
    cfg = VideoBenchConfig(seconds=args.seconds, width=w, height=h, fps=args.fps, tracker=args.tracker,
                           rounds=args.rounds, out_size=args.out_size)
    report = asyncio.run(run_video_bench(cfg, progress=lambda line: print(line, flush=True)))
    print("\n".join(report.lines()))
    return 0


def _cmd_bench_glass(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.lab.bench_glass import run_glass_bench

    w, h = args.size or (640, 480)
    report = asyncio.run(run_glass_bench(seconds=args.seconds, width=w, height=h, fps=args.fps))
    print("\n".join(report.lines()))
    return 0 if report.latencies_ms else 1


def _cmd_bench_tracker(args: argparse.Namespace) -> int:
    import dataclasses

    from flightsvc.lab.bench_tracker import BenchConfig, format_report, run_tracker_bench

    cfg = BenchConfig()
    if args.updates is not None:
        cfg = dataclasses.replace(cfg, n_updates=args.updates)
    if args.crop_px is not None:
        cfg = dataclasses.replace(cfg, options={"crop_px": args.crop_px})
    print(format_report(run_tracker_bench(cfg)))
    return 0


def _cmd_bench_enhance(args: argparse.Namespace) -> int:
    from flightsvc.lab.bench_enhance import run_enhance_bench
    from flightsvc.trackers import shipped_enhancer

    methods: dict[str, Any] = {"classical": None}
    net = shipped_enhancer()
    if net is not None:
        methods["unet"] = net
    rows = run_enhance_bench(methods, frames=args.frames, degraded=args.degraded, repeats=args.repeats)
    print(f"search-region enhancement, 640x480 BGR, ~1 M ev/s, {100 * args.degraded:.0f} % of {args.frames} "
          f"frames degraded (bursts of 3), one thread, median of {args.repeats} runs")
    for row in rows:
        print(row.line())
    return 0


def _cmd_bench_soak(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.lab.soak import SoakConfig, SoakError, run_soak

    w, h = args.size
    try:
        cfg = SoakConfig(out=Path(args.out), minutes=args.minutes, width=w, height=h, fps=args.fps,
                         events=args.events, tracker=args.tracker, flavour=args.flavour,
                         sample_s=args.sample_s, retarget_s=args.retarget_s, warmup_s=args.warmup_s,
                         mqtt=args.mqtt, record=args.record, source_options=tuple(args.option or ()),
                         tracker_period_ms=args.tracker_period_ms)
    except ValueError as exc:
        raise SoakError(str(exc)) from None
    report = asyncio.run(run_soak(cfg, None if args.quiet else (lambda line: print(line, flush=True))))
    print("\n".join(report.lines()))
    js, png = report.write(cfg.out)
    print(f"report → {js}, plot → {png}")
    return 0


def add_parser(sub: Any) -> None:
    """Adds the ``bench`` command group to the top-level subparsers."""
    bench = sub.add_parser("bench", help="throughput and latency benchmarks (medians)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True, metavar="BENCH")
    b_esim = bench_sub.add_parser("esim", help="event-camera simulator throughput on a hdr-dev scene")
    b_esim.add_argument("--scene", default="dev-01-normal-car")
    b_esim.add_argument("--size", action="append", help="WxH (repeatable; default 346x260 and 640x480)")
    b_esim.add_argument("--frames", type=int, default=30)
    b_esim.add_argument("--repeats", type=int, default=5)
    b_esim.set_defaults(func=_cmd_bench_esim)
    b_trk = bench_sub.add_parser("tracker", help="tracker update latency p50/p99 (fusion, CSRT, KCF) + RSS")
    b_trk.add_argument("--updates", type=int, help="timed updates per tracker (default: the bench's)")
    b_trk.add_argument("--crop-px", dest="crop_px", type=int, help="fusion search crop (default 64)")
    b_trk.set_defaults(func=_cmd_bench_tracker)
    b_enh = bench_sub.add_parser("enhance", help="time the search-region enhancement adds per frame "
                                                 "(640x480, 30 %% of frames degraded)")
    b_enh.add_argument("--frames", type=int, default=300)
    b_enh.add_argument("--degraded", type=float, default=0.3, help="share of degraded frames (default 0.3)")
    b_enh.add_argument("--repeats", type=int, default=3)
    b_enh.set_defaults(func=_cmd_bench_enhance)
    b_svc = bench_sub.add_parser(
        "service", help="the whole service end to end: `flightsvc run` (synthetic camera, or a "
                        "recording replayed in real time) in a child process against the mock "
                        "autopilot + GCS over UDP; ACK, frame→status/gimbal and tracker latencies, "
                        "frames, events, CPU and peak RSS")
    b_svc.add_argument("--source", choices=["synthetic", "replay"], default="synthetic",
                       help="synthetic: the live camera renders the scene (default); replay: "
                            "--input played back at its recorded rate (no renderer)")
    b_svc.add_argument("--input", metavar="DIR",
                       help="--source replay: the recording (e.g. from `flightsvc sim record`)")
    b_svc.add_argument("--seconds", type=float, default=20.0,
                       help="measured steady window after the track command (default 20)")
    b_svc.add_argument("--size", type=size_wh, metavar="WxH",
                       help="synthetic camera size (default 640x480; replay: the recording's)")
    b_svc.add_argument("--fps", type=float,
                       help="synthetic camera frame rate (default 30; replay: the recording's)")
    b_svc.add_argument("--events", action=argparse.BooleanOptionalAction, default=True,
                       help="simulate (replay: play) the event camera too (default: on)")
    b_svc.add_argument("--tracker", default="fusion", type=tracker_spec, metavar="TRACKER",
                       help="tracker name or NAME:key=value,... (default fusion)")
    b_svc.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot",
                       help="mock autopilot and gimbal protocol (default ardupilot)")
    b_svc.add_argument("--seed", type=int, help="closed-loop scene seed (default 7)")
    b_svc.add_argument("--command-hz", dest="command_hz", type=float, default=10.0,
                       help="COMMAND_LONGs (REQUEST_MESSAGE) per second while tracking (default 10)")
    b_svc.add_argument("--status-hz", dest="status_hz", type=float,
                       help="CAMERA_TRACKING_IMAGE_STATUS rate the GCS asks for (default: --fps)")
    b_svc.add_argument("--option", type=key_value, action="append", metavar="KEY=VALUE",
                       help="driver option for the service, e.g. esim_substeps=16 (repeatable)")
    b_svc.add_argument("--profile", metavar="FILE",
                       help="run the service under cProfile, stats to FILE (its event loop thread)")
    b_svc.add_argument("--record", metavar="DIR",
                       help="the service records the flight to DIR (a new directory), so the "
                            "recorder's cost is in the figures")
    b_svc.add_argument("--tracker-period-ms", type=positive_float, metavar="MS",
                       help="fault injection: every tracker update takes at least MS (200: 5 fps); "
                            "with --option event_flood_hz=2e7 the overload bench")
    b_svc.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    b_svc.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    b_svc.set_defaults(func=_cmd_bench_service)
    b_soak = bench_sub.add_parser(
        "soak", help="a long flight (`flightsvc run` with recording and MQTT to a Mosquitto it starts) "
                     "watched for leaks: RSS, threads, descriptors and tasks against time, plotted")
    b_soak.add_argument("--out", required=True, metavar="DIR", help="a new directory for the report")
    b_soak.add_argument("--minutes", type=positive_float, default=60.0, help="flight length (default 60)")
    b_soak.add_argument("--size", type=size_wh, default=(320, 240), metavar="WxH")
    b_soak.add_argument("--fps", type=positive_float, default=15.0)
    b_soak.add_argument("--events", action="store_true", help="simulate events too (large recording)")
    b_soak.add_argument("--tracker", default="fusion", type=tracker_spec, metavar="TRACKER")
    b_soak.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot")
    b_soak.add_argument("--sample-s", dest="sample_s", type=positive_float, default=10.0)
    b_soak.add_argument("--retarget-s", dest="retarget_s", type=positive_float, default=60.0,
                        help="the operator draws the target again this often (default 60 s)")
    b_soak.add_argument("--warmup-s", dest="warmup_s", type=float,
                        help="excluded from the growth figures (default a tenth, at least 60 s)")
    b_soak.add_argument("--no-mqtt", dest="mqtt", action="store_false", help="no broker, no MQTT")
    b_soak.add_argument("--no-record", dest="record", action="store_false", help="no recording")
    b_soak.add_argument("--option", type=key_value, action="append", metavar="KEY=VALUE",
                        help="driver option for the service, e.g. event_flood_hz=5e7 (repeatable)")
    b_soak.add_argument("--tracker-period-ms", type=positive_float, metavar="MS",
                        help="fault injection: every tracker update takes at least MS")
    b_soak.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    b_soak.set_defaults(func=_cmd_bench_soak)
    b_vid = bench_sub.add_parser(
        "video", help="what [video] serve costs: frame→status p50/p99 and the encoder thread's CPU, "
                      "video off and on back to back, the service in-process on a paced camera")
    b_vid.add_argument("--seconds", type=float, default=15.0, help="measured window per run (default 15)")
    b_vid.add_argument("--size", type=size_wh, metavar="WxH", help="camera size (default 640x480)")
    b_vid.add_argument("--fps", type=float, default=30.0, help="camera rate (default 30)")
    b_vid.add_argument("--out-size", dest="out_size", type=size_wh, metavar="WxH",
                       help="served stream size (default: the camera's)")
    b_vid.add_argument("--tracker", default="kcf", type=tracker_spec, metavar="TRACKER",
                       help="tracker (default kcf: cheap, so the encoder's share shows)")
    b_vid.add_argument("--rounds", type=int, default=2, help="runs of each mode, alternating (default 2)")
    b_vid.set_defaults(func=_cmd_bench_video)
    b_glass = bench_sub.add_parser(
        "glass", help="latency of the served video: a frame counter burned into each picture, read "
                      "back by a PyAV client on loopback (camera hand-off → decoded picture)")
    b_glass.add_argument("--seconds", type=float, default=15.0, help="how long to serve (default 15)")
    b_glass.add_argument("--size", type=size_wh, metavar="WxH", help="camera size (default 640x480)")
    b_glass.add_argument("--fps", type=float, default=30.0, help="camera rate (default 30)")
    b_glass.set_defaults(func=_cmd_bench_glass)
