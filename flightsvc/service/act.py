"""act: tracker results → the MAVLink camera component, the gimbal, geolocation, follow/landing targets.

:class:`Outbox` is the one way out to the link: it records what it sends and closes the
``frame_to_status`` / ``frame_to_gimbal`` latencies when the first message that carries a frame's
result leaves. :class:`Actuator` holds the protocol state machines (camera component, gimbal
manager client, geolocation, target outputs) for one camera; every method takes the time and
returns nothing but what it sent through the outbox, so a test drives it with a fake link and a
fake clock.

Vehicle and gimbal telemetry is applied frame-synchronously: what has arrived when a frame is
taken is the state its geolocation uses (:meth:`Actuator.take_telemetry`), on the frames' clock.
A replay feeds the recorded telemetry and commands instead.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from typing import Protocol

from flightsvc.drivers import CameraModel, GimbalFollower
from flightsvc.replay import Playback
from flightsvc.service.config import ComponentConfig
from flightsvc.video import advertised_stream
from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    GeoFix,
    GeoStateCache,
    GeoStatusInput,
    GeoTracker,
    GimbalController,
    GimbalFlavour,
    GimbalState,
    OperatorRequest,
    StopTrackingRequest,
    TrackingMode,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackStatusInput,
    geolocate,
)
from mav_bridge import TrackState as MavTrackState
from mav_bridge.messages import MavCmd, MavMessage, MsgId, as_gimbal_device_attitude_status, command_long
from mav_bridge.targets import (
    LandingFlavour,
    TargetOutputs,
    TargetOutputsConfig,
    landing_angles_from_pixel,
    landing_flavour_from_autopilot,
)
from perception.boxes import clip_px, px_to_norm, rect_norm_to_px
from perception.types import BoxPx, TrackResult, TrackState

__all__ = ["Actuator", "Link", "Outbox", "operator_commands"]

log = logging.getLogger("flightsvc.service")

GIMBAL_DEVICE_ATTITUDE_STATUS_ID = 285

_STEERING = frozenset({TrackState.TRACKING, TrackState.REDETECTED})
"""Tracker states whose box steers the gimbal and is reported ACTIVE."""


def operator_commands(requests: list[OperatorRequest], width: int, height: int, *,
                      default_radius: float,
                      ) -> list[tuple[BoxPx | None, bool]]:
    """The component's operator requests as ``(box, point)`` commands in pixels (``None``: stop);
    a point without a radius gets ``default_radius`` (the component's, which checked its size)."""
    out: list[tuple[BoxPx | None, bool]] = []
    for req in requests:
        if isinstance(req, TrackRectangleRequest):
            out.append((rect_norm_to_px(req.top_left_x, req.top_left_y, req.bottom_right_x,
                                        req.bottom_right_y, width, height), False))
        elif isinstance(req, TrackPointRequest):
            r = (req.radius if req.radius is not None else default_radius) * width
            box = BoxPx(req.x * width - r, req.y * height - r, 2 * r, 2 * r)
            out.append((clip_px(box, width, height) or box, True))
        elif isinstance(req, StopTrackingRequest):
            log.info("stop tracking (from %s)", req.source)
            out.append((None, False))
    return out


class Link(Protocol):
    """What the outbox needs of a MAVLink transport."""

    def send(self, msg: MavMessage, *, source: tuple[int, int] | None = None) -> object:
        ...


class Outbox:
    """MAVLink out, with the frame → output latencies and the recording of what went out."""

    def __init__(self, stats_observe: Callable[[str, float], None], *, gimbal_control: bool = True,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._observe = stats_observe
        self._clock_ns = clock_ns
        self.gimbal_control = gimbal_control
        self.link: Link | None = None
        self.record: Callable[[MavMessage], None] | None = None
        self.status_origin_ns: int | None = None
        """Arrival of the frame whose result the tracking status holds, until a status carried it."""
        self.gimbal_origin_ns: int | None = None
        """Arrival of the frame the gimbal's rate command comes from, until a setpoint carried it."""
        self._setpoints_seen = 0

    def send(self, msgs: list[MavMessage], source: tuple[int, int] | None) -> None:
        link = self.link
        if link is None:
            return
        for msg in msgs:
            link.send(msg, source=source)
            if self.record is not None:
                self.record(msg)
            if self.status_origin_ns is not None \
                    and msg.get_msgId() == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
                self._observe("frame_to_status", (self._clock_ns() - self.status_origin_ns) / 1e6)
                self.status_origin_ns = None

    def send_gimbal(self, msgs: list[MavMessage], gimbal: GimbalController) -> None:
        if not self.gimbal_control:
            return
        self.send(msgs, gimbal.source)
        sent = gimbal.stats.setpoints_sent
        if sent != self._setpoints_seen:
            self._setpoints_seen = sent
            if self.gimbal_origin_ns is not None and self.link is not None:
                self._observe("frame_to_gimbal", (self._clock_ns() - self.gimbal_origin_ns) / 1e6)
                self.gimbal_origin_ns = None

    def frame_result(self, origin_ns: int | None) -> None:
        """A frame's result is about to go out: time the next status and setpoint from ``origin_ns``
        (a later frame's result supersedes one that has not gone out yet; ``None``: untimed)."""
        self.status_origin_ns = self.gimbal_origin_ns = origin_ns


class Actuator:
    """Camera component, gimbal control, geolocation and target outputs of one camera."""

    def __init__(self, config: ComponentConfig, model: CameraModel, out: Outbox, *,
                 shadow: bool = False) -> None:
        """``shadow``: a replay whose commands are in its tlog gets a second component that reads
        them from the recorded traffic."""
        self.config = config
        self.model = model
        self.out = out
        k = model.intrinsics
        self.video_stream = advertised_stream(config.video, model)
        """The stream VIDEO_STREAM_INFORMATION advertises (``None``: no video); TRACK_* commands are
        in its coordinates."""
        self.component = CameraComponent(CameraConfig(
            component_id=config.component_id, system_id=config.system_id, resolution_h_px=k.width,
            resolution_v_px=k.height, gimbal_device_id=1, allowed_system_ids=config.allowed_system_ids,
            video_streams=(self.video_stream,) if self.video_stream is not None else ()))
        self.gimbal = GimbalController(dataclasses.replace(
            config.gimbal, component_id=config.component_id, system_id=config.system_id,
            flavour=config.flavour, hfov_rad=k.hfov_rad, vfov_rad=k.vfov_rad))
        self.shadow = (CameraComponent(CameraConfig(component_id=config.component_id,
                                                    resolution_h_px=k.width, resolution_v_px=k.height))
                       if shadow else None)
        self.geo_state = GeoStateCache()
        """Vehicle/gimbal state as of the frame being processed (times on the frames' clock)."""
        self.geo_tracker = GeoTracker()
        self.targets = TargetOutputs(TargetOutputsConfig(component_id=config.component_id))
        self._targets_ready = False
        self._asked_gimbal_rate = False
        self._telemetry_in: collections.deque[tuple[int, MavMessage]] = collections.deque(maxlen=4096)
        """Received since the last frame was taken: (frames'-clock time, message)."""
        self._lost_since_us: int | None = None
        """When the current loss began (our clock); ``None`` while a target is in view."""
        self._released_on_loss = False
        """The gimbal was released because the target stayed lost: a re-acquisition takes it back."""
        self.last_geo: GeoStatusInput | None = None
        self.point_mode = False

    # ------------------------------------------------------------------ link in

    def on_message(self, msg: MavMessage, now_us: int, frame_us: int, *, live: bool,
                   follower: GimbalFollower | None = None) -> tuple[list[MavMessage], list[OperatorRequest]]:
        """One received message: the component's replies (sent here) and the operator requests it
        produced. ``live``: a live flight's telemetry feeds geolocation (and a simulated camera
        that follows the gimbal); a replay's comes from its recording."""
        replies = self.component.handle(msg, now_us)
        self.out.send(replies, self.component.source)
        self.out.send_gimbal(self.gimbal.handle(msg, now_us), self.gimbal)
        if live:
            self._telemetry_in.append((frame_us, msg))
            status = as_gimbal_device_attitude_status(msg) if follower is not None else None
            if follower is not None and status is not None:
                g = GimbalState.from_message(status, now_us)
                if g.valid:
                    follower.set_gimbal(g)
        return replies, self.component.drain_requests()

    def take_live_telemetry(self) -> None:
        """Bring the vehicle/gimbal state up to the frame just taken: what has arrived by now."""
        while self._telemetry_in:
            frame_us, msg = self._telemetry_in.popleft()
            self.geo_state.handle(msg, frame_us)

    def take_replay_telemetry(self, t_us: int, playback: Playback, replay_codec: Codec,
                              record_bytes: Callable[[int, bytes], None] | None,
                              ) -> tuple[int, list[OperatorRequest]]:
        """Bring the vehicle/gimbal state up to the replayed frame at ``t_us``: the recorded
        telemetry up to the time the flight had it for that frame. Returns the frames'-clock time
        the state is as of and the requests the shadow component read from the recorded traffic."""
        state_us = playback.state_time(t_us)
        requests: list[OperatorRequest] = []
        for rec in playback.telemetry_until(state_us):
            for msg in replay_codec.feed(rec.data, datagram=True):
                self.geo_state.handle(msg, rec.t_us)
                if self.shadow is not None:
                    self.shadow.handle(msg, rec.t_us)
            if self.shadow is not None:
                requests += self.shadow.drain_requests()
            if record_bytes is not None:
                record_bytes(rec.t_us, rec.data)
        return state_us, requests

    # ------------------------------------------------------------------ periodic

    def send_due(self, now_us: int) -> None:
        """Heartbeats and the 275/276 streams that are due: right after a frame's result, so a fresh
        result goes out without waiting for the next tick (the component keeps the streams' rates)."""
        self.out.send(self.component.poll(now_us), self.component.source)

    def tick(self, now_us: int) -> None:
        """Heartbeats, the 275/276 streams and FOLLOW/LANDING_TARGET (every ``tick_s``)."""
        self.send_due(now_us)
        self._maybe_configure_targets()
        for msg, source in self.targets.poll(now_us):
            self.out.send([msg], source)

    def gimbal_tick(self, now_us: int, *, live: bool) -> None:
        """Gimbal-manager setpoints between frames; asks once for the gimbal attitude stream."""
        self.out.send_gimbal(self.gimbal.poll(now_us), self.gimbal)
        if live:
            self._maybe_ask_gimbal_rate()

    def release(self, now_us: int) -> None:
        self.out.send_gimbal(self.gimbal.stop(now_us), self.gimbal)

    # ------------------------------------------------------------------ operator commands

    def track_started(self, box: BoxPx, now_us: int, *, point: bool) -> None:
        """Report the requested target as ACTIVE at once (the tracker starts on the next frame, and
        a ground station should not see IDLE right after its command was accepted); take the gimbal."""
        self.point_mode = point
        self.out.frame_result(None)
        self.geo_tracker.reset()
        self._lost_since_us, self._released_on_loss = None, False
        self.component.update_track(self._track_status(now_us, MavTrackState.ACTIVE, box))
        self.out.send_gimbal(self.gimbal.start(now_us), self.gimbal)

    def track_stopped(self, now_us: int) -> None:
        self.out.frame_result(None)
        self.component.update_track(TrackStatusInput(now_us, MavTrackState.IDLE))
        self._end_track(now_us)

    def track_failed(self, now_us: int) -> None:
        """The tracker failed and was given up (nothing to restart it from): ERROR, no target data,
        the outputs stop and the gimbal is released at once (nothing will re-acquire the target)."""
        self.out.frame_result(None)
        self.component.update_track(TrackStatusInput(now_us, MavTrackState.ERROR))
        self._end_track(now_us)

    def _end_track(self, now_us: int) -> None:
        self.geo_tracker.reset()
        self._forget_target()
        self._lost_since_us, self._released_on_loss = None, False
        self.release(now_us)

    # ------------------------------------------------------------------ frame results

    def publish(self, result: TrackResult, now_us: int, state_us: int, taken_us: int,
                origin_ns: int) -> GeoFix | None:
        """Tracker result → tracking status, gimbal step and geolocation; returns the geo fix.

        TRACKING and REDETECTED steer (ACTIVE), COASTING holds the gimbal on its box (the COASTING
        flag), LOST (or no box) reports no target and stops the outputs (:meth:`_lost`).
        ``now_us`` is our clock (status, gimbal, outputs); ``state_us`` the frames'-clock time the
        vehicle and gimbal state is as of, which is when the frame was taken, ``taken_us``, on our
        clock: geolocation runs on the former (so a replay repeats it exactly), what goes out is
        stamped with the latter. ``origin_ns`` (monotonic) is when the frame arrived."""
        box = result.box
        self.out.frame_result(origin_ns)
        if box is None or result.state is TrackState.LOST:
            self._lost(now_us)
            return None
        steering = result.state in _STEERING
        self._found(now_us, steering=steering)
        state = MavTrackState.ACTIVE if steering else MavTrackState.COASTING
        self.component.update_track(self._track_status(now_us, state, box))
        u = box.x + (box.w - 1) / 2.0
        v = box.y + (box.h - 1) / 2.0
        self._steer(u, v, box, now_us, steering=steering)
        return self._geolocate(u, v, box, now_us, state_us, taken_us)

    def _found(self, now_us: int, *, steering: bool) -> None:
        """A result with a box ends a loss; one that steers takes the gimbal back if the loss had
        released it (the operator's command still holds)."""
        self._lost_since_us = None
        if steering and self._released_on_loss:
            self._released_on_loss = False
            if self.config.gimbal_control:
                log.info("target re-acquired: taking the gimbal again")
            self.out.send_gimbal(self.gimbal.start(now_us), self.gimbal)

    def _steer(self, u: float, v: float, box: BoxPx, now_us: int, *, steering: bool) -> None:
        """One gimbal step on the box centre ``(u, v)``. A coasting box is held, not predicted:
        steering on it would chase a stale position, so it only holds the gimbal."""
        k = self.model.intrinsics
        self.out.send_gimbal(self.gimbal.step(
            (u - k.cx) / k.width, (v - k.cy) / k.height, now_us, steering,
            target_size_norm=(box.w / k.width, box.h / k.height)), self.gimbal)

    def _geolocate(self, u: float, v: float, box: BoxPx, now_us: int, state_us: int,
                   taken_us: int) -> GeoFix | None:
        """Geolocation (CAMERA_TRACKING_GEO_STATUS, FOLLOW_TARGET) and LANDING_TARGET angles of
        the box centre ``(u, v)`` from the vehicle and gimbal state as of ``state_us``."""
        k = self.model.intrinsics
        terrain = (self.config.terrain_alt_amsl_m if self.config.terrain_alt_amsl_m is not None
                   else self.geo_state.home_alt_amsl_m())
        if terrain is None:
            return None
        vehicle, gimbal_state = self.geo_state.vehicle(), self.geo_state.gimbal()
        fix = geolocate(u, v, k, vehicle, gimbal_state, terrain, state_us)
        geo_status = self.geo_tracker.update(fix)
        if geo_status is not None:
            geo_status = dataclasses.replace(geo_status, t_us=taken_us)
        self.last_geo = geo_status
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

    def _lost(self, now_us: int) -> None:
        """The target is out of view (the command still holds; the tracker searches): no target in
        the tracking status (IDLE, see ``mav_bridge.TrackState.LOST``), no geolocation, no
        FOLLOW_TARGET / LANDING_TARGET, the gimbal's rates zero at once; after
        ``release_after_lost_s`` of continuous loss the gimbal is released."""
        self.component.update_track(TrackStatusInput(now_us, MavTrackState.LOST))
        self._forget_target()
        if self._lost_since_us is None:
            self._lost_since_us = now_us
            self.geo_tracker.reset()  # a re-acquired target's velocity from its new fixes only
        if now_us - self._lost_since_us > self.config.release_after_lost_s * 1e6:
            self._release_on_loss(now_us)
        else:
            self.out.send_gimbal(self.gimbal.step(math.nan, math.nan, now_us, False), self.gimbal)

    def _release_on_loss(self, now_us: int) -> None:
        release = self.gimbal.stop(now_us)  # idempotent: empty once released
        if release and self.config.gimbal_control:
            log.info("target lost for %.1f s: releasing the gimbal", self.config.release_after_lost_s)
        self._released_on_loss = True
        self.out.send_gimbal(release, self.gimbal)

    def _forget_target(self) -> None:
        """No target position: CAMERA_TRACKING_GEO_STATUS and the target outputs stop."""
        self.last_geo = None
        self.component.update_geo(None)
        self.targets.clear()

    def _track_status(self, now_us: int, state: MavTrackState, box: BoxPx) -> TrackStatusInput:
        """CAMERA_TRACKING_IMAGE_STATUS input for ``box`` (clipped, normalised; POINT mode reports
        the box centre and half its width as the radius)."""
        w, h = self.model.width_px, self.model.height_px
        x, y, bw, bh = px_to_norm(clip_px(box, w, h) or box, w, h).as_tuple()
        if self.point_mode:
            return TrackStatusInput(now_us, state, (x, y, bw, bh), mode=TrackingMode.POINT,
                                    point_norm=(x + bw / 2, y + bh / 2), radius_norm=bw / 2)
        return TrackStatusInput(now_us, state, (x, y, bw, bh))

    # ------------------------------------------------------------------ set-up once the ids are known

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

    def _maybe_ask_gimbal_rate(self) -> None:
        """Ask the autopilot for GIMBAL_DEVICE_ATTITUDE_STATUS at the rate rendering/geo need."""
        hb, src = self.component.autopilot, self.component.source
        if self._asked_gimbal_rate or hb is None or src is None or self.out.link is None:
            return
        self._asked_gimbal_rate = True
        msg = command_long(target_system=hb.src_system, target_component=hb.src_component,
                           command=MavCmd.SET_MESSAGE_INTERVAL,
                           params=(GIMBAL_DEVICE_ATTITUDE_STATUS_ID, self.config.gimbal_status_interval_us))
        self.out.send([msg], src)
