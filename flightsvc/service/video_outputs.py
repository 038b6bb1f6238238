"""publish (to the ground station's screen): the served video stream and the browser preview,
built and fed by the service, kept out of :class:`~flightsvc.service.service.FlightService`."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from flightsvc.errors import ConfigError
from flightsvc.service.act import Actuator
from flightsvc.service.video import VideoThread
from flightsvc.video import SERVE_STREAM_ID, PreviewApp, PreviewFeed, RtpH264Sender, VideoConfig
from perception.types import BoxNorm, Frame, TrackResult

__all__ = ["VideoOutputs"]


class VideoOutputs:
    """The encoder thread (``[video] mode = "serve"``) and the preview feed (``preview``); each
    ``None`` until started. :meth:`offer` hands both the processed frame without waiting."""

    def __init__(self, config: VideoConfig) -> None:
        self.config = config
        self.video: VideoThread | None = None
        self.preview: PreviewFeed | None = None

    def preview_app(self, on_command: Callable[[BoxNorm | None], None]) -> PreviewApp:
        """The preview's feed and web app; its commands (from an HTTP thread) reach
        ``on_command`` on the running loop."""
        loop = asyncio.get_running_loop()
        self.preview = PreviewFeed()

        def from_http(box_norm: BoxNorm | None) -> None:
            loop.call_soon_threadsafe(on_command, box_norm)

        return PreviewApp(self.preview, from_http)

    def start_video(self, act: Actuator, camera_fps: float) -> VideoThread:
        """The served stream's encoder thread, started; the stream is then reported running."""
        stream = act.video_stream
        assert stream is not None and stream.placement is not None  # serve always advertises one
        cfg = self.config
        fps = min(cfg.fps or camera_fps, camera_fps)
        sender = RtpH264Sender(cfg.host, cfg.port, stream.width_px, stream.height_px, fps,
                               bitrate_bps=cfg.serve_bitrate_bps, gop_s=cfg.gop_s)
        video = VideoThread(cfg, stream.placement, fps, sender, camera_fps=camera_fps)
        try:
            video.start()
        except OSError as exc:
            raise ConfigError("video.host", f"cannot send video to udp://{cfg.host}:{cfg.port}: "
                                            f"{exc.strerror or exc}") from None
        act.component.set_video_running(SERVE_STREAM_ID, True)
        self.video = video
        return video

    def offer(self, frame: Frame, result: TrackResult | None) -> None:
        """After the status went out: a reference into each slot, no wait."""
        if self.video is not None:
            self.video.offer(frame, result)
        if self.preview is not None:
            self.preview.offer(frame, result)
