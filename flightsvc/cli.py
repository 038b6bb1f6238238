"""The ``flightsvc`` command line. Subcommands import their heavy dependencies lazily."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Coroutine
from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flightsvc.errors import FlightsvcError
from flightsvc.trackers import parse_tracker_spec

if TYPE_CHECKING:
    from flightsvc.config import Config
    from flightsvc.drivers import FrameSource
    from flightsvc.mqtt import MqttConfig
    from mav_bridge import GimbalFlavour

__all__ = ["main"]

log = logging.getLogger("flightsvc")


def _cmd_sim_export(args: argparse.Namespace) -> int:
    from flightsvc.simexport import export_suite

    t0 = time.perf_counter()
    stats = export_suite(args.suite, Path(args.out_dir), workers=args.workers,
                         progress=not args.quiet)
    elapsed = time.perf_counter() - t0
    total_events = sum(s.events for s in stats)
    for s in stats:
        print(f"  {s.name:<32} {s.frames:5d} frames {s.events:10,d} events  {s.seconds:6.1f} s")
    print(f"suite {args.suite}: {len(stats)} sequences, {total_events:,} events, "
          f"{elapsed:.1f} s → {args.out_dir}")
    return 0


def _cmd_sim_record(args: argparse.Namespace) -> int:
    from flightsvc.simexport import record_synthetic_flight

    w, h = args.size
    stat = record_synthetic_flight(Path(args.out_dir), width=w, height=h, fps=args.fps,
                                   duration_s=args.duration, events=args.events, seed=args.seed,
                                   esim_substeps=args.esim_substeps, progress=not args.quiet)
    print(f"recorded {stat.frames} frames ({w}x{h} @ {args.fps:g} fps, target in view on "
          f"{stat.visible_frames}), {stat.events:,} events in {stat.seconds:.1f} s → {stat.path}")
    return 0


def _cmd_sim_preview(args: argparse.Namespace) -> int:
    from flightsvc.io.sequence import open_sequence
    from flightsvc.viz import write_contact_sheet

    seq = open_sequence(args.seq_dir)
    out = Path(args.out) if args.out else Path(args.seq_dir) / "preview.png"
    write_contact_sheet(seq, out, columns=args.columns)
    print(f"preview → {out}")
    return 0


def _format_table(rows: list[tuple[str, str, dict[str, float]]]) -> str:
    head = f"{'sequence':<28} {'tracker':<13} {'AUC':>6} {'P@20':>6} {'SR0.5':>6} {'AntiUAV':>8} {'fps':>7}"
    lines = [head, "-" * len(head)]
    for seq, trk, m in rows:
        lines.append(
            f"{seq:<28} {trk:<13} {m['auc']:6.3f} {m['precision_20']:6.3f} "
            f"{m['success_rate']:6.3f} {m['antiuav_acc']:8.3f} {m['fps']:7.1f}"
        )
    return "\n".join(lines)


def _evaluate(seq_paths: SequenceABC[str | Path], trackers: SequenceABC[str],
              out_dir: Path | None, progress: bool, plots_dir: Path | None = None,
              threads: int = 1) -> dict[str, object]:
    import cv2
    import numpy as np
    import torch
    from tqdm import tqdm

    from flightsvc.evaluation import (
        SequenceRun,
        best_of,
        paired_difference,
        run_tracker,
        write_plots,
        write_predictions,
    )
    from flightsvc.io.sequence import discover_sequences
    from flightsvc.trackers import make_tracker
    from perception.metrics import SequenceScores, mean_scores

    # One core by default, as on the companion computer: the fps column then means what it says,
    # and two evals side by side on a 2-core machine do not oversubscribe it (which made the
    # fusion tracker ~20x slower).
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    seqs = discover_sequences(seq_paths)
    rows: list[tuple[str, str, dict[str, float]]] = []
    per_tracker: dict[str, list[SequenceScores]] = {t: [] for t in trackers}
    fps: dict[str, list[float]] = {t: [] for t in trackers}
    runs: dict[str, list[SequenceRun]] = {t: [] for t in trackers}
    total = sum(len(s) for s in seqs) * len(trackers)
    with tqdm(total=total, desc="eval", unit="frame", disable=not progress) as bar:
        for seq in seqs:
            for name in trackers:
                run = run_tracker(seq, make_tracker(name), progress=bar.update)
                if out_dir is not None:
                    write_predictions(out_dir / name / f"{seq.name}.txt", run.boxes)
                m = {**_scores_dict(run.scores), "fps": run.fps}
                rows.append((seq.name, name, m))
                per_tracker[name].append(run.scores)
                fps[name].append(run.fps)
                runs[name].append(run)
    for name in trackers:
        mean = _scores_dict(mean_scores(per_tracker[name]))
        rows.append(("MEAN", name, {**mean, "fps": float(np.mean(fps[name]))}))
    print(_format_table(rows))
    paired: list[dict[str, object]] = []
    best_json: dict[str, object] | None = None
    if len(seqs) > 1 and len(trackers) > 1:
        ref = trackers[0]
        for name in trackers[1:]:
            d = paired_difference([sc.auc for sc in per_tracker[ref]], [sc.auc for sc in per_tracker[name]])
            paired.append({"tracker": name, "reference": ref, "metric": "auc", "mean": d.mean,
                           "se": d.se, "n": d.n, "better": d.better, "worse": d.worse})
            print(f"AUC {name} - {ref}: {d.mean:+.3f} ± {d.se:.3f} (standard error over {d.n} "
                  f"sequences; better on {d.better}, worse on {d.worse})")
        best = best_of({t: [sc.auc for sc in per_tracker[t]] for t in trackers})
        best_json = {"metric": "auc", "mean": best.mean, "wins": best.wins}
        wins = ", ".join(f"{t} {n}" for t, n in best.wins.items())
        print(f"AUC best tracker per sequence, chosen with hindsight: {best.mean:.3f} (best on: {wins})")
    if plots_dir is not None:
        label = ", ".join(Path(p).name for p in seq_paths)
        succ, prec = write_plots(runs, plots_dir, title=label if len(label) <= 40 else label[:37] + "...")
        print(f"plots → {succ}, {prec}")
    return {"rows": [{"sequence": s, "tracker": t, **m} for s, t, m in rows], "paired": paired,
            "best_of": best_json}


def _scores_dict(scores: object) -> dict[str, float]:
    keys = ("auc", "precision_20", "norm_precision", "success_rate", "antiuav_acc")
    return {k: float(getattr(scores, k)) for k in keys}


def _cmd_eval(args: argparse.Namespace) -> int:
    result = _evaluate(args.seq_dirs, args.tracker or ["csrt"], Path(args.out) if args.out else None,
                       progress=not args.quiet, plots_dir=Path(args.plots) if args.plots else None,
                       threads=args.threads)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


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

    from flightsvc.closed_loop import run_closed_loop
    from flightsvc.report import OverlayVideo, write_report
    from flightsvc.scenario import closed_loop_spec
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
    from flightsvc.simexport import export_suite
    from flightsvc.viz import write_contact_sheet

    print("2/3 rendering the synthetic 'smoke' suite (HDR scene + event camera)...")
    stats = export_suite("smoke", out / "smoke", workers=2, progress=not args.quiet)
    for s in stats:
        print(f"    {s.name}: {s.frames} frames, {s.events:,} events, {s.seconds:.1f} s")
    print("3/3 tracking it with the fusion tracker (frames + events) and the OpenCV baselines, "
          "scoring, previews...")
    result_eval = _evaluate([out / "smoke" / s.name for s in stats], ["fusion", "csrt", "kcf"],
                            out / "tracks", progress=not args.quiet)
    (out / "eval.json").write_text(json.dumps(result_eval, indent=2) + "\n", encoding="utf-8")
    for s in stats:
        png = write_contact_sheet(open_sequence(out / "smoke" / s.name), out / f"{s.name}.png")
        print(f"    {png}")
    print(f"demo done: results in {out}/")


def _cmd_bench_esim(args: argparse.Namespace) -> int:
    from flightsvc.bench import bench_esim

    for size in args.size or ["346x260", "640x480"]:
        w, h = (int(v) for v in size.lower().split("x"))
        result = bench_esim(args.scene, width=w, height=h, frames=args.frames, repeats=args.repeats)
        print("\n".join(result.lines()))
    return 0


def _cmd_bench_service(args: argparse.Namespace) -> int:
    import asyncio

    from flightsvc.bench_service import BenchError, ServiceBenchConfig, run_service_bench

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
                             profile=Path(args.profile) if args.profile else None)

    def progress(line: str) -> None:
        if not args.quiet:
            print(line, flush=True)

    report = asyncio.run(run_service_bench(cfg, progress))
    print("\n".join(report.lines()))
    if args.json:
        report.write_json(Path(args.json))
        print(f"report → {args.json}")
    return 0


def _cmd_train_tracker(args: argparse.Namespace) -> int:
    import dataclasses

    from flightsvc.train import TrainConfig, train_tracker

    cfg = dataclasses.replace(
        TrainConfig(), feature_window=args.feature_window, search_centre=args.search_centre,
        train_branches=args.train_branches, bias=args.bias)
    if args.crop is not None:
        cfg = dataclasses.replace(cfg, crop_px=args.crop)
    if args.max_sequences is not None:
        cfg = dataclasses.replace(cfg, max_sequences=args.max_sequences)
    out = Path(args.out)
    command = (f"flightsvc train tracker --steps {args.steps} --seed {args.seed} "
               f"--minutes {args.minutes:g} --out {args.out}"
               + (f" --crop {args.crop}" if args.crop is not None else "")
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + (" --feature-window" if args.feature_window else " --no-feature-window")
               + f" --search-centre {args.search_centre} --train-branches {args.train_branches}"
               + (" --bias" if args.bias else " --no-bias"))
    t0 = time.perf_counter()
    result = train_tracker(out, minutes=args.minutes, steps=args.steps, seed=args.seed, config=cfg,
                           command=command, show_progress=not args.quiet,
                           bank_cache=Path(args.bank_cache) if args.bank_cache else None)
    prov = result.provenance
    print(f"trained {prov['steps_done']} steps on {prov['triplets']} triplets "
          f"({len(prov['data_sequences'])} {prov['data_suite']} sequences); loss "
          f"{prov['loss_first']:.3f} -> {prov['loss_last_window']:.3f}; "
          f"{time.perf_counter() - t0:.0f} s → {out} ({len(result.weights)} bytes)")
    return 0


def _cmd_train_boxnet(args: argparse.Namespace) -> int:
    from flightsvc.train import write_weights
    from flightsvc.train_box import BoxTrainConfig, train_box_net

    cfg = BoxTrainConfig(steps=args.steps, seed=args.seed, seed_sets=args.seed_sets,
                         max_sequences=args.max_sequences, workers=args.workers)
    command = (f"flightsvc train boxnet --steps {args.steps} --seed {args.seed} --seed-sets {args.seed_sets}"
               + (f" --max-sequences {args.max_sequences}" if args.max_sequences is not None else "")
               + f" --out {args.out}")
    t0 = time.perf_counter()
    net, prov = train_box_net(cfg, command=command,
                              progress=None if args.quiet else print)
    out = Path(args.out)
    write_weights(out, net, prov)
    err, zero = prov["validation_abs_error"], prov["validation_abs_error_zero_prediction"]
    print(f"trained {args.steps} steps on {len(prov['sequences']) - len(prov['validation_sequences'])} "
          f"sequences; validation |log size error| w {err['log_w']:.3f} h {err['log_h']:.3f} "
          f"(predicting no change: {zero['log_w']:.3f} {zero['log_h']:.3f}); "
          f"{time.perf_counter() - t0:.0f} s → {out}")
    return 0


def _cmd_bench_tracker(args: argparse.Namespace) -> int:
    import dataclasses

    from flightsvc.bench_tracker import BenchConfig, format_report, run_tracker_bench

    cfg = BenchConfig()
    if args.updates is not None:
        cfg = dataclasses.replace(cfg, n_updates=args.updates)
    if args.crop_px is not None:
        cfg = dataclasses.replace(cfg, crop_px=args.crop_px)
    print(format_report(run_tracker_bench(cfg)))
    return 0


def _flavour(text: str | None) -> GimbalFlavour | None:
    from mav_bridge import GimbalFlavour

    if text is None:
        return None
    return {"ardupilot": GimbalFlavour.ARDUPILOT, "px4": GimbalFlavour.PX4,
            "mount": GimbalFlavour.MOUNT_LEGACY}[text]


def _input_option(driver: str) -> str:
    """The option a driver takes its input under (``--input``): ``input``, or ``path`` (replay)."""
    from flightsvc.drivers import get_driver

    options = get_driver(driver).options
    return "path" if "path" in options and "input" not in options else "input"


def _positive_int(text: str) -> int:
    if not text.strip().isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return int(text)


def _seed_sets(text: str) -> int:
    value = _positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected >= 2 seed sets (the last one is held out), got {text!r}")
    return value


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and int(w) > 0 and int(h) > 0):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}")
    return int(w), int(h)


def _key_value(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), value


def _run_config(args: argparse.Namespace) -> Config:
    """The config file (or defaults) with every CLI flag that was given laid over it."""
    from flightsvc.config import apply_overrides, load_config

    cfg = load_config(args.config)
    driver = args.source or cfg.source.driver
    flags: dict[str, object] = {
        "mavlink.url": args.mavlink, "mavlink.flavour": _flavour(args.flavour),
        "mavlink.sysid": args.sysid, "mavlink.compid": args.compid,
        "mavlink.signing_key_file": args.signing_key_file,
        "mavlink.allow_sysids": tuple(args.allow_sysid) if args.allow_sysid else None,
        "tracker.name": args.tracker, "mqtt.url": args.mqtt, "record.dir": args.record,
        "source.driver": args.source, "metrics.listen": args.metrics,
    }
    options: dict[str, object] = {
        _input_option(driver): args.input, "seed": args.seed, "fps": args.fps,
        "width": args.size[0] if args.size else None, "height": args.size[1] if args.size else None,
        "events": True if args.events else None,
    }
    options.update(dict(args.option or []))
    flags.update({f"source.options.{k}": v for k, v in options.items()})
    return apply_overrides(cfg, {k: v for k, v in flags.items() if v is not None})


def _cmd_config_show(args: argparse.Namespace) -> int:
    from flightsvc.config import dump_toml

    print(dump_toml(_run_config(args)), end="")
    return 0


def _live_source(cfg: Config) -> FrameSource:
    """The configured driver's source for a live ``run``: paced in real time and (synthetic) going
    on past the scene's length unless the options say otherwise."""
    from flightsvc.drivers import DriverError, FrameSource, get_driver, load_driver

    name = cfg.source.driver
    documented = get_driver(name).options
    options = dict(cfg.source.options)
    for key, value in (("realtime", True), ("endless", True)):
        if key in documented:
            options.setdefault(key, value)
    source = load_driver(name, **options)
    if not isinstance(source, FrameSource):
        raise DriverError(name, "`run` needs a frame source; this driver has none")
    return source


