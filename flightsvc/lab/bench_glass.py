"""``flightsvc bench glass``: latency of the served video, from the camera's hand-off of a frame to
the decoded picture at a ground-station client (issue 19's "glass-to-glass", less the physical
camera's exposure/readout and the display, which do not exist here).

The service runs in this process (``FlightService``, ``[video] mode = "serve"``) on the paced
camera of ``bench video`` with the frame index burned into each picture as a 16-bit bar code
(:func:`burn_index`: 16 black/white blocks along the bottom-left). A client thread opens the
stream's SDP with PyAV (FFmpeg's RTP demuxer and H.264 decoder, as QGroundControl's GStreamer
pipeline would), reads the bar code of every decoded picture (:func:`read_index`) and takes the
monotonic time then; the latency of a picture is that minus the time the camera handed the frame
out. All on one machine and one clock (loopback UDP), so no clock sync is involved. Nothing is
asserted about speed; the report gives p50 / p90 / p99 and how many pictures were read.
"""

from __future__ import annotations

import asyncio
import socket
import tempfile
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from flightsvc.lab.bench_video import PannedCamera
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.stats import nearest_rank_quantile
from flightsvc.video import VideoConfig, VideoMode, sdp_text
from flightsvc.video.rtp import RtpH264Sender
from perception.types import Frame

__all__ = ["BITS", "GlassReport", "burn_index", "free_rtp_port_pair", "read_index", "run_glass_bench"]

BITS = 16
_BLOCK = 16
_X0, _GAP = 8, 4


def _block_slices(height: int, k: int) -> tuple[slice, slice]:
    x = _X0 + k * (_BLOCK + _GAP)
    return slice(height - 8 - _BLOCK, height - 8), slice(x, x + _BLOCK)


def burn_index(image: npt.NDArray[np.uint8], index: int) -> npt.NDArray[np.uint8]:
    """A copy of ``image`` (BGR) with ``index`` (mod 2^16) as 16 black/white blocks, bit 0 first."""
    out = image.copy()
    for k in range(BITS):
        rows, cols = _block_slices(out.shape[0], k)
        out[rows, cols] = 255 if (index >> k) & 1 else 0
    return out


def read_index(gray: npt.NDArray[np.uint8]) -> int:
    """The index :func:`burn_index` wrote, read back from a decoded picture (block centres)."""
    value = 0
    for k in range(BITS):
        rows, cols = _block_slices(gray.shape[0], k)
        centre = gray[rows, cols][4:-4, 4:-4]
        if float(centre.mean()) > 127.5:
            value |= 1 << k
    return value


class CountedCamera(PannedCamera):
    """:class:`PannedCamera` with each frame's index burned in; ``sent_ns[index]`` is when it was
    handed to the service."""

    def __init__(self, width: int, height: int, fps: float) -> None:
        super().__init__(width, height, fps)
        self.sent_ns: dict[int, int] = {}

    async def __aenter__(self) -> CountedCamera:
        return self

    async def frames(self) -> AsyncIterator[Frame]:
        k = 0
        async for frame in super().frames():
            stamped = Frame(frame.t_us, burn_index(frame.image, k), frame.modality)
            self.sent_ns[k % (1 << BITS)] = self.frame_arrival_ns = time.monotonic_ns()
            yield stamped
            k += 1


@dataclass
class GlassReport:
    latencies_ms: list[float] = field(default_factory=list)
    """Camera hand-off → decoded at the client, per picture read."""
    sent_ms: list[float] = field(default_factory=list)
    """Camera hand-off → encoded and handed to the socket (the service's part)."""
    decoded: int = 0
    unreadable: int = 0
    error: str | None = None

    def lines(self) -> list[str]:
        ordered = sorted(self.latencies_ms)
        q = [nearest_rank_quantile(ordered, p) for p in (0.5, 0.9, 0.99)]
        if q[0] is None:
            return [f"glass bench: no picture read ({self.decoded} decoded; {self.error or 'no error'})"]
        sent = sorted(self.sent_ms)
        s50, s99 = nearest_rank_quantile(sent, 0.5), nearest_rank_quantile(sent, 0.99)
        return [f"glass bench: camera hand-off → decoded picture at the client, {len(self.latencies_ms)} "
                f"pictures read of {self.decoded} decoded ({self.unreadable} bar codes unreadable)",
                f"  latency p50 {q[0]:.1f} ms, p90 {q[1]:.1f} ms, p99 {q[2]:.1f} ms, "
                f"min {min(self.latencies_ms):.1f} ms",
                f"  of which the service (hand-off → encoded and sent): p50 {s50 or 0:.1f} ms, "
                f"p99 {s99 or 0:.1f} ms; the rest is the network stack and the client's RTP "
                f"demuxer and decoder"]


