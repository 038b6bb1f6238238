"""The flight service: a camera driver → the tracker → MAVLink camera component, gimbal, geolocation,
MQTT and recording.

``FlightService(config, source)`` takes any :class:`~flightsvc.drivers.FrameSource` (events too
when the driver has them: the tracker then gets ``Observation(t_us, frame, events)``). ``await
svc.run(duration_s)`` — or ``async with svc: await svc.wait()`` — enters the source, waits for its
first frame (the camera model comes from the source, the image size from that frame), then runs
one ``asyncio.TaskGroup`` of named tasks:

* ``frames``: one observation at a time from the source (the driver's own pump task fills a
  latest-wins frame slot and a bounded event queue, so a slow tracker drops frames, counted,
  and never grows memory); the tracker runs in the single ``perception`` worker thread, then
  come tracking status, the gimbal step, geolocation, MQTT and the recorder;
* ``mavlink-rx`` (commands, vehicle/gimbal telemetry in), ``mavlink-tick`` (heartbeats, the
  275/276 streams, FOLLOW/LANDING_TARGET at 100 Hz) and ``gimbal`` (gimbal-manager setpoints)
  when there is a link; ``mqtt`` with ``mqtt=``; ``health`` (a snapshot every second);
* the recorder writes in its own thread behind a bounded queue (``record_dir=``).

Metrics (:attr:`FlightService.stats`, a :class:`~flightsvc.stats.ServiceStats`) are observed where
things happen: ``capture`` (frame arrival in the driver's slot → taken by ``frames``), ``events``
(the frame's event packet assembled), ``track`` (tracker update, in the worker), ``frame_to_status``
and ``frame_to_gimbal`` (frame arrival → the first CAMERA_TRACKING_IMAGE_STATUS / gimbal setpoint
that carries that frame's result goes out), ``ack`` (COMMAND_LONG decoded → its COMMAND_ACK sent).
Counters, link and tracker gauges and CPU time by part are collected from their owners before each
health snapshot and scrape; ``metrics=`` serves them to Prometheus for the service's lifetime.

Nothing on the loop waits for perception or disk, so heartbeats and COMMAND_ACKs keep their
timing whatever the tracker costs. Vehicle and gimbal telemetry is applied frame-synchronously:
what has arrived when a frame is taken is the state its geolocation uses (not what arrives while
the tracker works), on the frames' clock (``now + offset``, the offset fixed at the first
frame), which is also the clock the recording's tlog is written on.

The run ends when the source ends, when ``duration_s`` is up or when it is cancelled
(SIGINT/SIGTERM in the CLI); every exit releases the gimbal and closes the recording readable.
A driver failure ends it with that error; a failure on one frame (tracker, geometry) is logged
with its traceback, counted in ``errors`` and the next frame goes on.

Replays (``replay=``, :mod:`flightsvc.replay`): before each frame the recorded telemetry the
flight had for it feeds the geolocation state (instead of the link's) and recorded track
commands are re-issued, so an as-fast-as-possible replay reproduces the recorded tracker output
and geolocation exactly.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import math
import queue
import sys
import threading
import time
from collections.abc import AsyncGenerator, Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Self, TypeVar

import numpy as np

from flightsvc.drivers import (
    ArrivalTimedSource,
    CameraModel,
    CpuAccountedSource,
    DriverError,
    EventSource,
    FrameSource,
    GimbalFollower,
    SourceStalledError,
    TruthSource,
    camera_model_of,
    event_role,
    observations,
)
from flightsvc.errors import ConfigError
from flightsvc.recording import CommandKind, RecordedCommand
from flightsvc.replay import CommandOrigin, Playback, ReplayInputs
from flightsvc.stats import MetricsEndpoint, ServiceStats, serve_prometheus
from flightsvc.synthetic import gimbal_attitude_from_state
from flightsvc.trackers import make_tracker
from mav_bridge import (
    CameraComponent,
    CameraConfig,
    CameraIntrinsicsPx,
    Codec,
    GeoFix,
    GeoStateCache,
    GeoStatusInput,
    GeoTracker,
    GimbalConfig,
    GimbalController,
    GimbalFlavour,
    GimbalState,
    LinkKind,
    MavlinkTransport,
    OperatorRequest,
    PidGains,
    SigningConfig,
    StopTrackingRequest,
    TrackingMode,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackStatusInput,
    geolocate,
    open_transport,
    parse_link_url,
    signing_timestamp,
)
from mav_bridge import TrackState as MavTrackState
from mav_bridge.geo import quat_to_euler_zyx
from mav_bridge.messages import (
    MavCmd,
    MavMessage,
    MsgId,
    as_gimbal_device_attitude_status,
    as_heartbeat,
    command_long,
)
from mav_bridge.targets import (
    LandingFlavour,
    TargetOutputs,
    TargetOutputsConfig,
    landing_angles_from_pixel,
    landing_flavour_from_autopilot,
)
from perception.boxes import clip_px, norm_to_px, px_to_norm, rect_norm_to_px
from perception.tracking import Tracker
from perception.types import BoxPx, Frame, Observation, TrackResult, TrackState

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttConfig, MqttPublisher, MqttStats

__all__ = ["CameraApp", "ComponentConfig", "FlightService", "FrameRecord", "FrameSink", "monotonic_us"]

log = logging.getLogger(__name__)

GIMBAL_DEVICE_ATTITUDE_STATUS_ID = 285
DEFAULT_POINT_RADIUS_NORM = 0.05
HEARTBEAT_FRESH_S = 3.0
"""The MAVLink link counts as up while the autopilot's last heartbeat is at most this old."""
DEFAULT_OUTBOUND_SYSID = 1
_OUTBOUND_KINDS = frozenset({LinkKind.UDP_OUT, LinkKind.TCP_OUT})

T = TypeVar("T")