def _mqtt_config(cfg: Config) -> MqttConfig | None:
    from flightsvc.errors import ConfigError

    if cfg.mqtt.url is None:
        return None
    from flightsvc.mqtt import MqttConfig, parse_mqtt_url

    try:
        return parse_mqtt_url(cfg.mqtt.url, MqttConfig(
            vehicle=cfg.mqtt.vehicle, username=cfg.mqtt.username, password=cfg.mqtt.password,
            ca_file=cfg.mqtt.ca_file))
    except ValueError as exc:
        raise ConfigError("mqtt.url", str(exc)) from None


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from flightsvc.component import FlightService
    from flightsvc.config import component_config

    cfg = _run_config(args)
    comp = dataclasses.replace(component_config(cfg), follow_target_sysid=args.follow_target_sysid,
                               landing_target=args.landing_target)
    from flightsvc.stats import parse_metrics_endpoint

    mqtt_cfg = _mqtt_config(cfg)
    # checked by the config already; parsed here into the endpoint the service binds at start
    metrics = parse_metrics_endpoint(cfg.metrics.listen) if cfg.metrics.listen else None
    source = _live_source(cfg)
    svc = FlightService(comp, source, mqtt=mqtt_cfg, record_dir=cfg.record.dir, metrics=metrics)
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

    from flightsvc.component import ComponentConfig, FlightService
    from flightsvc.drivers import load_driver
    from flightsvc.drivers.replay import ReplaySource
    from flightsvc.errors import ConfigError
    from flightsvc.replay import replay_inputs
    from flightsvc.trackers import parse_tracker_spec
    from mav_bridge import parse_link_url

    if args.mavlink is not None:
        try:
            parse_link_url(args.mavlink)
        except ValueError as exc:
            raise ConfigError("mavlink.url", str(exc)) from None
    source = load_driver("replay", path=args.dir, realtime=args.realtime, speed=args.speed)
    assert isinstance(source, ReplaySource)
    inputs = replay_inputs(source)
    tracker = args.tracker or inputs.tracker or "csrt"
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


