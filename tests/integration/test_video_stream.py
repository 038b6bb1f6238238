"""The served video as a ground station sees it, on real sockets over loopback: an independent pymavlink
GCS reads VIDEO_STREAM_INFORMATION and sends TRACK_RECTANGLE in the stream's (letterboxed)
coordinates, and a client decodes the RTP/H.264 stream with PyAV from an SDP file, as FFmpeg-style
clients do: frames at the advertised size and rate, the tracker's box drawn where the tracker has it.

Frames come from a paced in-test source with synthetic timestamps (33 333 µs apart), the box from a
scripted tracker, so every assertion is on counts, sizes, timestamps and pixels, not wall-clock time.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.drivers import SourceStats
from flightsvc.lab.bench_glass import free_rtp_port_pair
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.video import VideoConfig, VideoMode, box_in_stream_px, sdp_text
from mav_bridge import Fit, fit_placement
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState

av = pytest.importorskip("av", reason="PyAV (the video encoder and the test's decoder) not installed")

W, H, FPS = 640, 480, 30.0
OUT_W, OUT_H = 640, 360                      # letterboxed: the image at x 80..560, 480x360
FRAME_US = 33_333
BOX = BoxPx(300.0, 200.0, 80.0, 60.0)        # the scripted tracker's box, image pixels
PLACEMENT = fit_placement(W, H, OUT_W, OUT_H, Fit.LETTERBOX)


class PacedSource:
    """640x480 BGR frames at 30 fps (paced by the loop, timestamps k * 33 333 µs): a mid-gray
    gradient, so the green overlay is the only green in the picture."""

    name = "paced"

    def __init__(self, n_frames: int = 100_000) -> None:
        self._n = n_frames
        self.stats = SourceStats()
        ramp = np.linspace(60, 160, W, dtype=np.float32)[None, :].repeat(H, 0)
        self._image = np.stack([ramp] * 3, axis=-1).astype(np.uint8)
        self.frame_arrival_ns: int | None = None

    async def __aenter__(self) -> PacedSource:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def frames(self) -> AsyncIterator[Frame]:
        for k in range(self._n):
            self.stats = SourceStats(frames_received=k + 1)
            yield Frame(k * FRAME_US, self._image, Modality.RGB)
            await asyncio.sleep(1.0 / FPS)


class ScriptedTracker:
    """TRACKING on :data:`BOX` whatever it sees; remembers the box it was started on."""

    name = "scripted"

    def __init__(self) -> None:
        self.started_on: BoxPx | None = None

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.started_on = box

    def update(self, obs: Observation) -> TrackResult:
        return TrackResult(obs.t_us, BOX, 0.9, TrackState.TRACKING)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Received:
    """What the client decoded: every frame's (pts, width, height), the last pictures kept."""

    frames: list[tuple[int, int, int]] = field(default_factory=list)
    pictures: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    error: BaseException | None = None


def _receive(sdp: Path, stop: threading.Event, got: Received, opened: threading.Event) -> None:
    """A client: open the SDP (binds the RTP port), decode until ``stop`` or 3 s without data."""
    try:
        container = av.open(str(sdp), format="sdp", timeout=(20.0, 3.0),
                            options={"protocol_whitelist": "file,udp,rtp", "reorder_queue_size": "0"})
    except av.FFmpegError as exc:
        got.error = exc
        opened.set()
        return
    opened.set()
    with container:
        try:
            for frame in container.decode(video=0):
                got.frames.append((int(frame.pts or 0), frame.width, frame.height))
                if stop.is_set():
                    got.pictures.append(frame.to_ndarray(format="bgr24"))
                    if len(got.pictures) >= 3:
                        return
        except av.FFmpegError:  # the read timeout after the sender stopped
            return


