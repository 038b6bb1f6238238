"""``flightsvc bench service``: the whole service under load, end to end over real UDP loopback.

The service runs as it flies — ``flightsvc run --source synthetic ... --metrics`` in a child
process, so the CPU time and peak RSS measured are its own — against the mock autopilot (vehicle,
gimbal, QGC-like GCS) in this process. The scene clock of the child is pinned to this process's
(``start_monotonic_s``), so the ground truth of any moment is known here: the GCS draws the
target's box as an operator would and sends the track command, then one COMMAND_LONG the camera
answers (REQUEST_MESSAGE for CAMERA_INFORMATION) at ``command_hz`` while tracking.

``source="replay"`` (``--source replay --input DIR``) runs ``flightsvc run --source replay
--input DIR`` instead: a recording (``flightsvc sim record``: every frame of a 640x480, 30 fps
flight with events, which the live synthetic camera cannot render in real time on a small
computer) played back at its recorded rate, latest-wins like a camera, so the CPU and RSS are the
service's without a renderer (frame decoding and event-file reading, which a real camera driver
does not do, are counted apart). Its clock is pinned the same way; the GCS draws the recording's
ground-truth box of the frame due at the command time. The gimbal is steered as in flight, but the
replayed view does not follow it, so the report also says on how many tracking statuses the
reported box centre lay in the recorded true box.

Measured over the steady window (``seconds`` after the track command was acknowledged and
``settle_s`` more):

* ACK latency at the GCS, send → COMMAND_ACK received (exact, first attempts);
* the service's own stage histograms, read from its Prometheus endpoint at the window's start and
  end (bucket estimates, within one R10 bucket: about ±12 %): frame→status, frame→gimbal, tracker
  update, ACK inside the service, capture, event assembly;
* frames processed / delivered by the source / dropped, event rate;
* the camera's heartbeats at the GCS (how late each came) and the event queue's books (received,
  handed on, dropped, queued: with ``--option event_flood_hz=...`` and ``tracker_period_ms`` the
  overload bench);
* CPU of the service process (``/proc/PID/stat`` utime + stime over wall, % of one core), split by
  the service's own account into the source (synthetic: frame rendering, event simulation; replay:
  frame decoding, event-file reading), the tracker's worker thread and the rest (event loop:
  MAVLink, gimbal, status); peak RSS (VmHWM);
* the GCS's tracking statuses: how many were ACTIVE (and, replay, on the recorded target).

Timing lives here, in the application layer. Nothing is asserted about speed: the report says
what this machine did, with its load average.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from flightsvc.errors import FlightsvcError
from flightsvc.lab._bench_gcs import CAMERA, count, gimbal_rate_deg_s, heartbeats, setpoints
from flightsvc.lab._proc import cpu_seconds, free_port, peak_rss_mb
from flightsvc.lab.bench_service_report import Quantiles, ServiceBenchConfig, ServiceBenchReport
from flightsvc.stats import MetricsReading, scrape_metrics

if TYPE_CHECKING:
    from perception.types import BoxPx

__all__ = ["BenchError", "ServiceBenchConfig", "ServiceBenchReport", "run_service_bench"]

_MAV_CMD_REQUEST_MESSAGE = 512
_CAMERA_INFORMATION = 259
_TRACKING_STATUS_ACTIVE = 1


class BenchError(FlightsvcError):
    """The bench could not run (the service did not start, the target was not in view, ...)."""


# ------------------------------------------------------------------------------------------------
# the child process


def service_command(cfg: ServiceBenchConfig, mavlink_port: int, metrics_port: int,
                    start_monotonic_s: float, max_duration_s: float) -> list[str]:
    """The ``flightsvc run`` command line of the service under test."""
    python = [sys.executable, *(["-m", "cProfile", "-o", str(cfg.profile)] if cfg.profile else [])]
    if cfg.source == "replay":
        source = ["--source", "replay", "--input", str(cfg.input),
                  *([] if cfg.events else ["--option", "events=false"])]
    else:
        source = ["--source", "synthetic", "--size", f"{cfg.width}x{cfg.height}",
                  "--fps", f"{cfg.fps:g}", *(["--events"] if cfg.events else []),
                  "--seed", str(cfg.seed)]
    return [
        *python, "-m", "flightsvc", "run", *source, "--tracker", cfg.tracker,
        "--flavour", cfg.flavour, "--mavlink", f"udpout://127.0.0.1:{mavlink_port}",
        "--metrics", f"127.0.0.1:{metrics_port}",
        "--option", f"start_monotonic_s={start_monotonic_s!r}",
        *(arg for key, value in cfg.source_options for arg in ("--option", f"{key}={value}")),
        "--duration", f"{max_duration_s:.0f}",
        *(["--record", str(cfg.record)] if cfg.record is not None else []),
        *(["--fault-tracker-period-ms", f"{cfg.tracker_period_ms:g}"]
          if cfg.tracker_period_ms is not None else []),
    ]


# ------------------------------------------------------------------------------------------------
# the recording a replay bench plays


@dataclass(frozen=True, slots=True, eq=False)
class _Recording:
    """Frame times (from the first frame, µs) and ground-truth boxes of the replayed recording."""

    t_us: npt.NDArray[np.int64]
    boxes: npt.NDArray[np.float64]

    @property
    def duration_s(self) -> float:
        return float(self.t_us[-1]) / 1e6

    def due(self, scene_us: int) -> int | None:
        """The last frame due by ``scene_us`` (``None`` before the first)."""
        k = int(np.searchsorted(self.t_us, scene_us, side="right")) - 1
        return k if k >= 0 else None

    def box(self, k: int | None) -> BoxPx | None:
        from perception.types import BoxPx

        if k is None or k >= len(self.boxes) or not np.isfinite(self.boxes[k]).all():
            return None
        return BoxPx(*(float(v) for v in self.boxes[k]))


def _open_recording(cfg: ServiceBenchConfig) -> tuple[ServiceBenchConfig, _Recording]:
    """The recording of a replay bench, and the config with its size, rate, events and seed."""
    from flightsvc.errors import SequenceFormatError
    from flightsvc.io.sequence import open_sequence

    assert cfg.input is not None
    try:
        seq = open_sequence(cfg.input)
    except (SequenceFormatError, OSError) as exc:
        raise BenchError(f"cannot replay {cfg.input}: {exc}") from None
    if len(seq) < 2:
        raise BenchError(f"{cfg.input} holds {len(seq)} frame(s)")
    seed = seq.info.get("seed")
    fps = seq.fps if math.isfinite(seq.fps) and seq.fps > 0 else cfg.fps
    cfg = dataclasses.replace(
        cfg, width=seq.width, height=seq.height, fps=fps, events=cfg.events and seq.has_events,
        seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else cfg.seed)
    ts = np.asarray(seq.timestamps_us, dtype=np.int64)
    rec = _Recording(ts - ts[0], np.asarray(seq.groundtruth, dtype=np.float64))
    need_s = cfg.command_scene_s + cfg.settle_s + cfg.seconds + 2.0
    if rec.duration_s < need_s:
        raise BenchError(
            f"{cfg.input} is {rec.duration_s:.1f} s long; the bench needs {need_s:.1f} s (track "
            f"command at {cfg.command_scene_s:g} s, {cfg.settle_s:g} s settling, a {cfg.seconds:g} s "
            "window, 2 s margin): record a longer flight or shorten --seconds")
    if not any(rec.box(k) is not None for k in range(len(rec.t_us))):
        raise BenchError(f"{cfg.input} has no ground-truth box: the GCS cannot draw the target")
    return cfg, rec


def _on_target(msgs: list[Any], rec: _Recording, start_s: float, width: int, height: int,
               fps: float) -> int:
    """Tracking statuses whose box (or point) centre lies in the true box of the frame due one
    frame period before the status arrived (about the frame its result came from)."""
    from mav_bridge.messages import TrackingMode

    hits = 0
    lag_us = round(1e6 / fps)
    for m in msgs:
        box = rec.box(rec.due(m.t_us - round(start_s * 1e6) - lag_us))
        if box is None:
            continue
        msg = m.msg
        if int(msg.tracking_mode) == TrackingMode.RECTANGLE:
            u = (float(msg.rec_top_x) + float(msg.rec_bottom_x)) / 2.0 * width
            v = (float(msg.rec_top_y) + float(msg.rec_bottom_y)) / 2.0 * height
        else:
            u, v = float(msg.point_x) * width, float(msg.point_y) * height
        hits += box.x <= u <= box.x + box.w and box.y <= v <= box.y + box.h
    return hits


# ------------------------------------------------------------------------------------------------
# the run


async def run_service_bench(cfg: ServiceBenchConfig,
                            progress: Callable[[str], None] | None = None) -> ServiceBenchReport:
    """Run the bench (see the module docstring); ``progress`` gets a status line now and then."""
    from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
    from sim import Scene
    from sim.mock_autopilot import (
        CommandHandle,
        CommandState,
        Direction,
        Flavour,
        MockAutopilot,
        MockAutopilotRunner,
    )

    say = progress or (lambda _line: None)
    recording: _Recording | None = None
    if cfg.source == "replay":
        cfg, recording = _open_recording(cfg)
    spec = closed_loop_spec(seed=cfg.seed, fps=cfg.fps, width=cfg.width, height=cfg.height)
    mock_cfg = closed_loop_mock_config(spec, Flavour.parse(cfg.flavour), gcs=True,
                                       offset_norm=cfg.offset_norm, aim_time_s=cfg.command_scene_s)
    status_hz = cfg.status_hz if cfg.status_hz is not None else min(cfg.fps, 100.0)
    assert mock_cfg.gcs is not None
    mock_cfg = dataclasses.replace(mock_cfg, gcs=dataclasses.replace(
        mock_cfg.gcs, tracking_status_interval_us=max(10_000, round(1e6 / status_hz))))
    mock = MockAutopilot(mock_cfg)
    gcs = mock.gcs
    assert gcs is not None
    scene = Scene(spec) if recording is None else None
    mav_port = free_port(socket.SOCK_DGRAM)
    metrics_port = free_port(socket.SOCK_STREAM)
    start = time.monotonic() + cfg.lead_s
    budget = cfg.startup_timeout_s + cfg.command_scene_s + cfg.settle_s + cfg.seconds + 30.0
    cmd = service_command(cfg, mav_port, metrics_port, start, budget)
    load0 = os.getloadavg()

    def scene_us() -> int:
        return round((time.monotonic() - start) * 1e6)

    log = tempfile.TemporaryFile(mode="w+", prefix="flightsvc-bench-")  # noqa: SIM115 - closed below
    proc: subprocess.Popen[str] | None = None
    try:
        async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{mav_port}", tick_s=0.005) as runner:
            # the child's own interpreter and our own arguments; Popen returns at once
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,  # noqa: S603, ASYNC220
                                    text=True)
            say(f"service started (pid {proc.pid}): {' '.join(cmd[1:])}")

            def child_alive() -> None:
                if proc is not None and proc.poll() is not None:
                    log.seek(0)
                    tail = "".join(log.readlines()[-15:])
                    raise BenchError(f"the service exited with code {proc.returncode}:\n{tail}")

            async def wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
                deadline = time.monotonic() + timeout_s
                while not predicate():
                    child_alive()
                    if time.monotonic() > deadline:
                        raise BenchError(f"timed out after {timeout_s:g} s waiting for {what}")
                    with contextlib.suppress(TimeoutError):
                        await runner.wait_until(predicate, 0.25)

            # 1. up: the GCS discovered the camera, the scene reached the command time
            def discovered() -> bool:
                cam = gcs.cameras.get(CAMERA)
                return cam is not None and cam.discovered

            await wait(discovered, cfg.startup_timeout_s + cfg.lead_s, "the camera's discovery")
            await wait(lambda: scene_us() >= cfg.command_scene_s * 1e6, cfg.startup_timeout_s,
                       "the command time")
            reading = await _scrape_until_up(metrics_port, child_alive, 10.0)
            say(f"camera discovered; {reading.counter('frames')} frames so far; "
                f"scene time {scene_us() / 1e6:.1f} s")

            # 2. the operator draws the target's box
            if recording is None:
                assert scene is not None
                t_cmd = scene_us()
                vis = scene.visibility_at(t_cmd, mock.gimbal_attitude())
                if vis.box is None:
                    raise BenchError(f"the target is not visible at scene time {t_cmd / 1e6:.2f} s "
                                     f"(in view: {vis.in_view}); try a larger --lead or offset")
                b = vis.box
            else:  # the recorded true box of the frame being played
                rec = recording
                await wait(lambda: rec.box(rec.due(scene_us())) is not None, rec.duration_s,
                           "a recorded frame with the target in view")
                t_cmd = scene_us()
                box = rec.box(rec.due(t_cmd))
                assert box is not None
                b = box
            W, H = cfg.width, cfg.height
            track = gcs.track_rectangle(CAMERA, b.x / W, b.y / H, (b.x + b.w) / W, (b.y + b.h) / H)
            await runner.wait_command(track, timeout_s=10.0)
            track_ms = ((track.ack_us - track.sent_us[0]) / 1e3
                        if track.ack_us is not None and track.sent_us else None)
            say(f"track command {b.as_tuple()} → ACK result {track.result}")

            # 3. COMMAND_LONGs at command_hz from now on; the window opens after settle_s
            handles: list[tuple[float, CommandHandle]] = []

            async def commands() -> None:
                period = 1.0 / cfg.command_hz
                nxt = time.monotonic()
                while True:
                    handles.append((time.monotonic(), gcs.send_command(
                        CAMERA, _MAV_CMD_REQUEST_MESSAGE, float(_CAMERA_INFORMATION))))
                    nxt += period
                    await asyncio.sleep(max(0.0, nxt - time.monotonic()))

            sender = asyncio.create_task(commands(), name="bench-commands")
            try:
                await asyncio.sleep(cfg.settle_s)
                child_alive()
                first = await _scrape(metrics_port, child_alive)
                w0, cpu0, bench0 = time.monotonic(), cpu_seconds(proc.pid), time.process_time()
                rx0 = count(mock, "CAMERA_TRACKING_IMAGE_STATUS", Direction.RX)
                sp0 = setpoints(mock)
                last_print = w0
                prev = first
                while (now := time.monotonic()) < w0 + cfg.seconds:
                    await asyncio.sleep(min(cfg.progress_s, w0 + cfg.seconds - now))
                    child_alive()
                    if time.monotonic() - last_print >= cfg.progress_s * 0.99:
                        cur = await _scrape(metrics_port, child_alive)
                        say(_progress_line(cur, prev, first, time.monotonic() - last_print,
                                           time.monotonic() - w0, handles, w0))
                        prev, last_print = cur, time.monotonic()
                w1 = time.monotonic()
                last = await _scrape(metrics_port, child_alive)
                cpu1, bench1 = cpu_seconds(proc.pid), time.process_time()
                rss = peak_rss_mb(proc.pid)
                rx1 = count(mock, "CAMERA_TRACKING_IMAGE_STATUS", Direction.RX)
                sp1 = setpoints(mock)
                statuses = mock.recorder.messages(
                    "CAMERA_TRACKING_IMAGE_STATUS", Direction.RX, since_us=round(w0 * 1e6),
                    until_us=round(w1 * 1e6))
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
            # let the last commands of the window be answered
            window_handles = [h for t, h in handles if w0 <= t < w1]
            with contextlib.suppress(BenchError):
                await wait(lambda: all(h.done for h in window_handles), 3.0, "the last ACKs")
            _stop(proc)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        log.close()

    window = w1 - w0
    acks = [(h.ack_us - h.sent_us[0]) / 1e3 for h in window_handles
            if h.state is CommandState.DONE and h.ack_us is not None and h.attempts == 1]
    stages = {name: Quantiles.of_histogram(last.histogram(name).since(first.histogram(name)))
              for name in ("ack", "frame_to_status", "frame_to_gimbal", "capture", "events", "track",
                           "voxelise", "act", "mqtt", "record", "record_write")}

    def delta(name: str) -> int:
        return last.counter(name) - first.counter(name)

    cpu_pct = (cpu1 - cpu0) / window * 100.0 if cpu0 is not None and cpu1 is not None else None
    c0, c1 = first.cpu_seconds(), last.cpu_seconds()
    parts = {k: (c1[k] - c0.get(k, 0.0)) / window * 100.0 for k in sorted(c1) if k != "process"}
    if "process" in c1:
        parts["other"] = (c1["process"] - c0.get("process", 0.0)) / window * 100.0 - sum(parts.values())
    state = last.tracker_state()
    active = [m for m in statuses if int(m.msg.tracking_status) & _TRACKING_STATUS_ACTIVE]
    on_target = (_on_target(active, recording, start, cfg.width, cfg.height, cfg.fps)
                 if recording is not None else None)
    return ServiceBenchReport(
        config=cfg, command=cmd, window_s=window, load_avg_start=load0, load_avg_end=os.getloadavg(),
        track_ack_result=track.result, track_ack_ms=track_ms, ack_gcs=Quantiles.of_values(acks),
        commands_sent=len(window_handles),
        commands_retried=sum(1 for h in window_handles if h.attempts > 1),
        commands_timed_out=sum(1 for h in window_handles if h.state is CommandState.TIMED_OUT),
        stages=stages, frames_processed=delta("frames"), frames_received=delta("frames_received"),
        frames_dropped=delta("frames_dropped"), frame_errors=delta("frame_errors"),
        events=delta("events"), cpu_percent=cpu_pct, cpu_parts_percent=parts, peak_rss_mb=rss,
        bench_cpu_percent=(bench1 - bench0) / window * 100.0,
        tracker_state_end=state.value if state is not None else None,
        status_received=rx1 - rx0, setpoints_received=sp1 - sp0,
        gimbal_rate_deg_s=gimbal_rate_deg_s(mock, w0, w1),
        status_active=len(active), status_on_target=on_target,
        extra={"scene_time_at_command_s": t_cmd / 1e6, "status_hz_requested": status_hz,
               "track_box_px": list(b.as_tuple()), **heartbeats(mock, w0, w1),
               **_event_accounting(first, last)},
    )


async def _scrape(port: int, alive: Callable[[], None]) -> MetricsReading:
    """One scrape; a service that died meanwhile is reported with its log (``alive``), not as a
    refused connection."""
    try:
        return await scrape_metrics("127.0.0.1", port)
    except OSError as exc:
        await asyncio.sleep(0.5)  # let an exiting child be reaped
        alive()
        raise BenchError(f"the service's metrics endpoint stopped answering: {exc}") from None


async def _scrape_until_up(port: int, alive: Callable[[], None], timeout_s: float) -> MetricsReading:
    deadline = time.monotonic() + timeout_s
    while True:
        alive()
        try:
            return await scrape_metrics("127.0.0.1", port, timeout_s=2.0)
        except OSError:
            if time.monotonic() > deadline:
                raise BenchError(f"the service's metrics endpoint on port {port} did not answer") from None
            await asyncio.sleep(0.2)


def _event_accounting(first: MetricsReading, last: MetricsReading) -> dict[str, int]:
    """The event queue's books over the window: received = handed on + dropped + queue growth
    + the events held back for the next frame (``unaccounted``)."""
    def delta(name: str) -> int:
        return last.counter(name) - first.counter(name)

    q0, q1 = first.queue_depths().get("events", 0), last.queue_depths().get("events", 0)
    received, dropped = delta("events_received"), delta("events_dropped")
    return {"events_received": received, "events_dropped": dropped, "events_queued_end": q1,
            "events_unaccounted": received - delta("events") - dropped - (q1 - q0)}


def _progress_line(cur: MetricsReading, prev: MetricsReading, first: MetricsReading, dt: float,
                   elapsed: float, handles: list[tuple[float, Any]], w0: float) -> str:
    fps = (cur.counter("frames") - prev.counter("frames")) / dt
    trk = cur.histogram("track").since(prev.histogram("track")).quantile(0.5)
    done = [h for t, h in handles if t >= w0 and h.ack_us is not None]
    state = cur.tracker_state()
    cpu = cur.cpu_seconds().get("process", 0.0) - prev.cpu_seconds().get("process", 0.0)
    return (f"  {elapsed:5.1f} s: {fps:5.1f} fps processed, "
            f"{cur.counter('frames_dropped') - first.counter('frames_dropped')} dropped, "
            f"track p50 {trk if trk is not None else math.nan:.1f} ms, {len(done)} ACKs, "
            f"tracker {state.value if state else '?'}, service CPU {cpu / dt * 100:.0f} %")


def _stop(proc: subprocess.Popen[str]) -> None:
    """SIGTERM (the service shuts down cleanly), then wait; kill after 15 s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