def monotonic_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass(frozen=True, slots=True)
class ComponentConfig:
    """What ``flightsvc run`` configures; defaults work against the mock autopilot."""

    mavlink_url: str | None = "udpout://127.0.0.1:14550"
    """``None``: no MAVLink link at all (an offline replay)."""
    flavour: GimbalFlavour | None = None       # None: from the autopilot's heartbeat
    component_id: int = 100
    system_id: int | None = None               # None: learned from the autopilot's heartbeat
    tracker: str = "csrt"
    gimbal_rate_hz: float = 25.0
    gimbal_status_interval_us: int = 20_000    # asked of the autopilot (50 Hz) for rendering/geo
    terrain_alt_amsl_m: float | None = None    # None: home altitude from GLOBAL_POSITION_INT
    tick_s: float = 0.01
    gains: PidGains = field(default_factory=lambda: PidGains(kp=4.0, ki=1.5, kd=0.1,
                                                             max_integral_rate_rad_s=0.8))
    """Gimbal PID on angle error, both axes (tuned on the closed-loop scenario's 20 fps loop). The
    integral may carry up to 0.8 rad/s so a target circling at ~20-40 deg/s is followed without lag."""
    signing_key: bytes | None = field(default=None, repr=False)
    """MAVLink 2 signing key (32 bytes): sign everything we send, refuse unsigned/badly signed input."""
    allowed_system_ids: frozenset[int] | None = None
    """Only commands from these sysids are obeyed (``None``: any)."""
    follow_target_sysid: int | None = None
    """Send FOLLOW_TARGET from this second sysid (ArduPilot's FOLL_SYSID); ``None``: off."""
    landing_target: bool = False
    """Send LANDING_TARGET angles (precision landing on the tracked target); off by default."""
    release_after_lost_s: float = 3.0
    """Hand gimbal control back when the target has been lost this long."""
    max_rate_rad_s: float = math.radians(50.0)
    """Slew limit: faster swings blur the view and move the target too far between frames."""
    gimbal_control: bool = True
    """Take and steer the gimbal while tracking (a replay turns it off: its video is recorded)."""
    history_frames: int = 36_000
    """:attr:`FlightService.records` keeps the last this many frames (30 min at 20 fps)."""
    health_interval_s: float = 1.0
    perception_threads: int | None = 1
    """Intra-op threads of the tracker's numerical library (torch), set when a tracker that uses
    it is built. One: the fusion tracker needs a few ms per frame, and more threads spinning
    against the camera, recorder and event-simulator threads make it 50x slower on a loaded
    2-core computer. ``None``: leave the library's default."""


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """What happened on one frame (for summaries, plots and tests)."""

    t_us: int
    truth_box: tuple[float, float, float, float] | None
    truth_centre_px: tuple[float, float] | None
    truth_offset_ned_m: tuple[float, float, float] | None   # synthetic: target minus camera position
    track_box: tuple[float, float, float, float] | None
    state: TrackState
    gimbal_pitch_rad: float
    """The attitude the frame was rendered from (synthetic), else the last one reported; NaN: none."""
    gimbal_yaw_rad: float
    process_ms: float
    geo_lat_lon: tuple[float, float] | None


FrameSink = Callable[[Frame, FrameRecord], None]
"""Sees every processed frame with its record, in order, in a worker thread (the demo's video)."""


class _SourceEnded(Exception):  # noqa: N818 - a signal that ends the TaskGroup, not an error
    """The frame source delivered its last frame."""


@dataclass
class _Track:
    tracker: Tracker | None = None
    pending: tuple[CommandKind, BoxPx | None] | None = None
    """The last operator command since the previous frame; applied (and recorded) on the next."""
    generation: int = 0
    """Bumped by every command, so a tracker started before a stop is not installed after it."""
    mode_point: bool = False
    last: TrackResult | None = None


@dataclass(frozen=True, slots=True, eq=False)
class _Camera:
    """The parts that need the camera model (built on the first frame)."""

    model: CameraModel
    component: CameraComponent
    gimbal: GimbalController
    shadow: CameraComponent | None
    """Replays whose commands are in the tlog: a second component that reads them from it."""


