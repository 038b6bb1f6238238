"""The MAVLink camera component (Camera Protocol v2 + image tracking) as a pure state machine.

No sockets, no asyncio, no clock: every entry point takes ``now_us`` (a monotonic clock in µs owned
by the caller) and returns the messages to send, which the caller encodes with
:class:`mav_bridge.codec.Codec` using :attr:`CameraComponent.source` as the source ids.

Rules implemented (DESIGN.md "MAVLink roles and flows", reference/MAVLINK.md §1):

* HEARTBEAT every ``heartbeat_interval_us`` (1 Hz): MAV_TYPE_CAMERA, MAV_AUTOPILOT_INVALID, once the
  system id is known — configured, or learned from the first *vehicle* heartbeat (autopilot field not
  INVALID, type not GCS/camera/gimbal/companion/...). Commands are ignored until then.
* Commands (COMMAND_LONG, and COMMAND_INT with x/y/z as p5/p6/p7) are ours when target_system is our
  sysid or 0 and target_component is our compid or 0. Each command that is ours gets exactly one
  COMMAND_ACK (to the sender); others get none. A *broadcast* (target 0) command we do not implement
  is ignored rather than answered UNSUPPORTED, so we never race the autopilot's ACK for e.g. an ARM
  broadcast; directly addressed unknown commands get UNSUPPORTED.
* REQUEST_MESSAGE(259) and legacy REQUEST_CAMERA_INFORMATION(521) → ACK ACCEPTED, then
  CAMERA_INFORMATION. REQUEST_MESSAGE(275/276/0) one-shots. SET_MESSAGE_INTERVAL(275/276): -1 off,
  0 our default interval, >0 that interval in µs within [min, max]; anything else DENIED.
* TRACK_POINT / TRACK_RECTANGLE / STOP_TRACKING: Target Camera ID NaN, 0 or our compid; normalised
  geometry in 0..1 (origin top-left), top-left before bottom-right, a target at least
  ``min_target_px`` (2) wide and high inside the image (a point: its radius, or
  ``default_point_radius``, clipped to the image); NaN where a value is required → DENIED with the
  reason. Refusals are logged rate-limited (``refusal_log_burst`` lines per interval, then a count).
  Accepted commands surface as typed requests (:meth:`drain_requests`); the tracker's state comes
  back through :meth:`update_track`, and a fresh result goes out on its stream at the next
  :meth:`poll` (token bucket: the requested rate kept, see ``stream_burst``).
* A retransmission (same sender, command and params, higher ``confirmation``, within
  ``duplicate_window_us``) is ACKed again with the first result and not re-executed.
"""

from __future__ import annotations

import collections
import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

from mav_bridge.messages import TARGET_DATA_IN_STATUS as _IN_STATUS
from mav_bridge.messages import (
    CameraCapFlags,
    CommandIn,
    HeartbeatIn,
    MavCmd,
    MavMessage,
    MavResult,
    MsgId,
    TrackingMode,
    TrackingStatusFlags,
    as_command,
    as_heartbeat,
    camera_information,
    command_ack,
    heartbeat,
    tracking_geo_status,
    tracking_image_status,
)

__all__ = [
    "CameraComponent",
    "CameraConfig",
    "CameraStats",
    "GeoStatusInput",
    "OperatorRequest",
    "StopTrackingRequest",
    "TrackPointRequest",
    "TrackRectangleRequest",
    "TrackState",
    "TrackStatusInput",
]

logger = logging.getLogger(__name__)

_STREAMABLE: Final = (MsgId.CAMERA_TRACKING_IMAGE_STATUS, MsgId.CAMERA_TRACKING_GEO_STATUS)


# ------------------------------------------------------------------------------------------------
# inputs from the application


