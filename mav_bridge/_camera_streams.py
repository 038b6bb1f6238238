"""The camera component's message streams: CAMERA_TRACKING_IMAGE_STATUS (275) and
CAMERA_TRACKING_GEO_STATUS (276) at the intervals SET_MESSAGE_INTERVAL asked for (-1 off, 0 the
default interval, else within ``[min, max]``), the image-status stream started on TRACK_* with
``stream_on_track`` (and stopped again on STOP_TRACKING when started that way), and which of them
are due at a poll (the token bucket of :class:`~mav_bridge._camera_status.Stream`).

The :class:`~mav_bridge.camera.CameraComponent` holds one :class:`StatusStreams` and builds the
messages it says are due. Private: used only by :mod:`mav_bridge.camera`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Final

from mav_bridge._camera_commands import Reply, as_int
from mav_bridge._camera_config import CameraConfig
from mav_bridge._camera_status import Stream
from mav_bridge.messages import CommandIn, MavMessage, MavResult, MsgId

#: The camera component's logger (records keep the name they had before this module was split off).
logger = logging.getLogger("mav_bridge.camera")

_STREAMABLE: Final = (MsgId.CAMERA_TRACKING_IMAGE_STATUS, MsgId.CAMERA_TRACKING_GEO_STATUS)


class StatusStreams:
    """The 275/276 streams that are on, by message id, in the order they were switched on."""

    def __init__(self, config: CameraConfig) -> None:
        self._config = config
        self._streams: dict[int, Stream] = {}

    def interval_us(self, msg_id: int) -> int | None:
        """Current interval of a stream (``None``: off)."""
        s = self._streams.get(msg_id)
        return None if s is None else s.interval_us

    def mark_fresh(self, msg_id: int, t_us: int) -> None:
        """A new result for stream ``msg_id`` (if it is on) arrived at ``t_us``."""
        stream = self._streams.get(msg_id)
        if stream is not None:
            stream.mark_fresh(t_us)

    def due(self, now_us: int, build: Callable[[int], MavMessage | None]) -> list[MavMessage]:
        """The messages ``build`` makes for the streams due at ``now_us`` (a fresh result goes out
        at once, a repeat on schedule: :meth:`Stream.due`); ``None`` from ``build``: nothing to send."""
        burst = self._config.stream_burst
        out: list[MavMessage] = []
        for msg_id, stream in self._streams.items():
            if not stream.due(now_us, burst):
                continue
            built = build(msg_id)
            if built is not None:
                out.append(built)
                stream.spend()
        return out

    def set_message_interval(self, cmd: CommandIn, now_us: int, broadcast: bool) -> Reply | None:
        """SET_MESSAGE_INTERVAL(275/276): the command handler."""
        msg_id = as_int(cmd.param(1))
        streamable = msg_id in _STREAMABLE and (
            msg_id != MsgId.CAMERA_TRACKING_GEO_STATUS or self._config.advertise_geo_status)
        if msg_id is None or not streamable:
            return None if broadcast else Reply(MavResult.UNSUPPORTED,
                                                reason=f"no stream for {cmd.param(1)}")
        interval = as_int(cmd.param(2))
        cfg = self._config
        if interval == -1:
            self._streams.pop(msg_id, None)
            logger.info("stream %d off", msg_id)
            return Reply(MavResult.ACCEPTED)
        if interval == 0:
            interval = cfg.default_stream_interval_us
        if interval is None or not cfg.min_stream_interval_us <= interval <= cfg.max_stream_interval_us:
            return Reply(MavResult.DENIED, reason=(
                f"interval {cmd.param(2)} us outside -1, 0 or "
                f"[{cfg.min_stream_interval_us}, {cfg.max_stream_interval_us}]"))
        self._streams[msg_id] = Stream(interval, now_us)
        logger.info("stream %d every %d us", msg_id, interval)
        return Reply(MavResult.ACCEPTED)

    def autostart(self, now_us: int) -> None:
        """A track command was accepted: start the image-status stream at the default interval
        (``stream_on_track``) unless it is on already."""
        if self._config.stream_on_track and MsgId.CAMERA_TRACKING_IMAGE_STATUS not in self._streams:
            self._streams[MsgId.CAMERA_TRACKING_IMAGE_STATUS] = Stream(
                self._config.default_stream_interval_us, now_us, auto=True)

    def stop_auto(self) -> None:
        """Tracking stopped: stop the image-status stream if :meth:`autostart` started it."""
        stream = self._streams.get(MsgId.CAMERA_TRACKING_IMAGE_STATUS)
        if stream is not None and stream.auto:
            del self._streams[MsgId.CAMERA_TRACKING_IMAGE_STATUS]