def _cmd_mock_autopilot(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from flightsvc.scenario import closed_loop_mock_config, closed_loop_spec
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


def _add_run_options(run: argparse.ArgumentParser) -> None:
    """`run` flags; each overrides the config file's value only when given."""
    run.add_argument("--config", metavar="FILE", help="TOML config (default: built-in defaults)")
    run.add_argument("--source", metavar="DRIVER",
                     help="frame source: synthetic, replay, opencv or an installed plugin "
                          "[source.driver] (default synthetic: the closed-loop scene)")
    run.add_argument("--input", metavar="PATH_OR_URL",
                     help="replay: sequence/recording dir or video [source.options.path]; opencv: "
                          "device index, file, URL or GStreamer pipeline [source.options.input]")
    run.add_argument("--size", type=_size, metavar="WxH",
                     help="synthetic: image size; opencv: requested size [source.options.width/height]")
    run.add_argument("--fps", type=float, help="synthetic: frame rate; opencv: requested rate "
                                               "[source.options.fps]")
    run.add_argument("--events", action="store_true",
                     help="synthetic: also simulate the event camera [source.options.events]")
    run.add_argument("--option", type=_key_value, action="append", metavar="KEY=VALUE",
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
    run.add_argument("--tracker", type=_tracker_spec, metavar="TRACKER",
                     help="[tracker.name] (default csrt; see `eval --help` for names and options)")
    run.add_argument("--mqtt", metavar="URL", help="publish tracks to mqtt://HOST:PORT [mqtt.url]")
    run.add_argument("--record", metavar="DIR", help="record the flight to DIR [record.dir]")
    run.add_argument("--metrics", metavar="HOST:PORT",
                     help="serve Prometheus metrics on http://HOST:PORT/metrics, e.g. "
                          "127.0.0.1:9108 or [::1]:9108 [metrics.listen] (default: off)")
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


def _train_defaults() -> Any:
    from flightsvc.train import TrainConfig

    return TrainConfig()


def _box_train_defaults() -> Any:
    from flightsvc.train_box import BoxTrainConfig

    return BoxTrainConfig()


def _shipped_box_weights_name() -> str:
    from flightsvc.trackers import SHIPPED_BOX_WEIGHTS

    return SHIPPED_BOX_WEIGHTS


def _shipped_weights_name() -> str:
    from flightsvc.trackers import SHIPPED_WEIGHTS

    return SHIPPED_WEIGHTS


def _tracker_spec(text: str) -> str:
    """argparse type: a tracker name or ``NAME:key=value,...`` (checked, returned unchanged)."""
    try:
        parse_tracker_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightsvc",
        description="Flight-side event+frame tracking service for drones (MAVLink camera component).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--log-json", action="store_true", help="logs as JSON lines")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser("demo", help="closed-loop synthetic flight with report and video, then "
                                       "the smoke suite scored")
    demo.add_argument("--out", default="demo_out", help="output directory (default: demo_out)")
    demo.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot",
                      help="mock autopilot flavour (default ardupilot)")
    demo.add_argument("--duration", type=float, default=20.0, help="flight seconds (default 20)")
    demo.add_argument("--tracker", default="fusion", type=_tracker_spec, metavar="TRACKER",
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

    run = sub.add_parser("run", help="run the MAVLink camera component (tracking, gimbal, geolocation)")
    _add_run_options(run)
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
    rep.add_argument("--tracker", type=_tracker_spec, metavar="TRACKER",
                     help="tracker (default: the recording's, else csrt)")
    rep.add_argument("--out", metavar="DIR", help="record the replay (frames, tracks, geolocation, "
                                                  "telemetry) to DIR")
    rep.set_defaults(func=_cmd_replay)

    config = sub.add_parser("config", help="configuration")
    config_sub = config.add_subparsers(dest="config_command", required=True, metavar="CONFIG")
    show = config_sub.add_parser("show", help="print the effective config (file + flags) as TOML")
    _add_run_options(show)
    show.set_defaults(func=_cmd_config_show)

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

    ev = sub.add_parser("eval", help="run trackers over sequences and print OTB/Anti-UAV metrics")
    ev.add_argument("seq_dirs", nargs="+", metavar="SEQ_DIR",
                    help="sequence dirs/videos in any supported layout, or parents holding many")
    ev.add_argument("--tracker", action="append", type=_tracker_spec, metavar="TRACKER",
                    help="tracker to run (repeatable; default csrt): csrt, kcf, fusion, fusion-star, "
                         "frames, events, or a *-random variant; NAME:key=value,... sets FusionConfig "
                         "fields, e.g. fusion-random:fusion=responses,interp=0.02")
    ev.add_argument("--out", help="write DIR/<tracker>/<sequence>.txt predictions")
    ev.add_argument("--json", help="write the metrics table as JSON")
    ev.add_argument("--plots", help="write OTB-style success.png and precision.png to DIR")
    ev.add_argument("--threads", type=_positive_int, default=1,
                    help="intra-op threads for torch and OpenCV (default 1, one core as on the aircraft)")
    ev.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    ev.set_defaults(func=_cmd_eval)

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
    b_svc.add_argument("--size", type=_size, metavar="WxH",
                       help="synthetic camera size (default 640x480; replay: the recording's)")
    b_svc.add_argument("--fps", type=float,
                       help="synthetic camera frame rate (default 30; replay: the recording's)")
    b_svc.add_argument("--events", action=argparse.BooleanOptionalAction, default=True,
                       help="simulate (replay: play) the event camera too (default: on)")
    b_svc.add_argument("--tracker", default="fusion", type=_tracker_spec, metavar="TRACKER",
                       help="tracker name or NAME:key=value,... (default fusion)")
    b_svc.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot",
                       help="mock autopilot and gimbal protocol (default ardupilot)")
    b_svc.add_argument("--seed", type=int, help="closed-loop scene seed (default 7)")
    b_svc.add_argument("--command-hz", dest="command_hz", type=float, default=10.0,
                       help="COMMAND_LONGs (REQUEST_MESSAGE) per second while tracking (default 10)")
    b_svc.add_argument("--status-hz", dest="status_hz", type=float,
                       help="CAMERA_TRACKING_IMAGE_STATUS rate the GCS asks for (default: --fps)")
    b_svc.add_argument("--option", type=_key_value, action="append", metavar="KEY=VALUE",
                       help="driver option for the service, e.g. esim_substeps=16 (repeatable)")
    b_svc.add_argument("--profile", metavar="FILE",
                       help="run the service under cProfile, stats to FILE (its event loop thread)")
    b_svc.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    b_svc.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    b_svc.set_defaults(func=_cmd_bench_service)

    train = sub.add_parser("train", help="train models")
    train_sub = train.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    t_trk = train_sub.add_parser("tracker", help="UDT training of the fusion net on hdr-train (one thread)")
    defaults = _train_defaults()
    t_trk.add_argument("--minutes", type=float, default=60.0, help="hard time cap (default 60)")
    t_trk.add_argument("--steps", type=int, default=defaults.steps,
                       help=f"SGD steps (default {defaults.steps})")
    t_trk.add_argument("--seed", type=int, default=0)
    t_trk.add_argument("--out", default=f"perception/tracking/weights/{_shipped_weights_name()}",
                       help="weights file to write (default: the shipped file)")
    t_trk.add_argument("--crop", type=int, help="training crop in px (default 64, the tracker's)")
    t_trk.add_argument("--max-sequences", dest="max_sequences", type=int,
                       help="only the first N hdr-train sequences (smoke runs)")
    t_trk.add_argument("--feature-window", dest="feature_window", action=argparse.BooleanOptionalAction,
                       default=defaults.feature_window,
                       help="cosine-window the features in training as in tracking (default on)")
    t_trk.add_argument("--search-centre", dest="search_centre", choices=["own", "template"],
                       default=defaults.search_centre,
                       help="centre search crops where the template was (template, as UDT; default) "
                            "or on each frame's own box (own)")
    t_trk.add_argument("--train-branches", dest="train_branches", choices=["all", "events"],
                       default=defaults.train_branches,
                       help="train only the event branch, keeping the frame branch and decoder at the "
                            "random init (events, default), or every branch (all)")
    t_trk.add_argument("--bias", dest="bias", action=argparse.BooleanOptionalAction, default=defaults.bias,
                       help="conv biases (default off: no events in, no features out)")
    t_trk.add_argument("--bank-cache", dest="bank_cache",
                       help="npz cache of the rendered crop bank (reused when the settings match)")
    t_trk.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    t_trk.set_defaults(func=_cmd_train_tracker)
    box_defaults = _box_train_defaults()
    t_box = train_sub.add_parser(
        "boxnet", help="supervised training of the box-size net on hdr-train frames (one thread)")
    t_box.add_argument("--steps", type=_positive_int, default=box_defaults.steps,
                       help=f"Adam steps (default {box_defaults.steps})")
    t_box.add_argument("--seed", type=int, default=0)
    t_box.add_argument("--seed-sets", dest="seed_sets", type=_seed_sets, default=box_defaults.seed_sets,
                       help="hdr-train seed sets to render, the last held out "
                            f"(default {box_defaults.seed_sets})")
    t_box.add_argument("--max-sequences", dest="max_sequences", type=_positive_int,
                       help="only the first N hdr-train scenarios per seed set (smoke runs)")
    t_box.add_argument("--workers", type=_positive_int, default=box_defaults.workers,
                       help=f"rendering processes (default {box_defaults.workers}; the result does not "
                            "depend on it)")
    t_box.add_argument("--out", default=f"perception/tracking/weights/{_shipped_box_weights_name()}",
                       help="weights file to write (default: the shipped file)")
    t_box.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    t_box.set_defaults(func=_cmd_train_boxnet)

    sim = sub.add_parser("sim", help="synthetic drone scenes")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    exp = sim_sub.add_parser("export", help="render a named suite to canonical sequence dirs")
    exp.add_argument("--suite", required=True, help="suite name: smoke, hdr-dev, hdr-train")
    exp.add_argument("out_dir", metavar="OUT_DIR")
    exp.add_argument("--workers", type=int, default=2, help="parallel render processes (default 2)")
    exp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    exp.set_defaults(func=_cmd_sim_export)
    rec = sim_sub.add_parser(
        "record", help="render a synthetic flight (the closed-loop scene, the gimbal following the "
                       "target) with every frame, not in real time, as a recording for replays "
                       "and `bench service --source replay`")
    rec.add_argument("out_dir", metavar="OUT_DIR", help="recording directory (must not hold one)")
    rec.add_argument("--size", type=_size, default=(640, 480), metavar="WxH",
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
    return parser


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        doc = {"t": record.created, "level": record.levelname, "logger": record.name,
               "msg": record.getMessage()}
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc)


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever ``sys.stderr`` is at emit time (not the stream of when ``main`` ran), so
    a later redirection or a closed capture (``main`` called in-process, as tests do) is followed."""

    @property
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, _value: object) -> None:
        pass


def _setup_logging(verbose: bool, as_json: bool) -> None:
    handler = _StderrHandler()
    handler.setFormatter(_JsonFormatter() if as_json else
                         logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)


def main(argv: SequenceABC[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    _setup_logging(args.verbose, args.log_json)
    try:
        return int(args.func(args))
    except FlightsvcError as exc:
        log.error("%s", exc)  # noqa: TRY400 - expected user-facing error, no traceback
        return 2
    except KeyboardInterrupt:
        return 130
