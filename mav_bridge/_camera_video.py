"""The camera component's video streams: which of them are running, and the replies to the requests
for their VIDEO_STREAM_INFORMATION (269) / VIDEO_STREAM_STATUS (270), by REQUEST_MESSAGE (param2 =
stream id) or the legacy REQUEST_VIDEO_STREAM_INFORMATION (2504) / _STATUS (2505) (param1 = stream
id); 0 or NaN means every stream (rules in :mod:`mav_bridge.camera`).

The :class:`~mav_bridge.camera.CameraComponent` holds one :class:`VideoStreams` and routes these
requests to it. Private: used only by :mod:`mav_bridge.camera`.
"""

from __future__ import annotations

import math

from mav_bridge._camera_commands import Reply, as_int
from mav_bridge._camera_status import video_information_of, video_status_of
from mav_bridge.messages import CommandIn, MavResult, MsgId
from mav_bridge.video import VideoStream


class VideoStreams:
    """The configured video streams (ids from 1 in order) and their running flags (all start running)."""

    def __init__(self, streams: tuple[VideoStream, ...]) -> None:
        self._streams = streams
        self._running = [True] * len(streams)

    def set_running(self, stream_id: int, running: bool) -> None:
        if not 1 <= stream_id <= len(self._running):
            raise ValueError(f"no video stream {stream_id} (have {len(self._running)})")
        self._running[stream_id - 1] = running

    def running(self, stream_id: int) -> bool:
        return self._running[stream_id - 1]

    def request_information(self, cmd: CommandIn, _now_us: int, broadcast: bool) -> Reply | None:
        """Legacy REQUEST_VIDEO_STREAM_INFORMATION (2504), param1 = stream id."""
        return self.reply(MsgId.VIDEO_STREAM_INFORMATION, cmd.param(1), broadcast)

    def request_status(self, cmd: CommandIn, _now_us: int, broadcast: bool) -> Reply | None:
        """Legacy REQUEST_VIDEO_STREAM_STATUS (2505), param1 = stream id."""
        return self.reply(MsgId.VIDEO_STREAM_STATUS, cmd.param(1), broadcast)

    def reply(self, msg_id: int, stream_param: float, broadcast: bool) -> Reply | None:
        """VIDEO_STREAM_INFORMATION / _STATUS of stream ``stream_param`` (0: every stream)."""
        streams = self._streams
        if not streams:
            return None if broadcast else Reply(MavResult.UNSUPPORTED, reason="no video stream")
        # NaN is "unset" (MAVSDK sends REQUEST_MESSAGE(269) with every unused param NaN): all streams
        sid = 0 if math.isnan(stream_param) else as_int(stream_param)
        if sid is None or not 0 <= sid <= len(streams):
            return None if broadcast else Reply(
                MavResult.DENIED, reason=f"no video stream {stream_param} (have 1..{len(streams)})")
        ids = range(1, len(streams) + 1) if sid == 0 else (sid,)
        build = video_information_of if msg_id == MsgId.VIDEO_STREAM_INFORMATION else video_status_of
        return Reply(MavResult.ACCEPTED, tuple(
            build(streams[i - 1], stream_id=i, count=len(streams), running=self._running[i - 1])
            for i in ids))
