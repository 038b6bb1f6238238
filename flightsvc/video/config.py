"""The ``[video]`` settings (:class:`VideoConfig`) and the stream they advertise
(:func:`advertised_stream`)."""

from __future__ import annotations

import enum
import ipaddress
import math
import re
import urllib.parse
from dataclasses import dataclass
from typing import Final

from flightsvc.drivers import CameraModel
from mav_bridge import Fit, Placement, VideoStream, VideoStreamEncoding, VideoStreamType, fit_placement

__all__ = [
    "DEFAULT_RTP_PORT",
    "PAYLOAD_TYPE",
    "SERVE_STREAM_ID",
    "VideoConfig",
    "VideoConfigError",
    "VideoMode",
    "advertised_stream",
    "passthrough_type_and_uri",
    "serve_placement",
]

DEFAULT_RTP_PORT: Final = 5600
"""QGroundControl's default UDP video port (its ``udp://0.0.0.0:5600`` source)."""
PAYLOAD_TYPE: Final = 96
"""RTP payload type of the served H.264 (the first dynamic one: what ``rtph264pay`` and FFmpeg's
RTP muxer use, and what QGroundControl's ``application/x-rtp, encoding-name=H264`` caps accept)."""
SERVE_STREAM_ID: Final = 1
"""The id the one advertised stream has (VIDEO_STREAM_INFORMATION ids start at 1)."""
_HOST_RE: Final = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?")
_SCHEMES: Final = {"rtsp": VideoStreamType.RTSP, "rtsps": VideoStreamType.RTSP,
                   "udp": VideoStreamType.RTPUDP, "rtp": VideoStreamType.RTPUDP,
                   "tcp": VideoStreamType.TCP_MPEG, "mpegts": VideoStreamType.MPEG_TS}


class VideoConfigError(ValueError):
    """A bad ``[video]`` value; ``field`` names the :class:`VideoConfig` field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


class VideoMode(enum.Enum):
    OFF = "off"                  # no stream advertised (no HAS_VIDEO_STREAM)
    PASSTHROUGH = "passthrough"  # advertise the camera's own stream (``uri``)
    SERVE = "serve"              # encode the service's frames: H.264 over RTP/UDP to host:port


@dataclass(frozen=True, slots=True)
class VideoConfig:
    """What the ground station is told about video, and (``serve``) what the service sends it.

    ``passthrough``: ``uri`` is the camera's own stream (``rtsp://`` / ``rtsps://``, ``tcp://``,
    ``udp://HOST:PORT`` / ``rtp://`` for RTP over UDP, ``mpegts://HOST:PORT``), advertised at the
    camera's size and rate (or ``width_px`` x ``height_px`` when the stream is larger or smaller
    than the frames the driver hands the tracker: ``fit`` says how they relate). ``serve``: the
    tracker's frames, fitted into ``width_px`` x ``height_px`` (``None``: the frame size, rounded
    down to even) and optionally with the tracking overlay, as H.264 over RTP (payload type 96) to
    ``udp://host:port``, at most ``fps`` (``None``: the camera's rate)."""

    mode: VideoMode = VideoMode.OFF
    uri: str | None = None
    host: str = "127.0.0.1"
    port: int = DEFAULT_RTP_PORT
    width_px: int | None = None
    height_px: int | None = None
    fit: Fit = Fit.LETTERBOX
    fps: float | None = None
    bitrate_kbps: int | None = None
    """``serve``: the encoder's target (default 2000); ``passthrough``: the camera's, if known."""
    overlay: bool = True
    name: str = "flightsvc"
    encoding: VideoStreamEncoding = VideoStreamEncoding.H264
    """``passthrough``: the camera stream's encoding (``serve`` is always H.264)."""
    gop_s: float = 1.0
    """``serve``: seconds between key frames (a ground station that joins late waits this long)."""
    preview: bool = False
    """The browser preview beside ``/metrics`` (``/preview/``: live view, box, state, click to track;
    any mode). Needs the metrics endpoint, and is as reachable as it is (loopback by default)."""

    def __post_init__(self) -> None:
        if (self.width_px is None) != (self.height_px is None):
            raise VideoConfigError("width_px", "give both width_px and height_px, or neither")
        if self.width_px is not None and self.height_px is not None:
            if not (16 <= self.width_px <= 4096 and 16 <= self.height_px <= 4096):
                raise VideoConfigError("width_px", f"video size must be 16..4096 px, got "
                                                   f"{self.width_px}x{self.height_px}")
            if self.mode is VideoMode.SERVE and (self.width_px % 2 or self.height_px % 2):
                raise VideoConfigError("width_px", f"served H.264 (4:2:0) needs an even size, got "
                                                   f"{self.width_px}x{self.height_px}")
        if not 1 <= self.port <= 65535:
            raise VideoConfigError("port", f"port must be 1..65535, got {self.port}")
        if self.fps is not None and not (math.isfinite(self.fps) and 0 < self.fps <= 240):
            raise VideoConfigError("fps", f"fps must be in (0, 240], got {self.fps}")
        if self.bitrate_kbps is not None and not 0 <= self.bitrate_kbps <= 1_000_000:
            raise VideoConfigError("bitrate_kbps", f"must be 0..1000000, got {self.bitrate_kbps}")
        if not (math.isfinite(self.gop_s) and 0 < self.gop_s <= 60):
            raise VideoConfigError("gop_s", f"gop_s must be in (0, 60], got {self.gop_s}")
        if not 1 <= len(self.name.encode("utf-8")) <= 32:
            raise VideoConfigError("name", f"name must be 1..32 bytes, got {self.name!r}")
        if not _host_ok(self.host):
            raise VideoConfigError("host", f"bad host {self.host!r}: an IP address or a DNS name")
        if self.mode is VideoMode.PASSTHROUGH:
            if self.uri is None:
                raise VideoConfigError("uri", "passthrough advertises the camera's own stream: give "
                                              "its uri (e.g. rtsp://HOST:8554/main)")
            try:
                passthrough_type_and_uri(self.uri)
            except ValueError as exc:
                raise VideoConfigError("uri", str(exc)) from None

    @property
    def serve_bitrate_bps(self) -> int:
        return 1000 * (2000 if self.bitrate_kbps is None else self.bitrate_kbps)


