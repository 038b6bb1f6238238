"""Video for the ground station: the ``[video]`` settings, the stream they advertise, the served
picture (the tracker's frame fitted to the stream, with the tracking overlay) and its H.264/RTP sender.

* :mod:`~flightsvc.video.config`: :class:`VideoConfig` (``off`` / ``passthrough`` / ``serve``) and
  :func:`advertised_stream`, the :class:`mav_bridge.VideoStream` the camera component describes in
  VIDEO_STREAM_INFORMATION (its :class:`mav_bridge.Placement` maps TRACK_* coordinates);
* :mod:`~flightsvc.video.picture`: :func:`compose` / :func:`render`, pure;
* :mod:`~flightsvc.video.rtp`: :class:`RtpH264Sender` (PyAV: libx264 + FFmpeg's RTP muxer) and
  :func:`sdp_text`;
* :mod:`~flightsvc.video.preview`: the browser preview beside ``/metrics`` (:class:`PreviewApp`,
  fed by :class:`PreviewFeed`).

The thread that runs the sender beside the tracker is the service's publish stage
(:mod:`flightsvc.service.video`). Importing this package does nothing but define things (PyAV is
imported when a sender opens).
"""

from flightsvc.video.config import (
    DEFAULT_RTP_PORT,
    PAYLOAD_TYPE,
    SERVE_STREAM_ID,
    VideoConfig,
    VideoConfigError,
    VideoMode,
    advertised_stream,
    passthrough_type_and_uri,
    serve_placement,
)
from flightsvc.video.picture import STATE_COLOURS_BGR, box_in_stream_px, compose, overlay_thickness_px, render
from flightsvc.video.preview import PREVIEW_PATH, PreviewApp, PreviewFeed, point_box_norm
from flightsvc.video.rtp import RTP_CLOCK_HZ, RtpH264Sender, h264_encoder_name, sdp_text

__all__ = [
    "DEFAULT_RTP_PORT",
    "PAYLOAD_TYPE",
    "PREVIEW_PATH",
    "RTP_CLOCK_HZ",
    "SERVE_STREAM_ID",
    "STATE_COLOURS_BGR",
    "PreviewApp",
    "PreviewFeed",
    "RtpH264Sender",
    "VideoConfig",
    "VideoConfigError",
    "VideoMode",
    "advertised_stream",
    "box_in_stream_px",
    "compose",
    "h264_encoder_name",
    "overlay_thickness_px",
    "passthrough_type_and_uri",
    "point_box_norm",
    "render",
    "sdp_text",
    "serve_placement",
]
