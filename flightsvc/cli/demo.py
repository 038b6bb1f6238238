"""``flightsvc demo``: the closed-loop synthetic flight, its report and video, the smoke suite."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.cli._args import tracker_spec
from flightsvc.cli.evaluate import evaluate

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttConfig

log = logging.getLogger("flightsvc")


def _demo_mqtt(url: str | None) -> MqttConfig | None:
    """``--mqtt URL`` → the publisher's config; a malformed URL is a usage error (exit 2), a
    broker that is down is not (the flight goes on and the summary says so)."""
    if url is None:
        return None
    from flightsvc.errors import ConfigError
    from flightsvc.mqtt import MqttConfig, parse_mqtt_url

    try:
        return parse_mqtt_url(url, MqttConfig())
    except ValueError as exc:
        raise ConfigError("mqtt.url", str(exc)) from None


def _cmd_demo(args: argparse.Namespace) -> int:
    import asyncio
    import math

    from flightsvc.lab.closed_loop import run_closed_loop
    from flightsvc.lab.report import OverlayVideo, write_report
    from flightsvc.lab.scenario import closed_loop_spec
    from sim.mock_autopilot import Flavour

    out = Path(args.out)
    spec = closed_loop_spec()
    mqtt = _demo_mqtt(args.mqtt)
    steps = 1 if args.flight_only else 3
    print(f"1/{steps} closed-loop flight: camera component (tracker {args.tracker}"
          + (", with the event camera" if args.events else "") + f") + mock autopilot ({args.flavour}) "
          f"over MAVLink/UDP, {args.duration:.0f} s real time"
          + (f", publishing to {args.mqtt} (flightsvc/{mqtt.vehicle}/track, .../health)" if mqtt else "")
          + "...")
    video = OverlayVideo(out / "flight.mp4", spec.width_px, spec.height_px, spec.fps)
    try:
        result = asyncio.run(run_closed_loop(Flavour.parse(args.flavour), duration_s=args.duration,
                                             tracker=args.tracker, frame_sink=video, mqtt=mqtt,
                                             events=args.events))
    finally:
        video.close()
    doc = write_report(result, out / "report")
    m = result.metrics
    print(f"    track command ACK result {result.ack_result} (0 = accepted) after "
          f"{result.ack_latency_ms:.1f} ms")
    print(f"    target offset at command {m.initial_offset:.2f} of the image width; settled into "
          f"±{m.band:.0%} after {m.settling_s:.2f} s; overshoot {m.overshoot:.3f}")
    late = (f"{m.within_band_after_3s:.0%} of frames from 3 s on" if math.isfinite(m.within_band_after_3s)
            else "(the flight ended within 3 s of the command)")
    print(f"    within ±{m.band:.0%}: {late}; "
          f"time on target {doc['time_on_target_s']:.1f} s of {doc['flight_after_command_s']:.1f} s")
    acc = doc["tracking_accuracy"]
    print(f"    tracking accuracy against the scene's truth: success AUC {acc['success_auc']:.3f}, "
          f"precision@20px {acc['precision_20px']:.3f}, IoU>0.5 on {acc['success_rate_iou50']:.0%} "
          f"of {acc['frames']} frames; tracking on {doc['tracking_fraction']:.0%} of frames")
    lat = doc["frame_processing_ms"]
    print(f"    frame→status/gimbal latency p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms; "
          f"status stream {result.status_rate_hz:.2f} Hz")
    counts = result.message_counts
    keys = ("HEARTBEAT", "COMMAND_ACK", "CAMERA_TRACKING_IMAGE_STATUS", "GIMBAL_MANAGER_SET_PITCHYAW",
            "GIMBAL_MANAGER_SET_ATTITUDE", "GIMBAL_DEVICE_ATTITUDE_STATUS")
    print("    MAVLink messages in the mock autopilot's log (both ways): "
          + ", ".join(f"{k}={counts[k]}" for k in keys if k in counts))
    if mqtt is not None:
        st = result.mqtt
        if st is None or st.connects == 0:
            why = st.last_error if st is not None and st.last_error else "no connection"
            print(f"    MQTT: broker {args.mqtt} unreachable ({why}): nothing published; "
                  f"the flight went on without it")
        else:
            print(f"    MQTT: {st.published} messages published to {args.mqtt} (tracks and health), "
                  f"{st.dropped} dropped, connection lost {st.disconnects} times")
    plots = ", ".join(Path(p).name for p in doc["plots"])
    print(f"    report → {out / 'report'}/ (summary.json, {plots}), "
          f"video → {video.path} ({video.frames} frames)")
    if args.flight_only:
        print(f"demo done: results in {out}/")
        return 0
    _demo_suite(args, out)
    return 0


def _demo_suite(args: argparse.Namespace, out: Path) -> None:
    from flightsvc.io.sequence import open_sequence
    from flightsvc.lab.simexport import export_suite
    from flightsvc.lab.viz import write_contact_sheet

    print("2/3 rendering the synthetic 'smoke' suite (HDR scene + event camera)...")
    stats = export_suite("smoke", out / "smoke", workers=2, progress=not args.quiet)
    for s in stats:
        print(f"    {s.name}: {s.frames} frames, {s.events:,} events, {s.seconds:.1f} s")
    print("3/3 tracking it with the fusion tracker (frames + events) and the OpenCV baselines, "
          "scoring, previews...")
    result_eval = evaluate([out / "smoke" / s.name for s in stats], ["fusion", "csrt", "kcf-paper"],
                            out / "tracks", progress=not args.quiet)
    (out / "eval.json").write_text(json.dumps(result_eval, indent=2) + "\n", encoding="utf-8")
    for s in stats:
        png = write_contact_sheet(open_sequence(out / "smoke" / s.name), out / f"{s.name}.png")
        print(f"    {png}")
    print(f"demo done: results in {out}/")


def add_parser(sub: Any) -> None:
    """Adds the ``demo`` command group to the top-level subparsers."""
    demo = sub.add_parser("demo", help="closed-loop synthetic flight with report and video, then "
                                       "the smoke suite scored")
    demo.add_argument("--out", default="demo_out", help="output directory (default: demo_out)")
    demo.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot",
                      help="mock autopilot flavour (default ardupilot)")
    demo.add_argument("--duration", type=float, default=20.0, help="flight seconds (default 20)")
    demo.add_argument("--tracker", default="fusion", type=tracker_spec, metavar="TRACKER",
                      help="tracker in the camera component (default fusion, the project's own; "
                           "csrt for OpenCV's)")
    demo.add_argument("--events", action=argparse.BooleanOptionalAction, default=False,
                      help="simulate the event camera too, in real time next to the renderer "
                           "(default off: in this well-lit scene the events do not help the fusion "
                           "tracker, and on 2 cores the simulator costs dropped frames)")
    demo.add_argument("--mqtt", metavar="URL",
                      help="also publish tracks and health to mqtt://HOST:PORT (no broker needed "
                           "otherwise; one that is down does not stop the demo)")
    demo.add_argument("--flight-only", action="store_true",
                      help="only the closed-loop flight and its report (skip the smoke suite)")
    demo.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    demo.set_defaults(func=_cmd_demo)
