"""The ground-station role, QGroundControl-like (reference/MAVLINK.md §1.6, §1.7, §3.3).

* HEARTBEAT as MAV_TYPE_GCS / MAV_AUTOPILOT_INVALID.
* Camera discovery: every component whose heartbeat says MAV_TYPE_CAMERA (or whose compid is
  100..105) gets ``MAV_CMD_REQUEST_MESSAGE(259)``; missing ACK → retransmit with a higher
  ``confirmation``; ACK ACCEPTED but no CAMERA_INFORMATION within the timeout → a new cycle (≤ 3).
* Commands: one outstanding command per target component (FIFO), retransmitted on a missing ACK with
  ``confirmation`` + 1, at most ``command_retries`` times; IN_PROGRESS extends the wait without
  retransmitting. The final ACK result (or TIMED_OUT) is kept on the :class:`CommandHandle`.
* Tracking like QGC: TRACK_* to the camera's compid (unused params 0), then SET_MESSAGE_INTERVAL(275,
  500000 µs); STOP_TRACKING then SET_MESSAGE_INTERVAL(275, -1).
* Video like QGC's ``VehicleCameraControl`` (mavlink/qgroundcontrol, ``_checkForVideoStreams``):
  a camera whose CAMERA_INFORMATION has ``CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM`` gets
  ``REQUEST_MESSAGE(269, 0)`` (all streams); each VIDEO_STREAM_INFORMATION that comes back gets
  ``REQUEST_MESSAGE(270, stream id)``. Kept per camera (:attr:`CameraRecord.streams`,
  :attr:`CameraRecord.stream_status`). QGC alternates with the legacy 2504/2505 on retries; here
  a retry repeats the same command.
"""

from __future__ import annotations

import enum
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from sim.mock_autopilot._config import GcsConfig
from sim.mock_autopilot._mav import MavMsg, Outgoing, mav

__all__ = ["CameraRecord", "CommandHandle", "CommandState", "GcsRole"]

logger = logging.getLogger(__name__)

_CAMERA_COMPIDS = range(mav.MAV_COMP_ID_CAMERA, mav.MAV_COMP_ID_CAMERA6 + 1)
_CAMERA_INFORMATION = 259
_VIDEO_STREAM_INFORMATION = 269
_VIDEO_STREAM_STATUS = 270
_HAS_VIDEO_STREAM = 256
_TRACKING_IMAGE_STATUS = 275
_TRACKING_GEO_STATUS = 276


class CommandState(enum.Enum):
    QUEUED = "queued"
    SENT = "sent"               # waiting for an ACK
    IN_PROGRESS = "in_progress"
    DONE = "done"               # a final ACK arrived: see ``result``
    TIMED_OUT = "timed_out"     # no final ACK after all retries


@dataclass(eq=False, slots=True)
class CommandHandle:
    """One COMMAND_LONG the GCS sends, and what became of it."""

    target: tuple[int, int]
    command: int
    params: tuple[float, float, float, float, float, float, float]
    state: CommandState = CommandState.QUEUED
    result: int | None = None           # MAV_RESULT of the final ACK
    attempts: int = 0                   # transmissions so far (confirmation = attempts - 1)
    sent_us: list[int] = field(default_factory=list)
    ack_us: int | None = None
    _deadline_us: int = 0
    _callbacks: list[Callable[[CommandHandle], None]] = field(default_factory=list)

    @property
    def done(self) -> bool:
        return self.state in (CommandState.DONE, CommandState.TIMED_OUT)

    @property
    def accepted(self) -> bool:
        return self.state is CommandState.DONE and self.result == mav.MAV_RESULT_ACCEPTED

    def add_done_callback(self, fn: Callable[[CommandHandle], None]) -> None:
        if self.done:
            fn(self)
        else:
            self._callbacks.append(fn)

    def _finish(self, state: CommandState, result: int | None, now_us: int) -> None:
        self.state, self.result = state, result
        if result is not None:
            self.ack_us = now_us
        callbacks, self._callbacks = self._callbacks, []
        for fn in callbacks:
            fn(self)


class _Discovery(enum.Enum):
    REQUESTING = "requesting"   # REQUEST_MESSAGE(259) outstanding
    WAITING_INFO = "waiting"    # ACK ACCEPTED, CAMERA_INFORMATION not yet seen
    DONE = "done"
    FAILED = "failed"


@dataclass(slots=True)
class CameraRecord:
    """A camera component the GCS has seen."""

    system_id: int
    component_id: int
    first_seen_us: int
    information: MavMsg | None = None   # the CAMERA_INFORMATION message once received
    cycles: int = 0
    discovery: _Discovery = _Discovery.REQUESTING
    streams: dict[int, MavMsg] = field(default_factory=dict)
    """VIDEO_STREAM_INFORMATION by stream id, once received."""
    stream_status: dict[int, MavMsg] = field(default_factory=dict)
    """VIDEO_STREAM_STATUS by stream id, once received."""
    video_requested: bool = False
    _info_deadline_us: int | None = None

    @property
    def ids(self) -> tuple[int, int]:
        return (self.system_id, self.component_id)

    @property
    def discovered(self) -> bool:
        return self.information is not None

    @property
    def discovery_failed(self) -> bool:
        return self.discovery is _Discovery.FAILED


