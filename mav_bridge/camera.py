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
  CAMERA_INFORMATION. REQUEST_MESSAGE(275/276/0) one-shots.
* Video streams (``video_streams``, ids from 1 in order; CAMERA_INFORMATION then carries
  HAS_VIDEO_STREAM): REQUEST_MESSAGE(269 / 270, param2 = stream id, 0 or NaN = all) and the legacy
  REQUEST_VIDEO_STREAM_INFORMATION(2504) / _STATUS(2505) (param1 = stream id) → ACK ACCEPTED,
  then one VIDEO_STREAM_INFORMATION / VIDEO_STREAM_STATUS per stream; an id we do not have →
  DENIED, no streams configured → UNSUPPORTED (both ignored when broadcast).
* Coordinates: TRACK_* commands and CAMERA_TRACKING_IMAGE_STATUS are normalised to the first
  stream's picture; where that is the tracker's image scaled, letterboxed or cropped
  (:class:`mav_bridge.video.Placement`) they are mapped to and from the tracker's image here, so
  requests and track inputs are always normalised to the tracker's image.
* SET_MESSAGE_INTERVAL(275/276): -1 off, 0 our default interval, >0 that interval in µs within
  [min, max]; anything else DENIED.
* TRACK_POINT / TRACK_RECTANGLE / STOP_TRACKING: Target Camera ID NaN, 0 or our compid; normalised
  geometry in 0..1 (origin top-left), top-left before bottom-right, a target at least
  ``min_target_px`` (2) wide and high inside the image (a point: its radius, or
  ``default_point_radius``, clipped to the image); NaN where a value is required → DENIED with the
  reason. Refusals (commands from a sysid outside ``allowed_system_ids`` included) are logged
  rate-limited (``refusal_log_burst`` lines per interval, then a count).
  Accepted commands surface as typed requests (:meth:`drain_requests`); the tracker's state comes
  back through :meth:`update_track`, and a fresh result goes out on its stream at the next
  :meth:`poll` (token bucket: the requested rate kept, see ``stream_burst``).
* Tracker state → CAMERA_TRACKING_IMAGE_STATUS ``tracking_status``: ACTIVE → ACTIVE with the
  rectangle (or point) and ``target_data`` IN_STATUS; COASTING → the COASTING flag with the held
  box; LOST (a command in effect, the target out of view) and IDLE → IDLE, mode NONE,
  ``target_data`` 0, NaN geometry; ERROR (the tracker failed) → ERROR, no target data.
* A retransmission (same sender, command and params, higher ``confirmation``, within
  ``duplicate_window_us``) is ACKed again with the first result and not re-executed.

