"""``flightsvc run`` and ``flightsvc replay``: the service, live or over a recording."""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import key_value, positive_float, size_wh, tracker_spec
from flightsvc.service.config import DEFAULT_TRACKER, LIVE_HISTORY_FRAMES
from flightsvc.trackers import parse_tracker_spec

if TYPE_CHECKING:
    from collections.abc import Callable

    from flightsvc.config import Config
    from flightsvc.drivers import FrameSource
    from mav_bridge import GimbalFlavour
    from perception.tracking import Tracker

log = logging.getLogger("flightsvc")


def flavour(text: str | None) -> GimbalFlavour | None:
    from mav_bridge import GimbalFlavour

    if text is None:
        return None
    return {"ardupilot": GimbalFlavour.ARDUPILOT, "px4": GimbalFlavour.PX4,
            "mount": GimbalFlavour.MOUNT_LEGACY}[text]


def input_option(driver: str) -> str:
    """The option a driver takes its input under (``--input``): ``input``, or ``path`` (replay)."""
    from flightsvc.drivers import get_driver

    options = get_driver(driver).options
    return "path" if "path" in options and "input" not in options else "input"


def run_config(args: argparse.Namespace) -> Config:
    """The config file (or defaults) with every CLI flag that was given laid over it."""
    from flightsvc.config import apply_overrides, load_config

    cfg = load_config(args.config)
    driver = args.source or cfg.source.driver
    flags: dict[str, object] = {
        "mavlink.url": args.mavlink, "mavlink.flavour": flavour(args.flavour),
        "mavlink.sysid": args.sysid, "mavlink.compid": args.compid,
        "mavlink.signing_key_file": args.signing_key_file,
        "mavlink.allow_sysids": tuple(args.allow_sysid) if args.allow_sysid else None,
        "tracker.name": args.tracker, "mqtt.url": args.mqtt, "record.dir": args.record,
        "source.driver": args.source, "metrics.listen": args.metrics, "video.mode": args.video,
    }
    options: dict[str, object] = {
        input_option(driver): args.input, "seed": args.seed, "fps": args.fps,
        "width": args.size[0] if args.size else None, "height": args.size[1] if args.size else None,
        "events": True if args.events else None,
    }
    options.update(dict(args.option or []))
    flags.update({f"source.options.{k}": v for k, v in options.items()})
    return apply_overrides(cfg, {k: v for k, v in flags.items() if v is not None})