def _p(*values: float) -> tuple[float, float, float, float, float, float, float]:
    padded = (*values, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
    return (padded[0], padded[1], padded[2], padded[3], padded[4], padded[5], padded[6])


class GcsRole:
    """The sans-IO GCS. ``handle``/``poll`` return :class:`Outgoing` messages sent as our ids."""

    def __init__(self, config: GcsConfig) -> None:
        self.config = config
        self.ids = (config.system_id, config.component_id)
        self.cameras: dict[tuple[int, int], CameraRecord] = {}
        self.commands: list[CommandHandle] = []          # every command ever issued, in order
        self.unmatched_acks = 0
        self._queues: dict[tuple[int, int], deque[CommandHandle]] = {}
        self._next_heartbeat_us: int | None = None
        self._now_us = 0

    # --------------------------------------------------------------------------- public API
    def send_command(self, target: tuple[int, int], command: int, *params: float) -> CommandHandle:
        """Queue a COMMAND_LONG (missing params 0, as QGC sends them); it goes out on the next poll."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG has 7 params, got {len(params)}")
        handle = CommandHandle(target, int(command), _p(*params))
        self.commands.append(handle)
        self._queues.setdefault(target, deque()).append(handle)
        return handle

    def track_rectangle(self, camera: tuple[int, int], top_left_x: float, top_left_y: float,
                        bottom_right_x: float, bottom_right_y: float) -> CommandHandle:
        """TRACK_RECTANGLE (normalised, origin top-left) then the 275 stream request at 2 Hz."""
        handle = self.send_command(camera, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE,
                                   top_left_x, top_left_y, bottom_right_x, bottom_right_y, 0.0)
        self._request_tracking_status(camera, self.config.tracking_status_interval_us)
        return handle

    def track_point(self, camera: tuple[int, int], x: float, y: float, radius: float) -> CommandHandle:
        handle = self.send_command(camera, mav.MAV_CMD_CAMERA_TRACK_POINT, x, y, radius, 0.0)
        self._request_tracking_status(camera, self.config.tracking_status_interval_us)
        return handle

    def stop_tracking(self, camera: tuple[int, int]) -> CommandHandle:
        handle = self.send_command(camera, mav.MAV_CMD_CAMERA_STOP_TRACKING, 0.0)
        self._request_tracking_status(camera, -1)
        return handle

    def set_message_interval(self, target: tuple[int, int], msg_id: int, interval_us: float) -> CommandHandle:
        return self.send_command(target, mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), float(interval_us))

    def _request_tracking_status(self, camera: tuple[int, int], interval_us: int) -> None:
        self.set_message_interval(camera, _TRACKING_IMAGE_STATUS, interval_us)
        record = self.cameras.get(camera)
        geo_cap = mav.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS
        if self.config.request_geo_status and record is not None and record.information is not None \
                and int(record.information.flags) & geo_cap:
            self.set_message_interval(camera, _TRACKING_GEO_STATUS, interval_us)

    def last_command(self, command: int) -> CommandHandle | None:
        for handle in reversed(self.commands):
            if handle.command == command:
                return handle
        return None

    # --------------------------------------------------------------------------- sans-IO
    def handle(self, msg: MavMsg, now_us: int) -> list[Outgoing]:
        self._now_us = now_us
        kind = msg.get_type()
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, src, now_us)
        elif kind == "COMMAND_ACK":
            self._on_ack(msg, src, now_us)
        elif kind == "CAMERA_INFORMATION":
            record = self.cameras.get(src)
            if record is None:
                record = self.cameras[src] = CameraRecord(src[0], src[1], now_us)
            record.information = msg
            record.discovery = _Discovery.DONE
            record._info_deadline_us = None
            wants_video = self.config.discover_video and int(msg.flags) & _HAS_VIDEO_STREAM
            if wants_video and not record.video_requested:
                record.video_requested = True
                self.send_command(src, mav.MAV_CMD_REQUEST_MESSAGE, float(_VIDEO_STREAM_INFORMATION), 0.0)
        elif kind == "VIDEO_STREAM_INFORMATION" and (record := self.cameras.get(src)) is not None:
            stream_id = int(msg.stream_id)
            if stream_id not in record.streams:
                self.send_command(src, mav.MAV_CMD_REQUEST_MESSAGE, float(_VIDEO_STREAM_STATUS),
                                  float(stream_id))
            record.streams[stream_id] = msg
        elif kind == "VIDEO_STREAM_STATUS" and (record := self.cameras.get(src)) is not None:
            record.stream_status[int(msg.stream_id)] = msg
        return self.poll(now_us)

    def poll(self, now_us: int) -> list[Outgoing]:
        self._now_us = now_us
        out: list[Outgoing] = []
        if self._next_heartbeat_us is None or now_us >= self._next_heartbeat_us:
            out.append(self._out(mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, mav.MAV_MODE_MANUAL_ARMED, 0,
                mav.MAV_STATE_ACTIVE, 3)))
            interval = self.config.heartbeat_interval_us
            nxt = (self._next_heartbeat_us or now_us) + interval
            self._next_heartbeat_us = nxt if nxt > now_us else now_us + interval
        for record in self.cameras.values():
            self._discovery_timeouts(record, now_us)
        for queue in list(self._queues.values()):
            out.extend(self._service_queue(queue, now_us))
        return out

    # --------------------------------------------------------------------------- internals
    def _out(self, msg: MavMsg) -> Outgoing:
        return Outgoing(msg, self.ids)

    def _on_heartbeat(self, msg: MavMsg, src: tuple[int, int], now_us: int) -> None:
        is_camera = int(msg.type) == mav.MAV_TYPE_CAMERA or src[1] in _CAMERA_COMPIDS
        if not (is_camera and self.config.discover_cameras) or src in self.cameras:
            return
        logger.info("GCS: camera %d/%d seen, requesting CAMERA_INFORMATION", *src)
        record = self.cameras[src] = CameraRecord(src[0], src[1], now_us)
        self._start_discovery_cycle(record)

    def _start_discovery_cycle(self, record: CameraRecord) -> None:
        record.cycles += 1
        record.discovery = _Discovery.REQUESTING
        handle = self.send_command(record.ids, mav.MAV_CMD_REQUEST_MESSAGE, float(_CAMERA_INFORMATION))

        def on_done(h: CommandHandle) -> None:
            if record.information is not None:
                return
            if h.accepted:
                record.discovery = _Discovery.WAITING_INFO
                record._info_deadline_us = self._now_us + self.config.camera_info_timeout_us
            else:
                self._next_cycle_or_fail(record)

        handle.add_done_callback(on_done)

    def _next_cycle_or_fail(self, record: CameraRecord) -> None:
        if record.cycles < self.config.discovery_cycles:
            self._start_discovery_cycle(record)
        else:
            record.discovery = _Discovery.FAILED
            logger.warning("GCS: no CAMERA_INFORMATION from %d/%d after %d cycles",
                           *record.ids, record.cycles)

    def _discovery_timeouts(self, record: CameraRecord, now_us: int) -> None:
        if (record.discovery is _Discovery.WAITING_INFO and record._info_deadline_us is not None
                and now_us >= record._info_deadline_us):
            record._info_deadline_us = None
            self._next_cycle_or_fail(record)

    def _on_ack(self, msg: MavMsg, src: tuple[int, int], now_us: int) -> None:
        queue = self._queues.get(src)
        if not queue:
            self.unmatched_acks += 1
            return
        head = queue[0]
        if head.command != int(msg.command) or head.state not in (
                CommandState.SENT, CommandState.IN_PROGRESS):
            self.unmatched_acks += 1
            return
        target_ok = (int(msg.target_system) in (0, self.ids[0])
                     and int(msg.target_component) in (0, self.ids[1]))
        if not target_ok:
            self.unmatched_acks += 1
            return
        result = int(msg.result)
        if result == mav.MAV_RESULT_IN_PROGRESS:
            head.state = CommandState.IN_PROGRESS
            head._deadline_us = now_us + self.config.in_progress_timeout_us
            return
        queue.popleft()
        head._finish(CommandState.DONE, result, now_us)

    def _service_queue(self, queue: deque[CommandHandle], now_us: int) -> list[Outgoing]:
        out: list[Outgoing] = []
        while queue:
            head = queue[0]
            if head.state is CommandState.QUEUED:
                out.append(self._transmit(head, now_us))
                break
            if now_us < head._deadline_us:
                break
            if head.state is CommandState.SENT and head.attempts <= self.config.command_retries:
                out.append(self._transmit(head, now_us))
                break
            queue.popleft()
            logger.info("GCS: command %d to %d/%d timed out after %d attempts",
                        head.command, *head.target, head.attempts)
            head._finish(CommandState.TIMED_OUT, None, now_us)
        return out

    def _transmit(self, handle: CommandHandle, now_us: int) -> Outgoing:
        handle.state = CommandState.SENT
        confirmation = min(handle.attempts, 255)
        handle.attempts += 1
        handle.sent_us.append(now_us)
        handle._deadline_us = now_us + self.config.ack_timeout_us
        return self._out(mav.MAVLink_command_long_message(
            handle.target[0], handle.target[1], handle.command, confirmation, *handle.params))
