"""The camera component's own messages: CAMERA_INFORMATION (259) from its configuration,
VIDEO_STREAM_INFORMATION (269) / VIDEO_STREAM_STATUS (270) of its video streams, the
CAMERA_TRACKING_IMAGE_STATUS (275) and CAMERA_TRACKING_GEO_STATUS (276) built from the latest tracker
state, and the pacing of those two streams (token bucket, see ``CameraConfig.stream_burst``).

Pure functions and a small per-stream record; the :class:`~mav_bridge.camera.CameraComponent` owns the
state. Private: used only by :mod:`mav_bridge.camera`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mav_bridge._camera_types import GeoStatusInput, TrackState, TrackStatusInput
from mav_bridge.messages import TARGET_DATA_IN_STATUS as _IN_STATUS
from mav_bridge.messages import (
    MavMessage,
    TrackingMode,
    TrackingStatusFlags,
    VideoStreamStatusFlags,
    camera_information,
    tracking_geo_status,
    tracking_image_status,
    video_stream_information,
    video_stream_status,
)
from mav_bridge.video import Placement, VideoStream

if TYPE_CHECKING:
    from mav_bridge.camera import CameraConfig

_NOT_TRACKING = frozenset({TrackState.IDLE, TrackState.LOST})
"""States reported as CAMERA_TRACKING_STATUS_FLAGS_IDLE with no target data: no command, or a
command whose target is out of view (the component keeps the command; see TrackState.LOST)."""


@dataclass(slots=True)
class Stream:
    interval_us: int
    next_due_us: int
    auto: bool = False
    tokens: float = 1.0
    """Messages the stream may send now (token bucket, refilled one per interval)."""
    refilled_us: int | None = None
    fresh: bool = False
    """A new result arrived since the last message of this stream."""
    fresh_us: int | None = None
    result_interval_us: float | None = None
    """Smoothed time between results (``None``: fewer than two so far)."""

    def mark_fresh(self, now_us: int) -> None:
        if self.fresh_us is not None and now_us > self.fresh_us:
            dt = float(now_us - self.fresh_us)
            ema = self.result_interval_us
            self.result_interval_us = dt if ema is None else 0.8 * ema + 0.2 * dt
        self.fresh_us = now_us
        self.fresh = True

    def fresh_threshold(self) -> float:
        """Tokens a fresh result needs: while results come at about the stream's rate, one may go
        up to half an interval early (their jitter); when they come faster, a whole token (the
        stream's own message is then always a recent result)."""
        ema = self.result_interval_us
        return -0.5 if ema is not None and ema >= 0.75 * self.interval_us else 1.0

    def refill(self, now_us: int, burst: float) -> None:
        if self.refilled_us is not None and now_us > self.refilled_us:
            self.tokens = min(burst, self.tokens + (now_us - self.refilled_us) / self.interval_us)
        self.refilled_us = now_us if self.refilled_us is None else max(self.refilled_us, now_us)

    def due(self, now_us: int, burst: float) -> bool:
        """Refill, then whether a message may go out now (a fresh result, or a repeat on schedule);
        if so the next repeat's deadline is set. The caller then builds it and calls :meth:`spend`."""
        self.refill(now_us, burst)
        # a fresh result may borrow (its debt is repaid before the next message): see
        # fresh_threshold; the long-run rate stays the requested one
        fresh_ok = self.fresh and self.tokens >= self.fresh_threshold()
        repeat_ok = now_us >= self.next_due_us and self.tokens >= 1.0
        if not (fresh_ok or repeat_ok):
            return False
        if fresh_ok:
            # Re-phase on the results: the next repeat is due half an interval after the next
            # result is expected, so while results arrive at about the stream's rate each goes
            # out at once and no stale repeat takes its token; when they stop, repeats resume.
            self.next_due_us = now_us + self.interval_us * 3 // 2
        else:
            self.next_due_us = advance(self.next_due_us, self.interval_us, now_us)
        return True

    def spend(self) -> None:
        """A message of this stream went out."""
        self.tokens -= 1.0
        self.fresh = False


def camera_information_of(cfg: CameraConfig, *, time_boot_ms: int) -> MavMessage:
    """CAMERA_INFORMATION describing the configured camera (its tracking capabilities in ``flags``)."""
    return camera_information(
        time_boot_ms=time_boot_ms, vendor_name=cfg.vendor_name, model_name=cfg.model_name,
        firmware_version=cfg.firmware_version, focal_length_mm=cfg.focal_length_mm,
        sensor_size_h_mm=cfg.sensor_size_h_mm, sensor_size_v_mm=cfg.sensor_size_v_mm,
        resolution_h_px=cfg.resolution_h_px, resolution_v_px=cfg.resolution_v_px,
        flags=cfg.cap_flags, gimbal_device_id=cfg.gimbal_device_id,
    )


def video_flags(stream: VideoStream, *, running: bool) -> VideoStreamStatusFlags:
    flags = VideoStreamStatusFlags.RUNNING if running else VideoStreamStatusFlags.NONE
    return flags | VideoStreamStatusFlags.THERMAL if stream.thermal else flags


def video_information_of(stream: VideoStream, *, stream_id: int, count: int, running: bool) -> MavMessage:
    """VIDEO_STREAM_INFORMATION of ``stream``, the ``stream_id``-th (from 1) of ``count``."""
    return video_stream_information(
        stream_id=stream_id, count=count, stream_type=stream.stream_type,
        flags=video_flags(stream, running=running), framerate_hz=stream.framerate_hz,
        resolution_h_px=stream.width_px, resolution_v_px=stream.height_px, bitrate_bps=stream.bitrate_bps,
        rotation_deg=stream.rotation_deg, hfov_deg=round(stream.hfov_deg), name=stream.name,
        uri=stream.uri, encoding=stream.encoding)


def video_status_of(stream: VideoStream, *, stream_id: int, count: int, running: bool) -> MavMessage:
    """VIDEO_STREAM_STATUS of ``stream`` (``count`` is not in the message; same signature as
    :func:`video_information_of`)."""
    del count
    return video_stream_status(
        stream_id=stream_id, flags=video_flags(stream, running=running), framerate_hz=stream.framerate_hz,
        resolution_h_px=stream.width_px, resolution_v_px=stream.height_px, bitrate_bps=stream.bitrate_bps,
        rotation_deg=stream.rotation_deg, hfov_deg=round(stream.hfov_deg))


def image_status(track: TrackStatusInput | None, placement: Placement | None = None) -> MavMessage:
    """CAMERA_TRACKING_IMAGE_STATUS for the latest tracker state (``None``: none yet, idle), its
    geometry mapped from the tracker's image to the stream ``placement`` describes (``None``: as is)."""
    t = track
    if t is None or t.state in _NOT_TRACKING:
        return no_target(TrackingStatusFlags.IDLE)
    if t.state is TrackState.ERROR:
        return no_target(TrackingStatusFlags.ERROR)
    flags = active_flags(t.state)
    if t.mode is TrackingMode.RECTANGLE and t.box_norm is not None:
        x, y, w, h = t.box_norm if placement is None else placement.image_box_norm_to_stream_norm(t.box_norm)
        rect = (clip01(x), clip01(y), clip01(x + w), clip01(y + h))
        return tracking_image_status(status=flags, mode=TrackingMode.RECTANGLE,
                                     target_data=_IN_STATUS, rect=rect)
    if t.point_norm is not None:
        px, py = t.point_norm
    elif t.box_norm is not None:
        bx, by, bw, bh = t.box_norm
        px, py = bx + bw / 2, by + bh / 2
    else:  # excluded by TrackStatusInput validation
        return no_target(TrackingStatusFlags.ERROR)
    if placement is not None:
        px, py = placement.image_norm_to_stream_norm(px, py)
    radius_img = t.radius_norm
    if radius_img is not None and placement is not None:
        radius_img = placement.image_width_to_stream_width(radius_img)
    radius = math.nan if radius_img is None else min(1.0, radius_img)
    return tracking_image_status(status=flags, mode=TrackingMode.POINT, target_data=_IN_STATUS,
                                 point=(clip01(px), clip01(py)), radius=radius)


def geo_status(track: TrackStatusInput | None, geo: GeoStatusInput | None) -> MavMessage | None:
    """CAMERA_TRACKING_GEO_STATUS for the latest geolocation (``None`` while there is none)."""
    g = geo
    if g is None:
        return None
    t = track
    if t is None or t.state in _NOT_TRACKING:
        flags = TrackingStatusFlags.IDLE
    elif t.state is TrackState.ERROR:
        flags = TrackingStatusFlags.ERROR
    else:
        flags = active_flags(t.state)
    return tracking_geo_status(
        status=flags, lat_deg=g.lat_deg, lon_deg=g.lon_deg, alt_amsl_m=g.alt_amsl_m, h_acc_m=g.h_acc_m,
        v_acc_m=g.v_acc_m, vel_ned_m_s=g.vel_ned_m_s, vel_acc_m_s=g.vel_acc_m_s, dist_m=g.dist_m,
        hdg_rad=g.hdg_rad, hdg_acc_rad=g.hdg_acc_rad,
    )


def no_target(status: TrackingStatusFlags) -> MavMessage:
    return tracking_image_status(status=status, mode=TrackingMode.NONE, target_data=0)


def active_flags(state: TrackState) -> TrackingStatusFlags:
    return TrackingStatusFlags.ACTIVE if state is TrackState.ACTIVE else TrackingStatusFlags.COASTING


def advance(due_us: int | None, interval_us: int, now_us: int) -> int:
    """Next deadline without drift; if we fell more than one interval behind, restart from now."""
    if due_us is None:
        return now_us + interval_us
    nxt = due_us + interval_us
    return nxt if nxt > now_us else now_us + interval_us


def clip01(v: float) -> float:
    return min(1.0, max(0.0, v))
