"""H.264 over RTP/UDP with PyAV (FFmpeg's libx264 and RTP muxer): :class:`RtpH264Sender`, and the SDP
a client opens the stream with (:func:`sdp_text`).

What goes out is what QGroundControl's ``udp://`` H.264 source takes (``udpsrc`` with caps
``application/x-rtp, media=video, clock-rate=90000, encoding-name=H264`` → ``rtph264depay``):
RTP payload type 96, the 90 kHz clock, RFC 6184 packetisation (FU-A for NAL units longer than a
packet), SPS/PPS in-band before every key frame so a viewer that joins late starts at the next one.
The encoder is tuned for latency: libx264 ``ultrafast``/``zerolatency`` (no B-frames, no look-ahead),
one thread (its whole cost is on the calling thread, which is what the service's ``cpu_s.video``
counts), constant-ish bit rate with a one-second VBV.

PyAV is imported when a sender is opened, not when this module is.
"""

from __future__ import annotations

import fractions
import ipaddress
import logging
from types import TracebackType
from typing import TYPE_CHECKING, Any, Final, Self

import numpy as np
import numpy.typing as npt

from flightsvc.errors import ConfigError
from flightsvc.video.config import PAYLOAD_TYPE

if TYPE_CHECKING:
    import av.container
    import av.video.stream

__all__ = ["RTP_CLOCK_HZ", "RtpH264Sender", "h264_encoder_name", "sdp_text"]

log = logging.getLogger("flightsvc.video")

RTP_CLOCK_HZ: Final = 90_000
_TIME_BASE: Final = fractions.Fraction(1, RTP_CLOCK_HZ)


def h264_encoder_name() -> str:
    """The H.264 encoder PyAV's FFmpeg has: ``libx264`` (the wheels on PyPI bundle it), else
    ``libopenh264``; a :class:`~flightsvc.errors.ConfigError` if it has neither, or no PyAV."""
    try:
        import av.codec
    except ImportError:
        raise ConfigError("video.mode", "serve needs PyAV (pip install av)") from None
    for name in ("libx264", "libopenh264"):
        try:
            av.codec.Codec(name, "w")
        except av.codec.codec.UnknownCodecError:
            continue
        return name
    raise ConfigError("video.mode", "PyAV's FFmpeg has no H.264 encoder (libx264 or libopenh264)")


def _url_host(host: str) -> str:
    try:
        return f"[{host}]" if ipaddress.ip_address(host).version == 6 else host
    except ValueError:
        return host


def sdp_text(host: str, port: int, *, payload_type: int = PAYLOAD_TYPE) -> str:
    """The SDP of the stream for a client on ``host`` listening on ``port`` (FFmpeg, VLC,
    OpenCV's FFmpeg backend: ``-protocol_whitelist file,udp,rtp -i stream.sdp``)."""
    try:
        family = "IP6" if ipaddress.ip_address(host).version == 6 else "IP4"
    except ValueError:
        family = "IP4"
    return (f"v=0\r\no=- 0 0 IN {family} {host}\r\ns=flightsvc\r\nc=IN {family} {host}\r\nt=0 0\r\n"
            f"m=video {port} RTP/AVP {payload_type}\r\na=rtpmap:{payload_type} H264/{RTP_CLOCK_HZ}\r\n"
            f"a=fmtp:{payload_type} packetization-mode=1\r\n")


class RtpH264Sender:
    """One H.264 RTP stream to ``udp://host:port``: open (a context manager), :meth:`send` BGR
    frames with their capture times, close (flushes the encoder).

    Not thread-safe: one thread opens, sends and closes it (the service's video thread)."""

    def __init__(self, host: str, port: int, width_px: int, height_px: int, fps: float, *,
                 bitrate_bps: int = 2_000_000, gop_s: float = 1.0, packet_size: int = 1400) -> None:
        if width_px % 2 or height_px % 2:
            raise ValueError(f"H.264 4:2:0 needs an even size, got {width_px}x{height_px}")
        self.host, self.port = host, port
        self.width_px, self.height_px, self.fps = width_px, height_px, fps
        self.bitrate_bps, self.gop_s, self.packet_size = bitrate_bps, gop_s, packet_size
        self.encoder = ""
        self._container: av.container.OutputContainer | None = None
        self._stream: av.video.stream.VideoStream | None = None
        self._t0_us: int | None = None
        self._last_pts = -1
        self.frames_sent = 0
        self.bytes_sent = 0

    def open(self) -> None:
        """Create the encoder and the RTP muxer (its UDP socket). ``OSError`` / ``ConfigError`` if
        it cannot."""
        import av

        self.encoder = h264_encoder_name()
        url = f"rtp://{_url_host(self.host)}:{self.port}?pkt_size={self.packet_size}"
        container = av.open(url, mode="w", format="rtp")
        try:
            self._stream = self._add_stream(container)
        except BaseException:
            container.close()
            raise
        self._container = container
        log.info("serving H.264 (%s) %dx%d at %g fps, %d kbit/s over RTP to udp://%s:%d", self.encoder,
                 self.width_px, self.height_px, self.fps, self.bitrate_bps // 1000, self.host, self.port)

    def _add_stream(self, container: av.container.OutputContainer) -> av.video.stream.VideoStream:
        import av.video.stream

        rate = fractions.Fraction(self.fps).limit_denominator(1001)
        stream = container.add_stream(self.encoder, rate=rate)
        if not isinstance(stream, av.video.stream.VideoStream):  # pragma: no cover - H.264 is video
            raise TypeError(f"{self.encoder} gave a {type(stream).__name__}")
        ctx = stream.codec_context
        ctx.width, ctx.height, ctx.pix_fmt = self.width_px, self.height_px, "yuv420p"
        ctx.time_base = _TIME_BASE
        ctx.bit_rate = self.bitrate_bps
        ctx.thread_count = 1
        ctx.max_b_frames = 0
        ctx.gop_size = max(1, round(self.gop_s * self.fps))
        options: dict[str, str] = {"maxrate": str(self.bitrate_bps), "bufsize": str(self.bitrate_bps)}
        if self.encoder == "libx264":
            options |= {"preset": "ultrafast", "tune": "zerolatency"}
        ctx.options = options
        return stream

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def send(self, bgr: npt.NDArray[np.uint8], t_us: int) -> int:
        """Encode one ``height x width x 3`` BGR frame taken at ``t_us`` (µs, any clock that only
        goes forward) and send what the encoder gives back; returns the bytes sent. A frame not
        later than the one before on the 90 kHz clock is skipped (0)."""
        import av

        stream, container = self._stream, self._container
        if stream is None or container is None:
            raise RuntimeError("the RTP sender is not open")
        if self._t0_us is None:
            self._t0_us = t_us
        pts = (t_us - self._t0_us) * RTP_CLOCK_HZ // 1_000_000
        if pts <= self._last_pts:
            return 0
        self._last_pts = pts
        frame = av.VideoFrame.from_ndarray(bgr, format="bgr24")
        frame.pts, frame.time_base = pts, _TIME_BASE
        sent = self._mux(stream.encode(frame), container)
        self.frames_sent += 1
        return sent

    def _mux(self, packets: list[Any], container: av.container.OutputContainer) -> int:
        sent = 0
        for packet in packets:
            sent += packet.size
            container.mux(packet)
        self.bytes_sent += sent
        return sent

    def close(self) -> None:
        """Flush the encoder and close the socket (idempotent)."""
        stream, container = self._stream, self._container
        self._stream = self._container = None
        if container is None:
            return
        try:
            if stream is not None and self.frames_sent:
                self._mux(stream.encode(None), container)
        finally:
            container.close()