class Gcs:
    """An independent pymavlink ground station (255/190) on a UDP socket."""

    def __init__(self, port: int) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.addr = ("127.0.0.1", port)
        self.seen: list[mavlink2.MAVLink_message] = []

    def command(self, command: int, *params: float) -> None:
        p = [*params] + [0.0] * (7 - len(params))
        msg = mavlink2.MAVLink_command_long_message(1, 100, command, 0, *p)
        self.sock.sendto(bytes(msg.pack(self.mav)), self.addr)

    async def expect(self, name: str, timeout_s: float = 10.0, *, command: int | None = None,
                     ) -> mavlink2.MAVLink_message:
        """The first ``name`` message received (a COMMAND_ACK of ``command``), unread before."""
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(timeout_s):
            while True:
                for i, m in enumerate(self.seen):
                    if m.get_type() == name and (command is None or m.command == command):
                        return self.seen.pop(i)
                data = await loop.sock_recv(self.sock, 4096)
                self.seen += [m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


async def _until(done: Callable[[], bool], timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        while True:
            if done():
                return
            await asyncio.sleep(0.05)


@dataclass
class Outcome:
    info: mavlink2.MAVLink_message
    status: mavlink2.MAVLink_message
    camera_flags: int
    started_on: BoxPx | None
    received: Received
    encoded: int
    dropped: int
    track_status: mavlink2.MAVLink_message
    video_port: int


async def _serve_and_watch(tmp_path: Path) -> Outcome:
    video_port, link_port = free_rtp_port_pair(), _free_udp_port()
    sdp = tmp_path / "stream.sdp"
    sdp.write_text(sdp_text("127.0.0.1", video_port), encoding="utf-8")
    got, stop, opened = Received(), threading.Event(), threading.Event()
    client = threading.Thread(target=_receive, args=(sdp, stop, got, opened), daemon=True)
    client.start()
    await asyncio.to_thread(opened.wait, 30.0)  # bound before the first packet
    def factory(_name: str) -> ScriptedTracker:
        return ScriptedTracker()

    video = VideoConfig(mode=VideoMode.SERVE, host="127.0.0.1", port=video_port, width_px=OUT_W,
                        height_px=OUT_H, fit=Fit.LETTERBOX, bitrate_kbps=1500)
    app = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{link_port}", system_id=1,
                                        tracker="scripted", video=video),
                        PacedSource(), tracker_factory=factory)
    gcs = Gcs(link_port)
    try:
        async with app:
            gcs.command(512, 259)                     # REQUEST_MESSAGE(CAMERA_INFORMATION)
            cam_info = await gcs.expect("CAMERA_INFORMATION")
            gcs.command(512, 269, 0)                  # REQUEST_MESSAGE(VIDEO_STREAM_INFORMATION, all)
            info = await gcs.expect("VIDEO_STREAM_INFORMATION")
            gcs.command(2505, 1)                      # legacy REQUEST_VIDEO_STREAM_STATUS(1)
            status = await gcs.expect("VIDEO_STREAM_STATUS")
            # the tracker's box as the operator draws it on the letterboxed stream
            tl = PLACEMENT.image_norm_to_stream_norm(BOX.x / W, BOX.y / H)
            br = PLACEMENT.image_norm_to_stream_norm((BOX.x + BOX.w) / W, (BOX.y + BOX.h) / H)
            gcs.command(2005, *tl, *br)
            ack = await gcs.expect("COMMAND_ACK", command=2005)
            assert ack.result == 0
            gcs.command(512, 275)
            track_status: mavlink2.MAVLink_message | None = None
            async with asyncio.timeout(20.0):
                while track_status is None or track_status.tracking_status != 1 \
                        or app.stats.counter("video_encoded") < 60 or not app.perceiver.ready:
                    with contextlib.suppress(TimeoutError):
                        track_status = await gcs.expect("CAMERA_TRACKING_IMAGE_STATUS", 0.5)
                    gcs.command(512, 275)
            active = app.perceiver.tracker
            first_tracking = len(got.frames)
            await _until(lambda: len(got.frames) >= first_tracking + 60, 30.0)  # 60 with the box
            stop.set()
            await _until(lambda: len(got.pictures) >= 3 or not client.is_alive(), 30.0)
            health = app.health()
    finally:
        stop.set()
        gcs.sock.close()
    await asyncio.to_thread(client.join, 10.0)
    counters = health["counters"]
    assert isinstance(counters, dict)
    started_on = active.started_on if isinstance(active, ScriptedTracker) else None
    return Outcome(info, status, int(cam_info.flags), started_on, got,
                   int(counters["video_encoded"]), int(counters["video_dropped"]), track_status, video_port)