class TrackState(enum.Enum):
    """Tracker state as the camera component reports it (the application maps its own states)."""

    IDLE = "idle"
    ACTIVE = "active"
    COASTING = "coasting"  # predicted through occlusion → CAMERA_TRACKING_STATUS_FLAGS_COASTING
    ERROR = "error"


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class TrackStatusInput:
    """The latest tracker output, in normalised image coordinates (0..1, origin top-left).

    ``box_norm`` is ``(x, y, w, h)`` with ``x, y`` the top-left corner — the same tuple as
    ``perception.types.BoxNorm.as_tuple()``. ``point_norm`` is ``(x, y)``; ``radius_norm`` is a
    fraction of the image width. ACTIVE/COASTING need a box or a point; POINT mode without a point
    reports the box centre. Values outside 0..1 are clipped when the status message is built.
    """

    t_us: int
    state: TrackState
    box_norm: tuple[float, float, float, float] | None = None
    point_norm: tuple[float, float] | None = None
    radius_norm: float | None = None
    mode: TrackingMode = TrackingMode.RECTANGLE

    def __post_init__(self) -> None:
        if self.box_norm is not None:
            if len(self.box_norm) != 4 or not _finite(*self.box_norm):
                raise ValueError(f"box_norm must be 4 finite numbers (x, y, w, h), got {self.box_norm}")
            if self.box_norm[2] < 0 or self.box_norm[3] < 0:
                raise ValueError(f"box_norm needs w, h >= 0, got {self.box_norm}")
        if self.point_norm is not None and (len(self.point_norm) != 2 or not _finite(*self.point_norm)):
            raise ValueError(f"point_norm must be 2 finite numbers (x, y), got {self.point_norm}")
        if self.radius_norm is not None and not (_finite(self.radius_norm) and self.radius_norm >= 0):
            raise ValueError(f"radius_norm must be finite and >= 0, got {self.radius_norm}")
        if self.state in (TrackState.ACTIVE, TrackState.COASTING):
            if self.mode is TrackingMode.NONE:
                raise ValueError(f"{self.state.name} track status needs mode POINT or RECTANGLE")
            if self.box_norm is None and self.point_norm is None:
                raise ValueError(f"{self.state.name} track status needs box_norm or point_norm")
            if self.mode is TrackingMode.RECTANGLE and self.box_norm is None:
                raise ValueError("RECTANGLE mode needs box_norm")


@dataclass(frozen=True, slots=True)
class GeoStatusInput:
    """Target position estimate for CAMERA_TRACKING_GEO_STATUS (WGS84; NaN = unknown)."""

    t_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    h_acc_m: float = math.nan
    v_acc_m: float = math.nan
    vel_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    vel_acc_m_s: float = math.nan
    dist_m: float = math.nan
    hdg_rad: float = math.nan
    hdg_acc_rad: float = math.nan

    def __post_init__(self) -> None:
        if not (_finite(self.lat_deg, self.lon_deg, self.alt_amsl_m)
                and -90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"GeoStatusInput needs finite lat/lon/alt in range, got "
                             f"{self.lat_deg}, {self.lon_deg}, {self.alt_amsl_m}")


# ------------------------------------------------------------------------------------------------
# outputs to the application


@dataclass(frozen=True, slots=True)
class TrackRectangleRequest:
    """Operator asked to track a rectangle (normalised corners, origin top-left)."""

    t_us: int
    source: tuple[int, int]
    top_left_x: float
    top_left_y: float
    bottom_right_x: float
    bottom_right_y: float

    @property
    def box_norm(self) -> tuple[float, float, float, float]:
        """``(x, y, w, h)``, ready for ``perception.types.BoxNorm(*req.box_norm)``."""
        return (self.top_left_x, self.top_left_y,
                self.bottom_right_x - self.top_left_x, self.bottom_right_y - self.top_left_y)


@dataclass(frozen=True, slots=True)
class TrackPointRequest:
    """Operator asked to track a point; ``radius`` is a fraction of image width, ``None`` if unset."""

    t_us: int
    source: tuple[int, int]
    x: float
    y: float
    radius: float | None


@dataclass(frozen=True, slots=True)
class StopTrackingRequest:
    t_us: int
    source: tuple[int, int]


OperatorRequest = TrackRectangleRequest | TrackPointRequest | StopTrackingRequest