def _live_source(cfg: Config) -> FrameSource:
    """The configured driver's source for a live ``run``: paced in real time and (synthetic) going
    on past the scene's length unless the options say otherwise."""
    from flightsvc.drivers import DriverError, FrameSource, get_driver, load_driver

    name = cfg.source.driver
    documented = get_driver(name).options
    options = dict(cfg.source.options)
    # a live run: paced, endless, and nothing kept per frame that nobody in the process reads
    for key, value in (("realtime", True), ("endless", True), ("truths_kept", 64)):
        if key in documented:
            options.setdefault(key, value)
    source = load_driver(name, **options)
    if not isinstance(source, FrameSource):
        raise DriverError(name, "`run` needs a frame source; this driver has none")
    return source


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from flightsvc.cli._logging import setup_logging
    from flightsvc.config import component_config, log_settings, metrics_endpoint, mqtt_config
    from flightsvc.service import FlightService
    from flightsvc.trackers import make_tracker
    from flightsvc.trackers.faults import slowed_factory

    cfg = run_config(args)
    setup_logging(*log_settings(cfg, verbose=args.verbose, json=args.log_json))
    comp = dataclasses.replace(component_config(cfg), follow_target_sysid=args.follow_target_sysid,
                               landing_target=args.landing_target, history_frames=LIVE_HISTORY_FRAMES)
    mqtt_cfg = mqtt_config(cfg)
    metrics = metrics_endpoint(cfg)
    source = _live_source(cfg)
    factory: Callable[[str], Tracker] = make_tracker
    if args.fault_tracker_period_ms is not None:
        factory = slowed_factory(make_tracker, args.fault_tracker_period_ms / 1e3)
        log.warning("fault injection: every tracker update padded to %g ms",
                    args.fault_tracker_period_ms)
    svc = FlightService(comp, source, mqtt=mqtt_cfg, record_dir=cfg.record.dir, metrics=metrics,
                        tracker_factory=factory)
    log.info("camera component %d on %s, source %s, tracker %s%s%s%s", comp.component_id,
             comp.mavlink_url, cfg.source.driver, comp.tracker,
             f", MQTT {cfg.mqtt.url}" if mqtt_cfg else "",
             f", recording to {cfg.record.dir}" if cfg.record.dir else "",
             f", metrics on http://{metrics}/metrics" if metrics else "")
    if comp.signing_key is not None:
        log.info("MAVLink 2 signing on: unsigned or badly signed messages are refused")
    asyncio.run(_serve(svc.run(duration_s=args.duration)))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    import asyncio

    import numpy as np

    from flightsvc.drivers import load_driver
    from flightsvc.drivers.replay import ReplaySource
    from flightsvc.errors import ConfigError
    from flightsvc.replay import replay_inputs
    from flightsvc.service import ComponentConfig, FlightService
    from mav_bridge import parse_link_url

    if args.mavlink is not None:
        try:
            parse_link_url(args.mavlink)
        except ValueError as exc:
            raise ConfigError("mavlink.url", str(exc)) from None
    source = load_driver("replay", path=args.dir, realtime=args.realtime, speed=args.speed)
    assert isinstance(source, ReplaySource)
    inputs = replay_inputs(source)
    tracker = args.tracker or inputs.tracker or DEFAULT_TRACKER
    try:
        parse_tracker_spec(tracker)
    except ValueError as exc:
        raise ConfigError("tracker.name", f"the recording's tracker: {exc}; pass --tracker") from None
    comp = ComponentConfig(mavlink_url=args.mavlink, tracker=tracker, gimbal_control=False,
                           system_id=args.sysid)
    svc = FlightService(comp, source, replay=inputs, record_dir=Path(args.out) if args.out else None,
                        record_info={"replay_of": str(args.dir), "commands": inputs.origin.value})
    seq = source.sequence
    log.info("replaying %s (%d frames, %s%s) with %s; commands: %s; %d telemetry records",
             seq.path, len(seq), seq.layout, ", events" if source.has_events else "", tracker,
             inputs.origin.value, len(inputs.telemetry))
    t0 = time.perf_counter()
    asyncio.run(_serve(svc.run()))
    elapsed = time.perf_counter() - t0
    recs = svc.records
    boxes = sum(1 for r in recs if r.track_box is not None)
    geo = sum(1 for r in recs if r.geo_lat_lon is not None)
    p50 = float(np.median([r.process_ms for r in recs])) if recs else float("nan")
    print(f"replayed {len(recs)} frames in {elapsed:.1f} s ({tracker}, commands: {inputs.origin.value}): "
          f"{boxes} with a track box, {geo} geolocated; frame processing p50 {p50:.1f} ms"
          + (f"; output → {args.out}" if args.out else ""))
    return 0