class FlightService:
    """The tracking service on one frame source and (optionally) one MAVLink link."""

    def __init__(self, config: ComponentConfig, source: FrameSource, *,
                 replay: ReplayInputs | None = None,
                 tracker_factory: Callable[[str], Tracker] = make_tracker,
                 clock: Callable[[], int] = monotonic_us, frame_sink: FrameSink | None = None,
                 mqtt: MqttConfig | None = None, record_dir: Path | None = None,
                 record_info: Mapping[str, object] | None = None,
                 metrics: MetricsEndpoint | None = None) -> None:
        """``source`` is entered by :meth:`run`; ``replay`` feeds recorded telemetry and commands
        (:mod:`flightsvc.replay`); ``record_dir`` records the flight (canonical format, with
        ``record_info`` added to ``meta.json`` ``info``); ``metrics`` serves :attr:`stats` on
        ``http://HOST:PORT/metrics`` while it runs (port 0: a free one, see :attr:`metrics_port`)."""
        link_cfg = parse_link_url(config.mavlink_url) if config.mavlink_url is not None else None
        if config.system_id is None and link_cfg is not None and link_cfg.kind in _OUTBOUND_KINDS:
            # On an outbound link nothing arrives until we send, so we cannot wait for the
            # autopilot's heartbeat to learn its sysid: announce ourselves as system 1.
            log.warning("no --sysid on outbound link %s: using system id 1", config.mavlink_url)
            config = dataclasses.replace(config, system_id=DEFAULT_OUTBOUND_SYSID)
        self.config = config
        self.link_config = link_cfg
        self.source = source
        self.events: EventSource | None = event_role(source)
        # Optional capabilities, resolved once: runtime Protocol checks are slow on the frame path.
        self._arrival_source = source if isinstance(source, ArrivalTimedSource) else None
        self._truth_source = source if isinstance(source, TruthSource) else None
        self._replay = replay
        self._replay_codec = Codec(255, 190)  # decodes recorded telemetry; never sends
        self._tracker_factory = tracker_factory
        self._clock = clock
        self._frame_sink = frame_sink
        self._mqtt_config = mqtt
        self._mqtt: MqttPublisher | None = None
        self._mqtt_last: MqttPublisher | None = None  # kept after the run for its stats
        self._record_dir = record_dir
        self._record_info = dict(record_info or {})
        self._recorder: _RecorderThread | None = None
        self._link: MavlinkTransport | None = None
        self._perception: ThreadPoolExecutor | None = None
        signing = (SigningConfig(config.signing_key, initial_timestamp=signing_timestamp(time.time()))
                   if config.signing_key is not None else None)
        self.codec = Codec(config.system_id or DEFAULT_OUTBOUND_SYSID, config.component_id,
                           signing=signing)
        self.geo_state = GeoStateCache()
        """Vehicle/gimbal state as of the frame being processed (times on the frames' clock)."""
        self._telemetry_in: collections.deque[tuple[int, MavMessage]] = collections.deque(maxlen=4096)
        """Received since the last frame was taken: (frames'-clock time, message)."""
        self.geo_tracker = GeoTracker()
        self.targets = TargetOutputs(TargetOutputsConfig(component_id=config.component_id))
        self._targets_ready = False
        self._camera: _Camera | None = None
        self._track = _Track()
        self._history: collections.deque[FrameRecord] = collections.deque(maxlen=config.history_frames)
        self._lost_since_us: int | None = None
        self._last_geo: GeoStatusInput | None = None
        self._asked_gimbal_rate = False
        self._frame_offset_us = 0
        self._started: asyncio.Event | None = None
        self._ready = False
        self._runner: asyncio.Task[None] | None = None
        self.errors = 0
        self.last_health: dict[str, object] | None = None
        self.stats = ServiceStats()
        """Latency histograms, counters, gauges and CPU time (:mod:`flightsvc.stats`)."""
        self.stats.add_collector(self._collect_stats)
        self._metrics_endpoint = metrics
        self._metrics_port: int | None = None
        self._taken_ns = 0
        """When the frames task took the current frame from the source (``time.monotonic_ns``)."""
        self._origin_ns = 0
        """When the current frame arrived from the camera (its slot), else when it was taken."""
        self._status_origin_ns: int | None = None
        """Arrival of the frame whose result the tracking status holds, until a status carried it."""
        self._gimbal_origin_ns: int | None = None
        """Arrival of the frame the gimbal's rate command comes from, until a setpoint carried it."""
        self._setpoints_seen = 0
        self._autopilot_hb_ns: int | None = None
        self._perception_cpu_s = 0.0

    # ------------------------------------------------------------------ what tests and tools read

    @property
    def records(self) -> list[FrameRecord]:
        return list(self._history)

    def _parts(self) -> _Camera:
        if self._camera is None:
            raise RuntimeError("the service has not received its first frame yet")
        return self._camera

    @property
    def started(self) -> bool:
        """True once the first frame is in and the link and recorder are open (until the end)."""
        return self._ready

    @property
    def model(self) -> CameraModel:
        return self._parts().model

    @property
    def intrinsics(self) -> CameraIntrinsicsPx:
        return self._parts().model.intrinsics

    @property
    def component(self) -> CameraComponent:
        return self._parts().component

    @property
    def gimbal(self) -> GimbalController:
        return self._parts().gimbal

    @property
    def metrics_port(self) -> int | None:
        """The Prometheus endpoint's bound port while it serves (``None``: no endpoint)."""
        return self._metrics_port

    def component_geo(self) -> GeoStatusInput | None:
        """The latest target geolocation sent in CAMERA_TRACKING_GEO_STATUS (None when unknown)."""
        return self._last_geo

    @property
    def mqtt_stats(self) -> MqttStats | None:
        """The MQTT publisher's counters (live, or as it ended); ``None`` without MQTT or before it
        started."""
        return self._mqtt_last.stats if self._mqtt_last is not None else None

    def health(self) -> dict[str, object]:
        """The health message: tracker state, frame timing, source/link/recorder drop counters,
        and :meth:`ServiceStats.snapshot` (``latency_ms``, ``counters``, ``links``,
        ``tracker_state``, ``queues``, ``cpu_s``; schema in docs/ARCHITECTURE.md)."""
        recs = list(self._history)[-40:]
        last = self._track.last
        cam = self._camera
        src = self.source.stats
        return {
            "state": (last.state.value if last is not None else TrackState.IDLE.value),
            "frames": len(self._history),
            "process_ms_p50": float(np.median([r.process_ms for r in recs])) if recs else None,
            "frame_errors": self.errors,
            "source": {"name": self.source.name, "frames_received": src.frames_received,
                       "frames_dropped": src.frames_dropped,
                       "event_packets_dropped": src.event_packets_dropped,
                       "events_dropped": src.events_dropped},
            "mavlink": {"decoded": self.codec.stats.decoded, "bad_crc": self.codec.stats.bad_crc,
                        "garbage_bytes": self.codec.stats.garbage_bytes,
                        "unsigned_refused": self.codec.stats.unsigned_refused,
                        "autopilot_seen": cam is not None and cam.component.autopilot is not None},
            "gimbal": ({"state": cam.gimbal.state.name, "setpoints": cam.gimbal.stats.setpoints_sent}
                       if cam is not None else None),
            "recorder_dropped": self._recorder.dropped if self._recorder is not None else 0,
            **self.stats.snapshot(),
        }

    def _collect_stats(self) -> None:
        """Mirror what other objects count into :attr:`stats` (runs before each snapshot/scrape)."""
        st = self.stats
        src = self.source.stats
        st.set_counter("frames_received", src.frames_received)
        st.set_counter("frames_dropped", src.frames_dropped)
        st.set_counter("event_packets", src.event_packets_received)
        st.set_counter("event_packets_dropped", src.event_packets_dropped)
        st.set_counter("events_dropped", src.events_dropped)
        st.set_counter("frame_errors", self.errors)
        codec = self.codec.stats
        st.set_counter("mavlink_decoded", codec.decoded)
        st.set_counter("mavlink_bad_crc", codec.bad_crc)
        st.set_counter("mavlink_garbage_bytes", codec.garbage_bytes)
        st.set_counter("mavlink_unsigned_refused", codec.unsigned_refused)
        if self._recorder is not None:
            st.set_counter("recorder_dropped", self._recorder.dropped)
            st.set_queue_depth("recorder", self._recorder.depth)
        pub = self._mqtt_last  # its counters stay readable after the publisher closed
        if pub is not None:
            mq = pub.stats
            st.set_counter("mqtt_published", mq.published)
            st.set_counter("mqtt_dropped", mq.dropped)
            st.set_counter("mqtt_reconnects", max(mq.connects - 1, 0))
            st.set_queue_depth("mqtt", pub.queued)
        if self._mqtt_config is not None:
            st.set_link("mqtt", self._mqtt is not None and self._mqtt.connected)
        if self.link_config is not None:
            hb = self._autopilot_hb_ns
            st.set_link("mavlink", hb is not None
                        and time.monotonic_ns() - hb <= HEARTBEAT_FRESH_S * 1e9)
        last = self._track.last
        st.set_tracker_state(last.state if last is not None else TrackState.IDLE)
        st.set_cpu_seconds("process", time.process_time())
        st.set_cpu_seconds("perception", self._perception_cpu_s)
        if isinstance(self.source, CpuAccountedSource):
            for part, seconds in self.source.cpu_seconds().items():
                st.set_cpu_seconds(f"source_{part}", seconds)

    # ------------------------------------------------------------------ running

    async def __aenter__(self) -> Self:
        """Start :meth:`run` in a task and return once the first frame is in (or it failed)."""
        self._started = asyncio.Event()
        self._runner = asyncio.create_task(self.run(), name="flight-service")
        started = asyncio.create_task(self._started.wait(), name="flight-service-started")
        try:
            await asyncio.wait({self._runner, started}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            started.cancel()
        if self._runner.done():
            self._runner.result()  # raises what stopped it before the first frame
        return self

    async def wait(self) -> None:
        """Until the service ends by itself (its source ended) or fails."""
        if self._runner is None:
            raise RuntimeError("use 'async with' first")
        await asyncio.shield(self._runner)

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        runner, self._runner = self._runner, None
        if runner is None:
            return
        runner.cancel()
        try:
            await runner
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                raise

    async def run(self, duration_s: float | None = None) -> None:
        """Run until the source ends, ``duration_s`` has passed, or cancellation; then release the
        gimbal and close the recording. Driver failures raise (``DriverError``...)."""
        deadline = asyncio.timeout(duration_s)
        try:
            async with deadline:
                await self._run()
        except TimeoutError:
            if not deadline.expired():
                raise

    async def _run(self) -> None:
        async with contextlib.AsyncExitStack() as stack:
            ep = self._metrics_endpoint
            if ep is not None:  # first: a port that cannot be bound fails the start at once
                try:
                    server = await stack.enter_async_context(
                        serve_prometheus(self.stats, ep.host, ep.port))
                except OSError as exc:
                    raise ConfigError("metrics.listen", f"cannot serve metrics on {ep}: "
                                                        f"{exc.strerror or exc}") from None
                self._metrics_port = server.port
                stack.callback(setattr, self, "_metrics_port", None)
            await stack.enter_async_context(self.source)
            obs_iter = observations(self.source, self.events, on_frame=self._on_frame)
            stack.push_async_callback(obs_iter.aclose)
            first = await self._next(obs_iter)
            if first is None:
                log.warning("source %s delivered no frame", self.source.name)
                return
            first_us = self._clock()
            self._frame_offset_us = first.t_us - first_us
            self._camera = self._build_camera(first)
            self._perception = ThreadPoolExecutor(1, thread_name_prefix="perception")
            stack.callback(self._perception.shutdown, wait=False, cancel_futures=True)
            # load the tracker's libraries and weights now, not on the operator's first command
            self._perception.submit(self._in_perception, self._build_tracker)
            if self.link_config is not None:
                self._link = await stack.enter_async_context(open_transport(self.link_config,
                                                                             self.codec))
            if self._record_dir is not None:
                info = {"source": self.source.name, "tracker": self.config.tracker,
                        **self._record_info}
                try:
                    self._recorder = _RecorderThread(
                        self._record_dir, self.model,
                        self.events.sensor_size if self.events else None, info)
                except OSError as exc:  # a directory that holds a recording, or is not writable
                    raise ConfigError("record.dir", f"cannot record to {self._record_dir}: "
                                                    f"{exc}") from None
                stack.callback(self._recorder.close)
            stack.callback(self._release_gimbal)
            playback = Playback(self._replay) if self._replay is not None else None
            log.info("%s camera %dx%d (hfov %.1f deg, %g fps)%s", self.source.name,
                     self.model.width_px, self.model.height_px,
                     math.degrees(self.intrinsics.hfov_rad), self.model.fps,
                     ", with events" if self.events else "")
            self._ready = True
            if self._started is not None:
                self._started.set()
            try:
                await self._serve(obs_iter, first, playback)
            finally:
                self._ready = False

    def _on_frame(self, frame: Frame) -> None:  # noqa: ARG002 - observations() callback
        """A frame was just taken from the source: the ``capture`` latency and the frame's origin."""
        self._taken_ns = time.monotonic_ns()
        src = self._arrival_source
        arrival = src.frame_arrival_ns if src is not None else None
        if arrival is not None and arrival <= self._taken_ns:
            self.stats.observe("capture", (self._taken_ns - arrival) / 1e6)
            self._origin_ns = arrival
        else:
            self._origin_ns = self._taken_ns

    async def _next(self, obs_iter: AsyncGenerator[Observation, None]) -> Observation | None:
        try:
            obs = await anext(obs_iter, None)
        except SourceStalledError as exc:
            raise DriverError(self.source.name, str(exc)) from None
        if obs is not None:
            self.stats.inc("frames")
            if obs.events is not None:
                self.stats.observe("events", (time.monotonic_ns() - self._taken_ns) / 1e6)
                self.stats.inc("events", len(obs.events))
        return obs

    async def _serve(self, obs_iter: AsyncGenerator[Observation, None], first: Observation,
                     playback: Playback | None) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._frame_loop(obs_iter, first, playback), name="frames")
                if self._link is not None:
                    tg.create_task(self._rx_loop(self._link), name="mavlink-rx")
                    tg.create_task(self._tick_loop(self._link), name="mavlink-tick")
                    tg.create_task(self._gimbal_loop(self._link), name="gimbal")
                if self._mqtt_config is not None:
                    tg.create_task(self._mqtt_loop(), name="mqtt")
                tg.create_task(self._health_loop(), name="health")
        except ExceptionGroup as group:
            _, rest = group.split(_SourceEnded)
            if rest is None:
                log.info("source %s ended after %d frames", self.source.name,
                         self.source.stats.frames_received)
                return
            leaves = _leaves(rest)
            if len(leaves) == 1:
                raise leaves[0] from None
            raise rest from None

    def _build_camera(self, first: Observation) -> _Camera:
        assert first.frame is not None  # observations() always carries the frame
        model = camera_model_of(self.source, first.frame)
        cfg, k = self.config, model.intrinsics
        component = CameraComponent(CameraConfig(
            component_id=cfg.component_id, system_id=cfg.system_id, resolution_h_px=k.width,
            resolution_v_px=k.height, gimbal_device_id=1, allowed_system_ids=cfg.allowed_system_ids))
        gimbal = GimbalController(GimbalConfig(
            component_id=cfg.component_id, system_id=cfg.system_id, flavour=cfg.flavour,
            hfov_rad=k.hfov_rad, vfov_rad=k.vfov_rad, rate_hz=cfg.gimbal_rate_hz, yaw=cfg.gains,
            pitch=cfg.gains, max_rate_rad_s=cfg.max_rate_rad_s,
        ))
        shadow = None
        if self._replay is not None and self._replay.origin is CommandOrigin.TLOG:
            shadow = CameraComponent(CameraConfig(component_id=cfg.component_id,
                                                  resolution_h_px=k.width, resolution_v_px=k.height))
        return _Camera(model, component, gimbal, shadow)

    # ------------------------------------------------------------------ MAVLink

    def _frame_time_us(self, now_us: int) -> int:
        """``now_us`` (our clock) on the frames' clock, as the recording keeps its telemetry."""
        return max(0, now_us + self._frame_offset_us)

    def _send(self, msgs: list[MavMessage], source: tuple[int, int] | None) -> None:
        link = self._link
        if link is None:
            return
        for msg in msgs:
            link.send(msg, source=source)
            self._record_mavlink(msg)
            if self._status_origin_ns is not None \
                    and msg.get_msgId() == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
                self.stats.observe("frame_to_status",
                                   (time.monotonic_ns() - self._status_origin_ns) / 1e6)
                self._status_origin_ns = None

    def _send_gimbal(self, msgs: list[MavMessage]) -> None:
        if self.config.gimbal_control:
            self._send(msgs, self.gimbal.source)
            sent = self.gimbal.stats.setpoints_sent
            if sent != self._setpoints_seen:
                self._setpoints_seen = sent
                if self._gimbal_origin_ns is not None and self._link is not None:
                    self.stats.observe("frame_to_gimbal",
                                       (time.monotonic_ns() - self._gimbal_origin_ns) / 1e6)
                    self._gimbal_origin_ns = None

    def _record_mavlink(self, msg: MavMessage, t_us: int | None = None) -> None:
        """Live link traffic into the recording at ``t_us`` (frames' clock; default now). A
        replay records the replayed telemetry instead."""
        if self._recorder is not None and self._replay is None:
            self._recorder.mavlink(t_us if t_us is not None else self._frame_time_us(self._clock()),
                                   msg)

    def _release_gimbal(self) -> None:
        if self._camera is not None:
            self._send_gimbal(self.gimbal.stop(self._clock()))

    async def _rx_loop(self, link: MavlinkTransport) -> None:
        follower = self.source if isinstance(self.source, GimbalFollower) else None
        while True:
            msg, rx_ns = await link.recv_timed()
            now = self._clock()
            frame_us = self._frame_time_us(now)
            self._record_mavlink(msg, frame_us)
            replies = self.component.handle(msg, now)
            self._send(replies, self.component.source)
            if any(m.get_msgId() == MsgId.COMMAND_ACK for m in replies):
                self.stats.observe("ack", (time.monotonic_ns() - rx_ns) / 1e6)
            hb = as_heartbeat(msg)
            autopilot = self.component.autopilot
            if hb is not None and autopilot is not None and hb.probably_vehicle \
                    and hb.src_system == autopilot.src_system:
                self._autopilot_hb_ns = rx_ns
            self._send_gimbal(self.gimbal.handle(msg, now))
            if self._replay is None:  # a replay's vehicle and gimbal are the recorded ones
                self._telemetry_in.append((frame_us, msg))
                status = as_gimbal_device_attitude_status(msg) if follower is not None else None
                if follower is not None and status is not None:
                    g = GimbalState.from_message(status, now)
                    if g.valid:
                        follower.set_gimbal(gimbal_attitude_from_state(g))
            self._apply_requests(self.component.drain_requests(), now)

    async def _tick_loop(self, link: MavlinkTransport) -> None:
        while True:
            now = self._clock()
            self._send(self.component.poll(now), self.component.source)
            self._maybe_configure_targets()
            for msg, source in self.targets.poll(now):
                link.send(msg, source=source)
                self._record_mavlink(msg)
            await asyncio.sleep(self.config.tick_s)

    async def _gimbal_loop(self, link: MavlinkTransport) -> None:
        while True:
            self._send_gimbal(self.gimbal.poll(self._clock()))
            self._maybe_ask_gimbal_rate(link)
            await asyncio.sleep(self.config.tick_s)

    def _maybe_configure_targets(self) -> None:
        """FOLLOW_TARGET / LANDING_TARGET need our sysid and the stack (frames differ): set them up
        once both are known. Both outputs stay off unless configured."""
        cfg = self.config
        if self._targets_ready or (cfg.follow_target_sysid is None and not cfg.landing_target):
            return
        src, hb = self.component.source, self.component.autopilot
        if src is None or hb is None:
            return
        flavour = (LandingFlavour.PX4 if cfg.flavour is GimbalFlavour.PX4 else
                   LandingFlavour.ARDUPILOT if cfg.flavour is not None else
                   landing_flavour_from_autopilot(hb.autopilot) or LandingFlavour.ARDUPILOT)
        self.targets = TargetOutputs(TargetOutputsConfig(
            follow_target=cfg.follow_target_sysid is not None, follow_sysid=cfg.follow_target_sysid,
            landing_target=cfg.landing_target, landing_flavour=flavour,
            system_id=src[0], component_id=src[1],
        ))
        self._targets_ready = True
        log.info("target outputs: follow_target=%s landing_target=%s (%s)",
                 cfg.follow_target_sysid, cfg.landing_target, flavour.name)

    def _maybe_ask_gimbal_rate(self, link: MavlinkTransport) -> None:
        """Ask the autopilot for GIMBAL_DEVICE_ATTITUDE_STATUS at the rate rendering/geo need."""
        hb = self.component.autopilot
        src = self.component.source
        if self._asked_gimbal_rate or self._replay is not None or hb is None or src is None:
            return
        self._asked_gimbal_rate = True
        msg = command_long(
            target_system=hb.src_system, target_component=hb.src_component,
            command=MavCmd.SET_MESSAGE_INTERVAL,
            params=(GIMBAL_DEVICE_ATTITUDE_STATUS_ID, self.config.gimbal_status_interval_us),
        )
        link.send(msg, source=src)
        self._record_mavlink(msg)

    async def _mqtt_loop(self) -> None:
        from flightsvc.mqtt import MqttPublisher, StopCommand, TrackCommand

        assert self._mqtt_config is not None
        async with MqttPublisher(self._mqtt_config, health_source=self.health) as pub:
            self._mqtt = self._mqtt_last = pub
            try:
                async for cmd in pub.commands():
                    now = self._clock()
                    if isinstance(cmd, TrackCommand):
                        k = self.intrinsics
                        self._start_track(norm_to_px(cmd.box_norm, k.width, k.height), point=False,
                                          now_us=now)
                    elif isinstance(cmd, StopCommand):
                        log.info("stop tracking (MQTT)")
                        self._stop_track(now)
            finally:
                self._mqtt = None

    async def _health_loop(self) -> None:
        last = (0, 0, 0)
        while True:
            await asyncio.sleep(self.config.health_interval_s)
            self.last_health = self.health()
            stats = self.source.stats
            recorder = self._recorder.dropped if self._recorder is not None else 0
            now = (stats.frames_dropped, stats.events_dropped, recorder)
            if now[1] > last[1] or now[2] > last[2]:
                log.warning("dropped in the last %.0f s: %d events (event queue full), %d recorder "
                            "items (disk too slow)", self.config.health_interval_s,
                            now[1] - last[1], now[2] - last[2])
            if now[0] > last[0]:
                log.debug("%d frames dropped (tracker slower than the camera)", now[0] - last[0])
            last = now

    # ------------------------------------------------------------------ operator commands

    def _apply_requests(self, requests: list[OperatorRequest], now_us: int) -> None:
        k = self.intrinsics
        w, h = k.width, k.height
        for req in requests:
            if isinstance(req, TrackRectangleRequest):
                box = rect_norm_to_px(req.top_left_x, req.top_left_y, req.bottom_right_x,
                                      req.bottom_right_y, w, h)
                self._start_track(box, point=False, now_us=now_us)
            elif isinstance(req, TrackPointRequest):
                r = (req.radius if req.radius is not None else DEFAULT_POINT_RADIUS_NORM) * w
                box = BoxPx(req.x * w - r, req.y * h - r, 2 * r, 2 * r)
                self._start_track(clip_px(box, w, h) or box, point=True, now_us=now_us)
            elif isinstance(req, StopTrackingRequest):
                log.info("stop tracking (from %s)", req.source)
                self._stop_track(now_us)

    def _stop_track(self, now_us: int) -> None:
        self.stats.inc("commands")
        self._status_origin_ns = self._gimbal_origin_ns = None
        tr = self._track
        tr.tracker = None
        tr.pending = (CommandKind.STOP, None)
        tr.generation += 1
        tr.last = None
        self.component.update_track(TrackStatusInput(now_us, MavTrackState.IDLE))
        self.geo_tracker.reset()
        self._last_geo = None
        self.component.update_geo(None)
        self.targets.clear()
        self._send_gimbal(self.gimbal.stop(now_us))

    def _start_track(self, box: BoxPx, *, point: bool, now_us: int) -> None:
        log.info("track %s %s", "point" if point else "rectangle", box)
        self.stats.inc("commands")
        self._status_origin_ns = self._gimbal_origin_ns = None
        tr = self._track
        tr.pending = (CommandKind.POINT if point else CommandKind.RECTANGLE, box)
        tr.generation += 1
        tr.mode_point = point
        self.geo_tracker.reset()
        # Report the requested target as ACTIVE at once: the tracker starts on the next frame, and a
        # ground station should not see IDLE right after its command was accepted.
        self.component.update_track(self._track_status(now_us, MavTrackState.ACTIVE, box))
        self._send_gimbal(self.gimbal.start(now_us))

    def _take_command(self, t_us: int) -> RecordedCommand | None:
        pending, self._track.pending = self._track.pending, None
        return RecordedCommand(t_us, *pending) if pending is not None else None

    def _take_telemetry(self, t_us: int, now_us: int, playback: Playback | None) -> int:
        """Bring the vehicle/gimbal state up to the frame at ``t_us`` taken at ``now_us``; returns
        the frames'-clock time the state is as of. Live: what has arrived; replay: the recorded
        telemetry up to the time the flight had it for that frame, then its commands."""
        if playback is None:
            while self._telemetry_in:
                frame_us, msg = self._telemetry_in.popleft()
                self.geo_state.handle(msg, frame_us)
            return self._frame_time_us(now_us)
        state_us = playback.state_time(t_us)
        shadow = self._parts().shadow
        for rec in playback.telemetry_until(state_us):
            for msg in self._replay_codec.feed(rec.data, datagram=True):
                self.geo_state.handle(msg, rec.t_us)
                if shadow is not None:
                    shadow.handle(msg, rec.t_us)
            if shadow is not None:
                self._apply_requests(shadow.drain_requests(), now_us)
            if self._recorder is not None:
                self._recorder.mavlink_bytes(rec.t_us, rec.data)
        for cmd in playback.commands_until(t_us):
            if cmd.box is None:
                self._stop_track(now_us)
            else:
                self._start_track(cmd.box, point=cmd.kind is CommandKind.POINT, now_us=now_us)
        return state_us

    # ------------------------------------------------------------------ frames

    async def _frame_loop(self, obs_iter: AsyncGenerator[Observation, None], first: Observation,
                          playback: Playback | None) -> None:
        obs: Observation | None = first
        while obs is not None:
            t0 = self._clock()
            state_us = self._take_telemetry(obs.t_us, t0, playback)
            try:
                await self._process(obs, t0, state_us, self._origin_ns)
            except Exception:  # the per-frame boundary: one bad frame must not stop the service
                self.errors += 1
                log.exception("processing the frame at %d us failed", obs.t_us)
            obs = await self._next(obs_iter)
        raise _SourceEnded

    def _build_tracker(self) -> Tracker:
        """Perception thread: a fresh tracker (the first one imports torch and loads weights: a
        second or more, so the service builds one at start to have that done)."""
        tracker = self._tracker_factory(self.config.tracker)
        torch = sys.modules.get("torch")
        if torch is not None and self.config.perception_threads is not None:
            torch.set_num_threads(self.config.perception_threads)
        return tracker

    async def _perceive(self, fn: Callable[..., T], *args: object) -> T:
        """Run ``fn(*args)`` in the perception worker thread (its CPU time counted)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._perception, self._in_perception, fn, *args)

    def _in_perception(self, fn: Callable[..., T], *args: object) -> T:
        """Perception thread: ``fn(*args)``, adding the thread's CPU time to the account (the one
        worker thread is the only writer)."""
        cpu0 = time.thread_time()
        try:
            return fn(*args)
        finally:
            self._perception_cpu_s += time.thread_time() - cpu0

    def _update_tracker(self, tracker: Tracker, obs: Observation) -> TrackResult:
        """Perception thread: one tracker update, timed into the ``track`` stage."""
        with self.stats.timed("track"):
            return tracker.update(obs)

    async def _process(self, obs: Observation, t0: int, state_us: int, origin_ns: int) -> None:
        assert obs.frame is not None
        tr = self._track
        command = self._take_command(obs.t_us)
        result: TrackResult | None = None
        if command is not None and command.box is not None:
            generation = tr.generation
            tracker = await self._perceive(self._build_tracker)
            await self._perceive(tracker.initialize, obs, command.box)
            if tr.generation == generation:  # no stop/new target while it was starting
                tr.tracker = tracker
            result = TrackResult(obs.t_us, command.box, 1.0, TrackState.TRACKING)
        elif tr.tracker is not None:
            result = await self._perceive(self._update_tracker, tr.tracker, obs)
        now = self._clock()
        tr.last = result
        fix = self._publish(result, now, state_us, t0, origin_ns)
        truth = self._truth_source.truth(obs.t_us) if self._truth_source is not None else None
        pitch_yaw = truth.gimbal_pitch_yaw_rad if truth is not None else None
        if pitch_yaw is None:
            g = self.geo_state.gimbal()
            pitch_yaw = (quat_to_euler_zyx(g.q_wxyz)[1:] if g is not None and g.valid
                         else (math.nan, math.nan))
        record = FrameRecord(
            t_us=obs.t_us,
            truth_box=truth.box.as_tuple() if truth is not None and truth.box else None,
            truth_centre_px=truth.centre_px if truth is not None else None,
            truth_offset_ned_m=truth.target_offset_ned_m if truth is not None else None,
            track_box=result.box.as_tuple() if result is not None and result.box else None,
            state=result.state if result is not None else TrackState.IDLE,
            gimbal_pitch_rad=pitch_yaw[0], gimbal_yaw_rad=pitch_yaw[1],
            process_ms=(now - t0) / 1e3,
            geo_lat_lon=(fix.lat_deg, fix.lon_deg) if fix is not None else None,
        )
        self._history.append(record)
        if self._mqtt is not None and result is not None:
            self._mqtt.publish_track(result, self.model.width_px, self.model.height_px,
                                     self.component_geo())
        if self._recorder is not None:
            self._recorder.frame(_FrameItem(
                obs, truth.box if truth is not None else None, result, command, state_us,
                (fix.lat_deg, fix.lon_deg, fix.alt_amsl_m) if fix is not None else None))
        if self._frame_sink is not None:
            await asyncio.to_thread(self._frame_sink, obs.frame, record)

    def _track_status(self, now_us: int, state: MavTrackState, box: BoxPx) -> TrackStatusInput:
        """CAMERA_TRACKING_IMAGE_STATUS input for ``box`` (clipped, normalised; POINT mode reports
        the box centre and half its width as the radius)."""
        w, h = self.model.width_px, self.model.height_px
        x, y, bw, bh = px_to_norm(clip_px(box, w, h) or box, w, h).as_tuple()
        if self._track.mode_point:
            return TrackStatusInput(now_us, state, (x, y, bw, bh), mode=TrackingMode.POINT,
                                    point_norm=(x + bw / 2, y + bh / 2), radius_norm=bw / 2)
        return TrackStatusInput(now_us, state, (x, y, bw, bh))

    def _publish(self, result: TrackResult | None, now_us: int, state_us: int,
                 taken_us: int, origin_ns: int) -> GeoFix | None:
        """Tracker result → tracking status, gimbal step and geolocation; returns the geo fix.

        ``now_us`` is our clock (status, gimbal, outputs); ``state_us`` the frames'-clock time the
        vehicle and gimbal state is as of (:meth:`_take_telemetry`), which is when the frame was
        taken, ``taken_us``, on our clock: geolocation runs on the former (so a replay repeats it
        exactly), what goes out is stamped with the latter. ``origin_ns`` (monotonic) is when the
        frame arrived: the status and the setpoint carrying this result are timed from it."""
        if result is None or self._track.tracker is None:
            return None
        k = self.intrinsics
        box = result.box
        # a later frame's result supersedes one that has not gone out yet
        self._status_origin_ns = self._gimbal_origin_ns = origin_ns
        if box is None or result.state is TrackState.LOST:
            self.component.update_track(TrackStatusInput(now_us, MavTrackState.ERROR))
            self.component.update_geo(None)
            self.targets.clear()
            if self._lost_since_us is None:
                self._lost_since_us = now_us
            if now_us - self._lost_since_us > self.config.release_after_lost_s * 1e6:
                release = self.gimbal.stop(now_us)  # idempotent: empty once released
                if release and self.config.gimbal_control:
                    log.info("target lost for %.1f s: releasing the gimbal",
                             self.config.release_after_lost_s)
                self._send_gimbal(release)
            else:
                self._send_gimbal(self.gimbal.step(math.nan, math.nan, now_us, False))
            return None
        self._lost_since_us = None
        state = MavTrackState.COASTING if result.state is TrackState.COASTING else MavTrackState.ACTIVE
        u = box.x + (box.w - 1) / 2.0
        v = box.y + (box.h - 1) / 2.0
        self.component.update_track(self._track_status(now_us, state, box))
        ex = (u - k.cx) / k.width
        ey = (v - k.cy) / k.height
        # A coasting box is held, not predicted: steering on it would chase a stale position.
        self._send_gimbal(self.gimbal.step(ex, ey, now_us, state is MavTrackState.ACTIVE,
                                           target_size_norm=(box.w / k.width, box.h / k.height)))
        terrain = (self.config.terrain_alt_amsl_m if self.config.terrain_alt_amsl_m is not None
                   else self.geo_state.home_alt_amsl_m())
        if terrain is None:
            return None
        vehicle, gimbal_state = self.geo_state.vehicle(), self.geo_state.gimbal()
        fix = geolocate(u, v, k, vehicle, gimbal_state, terrain, state_us)
        geo_status = self.geo_tracker.update(fix)
        if geo_status is not None:
            geo_status = dataclasses.replace(geo_status, t_us=taken_us)
        self._last_geo = geo_status
        self.component.update_geo(geo_status)
        self.targets.update_geo(geo_status, now_us)
        angles = (landing_angles_from_pixel(u, v, k, vehicle, gimbal_state,
                                            box_w_px=box.w, box_h_px=box.h, now_us=state_us)
                  if vehicle is not None else None)
        if angles is None:
            self.targets.update_angles(math.nan, math.nan, math.nan, math.nan, math.nan, now_us)
        else:
            self.targets.update_angles(angles.angle_x_rad, angles.angle_y_rad,
                                       fix.slant_range_m if fix is not None else math.nan,
                                       angles.size_x_rad, angles.size_y_rad, now_us)
        return fix


CameraApp = FlightService
"""The earlier name of :class:`FlightService`."""


def _leaves(group: BaseExceptionGroup[BaseException]) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


@dataclass(frozen=True, slots=True, eq=False)
class _FrameItem:
    """One processed frame for the recorder: observation, truth, tracker output, the command
    that took effect on it, and the target's geolocation (lat, lon, alt) from the state at
    ``state_us``."""

    obs: Observation
    truth: BoxPx | None
    result: TrackResult | None
    command: RecordedCommand | None
    state_us: int
    geo: tuple[float, float, float] | None


@dataclass(frozen=True, slots=True)
class _MavItem:
    t_us: int
    data: bytes


class _RecorderThread:
    """Runs the :class:`~flightsvc.recording.Recorder` in its own thread behind a bounded queue,
    so PNG encoding and file flushes never delay heartbeats or ACKs. A full queue (disk too slow)
    drops the newest item and counts it; :meth:`close` drains what is queued."""

    def __init__(self, directory: Path, model: CameraModel, event_sensor: tuple[int, int] | None,
                 info: Mapping[str, object], *, queue_size: int = 2000) -> None:
        from flightsvc.io.sequence import CameraInfo
        from flightsvc.recording import Recorder

        k = model.intrinsics
        self._rec = Recorder(directory, width=k.width, height=k.height, modality=model.modality,
                             fps=model.fps, event_sensor=event_sensor,
                             camera=CameraInfo(k.fx, k.fy, k.cx, k.cy), info=info)
        self._rec.open()
        self._q: queue.Queue[_FrameItem | _MavItem | None] = queue.Queue(queue_size)
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _put(self, item: _FrameItem | _MavItem) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    @property
    def depth(self) -> int:
        """Items waiting to be written."""
        return self._q.qsize()

    def frame(self, item: _FrameItem) -> None:
        self._put(item)

    def mavlink(self, t_us: int, msg: MavMessage) -> None:
        buf = msg.get_msgbuf()
        if buf:
            self._put(_MavItem(t_us, bytes(buf)))

    def mavlink_bytes(self, t_us: int, data: bytes) -> None:
        self._put(_MavItem(t_us, data))

    def _write(self, item: _FrameItem | _MavItem) -> None:
        rec = self._rec
        if isinstance(item, _MavItem):
            rec.write_mavlink(item.t_us, item.data)
            return
        obs = item.obs
        assert obs.frame is not None
        if obs.events is not None and rec.event_sensor is not None:
            rec.write_events(obs.events)
        if item.command is not None:
            rec.write_command(item.command)
        rec.write_frame(obs.frame, truth=item.truth)
        rec.write_track(item.result, t_us=obs.t_us)
        rec.write_geo(obs.t_us, item.state_us, item.geo)

    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            try:
                self._write(item)
            except (OSError, ValueError):
                self.dropped += 1
                log.exception("recording failed for one %s", type(item).__name__.strip("_"))

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=30.0)
        self._rec.close()