def _host_ok(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return _HOST_RE.fullmatch(host) is not None
    return True


def passthrough_type_and_uri(uri: str) -> tuple[VideoStreamType, str]:
    """The VIDEO_STREAM_TYPE of a camera stream URL and what goes in the message's ``uri``: the URL
    itself for RTSP and TCP, the UDP port for RTP/UDP and MPEG-TS (the spec: "URI gives the port
    number"; the ground station listens on it). Anything else is a ``ValueError``."""
    parts = urllib.parse.urlsplit(uri)
    kind = _SCHEMES.get(parts.scheme.lower())
    if kind is None:
        raise ValueError(f"unknown video uri scheme in {uri!r} (known: {', '.join(sorted(_SCHEMES))})")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"bad port in video uri {uri!r}") from None
    if not parts.hostname:
        raise ValueError(f"video uri {uri!r} has no host")
    if kind in (VideoStreamType.RTPUDP, VideoStreamType.MPEG_TS):
        if port is None:
            raise ValueError(f"a {parts.scheme}:// video uri needs a port, got {uri!r}")
        return kind, str(port)
    if len(uri.encode("utf-8")) > 160:
        raise ValueError(f"video uri longer than VIDEO_STREAM_INFORMATION's 160 bytes: {uri!r}")
    return kind, uri


def _even(n: int) -> int:
    return max(2, n - n % 2)


def serve_placement(config: VideoConfig, image_w: int, image_h: int) -> Placement:
    """Where the tracker's ``image_w x image_h`` frames go in the served stream."""
    if config.width_px is None or config.height_px is None:
        out_w, out_h = _even(image_w), _even(image_h)
        fit = Fit.STRETCH if (out_w, out_h) == (image_w, image_h) else config.fit
    else:
        out_w, out_h, fit = config.width_px, config.height_px, config.fit
    return fit_placement(image_w, image_h, out_w, out_h, fit)


def _stream_hfov_deg(hfov_rad: float, placement: Placement) -> float:
    """The horizontal field of view across the stream's picture (a crop shows less of the image)."""
    visible, _ = placement.visible_image_fraction
    return math.degrees(2.0 * math.atan(visible * math.tan(hfov_rad / 2.0)))


def advertised_stream(config: VideoConfig, model: CameraModel) -> VideoStream | None:
    """The stream VIDEO_STREAM_INFORMATION describes for ``config`` and the camera (``None``: off)."""
    w, h = model.width_px, model.height_px
    if config.mode is VideoMode.OFF:
        return None
    if config.mode is VideoMode.PASSTHROUGH:
        assert config.uri is not None  # checked by VideoConfig
        kind, uri = passthrough_type_and_uri(config.uri)
        sw, sh = (config.width_px, config.height_px) if config.width_px and config.height_px else (w, h)
        placement = fit_placement(w, h, sw, sh, config.fit)
        return VideoStream(
            name=config.name, stream_type=kind, uri=uri, width_px=sw, height_px=sh,
            framerate_hz=config.fps or model.fps, bitrate_bps=1000 * (config.bitrate_kbps or 0),
            hfov_deg=_stream_hfov_deg(model.intrinsics.hfov_rad, placement), encoding=config.encoding,
            placement=placement)
    placement = serve_placement(config, w, h)
    return VideoStream(
        name=config.name, stream_type=VideoStreamType.RTPUDP, uri=str(config.port),
        width_px=placement.stream_w, height_px=placement.stream_h,
        framerate_hz=min(config.fps or model.fps, model.fps), bitrate_bps=config.serve_bitrate_bps,
        hfov_deg=_stream_hfov_deg(model.intrinsics.hfov_rad, placement),
        encoding=VideoStreamEncoding.H264, placement=placement)