async def _serve(main: Coroutine[Any, Any, None]) -> None:
    """Run ``main`` until it ends or SIGINT/SIGTERM arrives; then cancel it so every ``finally``
    (gimbal release, recorder close, link close) runs before the process exits with 0."""
    import asyncio
    import contextlib
    import signal

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    runner = asyncio.create_task(main, name="service")
    waiter = asyncio.create_task(stop.wait(), name="signals")
    try:
        done, _ = await asyncio.wait({runner, waiter}, return_when=asyncio.FIRST_COMPLETED)
        if runner not in done:
            log.info("signal received: shutting down")
            runner.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await runner
        else:
            runner.result()
    finally:
        waiter.cancel()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def add_run_options(run: argparse.ArgumentParser) -> None:
    """`run` flags; each overrides the config file's value only when given."""
    run.add_argument("--config", metavar="FILE", help="TOML config (default: built-in defaults)")
    run.add_argument("--source", metavar="DRIVER",
                     help="frame source: synthetic, replay, opencv or an installed plugin "
                          "[source.driver] (default synthetic: the closed-loop scene)")
    run.add_argument("--input", metavar="PATH_OR_URL",
                     help="replay: sequence/recording dir or video [source.options.path]; opencv: "
                          "device index, file, URL or GStreamer pipeline [source.options.input]")
    run.add_argument("--size", type=size_wh, metavar="WxH",
                     help="synthetic: image size; opencv: requested size [source.options.width/height]")
    run.add_argument("--fps", type=float, help="synthetic: frame rate; opencv: requested rate "
                                               "[source.options.fps]")
    run.add_argument("--events", action="store_true",
                     help="synthetic: also simulate the event camera [source.options.events]")
    run.add_argument("--option", type=key_value, action="append", metavar="KEY=VALUE",
                     help="any driver option [source.options.KEY], e.g. realtime=false, hfov_deg=70 "
                          "(repeatable); `run` paces sources in real time and runs the synthetic "
                          "scene endlessly unless realtime/endless are set")
    run.add_argument("--mavlink", metavar="URL",
                     help="udpin://H:P, udpout://H:P, tcpin://H:P, tcpout://H:P, serial:///dev/X:BAUD "
                          "[mavlink.url] (default udpout://127.0.0.1:14550)")
    run.add_argument("--flavour", choices=["ardupilot", "px4", "mount"],
                     help="gimbal protocol [mavlink.flavour] (default: from the autopilot's heartbeat)")
    run.add_argument("--sysid", type=int, help="MAVLink system id [mavlink.sysid] (default: autopilot's)")
    run.add_argument("--compid", type=int, help="camera component id 100..105 [mavlink.compid]")
    run.add_argument("--tracker", type=tracker_spec, metavar="TRACKER",
                     help=f"[tracker.name] (default {DEFAULT_TRACKER}; see `eval --help` for names and "
                          "options)")
    run.add_argument("--mqtt", metavar="URL", help="publish tracks to mqtt://HOST:PORT [mqtt.url]")
    run.add_argument("--record", metavar="DIR", help="record the flight to DIR [record.dir]")
    run.add_argument("--metrics", metavar="HOST:PORT",
                     help="serve Prometheus metrics on http://HOST:PORT/metrics, e.g. "
                          "127.0.0.1:9108 or [::1]:9108 [metrics.listen] (default: off)")
    run.add_argument("--video", choices=["off", "passthrough", "serve"],
                     help="video stream for the ground station [video.mode]: passthrough advertises "
                          "[video] uri; serve sends H.264/RTP with the overlay to [video] host:port "
                          "(default udp://127.0.0.1:5600)")
    run.add_argument("--signing-key-file", metavar="PATH",
                     help="MAVLink 2 signing key: 32 raw bytes, 64 hex digits or a passphrase "
                          "(default: $FLIGHTSVC_MAVLINK_KEY; unset = no signing)")
    run.add_argument("--allow-sysid", type=int, action="append", metavar="SYSID",
                     help="obey commands only from this system id (repeatable)")
    run.add_argument("--follow-target-sysid", type=int, metavar="SYSID",
                     help="send FOLLOW_TARGET from this second sysid (set the vehicle's FOLL_SYSID to it)")
    run.add_argument("--landing-target", action="store_true",
                     help="send LANDING_TARGET angles for precision landing on the tracked target")
    run.add_argument("--seed", type=int, help="synthetic scene seed [source.options.seed] (default 7)")
    run.add_argument("--duration", type=float, help="stop after this many seconds")
    run.add_argument("--fault-tracker-period-ms", type=positive_float, metavar="MS",
                     help="fault injection (overload benches): every tracker update takes at least MS")


def add_parser(sub: Any) -> None:
    """Adds the ``run`` command group to the top-level subparsers."""
    run = sub.add_parser("run", help="run the MAVLink camera component (tracking, gimbal, geolocation)")
    add_run_options(run)
    run.set_defaults(func=_cmd_run)

    rep = sub.add_parser("replay", help="replay a recorded flight or a dataset through the service "
                                        "(tracker, geolocation from the recorded telemetry, outputs)")
    rep.add_argument("dir", metavar="DIR", help="recording, canonical sequence or public-layout dataset")
    rep.add_argument("--mavlink", metavar="URL",
                     help="also serve a ground station on this link (status, geo, commands; the "
                          "gimbal is never steered) (default: offline)")
    rep.add_argument("--sysid", type=int, help="MAVLink system id on --mavlink (default 1)")
    rep.add_argument("--realtime", action="store_true",
                     help="pace at the recorded rate (default: as fast as possible, no frame "
                          "dropped, deterministic)")
    rep.add_argument("--speed", type=float, default=1.0, help="with --realtime: speed factor")
    rep.add_argument("--tracker", type=tracker_spec, metavar="TRACKER",
                     help=f"tracker (default: the recording's, else {DEFAULT_TRACKER})")
    rep.add_argument("--out", metavar="DIR", help="record the replay (frames, tracks, geolocation, "
                                                  "telemetry) to DIR")
    rep.set_defaults(func=_cmd_replay)