# ------------------------------------------------------------------------------------------------
# configuration and counters


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Everything configurable about the camera component, with all defaults in one place."""

    component_id: int = 100                 # MAV_COMP_ID_CAMERA .. CAMERA6 (100..105)
    system_id: int | None = None            # None: learn from the autopilot's heartbeat
    vendor_name: str = "flightsvc"
    model_name: str = "event-frame tracker"
    firmware_version: int = 0
    resolution_h_px: int = 640
    resolution_v_px: int = 480
    focal_length_mm: float = math.nan
    sensor_size_h_mm: float = math.nan
    sensor_size_v_mm: float = math.nan
    gimbal_device_id: int = 0               # compid of our gimbal device, 1..6 non-MAVLink, 0 none
    advertise_geo_status: bool = True       # HAS_TRACKING_GEO_STATUS; 276 is only sent once update_geo() fed
    heartbeat_interval_us: int = 1_000_000
    default_stream_interval_us: int = 500_000   # SET_MESSAGE_INTERVAL p2 = 0 (QGC itself asks 500 ms)
    min_stream_interval_us: int = 10_000        # fastest accepted stream: 100 Hz
    max_stream_interval_us: int = 60_000_000    # slowest accepted stream: one a minute
    stream_on_track: bool = False           # start 275 at the default rate on TRACK_* if nobody asked
    duplicate_window_us: int = 3_000_000
    allowed_system_ids: frozenset[int] | None = None  # None: accept commands from any sysid
    min_target_px: float = 2.0
    """TRACK_RECTANGLE / TRACK_POINT whose target, inside the image, is narrower or lower than this
    are DENIED (a tracker cannot start on them)."""
    default_point_radius: float = 0.05
    """TRACK_POINT without a radius (NaN): a target this fraction of the image width across each way."""
    refusal_log_burst: int = 5
    refusal_log_interval_us: int = 10_000_000
    """Refused commands are logged one line each for the first ``refusal_log_burst`` in an interval,
    then once per interval as a count (a flood of hostile commands must not flood the log)."""
    stream_burst: float = 2.0
    """Streams are rate-limited by a token bucket (one token per interval, this many at most). A
    fresh tracker result (update_track / update_geo) goes out on its 275/276 stream at the next
    poll instead of waiting for the stream's next slot: while results come at about the stream's
    rate, up to half an interval ahead of the bucket (their jitter); repeats of an unchanged result
    fill in on the schedule when a whole token is there. The long-run rate is the requested one."""

    def __post_init__(self) -> None:
        if not 100 <= self.component_id <= 105:
            raise ValueError(f"camera component id must be 100..105, got {self.component_id}")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system id must be 1..255 or None, got {self.system_id}")
        if self.resolution_h_px <= 0 or self.resolution_v_px <= 0:
            raise ValueError(
                f"resolution must be positive, got {self.resolution_h_px}x{self.resolution_v_px}")
        if not 0 <= self.gimbal_device_id <= 255:
            raise ValueError(f"gimbal_device_id must be 0..255, got {self.gimbal_device_id}")
        if self.heartbeat_interval_us <= 0 or self.duplicate_window_us < 0:
            raise ValueError("heartbeat interval must be > 0 and duplicate window >= 0")
        if not 0 < self.min_stream_interval_us <= self.max_stream_interval_us:
            raise ValueError("need 0 < min_stream_interval_us <= max_stream_interval_us")
        if not self.min_stream_interval_us <= self.default_stream_interval_us <= self.max_stream_interval_us:
            raise ValueError("default_stream_interval_us must lie within [min, max]")
        if not (self.min_target_px > 0 and 0 < self.default_point_radius <= 1 and self.refusal_log_burst >= 0
                and self.refusal_log_interval_us > 0):
            raise ValueError("min_target_px, default_point_radius, refusal_log_* out of range")
        if not 1.0 <= self.stream_burst <= 10.0:
            raise ValueError(f"stream_burst must be in [1, 10], got {self.stream_burst}")

    @property
    def cap_flags(self) -> int:
        flags = CameraCapFlags.HAS_TRACKING_POINT | CameraCapFlags.HAS_TRACKING_RECTANGLE
        if self.advertise_geo_status:
            flags |= CameraCapFlags.HAS_TRACKING_GEO_STATUS
        return int(flags)


@dataclass(slots=True)
class CameraStats:
    """Running counters of the component (for health reporting and tests)."""

    acks: collections.Counter[str] = field(default_factory=collections.Counter)  # by MAV_RESULT name
    commands: collections.Counter[int] = field(default_factory=collections.Counter)  # ours, by MAV_CMD id
    denied_bad_input: int = 0           # DENIED because of parameter values
    duplicates: int = 0                 # retransmissions answered without re-executing
    ignored_other_target: int = 0       # addressed to another system/component
    ignored_broadcast: int = 0          # broadcast command we do not implement
    ignored_no_sysid: int = 0           # arrived before our system id was known
    ignored_own_echo: int = 0           # our own messages looped back
    ignored_not_allowed: int = 0        # sender not in allowed_system_ids
    autopilot_conflicts: int = 0        # vehicle heartbeats from a second sysid
    sent: collections.Counter[str] = field(default_factory=collections.Counter)  # by message name


class _RefusalLog:
    """One log line per refused command for the first few of each interval, then a count."""

    def __init__(self, burst: int, interval_us: int) -> None:
        self._burst, self._interval_us = burst, interval_us
        self._window_start: int | None = None
        self._in_window = 0
        self.suppressed = 0
        """Refusals not logged one by one since the last summary."""

    def log(self, line: str, now_us: int | None) -> None:
        now = now_us if now_us is not None else 0
        if self._window_start is None or now - self._window_start >= self._interval_us:
            if self.suppressed:
                logger.warning("%d more commands refused in the last %.0f s (not logged one by one)",
                               self.suppressed, self._interval_us / 1e6)
            self._window_start, self._in_window, self.suppressed = now, 0, 0
        self._in_window += 1
        if self._in_window <= self._burst:
            logger.info("%s", line)
        else:
            self.suppressed += 1


@dataclass(slots=True)
class _Stream:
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


@dataclass(slots=True)
class _Recent:
    confirmation: int
    params: tuple[float, ...]
    result: MavResult
    t_us: int


@dataclass(frozen=True, slots=True)
class _Reply:
    result: MavResult
    after: tuple[MavMessage, ...] = ()
    request: OperatorRequest | None = None
    reason: str = ""


_Handler = Callable[[CommandIn, int, bool], "_Reply | None"]

#: Commands whose effects are idempotent requests: a retransmission is simply executed again.
_IDEMPOTENT: Final = frozenset({MavCmd.REQUEST_MESSAGE, MavCmd.REQUEST_CAMERA_INFORMATION})


def _same_params(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def _as_int(value: float) -> int | None:
    """The integer a float parameter carries, ``None`` if NaN/inf or not integral."""
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


def _unit(value: float) -> bool:
    return math.isfinite(value) and 0.0 <= value <= 1.0


def _clip01(v: float) -> float:
    return min(1.0, max(0.0, v))


# ------------------------------------------------------------------------------------------------


class CameraComponent:
    """Sans-IO camera component. Feed it decoded messages and time; send what it returns."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config if config is not None else CameraConfig()
        self.stats = CameraStats()
        self._sysid: int | None = self.config.system_id
        self._autopilot: HeartbeatIn | None = None
        self._boot_us: int | None = None
        self._next_heartbeat_us: int | None = None
        self._refusals = _RefusalLog(self.config.refusal_log_burst, self.config.refusal_log_interval_us)
        self._streams: dict[int, _Stream] = {}
        self._track: TrackStatusInput | None = None
        self._geo: GeoStatusInput | None = None
        self._requests: collections.deque[OperatorRequest] = collections.deque()
        self._recent: dict[tuple[int, int, int], _Recent] = {}
        self._handlers: dict[int, _Handler] = {
            MavCmd.REQUEST_MESSAGE: self._cmd_request_message,
            MavCmd.REQUEST_CAMERA_INFORMATION: self._cmd_request_camera_information,
            MavCmd.SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            MavCmd.CAMERA_TRACK_POINT: self._cmd_track_point,
            MavCmd.CAMERA_TRACK_RECTANGLE: self._cmd_track_rectangle,
            MavCmd.CAMERA_STOP_TRACKING: self._cmd_stop_tracking,
        }

    # ---------------------------------------------------------------------------- properties
    @property
    def system_id(self) -> int | None:
        """Our MAVLink system id; ``None`` until configured or learned."""
        return self._sysid

    @property
    def component_id(self) -> int:
        return self.config.component_id

    @property
    def source(self) -> tuple[int, int] | None:
        """``(sysid, compid)`` to encode our messages with; ``None`` while the sysid is unknown."""
        return None if self._sysid is None else (self._sysid, self.config.component_id)

    @property
    def autopilot(self) -> HeartbeatIn | None:
        """The vehicle heartbeat we adopted (its ``autopilot`` field picks the gimbal flavour later)."""
        return self._autopilot

    def stream_interval_us(self, msg_id: int) -> int | None:
        """Current interval of a stream (``None``: off)."""
        s = self._streams.get(msg_id)
        return None if s is None else s.interval_us

    # ---------------------------------------------------------------------------- app inputs
    def update_track(self, status: TrackStatusInput) -> None:
        """Latest tracker state; the next CAMERA_TRACKING_IMAGE_STATUS is built from it (sent at the
        next :meth:`poll` when ``fresh_result_spacing`` of the stream's interval has passed)."""
        self._track = status
        self._mark_fresh(MsgId.CAMERA_TRACKING_IMAGE_STATUS, status.t_us)

    def update_geo(self, geo: GeoStatusInput | None) -> None:
        """Latest target geolocation (``None``: unknown). Hook for the geolocation stage."""
        self._geo = geo
        if geo is not None:
            self._mark_fresh(MsgId.CAMERA_TRACKING_GEO_STATUS, geo.t_us)

    def _mark_fresh(self, msg_id: int, t_us: int) -> None:
        stream = self._streams.get(msg_id)
        if stream is not None:
            stream.mark_fresh(t_us)

    def drain_requests(self) -> list[OperatorRequest]:
        """Operator requests accepted since the last call, oldest first."""
        out = list(self._requests)
        self._requests.clear()
        return out

    # ---------------------------------------------------------------------------- protocol
    def handle(self, msg: MavMessage, now_us: int) -> list[MavMessage]:
        """React to one decoded message; returns the replies (ACKs and requested messages)."""
        self._touch(now_us)
        hb = as_heartbeat(msg)
        if hb is not None:
            self._on_heartbeat(hb, now_us)
            return []
        cmd = as_command(msg)
        if cmd is not None:
            return self._on_command(cmd, now_us)
        return []

    def poll(self, now_us: int) -> list[MavMessage]:
        """Time-driven output: heartbeats and the requested streams that are due at ``now_us``."""
        self._touch(now_us)
        out: list[MavMessage] = []
        if self._sysid is None:
            return out
        interval = self.config.heartbeat_interval_us
        if self._next_heartbeat_us is None or now_us >= self._next_heartbeat_us:
            out.append(self._sent(heartbeat()))
            self._next_heartbeat_us = _advance(self._next_heartbeat_us, interval, now_us)
        burst = self.config.stream_burst
        for msg_id, stream in self._streams.items():
            stream.refill(now_us, burst)
            # a fresh result may borrow (its debt is repaid before the next message): see
            # _Stream.fresh_threshold; the long-run rate stays the requested one
            fresh_ok = stream.fresh and stream.tokens >= stream.fresh_threshold()
            repeat_ok = now_us >= stream.next_due_us and stream.tokens >= 1.0
            if not (fresh_ok or repeat_ok):
                continue
            if fresh_ok:
                # Re-phase on the results: the next repeat is due half an interval after the next
                # result is expected, so while results arrive at about the stream's rate each goes
                # out at once and no stale repeat takes its token; when they stop, repeats resume.
                stream.next_due_us = now_us + stream.interval_us * 3 // 2
            else:
                stream.next_due_us = _advance(stream.next_due_us, stream.interval_us, now_us)
            built = self._build_stream_message(msg_id)
            if built is not None:
                out.append(self._sent(built))
                stream.tokens -= 1.0
                stream.fresh = False
        return out

    # ---------------------------------------------------------------------------- internals
    def _touch(self, now_us: int) -> None:
        if self._boot_us is None:
            self._boot_us = now_us

    def _sent(self, msg: MavMessage) -> MavMessage:
        self.stats.sent[msg.get_type()] += 1
        return msg

    def _on_heartbeat(self, hb: HeartbeatIn, now_us: int) -> None:
        if not hb.probably_vehicle:
            return
        if self._autopilot is None:
            self._autopilot = hb
            if self._sysid is None:
                self._sysid = hb.src_system
                self._next_heartbeat_us = now_us  # announce ourselves right away
                logger.info("adopted system id %d from the autopilot heartbeat (compid %d, autopilot %d)",
                            hb.src_system, hb.src_component, hb.autopilot)
            elif hb.src_system != self._sysid:
                logger.warning("autopilot heartbeat from sysid %d but we are configured as sysid %d",
                               hb.src_system, self._sysid)
        elif hb.src_system != self._autopilot.src_system:
            self.stats.autopilot_conflicts += 1
            if self.stats.autopilot_conflicts == 1:
                logger.warning("second vehicle heartbeat from sysid %d (keeping sysid %d)",
                               hb.src_system, self._autopilot.src_system)

    def _on_command(self, cmd: CommandIn, now_us: int) -> list[MavMessage]:  # noqa: PLR0911
        sysid, compid = self._sysid, self.config.component_id
        if sysid is None:
            self.stats.ignored_no_sysid += 1
            return []
        if (cmd.src_system, cmd.src_component) == (sysid, compid):
            self.stats.ignored_own_echo += 1
            return []
        if cmd.target_system not in (0, sysid) or cmd.target_component not in (0, compid):
            self.stats.ignored_other_target += 1
            return []
        broadcast = cmd.target_system == 0 or cmd.target_component == 0
        allowed = self.config.allowed_system_ids
        if allowed is not None and cmd.src_system not in allowed:
            self.stats.ignored_not_allowed += 1
            logger.info("ignoring command %d from sysid %d (not in allow-list)", cmd.command, cmd.src_system)
            return []

        handler = self._handlers.get(cmd.command)
        if handler is None:
            if broadcast:
                self.stats.ignored_broadcast += 1
                return []
            return self._ack(cmd, _Reply(MavResult.UNSUPPORTED, reason="unknown command"), now_us=now_us)

        key = (cmd.src_system, cmd.src_component, cmd.command)
        prev = self._recent.get(key)
        if (cmd.command not in _IDEMPOTENT and prev is not None and cmd.confirmation > prev.confirmation
                and now_us - prev.t_us <= self.config.duplicate_window_us
                and _same_params(prev.params, cmd.params)):
            prev.confirmation = cmd.confirmation
            self.stats.duplicates += 1
            logger.debug("retransmission of command %d (confirmation %d): re-ACK %s",
                         cmd.command, cmd.confirmation, prev.result.name)
            return self._ack(cmd, _Reply(prev.result, reason="retransmission"), count=False, now_us=now_us)

        reply = handler(cmd, now_us, broadcast)
        if reply is None:  # broadcast for something that is not ours to answer
            self.stats.ignored_broadcast += 1
            return []
        self._prune_recent(now_us)
        self._recent[key] = _Recent(cmd.confirmation, cmd.params, reply.result, now_us)
        if reply.request is not None and reply.result is MavResult.ACCEPTED:
            self._requests.append(reply.request)
        return self._ack(cmd, reply, now_us=now_us)

    def _ack(self, cmd: CommandIn, reply: _Reply, *, count: bool = True,
             now_us: int | None = None) -> list[MavMessage]:
        if count:
            self.stats.commands[cmd.command] += 1
            if reply.result is MavResult.DENIED:
                self.stats.denied_bad_input += 1
        self.stats.acks[reply.result.name] += 1
        line = (f"command {cmd.command} from {cmd.src_system}/{cmd.src_component} -> {reply.result.name}"
                + (f" ({reply.reason})" if reply.reason else ""))
        if reply.result is MavResult.ACCEPTED:
            logger.log(logging.DEBUG if reply.request is None else logging.INFO, "%s", line)
        else:
            self._refusals.log(line, self._boot_us if now_us is None else now_us)
        ack = command_ack(command=cmd.command, result=reply.result,
                          target_system=cmd.src_system, target_component=cmd.src_component)
        out = [self._sent(ack)]
        out.extend(self._sent(m) for m in reply.after)
        return out

    def _prune_recent(self, now_us: int) -> None:
        window = self.config.duplicate_window_us
        stale = [k for k, r in self._recent.items() if now_us - r.t_us > window]
        for k in stale:
            del self._recent[k]

    def _camera_id_ok(self, value: float) -> bool:
        """Target Camera ID: NaN (unset, as MAVSDK sends), 0 (all cameras) or our own compid."""
        if math.isnan(value):
            return True
        return _as_int(value) in (0, self.config.component_id)

    # ---------------------------------------------------------------------------- commands
    def _cmd_request_message(  # noqa: PLR0911
        self, cmd: CommandIn, now_us: int, broadcast: bool,
    ) -> _Reply | None:
        msg_id = _as_int(cmd.param(1))
        if msg_id is None:
            return None if broadcast else _Reply(MavResult.DENIED, reason="message id is not an integer")
        if msg_id == MsgId.CAMERA_INFORMATION:
            return _Reply(MavResult.ACCEPTED, (self._camera_information(now_us),))
        if msg_id == MsgId.HEARTBEAT:
            return _Reply(MavResult.ACCEPTED, (heartbeat(),))
        if msg_id == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
            return _Reply(MavResult.ACCEPTED, (self._image_status(),))
        if msg_id == MsgId.CAMERA_TRACKING_GEO_STATUS and self.config.advertise_geo_status:
            geo = self._geo_status()
            if geo is None:
                return _Reply(MavResult.TEMPORARILY_REJECTED, reason="no target geolocation yet")
            return _Reply(MavResult.ACCEPTED, (geo,))
        return None if broadcast else _Reply(MavResult.UNSUPPORTED, reason=f"message {msg_id} not provided")

    def _cmd_request_camera_information(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> _Reply:
        if cmd.param(1) == 0:  # "0: No action"
            return _Reply(MavResult.ACCEPTED)
        return _Reply(MavResult.ACCEPTED, (self._camera_information(now_us),))

    def _cmd_set_message_interval(self, cmd: CommandIn, now_us: int, broadcast: bool) -> _Reply | None:
        msg_id = _as_int(cmd.param(1))
        streamable = msg_id in _STREAMABLE and (
            msg_id != MsgId.CAMERA_TRACKING_GEO_STATUS or self.config.advertise_geo_status)
        if msg_id is None or not streamable:
            return None if broadcast else _Reply(MavResult.UNSUPPORTED,
                                                 reason=f"no stream for {cmd.param(1)}")
        interval = _as_int(cmd.param(2))
        cfg = self.config
        if interval == -1:
            self._streams.pop(msg_id, None)
            logger.info("stream %d off", msg_id)
            return _Reply(MavResult.ACCEPTED)
        if interval == 0:
            interval = cfg.default_stream_interval_us
        if interval is None or not cfg.min_stream_interval_us <= interval <= cfg.max_stream_interval_us:
            return _Reply(MavResult.DENIED, reason=(
                f"interval {cmd.param(2)} us outside -1, 0 or "
                f"[{cfg.min_stream_interval_us}, {cfg.max_stream_interval_us}]"))
        self._streams[msg_id] = _Stream(interval, now_us)
        logger.info("stream %d every %d us", msg_id, interval)
        return _Reply(MavResult.ACCEPTED)

    def _cmd_track_point(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> _Reply:
        x, y, radius, cam = cmd.param(1), cmd.param(2), cmd.param(3), cmd.param(4)
        if not self._camera_id_ok(cam):
            return _Reply(MavResult.DENIED, reason=f"target camera id {cam} is not ours")
        if not (_unit(x) and _unit(y)):
            return _Reply(MavResult.DENIED, reason=f"point ({x}, {y}) outside 0..1")
        if not (math.isnan(radius) or _unit(radius)):
            return _Reply(MavResult.DENIED, reason=f"radius {radius} outside 0..1")
        r = self.config.default_point_radius if math.isnan(radius) else radius
        w_img, h_img = self.config.resolution_h_px, self.config.resolution_v_px
        r_px = r * w_img
        w_px = min(x * w_img + r_px, w_img) - max(x * w_img - r_px, 0.0)
        h_px = min(y * h_img + r_px, h_img) - max(y * h_img - r_px, 0.0)
        if min(w_px, h_px) < self.config.min_target_px:
            return _Reply(MavResult.DENIED, reason=(
                f"point target {w_px:.2f} x {h_px:.2f} px inside the image, need "
                f"{self.config.min_target_px:g} px (radius {radius})"))
        self._maybe_autostart(now_us)
        req = TrackPointRequest(now_us, (cmd.src_system, cmd.src_component), x, y,
                                None if math.isnan(radius) else radius)
        return _Reply(MavResult.ACCEPTED, request=req, reason=f"track point ({x:.3f}, {y:.3f})")

    def _cmd_track_rectangle(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> _Reply:
        tlx, tly, brx, bry, cam = cmd.params[:5]
        if not self._camera_id_ok(cam):
            return _Reply(MavResult.DENIED, reason=f"target camera id {cam} is not ours")
        if not all(_unit(v) for v in (tlx, tly, brx, bry)):
            return _Reply(MavResult.DENIED, reason=f"rectangle {tlx, tly, brx, bry} outside 0..1")
        w_px = (brx - tlx) * self.config.resolution_h_px
        h_px = (bry - tly) * self.config.resolution_v_px
        if min(w_px, h_px) < self.config.min_target_px:
            return _Reply(MavResult.DENIED, reason=(
                f"degenerate rectangle ({w_px:.2f} x {h_px:.2f} px, need {self.config.min_target_px:g} px)"))
        self._maybe_autostart(now_us)
        req = TrackRectangleRequest(now_us, (cmd.src_system, cmd.src_component), tlx, tly, brx, bry)
        return _Reply(MavResult.ACCEPTED, request=req,
                      reason=f"track rectangle ({tlx:.3f}, {tly:.3f})-({brx:.3f}, {bry:.3f})")

    def _cmd_stop_tracking(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> _Reply:
        if not self._camera_id_ok(cmd.param(1)):
            return _Reply(MavResult.DENIED, reason=f"target camera id {cmd.param(1)} is not ours")
        stream = self._streams.get(MsgId.CAMERA_TRACKING_IMAGE_STATUS)
        if stream is not None and stream.auto:
            del self._streams[MsgId.CAMERA_TRACKING_IMAGE_STATUS]
        req = StopTrackingRequest(now_us, (cmd.src_system, cmd.src_component))
        return _Reply(MavResult.ACCEPTED, request=req, reason="stop tracking")

    def _maybe_autostart(self, now_us: int) -> None:
        if self.config.stream_on_track and MsgId.CAMERA_TRACKING_IMAGE_STATUS not in self._streams:
            self._streams[MsgId.CAMERA_TRACKING_IMAGE_STATUS] = _Stream(
                self.config.default_stream_interval_us, now_us, auto=True)

    # ---------------------------------------------------------------------------- messages
    def _camera_information(self, now_us: int) -> MavMessage:
        cfg = self.config
        boot = self._boot_us if self._boot_us is not None else now_us
        return camera_information(
            time_boot_ms=(now_us - boot) // 1000, vendor_name=cfg.vendor_name, model_name=cfg.model_name,
            firmware_version=cfg.firmware_version, focal_length_mm=cfg.focal_length_mm,
            sensor_size_h_mm=cfg.sensor_size_h_mm, sensor_size_v_mm=cfg.sensor_size_v_mm,
            resolution_h_px=cfg.resolution_h_px, resolution_v_px=cfg.resolution_v_px,
            flags=cfg.cap_flags, gimbal_device_id=cfg.gimbal_device_id,
        )

    def _build_stream_message(self, msg_id: int) -> MavMessage | None:
        if msg_id == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
            return self._image_status()
        return self._geo_status()

    def _image_status(self) -> MavMessage:
        t = self._track
        if t is None or t.state is TrackState.IDLE:
            return _no_target(TrackingStatusFlags.IDLE)
        if t.state is TrackState.ERROR:
            return _no_target(TrackingStatusFlags.ERROR)
        flags = _active_flags(t.state)
        if t.mode is TrackingMode.RECTANGLE and t.box_norm is not None:
            x, y, w, h = t.box_norm
            rect = (_clip01(x), _clip01(y), _clip01(x + w), _clip01(y + h))
            return tracking_image_status(status=flags, mode=TrackingMode.RECTANGLE,
                                         target_data=_IN_STATUS, rect=rect)
        if t.point_norm is not None:
            px, py = t.point_norm
        elif t.box_norm is not None:
            bx, by, bw, bh = t.box_norm
            px, py = bx + bw / 2, by + bh / 2
        else:  # excluded by TrackStatusInput validation
            return _no_target(TrackingStatusFlags.ERROR)
        radius = math.nan if t.radius_norm is None else min(1.0, t.radius_norm)
        return tracking_image_status(status=flags, mode=TrackingMode.POINT, target_data=_IN_STATUS,
                                     point=(_clip01(px), _clip01(py)), radius=radius)

    def _geo_status(self) -> MavMessage | None:
        g = self._geo
        if g is None:
            return None
        t = self._track
        if t is None or t.state is TrackState.IDLE:
            flags = TrackingStatusFlags.IDLE
        elif t.state is TrackState.ERROR:
            flags = TrackingStatusFlags.ERROR
        else:
            flags = _active_flags(t.state)
        return tracking_geo_status(
            status=flags, lat_deg=g.lat_deg, lon_deg=g.lon_deg, alt_amsl_m=g.alt_amsl_m, h_acc_m=g.h_acc_m,
            v_acc_m=g.v_acc_m, vel_ned_m_s=g.vel_ned_m_s, vel_acc_m_s=g.vel_acc_m_s, dist_m=g.dist_m,
            hdg_rad=g.hdg_rad, hdg_acc_rad=g.hdg_acc_rad,
        )


def _no_target(status: TrackingStatusFlags) -> MavMessage:
    return tracking_image_status(status=status, mode=TrackingMode.NONE, target_data=0)


def _active_flags(state: TrackState) -> TrackingStatusFlags:
    return TrackingStatusFlags.ACTIVE if state is TrackState.ACTIVE else TrackingStatusFlags.COASTING


def _advance(due_us: int | None, interval_us: int, now_us: int) -> int:
    """Next deadline without drift; if we fell more than one interval behind, restart from now."""
    if due_us is None:
        return now_us + interval_us
    nxt = due_us + interval_us
    return nxt if nxt > now_us else now_us + interval_us