@pytest.fixture(scope="module")
def outcome(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    return asyncio.run(_serve_and_watch(tmp_path_factory.mktemp("video")))


@pytest.mark.slow
def test_the_stream_is_advertised_as_served(outcome: Outcome) -> None:
    info, status = outcome.info, outcome.status
    assert outcome.camera_flags & 256  # HAS_VIDEO_STREAM
    assert (info.stream_id, info.count, info.type, info.encoding, info.flags) == (1, 1, 1, 1, 1)
    assert (info.resolution_h, info.resolution_v, info.framerate) == (OUT_W, OUT_H, FPS)
    assert info.bitrate == 1_500_000
    assert info.hfov == 60                        # the camera's (letterboxing crops nothing)
    assert info.uri == str(outcome.video_port)    # RTP/UDP: the port the GCS listens on
    assert (status.stream_id, status.flags, status.resolution_h, status.resolution_v) == (1, 1, OUT_W, OUT_H)


@pytest.mark.slow
def test_a_rectangle_on_the_stream_starts_the_tracker_on_the_same_pixels(outcome: Outcome) -> None:
    got = outcome.started_on
    assert got is not None
    # float32 on the wire: within a thousandth of a pixel of the tracker's own box
    assert (got.x, got.y, got.w, got.h) == pytest.approx((BOX.x, BOX.y, BOX.w, BOX.h), abs=2e-3)
    ts = outcome.track_status  # and the status comes back in the stream's coordinates
    tl = PLACEMENT.image_norm_to_stream_norm(BOX.x / W, BOX.y / H)
    assert (ts.rec_top_x, ts.rec_top_y) == pytest.approx(tl, abs=1e-6)


@pytest.mark.slow
def test_frames_arrive_at_the_advertised_size_and_rate(outcome: Outcome) -> None:
    frames = outcome.received.frames
    assert len(frames) >= 60
    assert {(w, h) for _, w, h in frames} == {(OUT_W, OUT_H)}
    steps = np.diff([pts for pts, _, _ in frames])
    assert np.all(steps > 0)
    # the 90 kHz clock of the frames' own times: 3000 ticks a frame at 30 fps (a frame the encoder
    # dropped makes one step of two)
    assert float(np.median(steps)) == pytest.approx(90_000 / FPS, rel=0.02)
    # nearly everything encoded reached the client (it joins at the first key frame after it
    # opened; UDP on loopback loses nothing here)
    assert len(frames) >= 0.8 * outcome.encoded - 30
    assert outcome.dropped <= 0.2 * outcome.encoded


@pytest.mark.slow
def test_the_overlay_box_is_on_the_picture(outcome: Outcome) -> None:
    pictures = outcome.received.pictures
    assert pictures, "no picture decoded after the tracker started"
    img = pictures[-1].astype(np.int16)
    x0, y0, x1, y1 = box_in_stream_px(BOX, PLACEMENT)
    assert (x0, y0) == (80 + 225, 150)            # 300 * 0.75 + 80, 200 * 0.75
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    greenness = g - np.maximum(r, b)
    edge = np.concatenate([greenness[y0 + 1, x0 + 4:x1 - 4], greenness[y1 - 1, x0 + 4:x1 - 4],
                           greenness[y0 + 4:y1 - 4, x0 + 1], greenness[y0 + 4:y1 - 4, x1 - 1]])
    inside = greenness[y0 + 10:y1 - 10, x0 + 10:x1 - 10]
    assert float(np.median(edge)) > 100            # the box's edge is green
    assert float(np.abs(inside).max()) < 40        # the gray picture inside it is not
    assert float(np.abs(img[60:, :60]).max()) < 40  # the letterbox bar is black (below the label)
    assert float(greenness[:40, :60].max()) > 100   # the label, TRACKING in its green, top left