The configuration and counters, the application-facing data types, the command checks, the builders
of the messages we send, the 275/276 streams and the video streams live in private modules beside this
one (``_camera_config``, ``_camera_types``, ``_camera_commands``, ``_camera_status``,
``_camera_streams``, ``_camera_video``); import the public names from here.
"""

from __future__ import annotations

import collections
import logging

from mav_bridge._camera_commands import (
    IDEMPOTENT,
    Handler,
    Recent,
    RefusalLog,
    Reply,
    as_int,
    camera_id_ok,
    same_params,
    track_point,
    track_rectangle,
)
from mav_bridge._camera_config import CameraConfig, CameraStats
from mav_bridge._camera_status import advance, camera_information_of, geo_status, image_status
from mav_bridge._camera_streams import StatusStreams
from mav_bridge._camera_types import (
    GeoStatusInput,
    OperatorRequest,
    StopTrackingRequest,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
)
from mav_bridge._camera_video import VideoStreams
from mav_bridge.messages import (
    CommandIn,
    HeartbeatIn,
    MavCmd,
    MavMessage,
    MavResult,
    MsgId,
    as_command,
    as_heartbeat,
    command_ack,
    heartbeat,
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
        self._refusals = RefusalLog(self.config.refusal_log_burst, self.config.refusal_log_interval_us)
        self._streams = StatusStreams(self.config)
        self._track: TrackStatusInput | None = None
        self._geo: GeoStatusInput | None = None
        self._requests: collections.deque[OperatorRequest] = collections.deque()
        self._recent: dict[tuple[int, int, int], Recent] = {}
        self._video = VideoStreams(self.config.video_streams)
        self._handlers: dict[int, Handler] = {
            MavCmd.REQUEST_MESSAGE: self._cmd_request_message,
            MavCmd.REQUEST_CAMERA_INFORMATION: self._cmd_request_camera_information,
            MavCmd.SET_MESSAGE_INTERVAL: self._streams.set_message_interval,
            MavCmd.CAMERA_TRACK_POINT: self._cmd_track_point,
            MavCmd.CAMERA_TRACK_RECTANGLE: self._cmd_track_rectangle,
            MavCmd.CAMERA_STOP_TRACKING: self._cmd_stop_tracking,
            MavCmd.REQUEST_VIDEO_STREAM_INFORMATION: self._video.request_information,
            MavCmd.REQUEST_VIDEO_STREAM_STATUS: self._video.request_status,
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
        return self._streams.interval_us(msg_id)

    # ---------------------------------------------------------------------------- app inputs
    def update_track(self, status: TrackStatusInput) -> None:
        """Latest tracker state; the next CAMERA_TRACKING_IMAGE_STATUS is built from it (sent at the
        next :meth:`poll` when ``fresh_result_spacing`` of the stream's interval has passed)."""
        self._track = status
        self._streams.mark_fresh(MsgId.CAMERA_TRACKING_IMAGE_STATUS, status.t_us)

    def update_geo(self, geo: GeoStatusInput | None) -> None:
        """Latest target geolocation (``None``: unknown). Hook for the geolocation stage."""
        self._geo = geo
        if geo is not None:
            self._streams.mark_fresh(MsgId.CAMERA_TRACKING_GEO_STATUS, geo.t_us)

    def set_video_running(self, stream_id: int, running: bool) -> None:
        """Whether stream ``stream_id`` (from 1) is being sent now (VIDEO_STREAM_STATUS_FLAGS_RUNNING;
        every stream starts as running)."""
        self._video.set_running(stream_id, running)

    def video_running(self, stream_id: int) -> bool:
        return self._video.running(stream_id)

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
            self._next_heartbeat_us = advance(self._next_heartbeat_us, interval, now_us)
        # a fresh result goes out at once, a repeat on schedule (token bucket: Stream.due)
        out.extend(self._sent(m) for m in self._streams.due(now_us, self._build_stream_message))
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
        if allowed is not None and cmd.src_system not in allowed:  # a refusal: logged rate-limited
            self.stats.ignored_not_allowed += 1
            self._refusals.log(
                f"ignoring command {cmd.command} from sysid {cmd.src_system} (not in allow-list)", now_us)
            return []

        handler = self._handlers.get(cmd.command)
        if handler is None:
            if broadcast:
                self.stats.ignored_broadcast += 1
                return []
            return self._ack(cmd, Reply(MavResult.UNSUPPORTED, reason="unknown command"), now_us=now_us)

        key = (cmd.src_system, cmd.src_component, cmd.command)
        prev = self._recent.get(key)
        if (cmd.command not in IDEMPOTENT and prev is not None and cmd.confirmation > prev.confirmation
                and now_us - prev.t_us <= self.config.duplicate_window_us
                and same_params(prev.params, cmd.params)):
            prev.confirmation = cmd.confirmation
            self.stats.duplicates += 1
            logger.debug("retransmission of command %d (confirmation %d): re-ACK %s",
                         cmd.command, cmd.confirmation, prev.result.name)
            return self._ack(cmd, Reply(prev.result, reason="retransmission"), count=False, now_us=now_us)

        reply = handler(cmd, now_us, broadcast)
        if reply is None:  # broadcast for something that is not ours to answer
            self.stats.ignored_broadcast += 1
            return []
        self._prune_recent(now_us)
        self._recent[key] = Recent(cmd.confirmation, cmd.params, reply.result, now_us)
        if reply.request is not None and reply.result is MavResult.ACCEPTED:
            self._requests.append(reply.request)
        return self._ack(cmd, reply, now_us=now_us)

    def _ack(self, cmd: CommandIn, reply: Reply, *, count: bool = True,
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

    # ---------------------------------------------------------------------------- commands
    def _cmd_request_message(  # noqa: PLR0911
        self, cmd: CommandIn, now_us: int, broadcast: bool,
    ) -> Reply | None:
        msg_id = as_int(cmd.param(1))
        if msg_id is None:
            return None if broadcast else Reply(MavResult.DENIED, reason="message id is not an integer")
        if msg_id == MsgId.CAMERA_INFORMATION:
            return Reply(MavResult.ACCEPTED, (self._camera_information(now_us),))
        if msg_id == MsgId.HEARTBEAT:
            return Reply(MavResult.ACCEPTED, (heartbeat(),))
        if msg_id == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
            return Reply(MavResult.ACCEPTED, (self._image_status(),))
        if msg_id in (MsgId.VIDEO_STREAM_INFORMATION, MsgId.VIDEO_STREAM_STATUS):
            return self._video.reply(msg_id, cmd.param(2), broadcast)
        if msg_id == MsgId.CAMERA_TRACKING_GEO_STATUS and self.config.advertise_geo_status:
            geo = geo_status(self._track, self._geo)
            if geo is None:
                return Reply(MavResult.TEMPORARILY_REJECTED, reason="no target geolocation yet")
            return Reply(MavResult.ACCEPTED, (geo,))
        return None if broadcast else Reply(MavResult.UNSUPPORTED, reason=f"message {msg_id} not provided")

    def _cmd_request_camera_information(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> Reply:
        if cmd.param(1) == 0:  # "0: No action"
            return Reply(MavResult.ACCEPTED)
        return Reply(MavResult.ACCEPTED, (self._camera_information(now_us),))

    def _cmd_track_point(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> Reply:
        return self._track_reply(track_point(self.config, cmd, now_us), now_us)

    def _cmd_track_rectangle(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> Reply:
        return self._track_reply(track_rectangle(self.config, cmd, now_us), now_us)

    def _track_reply(self, reply: Reply, now_us: int) -> Reply:
        """TRACK_POINT / TRACK_RECTANGLE accepted: start the image-status stream (``stream_on_track``)."""
        if reply.result is MavResult.ACCEPTED:
            self._streams.autostart(now_us)
        return reply

    def _cmd_stop_tracking(self, cmd: CommandIn, now_us: int, _broadcast: bool) -> Reply:
        if not camera_id_ok(self.config, cmd.param(1)):
            return Reply(MavResult.DENIED, reason=f"target camera id {cmd.param(1)} is not ours")
        self._streams.stop_auto()
        req = StopTrackingRequest(now_us, (cmd.src_system, cmd.src_component))
        return Reply(MavResult.ACCEPTED, request=req, reason="stop tracking")

    # ---------------------------------------------------------------------------- messages
    def _camera_information(self, now_us: int) -> MavMessage:
        boot = self._boot_us if self._boot_us is not None else now_us
        return camera_information_of(self.config, time_boot_ms=(now_us - boot) // 1000)

    def _image_status(self) -> MavMessage:
        return image_status(self._track, self.config.tracking_placement)

    def _build_stream_message(self, msg_id: int) -> MavMessage | None:
        if msg_id == MsgId.CAMERA_TRACKING_IMAGE_STATUS:
            return self._image_status()
        return geo_status(self._track, self._geo)