def free_rtp_port_pair() -> int:
    """An even UDP port p with p + 1 free too (RTP and its RTCP)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("127.0.0.1", 0))
            p = int(a.getsockname()[1]) & ~1
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s1, \
                    socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s2:
                s1.bind(("127.0.0.1", p))
                s2.bind(("127.0.0.1", p + 1))
        except OSError:
            continue
        return p
    raise RuntimeError("no free UDP port pair")


def _client(sdp: Path, camera: CountedCamera, report: GlassReport, stop: threading.Event,
            opened: threading.Event, skip: int) -> None:
    import av

    try:
        container = av.open(str(sdp), format="sdp", timeout=(20.0, 3.0),
                            options={"protocol_whitelist": "file,udp,rtp", "reorder_queue_size": "0",
                                     "fflags": "nobuffer", "flags": "low_delay"})
    except av.FFmpegError as exc:
        report.error = str(exc)
        opened.set()
        return
    opened.set()
    container.streams.video[0].codec_context.flags |= av.codec.context.Flags.low_delay  # no hold-back
    with container:
        try:
            for picture in container.decode(video=0):
                now = time.monotonic_ns()
                report.decoded += 1
                if stop.is_set():
                    return
                index = read_index(np.asarray(picture.to_ndarray(format="gray"), dtype=np.uint8))
                sent = camera.sent_ns.get(index)
                if sent is None or not 0 <= now - sent < 5_000_000_000:
                    report.unreadable += 1
                elif report.decoded > skip:
                    report.latencies_ms.append((now - sent) / 1e6)
        except av.FFmpegError as exc:  # the read timeout after the sender stopped
            report.error = report.error or str(exc)


async def run_glass_bench(*, seconds: float = 15.0, width: int = 640, height: int = 480,
                          fps: float = 30.0, skip: int = 30) -> GlassReport:
    """Serve ``seconds`` of the counted camera and measure every decoded picture (the first
    ``skip`` are the decoder's warm-up)."""
    camera, report = CountedCamera(width, height, fps), GlassReport()
    port = free_rtp_port_pair()
    stop, opened = threading.Event(), threading.Event()
    with tempfile.TemporaryDirectory() as tmp:
        sdp = Path(tmp) / "stream.sdp"
        sdp.write_text(sdp_text("127.0.0.1", port), encoding="utf-8")
        client = threading.Thread(target=_client, args=(sdp, camera, report, stop, opened, skip),
                                  daemon=True, name="glass-client")
        client.start()
        await asyncio.to_thread(opened.wait, 30.0)
        video = VideoConfig(mode=VideoMode.SERVE, host="127.0.0.1", port=port, overlay=False)
        app = FlightService(ComponentConfig(mavlink_url=None, tracker="kcf", video=video), camera)
        send = RtpH264Sender.send

        def timed_send(self: RtpH264Sender, bgr: npt.NDArray[np.uint8], t_us: int) -> int:
            n = send(self, bgr, t_us)
            sent = camera.sent_ns.get(read_index(bgr[:, :, 0]))
            if sent is not None:
                report.sent_ms.append((time.monotonic_ns() - sent) / 1e6)
            return n

        RtpH264Sender.send = timed_send  # type: ignore[method-assign]  # the bench's probe
        try:
            async with app:
                await asyncio.sleep(seconds)
        finally:
            RtpH264Sender.send = send  # type: ignore[method-assign]
        stop.set()
        await asyncio.to_thread(client.join, 10.0)
    return report
