"""Closed-loop flight in simulation: camera component + mock autopilot (vehicle, gimbal, GCS).

Both run in one event loop and talk real MAVLink bytes over UDP loopback. The GCS role sends the
track command at :data:`flightsvc.lab.scenario.COMMAND_TIME_S` with the target's box as an operator
would draw it; the gimbal commands move the mock gimbal, whose reported attitude moves the
rendered view (the ``synthetic`` driver follows the attitude the autopilot reports).
:func:`loop_metrics` turns the per-frame log into settling time and overshoot.

With ``mqtt=`` the service also publishes tracks and health to that broker (``flightsvc demo
--mqtt URL``); an unreachable broker never stops the flight, :attr:`ClosedLoopResult.mqtt` says
what was published. ``during=`` runs a coroutine alongside the flight once the track command is
accepted (end-to-end tests use it to kill the broker, send MQTT commands, ...).
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flightsvc.lab.scenario import COMMAND_TIME_S, closed_loop_mock_config, closed_loop_spec
from flightsvc.lab.synthetic_driver import FrameTruth, SyntheticSource
from flightsvc.service import ComponentConfig, FlightService, FrameRecord
from flightsvc.trackers import make_tracker
from perception.types import Frame
from sim.mock_autopilot import Direction, Flavour, MockAutopilot, MockAutopilotRunner, Recorder

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttConfig, MqttStats
    from perception.tracking import Tracker

__all__ = ["ClosedLoopResult", "DuringFlight", "FlightRecord", "FlightSink", "LoopMetrics", "loop_metrics",
           "run_closed_loop", "with_truth"]

CAMERA_IDS = (1, 100)

DuringFlight = Callable[[FlightService, MockAutopilotRunner, SyntheticSource], Awaitable[None]]
"""``during(service, runner, camera)``: run alongside the flight from the accepted track command on
(``runner.mock`` is the autopilot, ``runner.mock.gcs`` its ground station, ``camera.truth(t_us)``
the scene's truth of a frame)."""


@dataclass(frozen=True, slots=True)
class FlightRecord(FrameRecord):
    """One frame of a simulated flight: what the service did (its :class:`FrameRecord`; the gimbal
    angles here are the attitude the frame was rendered from, the scene's truth) joined with what
    the scene knows of the same frame (the synthetic driver's truth)."""

    truth_box: tuple[float, float, float, float] | None
    truth_centre_px: tuple[float, float] | None
    truth_offset_ned_m: tuple[float, float, float] | None   # target minus camera position


FlightSink = Callable[[Frame, FlightRecord], None]
"""Sees every processed frame of a flight with its joined record (the demo's video)."""


def with_truth(record: FrameRecord, truth: FrameTruth | None) -> FlightRecord:
    """The service's record of a frame with the scene's truth of it (``None``: unknown)."""
    pitch, yaw = (truth.gimbal_pitch_yaw_rad if truth is not None
                  else (record.gimbal_pitch_rad, record.gimbal_yaw_rad))
    return FlightRecord(
        t_us=record.t_us,
        truth_box=truth.box.as_tuple() if truth is not None and truth.box is not None else None,
        truth_centre_px=truth.centre_px if truth is not None else None,
        truth_offset_ned_m=truth.target_offset_ned_m if truth is not None else None,
        track_box=record.track_box, state=record.state, gimbal_pitch_rad=pitch, gimbal_yaw_rad=yaw,
        process_ms=record.process_ms, geo_lat_lon=record.geo_lat_lon, enhanced_region=record.enhanced_region)


@dataclass(frozen=True, slots=True)
class LoopMetrics:
    """Image-centre error of the *true* target centre, as a fraction of the image width."""

    initial_offset: float          # |error| on the command frame
    settling_s: float              # first time in the band after the last exit past SETTLE_EXIT x band
    settling_frames: int | None    # processed frames from the command to that time (None: never)
    overshoot: float               # largest error past the centre on the far side (fraction of width)
    within_band_after_3s: float    # fraction of frames with |error| <= band, from 3 s on
    band: float
    frames: int


@dataclass(frozen=True, slots=True, eq=False)
class ClosedLoopResult:
    recorder: Recorder
    flavour: Flavour
    ack_result: int | None
    records: list[FlightRecord]
    command_t_us: int
    width: int
    height: int
    message_counts: dict[str, int]
    metrics: LoopMetrics
    status_rate_hz: float
    """CAMERA_TRACKING_IMAGE_STATUS rate the GCS received after asking for 2 Hz (NaN: < 2 messages)."""
    status_span_s: float
    mqtt: MqttStats | None = None
    """The service's MQTT counters at the end of the flight (``None``: no ``mqtt=``)."""
    ack_latency_ms: float = math.nan
    """Track command first sent → its final COMMAND_ACK, at the ground station (NaN: no ACK)."""


def _errors(records: list[FlightRecord], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(|error| in widths, signed x error in widths) per record; NaN where the target is out of view."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    mag = np.full(len(records), np.nan)
    ex = np.full(len(records), np.nan)
    for i, r in enumerate(records):
        if r.truth_centre_px is not None:
            u, v = r.truth_centre_px
            mag[i] = math.hypot(u - cx, v - cy) / width
            ex[i] = (u - cx) / width
    return mag, ex


SETTLE_EXIT = 1.5
"""A settled loop counts as unsettled again only past this multiple of the band."""


def loop_metrics(records: list[FlightRecord], command_t_us: int, width: int, height: int,
                 band: float = 0.05) -> LoopMetrics:
    """Settling, overshoot and time-in-band from the command frame on (target lost = out of band)."""
    recs = [r for r in records if r.t_us >= command_t_us]
    if not recs:
        raise ValueError("no frames after the command")
    t = np.array([(r.t_us - command_t_us) / 1e6 for r in recs])
    mag, ex = _errors(recs, width, height)
    out = ~(mag <= band)  # NaN (out of view) counts as outside
    # Settled: in the band, and never again outside SETTLE_EXIT x the band (hysteresis: a frame of
    # tracker-box jitter just past the band edge does not un-settle a loop that holds the target).
    exits = np.flatnonzero(~(mag <= SETTLE_EXIT * band))
    first = int(exits[-1]) + 1 if exits.size else 0
    inside = np.flatnonzero(~out[first:])
    settling, settling_frames = math.nan, None
    if inside.size:
        settling_frames = first + int(inside[0])
        settling = float(t[settling_frames])
    side = np.sign(ex[0]) if np.isfinite(ex[0]) else 0.0
    overshoot = float(np.nanmax(np.maximum(-side * ex, 0.0))) if side else math.nan
    late = ~out[t >= 3.0]
    return LoopMetrics(
        initial_offset=float(mag[0]), settling_s=settling, settling_frames=settling_frames,
        overshoot=overshoot,
        within_band_after_3s=float(late.mean()) if late.size else math.nan, band=band,
        frames=len(recs),
    )


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _alongside(flight: asyncio.Task[None], side: Awaitable[None]) -> None:
    """Wait for ``flight`` and ``side`` together, each to its end; the first to fail raises (``side``
    is then cancelled, ``flight`` is left to the caller)."""
    task = asyncio.ensure_future(side)
    try:
        await asyncio.wait({flight, task}, return_when=asyncio.FIRST_EXCEPTION)
        if task.done():
            task.result()
        await flight
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


async def run_closed_loop(flavour: Flavour, *, seed: int = 7, duration_s: float = 9.0,
                          tracker: str = "csrt", offset_norm: float = 0.33,
                          follow_target_sysid: int | None = None,
                          landing_target: bool = False, frame_sink: FlightSink | None = None,
                          events: bool = False, record_dir: Path | None = None,
                          mqtt: MqttConfig | None = None, during: DuringFlight | None = None,
                          tracker_factory: Callable[[str], Tracker] = make_tracker,
                          ) -> ClosedLoopResult:
    """Fly ``duration_s`` of the closed-loop scenario; the track command goes out at 1.5 s.
    ``events`` simulates the event camera too (the fusion trackers use it); ``record_dir``
    records the flight; ``mqtt`` publishes tracks and health there (a broker that is down only
    shows in :attr:`ClosedLoopResult.mqtt`); ``during`` runs alongside the flight after the
    command's ACK, and the flight's end waits for it (its failure fails the run);
    ``tracker_factory`` builds the tracker from its name (tests wrap it, e.g. to slow it down)."""
    spec = closed_loop_spec(seed=seed)
    mock = MockAutopilot(closed_loop_mock_config(spec, flavour, offset_norm=offset_norm))
    port = _free_udp_port()
    source = SyntheticSource(spec=spec, events=events, realtime=True)

    def sink(frame: Frame, record: FrameRecord) -> None:
        assert frame_sink is not None
        frame_sink(frame, with_truth(record, source.truth(record.t_us)))

    app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}", tracker=tracker,
                                        follow_target_sysid=follow_target_sysid,
                                        landing_target=landing_target),
                        source, frame_sink=sink if frame_sink is not None else None,
                        record_dir=record_dir, mqtt=mqtt,
                        tracker_factory=tracker_factory,
                        record_info={"scene": spec.name, "seed": seed})
    ack: int | None = None
    ack_latency_ms = math.nan
    command_t_us = 0
    async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{port}") as runner:
        flight = asyncio.create_task(app.run(duration_s=duration_s), name="camera-app")
        try:
            assert mock.gcs is not None
            gcs = mock.gcs

            def seen() -> FlightRecord | None:
                last = app.records[-1] if app.records else None
                return with_truth(last, source.truth(last.t_us)) if last is not None else None

            def ready() -> bool:
                cam = gcs.cameras.get(CAMERA_IDS)
                last = seen()
                # an operator commands once the camera shows video; here: once the tracker is
                # built and warmed up, so the first frames after the command are not stalled
                return (last is not None and last.truth_box is not None
                        and last.t_us >= COMMAND_TIME_S * 1e6 and app.perceiver.ready
                        and cam is not None and cam.discovered and app.gimbal.flavour is not None)

            await runner.wait_until(ready, timeout_s=COMMAND_TIME_S + 5.0)
            last = seen()
            assert last is not None and last.truth_box is not None
            x, y, w, h = last.truth_box
            W, H = spec.width_px, spec.height_px
            command_t_us = last.t_us
            handle = gcs.track_rectangle(CAMERA_IDS, x / W, y / H, (x + w) / W, (y + h) / H)
            await runner.wait_command(handle, timeout_s=5.0)
            ack = handle.result
            if handle.ack_us is not None and handle.sent_us:
                ack_latency_ms = (handle.ack_us - handle.sent_us[0]) / 1e3
            if during is not None:
                await _alongside(flight, during(app, runner, source))
            await flight
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
    times = [m.t_us for m in mock.recorder.messages("CAMERA_TRACKING_IMAGE_STATUS", Direction.RX)]
    span_s = (times[-1] - times[0]) / 1e6 if len(times) > 1 else 0.0
    records = [with_truth(r, source.truth(r.t_us)) for r in app.records]
    return ClosedLoopResult(
        recorder=mock.recorder, flavour=flavour, ack_result=ack, records=records,
        command_t_us=command_t_us,
        width=spec.width_px, height=spec.height_px, message_counts=dict(mock.recorder.counts()),
        metrics=loop_metrics(records, command_t_us, spec.width_px, spec.height_px),
        status_rate_hz=(len(times) - 1) / span_s if span_s > 0 else math.nan, status_span_s=span_s,
        mqtt=app.mqtt_stats, ack_latency_ms=ack_latency_ms,
    )
