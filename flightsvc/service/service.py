"""The flight service: assembles the stages and supervises them in one TaskGroup.

Where a processed frame goes after the MAVLink outputs is :mod:`flightsvc.service.frame_outputs`,
operator commands go through :mod:`flightsvc.service.commands` and the TaskGroup's supervision is
:mod:`flightsvc.service.supervise`.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import logging
import math
import time
from collections.abc import AsyncGenerator, Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from flightsvc.drivers import AnnotatedSource, CameraModel, FrameSource, GimbalFollower, camera_model_of
from flightsvc.errors import ConfigError
from flightsvc.recording import CommandKind
from flightsvc.replay import CommandOrigin, Playback, ReplayInputs
from flightsvc.service.act import Actuator, Outbox
from flightsvc.service.commands import OperatorCommands
from flightsvc.service.config import ComponentConfig
from flightsvc.service.frame_outputs import FrameOutputs
from flightsvc.service.lifecycle import Lifecycle
from flightsvc.service.observe import Intake
from flightsvc.service.perceive import Perceiver
from flightsvc.service.publish import DropWatch, ErrorTally, Vitals, collect_stats, health
from flightsvc.service.records import FrameRecord, FrameSink
from flightsvc.service.supervise import Loop, SourceEnded, every_tick, supervise
from flightsvc.service.video_outputs import VideoOutputs
from flightsvc.stats import MetricsEndpoint, PrometheusServer, ServiceStats, serve_prometheus
from flightsvc.stats.server import WsgiApp
from flightsvc.trackers import make_tracker
from flightsvc.video import PREVIEW_PATH, VideoMode
from mav_bridge import (
    CameraComponent,
    Codec,
    GeoFix,
    GeoStatusInput,
    GimbalController,
    LinkConfig,
    LinkKind,
    MavlinkTransport,
    SigningConfig,
    open_transport,
    parse_link_url,
    signing_timestamp,
)
from mav_bridge.messages import MavMessage, MsgId, as_heartbeat
from perception.boxes import norm_to_px
from perception.tracking import Tracker
from perception.types import BoxNorm, Observation, TrackResult
from pinhole import Intrinsics

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttConfig, MqttStats

__all__ = ["FlightService", "monotonic_us"]

log = logging.getLogger("flightsvc.service")

DEFAULT_OUTBOUND_SYSID = 1
_OUTBOUND_KINDS = frozenset({LinkKind.UDP_OUT, LinkKind.TCP_OUT})


def monotonic_us() -> int:
    return time.monotonic_ns() // 1000


def _with_link(config: ComponentConfig) -> tuple[ComponentConfig, LinkConfig | None]:
    """The config and its parsed link. On an outbound link nothing arrives until we send, so we
    cannot wait for the autopilot's heartbeat to learn its sysid: we announce ourselves as 1."""
    link_cfg = parse_link_url(config.mavlink_url) if config.mavlink_url is not None else None
    if config.system_id is None and link_cfg is not None and link_cfg.kind in _OUTBOUND_KINDS:
        log.warning("no --sysid on outbound link %s: using system id 1", config.mavlink_url)
        config = dataclasses.replace(config, system_id=DEFAULT_OUTBOUND_SYSID)
    return config, link_cfg


def _codec(config: ComponentConfig) -> Codec:
    """Our codec: our ids, signing everything with the configured key (if any)."""
    signing = (SigningConfig(config.signing_key, initial_timestamp=signing_timestamp(time.time()))
               if config.signing_key is not None else None)
    return Codec(config.system_id or DEFAULT_OUTBOUND_SYSID, config.component_id, signing=signing)


async def _serve_metrics(stack: contextlib.AsyncExitStack, stats: ServiceStats, ep: MetricsEndpoint,
                         apps: Mapping[str, WsgiApp]) -> PrometheusServer:
    """The /metrics server (and ``apps`` beside it) on ``ep``, closed with ``stack``; a port that
    cannot be bound is a ``ConfigError`` on ``metrics.listen``."""
    try:
        server: PrometheusServer = await stack.enter_async_context(
            serve_prometheus(stats, ep.host, ep.port, apps=apps))
    except OSError as exc:
        raise ConfigError("metrics.listen", f"cannot serve metrics on {ep}: {exc.strerror or exc}") from None
    return server


class FlightService(Lifecycle):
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
        config, link_cfg = _with_link(config)
        self.config, self.link_config, self.source = config, link_cfg, source
        self.stats = ServiceStats()
        """Latency histograms, counters, gauges and CPU time (:mod:`flightsvc.stats`)."""
        self.stats.add_collector(lambda: collect_stats(self.stats, self._vitals()))
        self.intake = Intake(source, self.stats, on_down=self._source_down)
        self.events = self.intake.events
        self.perceiver = Perceiver(config.tracker, tracker_factory, self.stats,
                                   threads=config.perception_threads)
        self.out = Outbox(self.stats.observe, gimbal_control=config.gimbal_control)
        self.out.record = self._record_mavlink
        self._commands = OperatorCommands(self.perceiver, self.stats, lambda: self.act)
        self._follower = source if isinstance(source, GimbalFollower) else None
        self._replay = replay
        self._replay_codec = Codec(255, 190)  # decodes recorded telemetry; never sends
        self._clock = clock
        self._screens = VideoOutputs(config.video)
        self._outputs = FrameOutputs(
            self.stats, self._screens, history_frames=config.history_frames, mqtt=mqtt,
            record_dir=record_dir, record_info=record_info, frame_sink=frame_sink,
            annotated=source if isinstance(source, AnnotatedSource) else None)
        self._metrics_endpoint = metrics
        self._metrics_port: int | None = None
        self.codec = _codec(config)
        self._act: Actuator | None = None
        self._link: MavlinkTransport | None = None
        self._frame_offset_us = 0
        super().__init__()
        self._ready = False
        self._autopilot_hb_ns: int | None = None
        self._frame_errors = ErrorTally(log)
        self.last_health: dict[str, object] | None = None

    # ------------------------------------------------------------------ what tests and tools read

    @property
    def errors(self) -> int:
        """Frames whose processing failed (counted, logged once per kind)."""
        return self._frame_errors.count

    @property
    def records(self) -> list[FrameRecord]:
        return list(self._outputs.history)

    @property
    def act(self) -> Actuator:
        if self._act is None:
            raise RuntimeError("the service has not received its first frame yet")
        return self._act

    @property
    def started(self) -> bool:
        """True once the first frame is in and the link and recorder are open (until the end)."""
        return self._ready

    @property
    def model(self) -> CameraModel:
        return self.act.model

    @property
    def intrinsics(self) -> Intrinsics:
        return self.act.model.intrinsics

    @property
    def component(self) -> CameraComponent:
        return self.act.component

    @property
    def gimbal(self) -> GimbalController:
        return self.act.gimbal

    @property
    def metrics_port(self) -> int | None:
        """The Prometheus endpoint's bound port while it serves (``None``: no endpoint)."""
        return self._metrics_port

    def component_geo(self) -> GeoStatusInput | None:
        """The latest target geolocation sent in CAMERA_TRACKING_GEO_STATUS (None when unknown)."""
        return self._act.last_geo if self._act is not None else None

    @property
    def mqtt_stats(self) -> MqttStats | None:
        """The MQTT publisher's counters (live, or as it ended); ``None`` without MQTT or before it
        started."""
        last = self._outputs.mqtt_last
        return last.stats if last is not None else None

    def _vitals(self) -> Vitals:
        act, outputs = self._act, self._outputs
        return Vitals(
            source=self.source, codec=self.codec, frame_errors=self.errors, last=self.perceiver.last,
            perception_cpu_s=self.perceiver.cpu_s, recorder=outputs.recorder, mqtt=outputs.mqtt_last,
            mqtt_configured=outputs.mqtt_config is not None,
            mqtt_connected=outputs.mqtt is not None and outputs.mqtt.connected,
            link_configured=self.link_config is not None, autopilot_hb_ns=self._autopilot_hb_ns,
            gimbal=act.gimbal if act is not None else None,
            autopilot_seen=act is not None and act.component.autopilot is not None,
            tracker_errors=self.perceiver.failures, video=self._screens.video, link=self._link,
            source_down=self.intake.down, source_restarts=self.intake.restarts)

    def _source_down(self, reason: str) -> None:  # noqa: ARG002 - the intake logged it
        """The camera failed and is being restarted: no picture, so the track ends with ERROR
        (tracking status, gimbal released); the operator commands again once it is back."""
        if self._act is None:
            return
        self.perceiver.command(None)
        self._act.track_failed(self._clock())

    def health(self) -> dict[str, object]:
        """The health message (:func:`flightsvc.service.publish.health`)."""
        history = self._outputs.history
        latest = list(itertools.islice(reversed(history), 40))[::-1]  # not a copy of all of it
        return health(self.stats, self._vitals(), latest, len(history))

    # ------------------------------------------------------------------ running

    async def _run(self) -> None:
        async with contextlib.AsyncExitStack() as stack:
            ep = self._metrics_endpoint
            if self.config.video.preview and ep is None:
                raise ConfigError("video.preview", "the preview is served beside /metrics: give a "
                                                   "metrics endpoint")
            if ep is not None:  # first: a port that cannot be bound fails the start at once
                apps = ({PREVIEW_PATH: self._screens.preview_app(self._command_norm)}
                        if self.config.video.preview else {})
                server = await _serve_metrics(stack, self.stats, ep, apps)
                self._metrics_port = server.port
                stack.callback(setattr, self, "_metrics_port", None)
                if self._screens.preview is not None:
                    stack.callback(self._screens.preview.close)
                    where = MetricsEndpoint(server.host, server.port)
                    log.info("preview on http://%s%s/", where, PREVIEW_PATH)
            self.perceiver.start()
            stack.callback(self.perceiver.close)
            self.perceiver.preload()  # imports and weights while the source starts
            await stack.enter_async_context(self.source)
            stream = self.intake.stream()
            stack.push_async_callback(stream.aclose)
            stack.push_async_callback(self.intake.aclose)
            first = await self.intake.next(stream)
            if first is None:
                log.warning("source %s delivered no frame", self.source.name)
                return
            assert first.frame is not None  # observations() always carries the frame
            self._frame_offset_us = first.t_us - self._clock()
            model = camera_model_of(self.source, first.frame)
            self._act = Actuator(self.config, model, self.out, shadow=self._replay is not None
                                 and self._replay.origin is CommandOrigin.TLOG)
            self.perceiver.warm_up(first)  # FFT plans, lazy initialisation: not on the first command
            if self.link_config is not None:
                self._link = await stack.enter_async_context(open_transport(self.link_config, self.codec))
                self.out.link = self._link
            self._outputs.open_recorder(stack, model, self.events, self.source.name, self.config.tracker)
            if self.config.video.mode is VideoMode.SERVE:
                stack.callback(self._screens.start_video(self.act, model.fps).close)
            stack.callback(lambda: self.act.release(self._clock()))
            log.info("%s camera %dx%d (hfov %.1f deg, %g fps)%s", self.source.name, model.width_px,
                     model.height_px, math.degrees(model.intrinsics.hfov_rad), model.fps,
                     ", with events" if self.events else "")
            self._ready = True
            self._set_started()
            try:
                await self._serve(stream, first)
            finally:
                self._ready = False

    def _command_norm(self, box_norm: BoxNorm | None) -> None:
        """A normalised box (MQTT, the preview) or a stop: ignored before the first frame."""
        if self._act is None:
            return
        k = self.intrinsics
        self._commands.command(norm_to_px(box_norm, k.width, k.height) if box_norm is not None else None,
                               now_us=self._clock())

    async def _serve(self, stream: AsyncGenerator[Observation, None], first: Observation) -> None:
        link, tick_s = self._link, self.config.tick_s
        loops: list[Loop] = [("frames", lambda: self._frame_loop(stream, first))]
        if link is not None:
            loops += [("mavlink-rx", lambda: self._rx_loop(link)),
                      ("mavlink-tick", lambda: every_tick(self.act.tick, self._clock, tick_s)),
                      ("gimbal", lambda: every_tick(lambda now: self.act.gimbal_tick(
                          now, live=self._replay is None), self._clock, tick_s))]
        if self._outputs.mqtt_config is not None:
            loops.append(("mqtt", lambda: self._outputs.mqtt_loop(self.health, self._command_norm)))
        loops.append(("health", self._health_loop))
        await supervise(loops, self.source)

    # ------------------------------------------------------------------ the loops

    async def _frame_loop(self, stream: AsyncGenerator[Observation, None], first: Observation) -> None:
        playback = Playback(self._replay) if self._replay is not None else None
        obs: Observation | None = first
        while obs is not None:
            t0 = self._clock()
            if playback is None:
                self.act.take_live_telemetry()
                state_us = self._frame_time_us(t0)
            else:
                state_us, requests = self.act.take_replay_telemetry(
                    obs.t_us, playback, self._replay_codec,
                    self._outputs.recorder.mavlink_bytes if self._outputs.recorder is not None else None)
                self._commands.requests(requests, t0)
                for cmd in playback.commands_until(obs.t_us):
                    self._commands.command(cmd.box, point=cmd.kind is CommandKind.POINT, now_us=t0)
            try:
                await self._process(obs, t0, state_us, self.intake.origin_ns)
            except Exception as exc:  # the per-frame boundary: one bad frame must not stop the service
                self._frame_errors.record(exc, f"processing the frame at {obs.t_us} us")
            obs = await self.intake.next(stream)
        raise SourceEnded

    async def _process(self, obs: Observation, t0: int, state_us: int, origin_ns: int) -> None:
        assert obs.frame is not None
        result, command = await self.perceiver.process(obs)
        now = self._clock()
        with self.stats.timed("act"):
            fix = self._act_on(result, now, state_us, t0, origin_ns)
            if self._link is not None:
                self.act.send_due(now)
        await self._outputs.frame(obs, result, command, self.act, now, t0, state_us, fix, self.perceiver.seen)

    def _act_on(self, result: TrackResult | None, now: int, state_us: int, t0: int,
                origin_ns: int) -> GeoFix | None:
        """The frame's result → the outputs (:meth:`Actuator.publish`); a tracker the perceiver
        gave up on reports ERROR and hands the gimbal back. Nothing for a result whose tracker a
        stop replaced while it started (the stop has set the outputs)."""
        if result is None:
            return None
        if self.perceiver.tracker is not None:
            return self.act.publish(result, now, state_us, t0, origin_ns)
        if self.perceiver.gave_up:
            self.act.track_failed(now)
        return None

    async def _rx_loop(self, link: MavlinkTransport) -> None:
        live = self._replay is None  # a replay's vehicle and gimbal are the recorded ones
        while True:
            msg, rx_ns = await link.recv_timed()
            now = self._clock()
            frame_us = self._frame_time_us(now)
            self._record_mavlink(msg, frame_us)
            replies, requests = self.act.on_message(msg, now, frame_us, live=live, follower=self._follower)
            if any(m.get_msgId() == MsgId.COMMAND_ACK for m in replies):
                self.stats.observe("ack", (time.monotonic_ns() - rx_ns) / 1e6)
            hb, autopilot = as_heartbeat(msg), self.component.autopilot
            if hb is not None and autopilot is not None and hb.probably_vehicle \
                    and hb.src_system == autopilot.src_system:
                self._autopilot_hb_ns = rx_ns
            self._commands.requests(requests, now)

    async def _health_loop(self) -> None:
        drops = DropWatch(self.config.health_interval_s)
        while True:
            await asyncio.sleep(self.config.health_interval_s)
            self.last_health = self.health()
            recorder = self._outputs.recorder
            drops.check(self.source.stats, recorder.dropped if recorder is not None else 0)

    # ------------------------------------------------------------------ clocks and recording

    def _frame_time_us(self, now_us: int) -> int:
        """``now_us`` (our clock) on the frames' clock, as the recording keeps its telemetry."""
        return max(0, now_us + self._frame_offset_us)

    def _record_mavlink(self, msg: MavMessage, t_us: int | None = None) -> None:
        """Live link traffic into the recording at ``t_us`` (frames' clock; default now). A
        replay records the replayed telemetry instead."""
        recorder = self._outputs.recorder
        if recorder is not None and self._replay is None:
            recorder.mavlink(t_us if t_us is not None else self._frame_time_us(self._clock()), msg)

