"""``flightsvc bench video``: what serving the video costs the service, measured back to back.

The service runs in this process (``FlightService``) on a paced camera: 640x480 at 30 fps of a
panning texture with a bright target and per-frame sensor noise (pre-rendered, so the source costs
next to nothing, and noisy, so H.264 has real work), against a pymavlink ground station on UDP
loopback that streams CAMERA_TRACKING_IMAGE_STATUS at the frame rate and sends the track command.
Runs alternate ``off`` / ``serve`` (``rounds`` of each, ABAB...) so a machine whose load drifts
shows it in both. Per run, over the window after ``warmup_s``:

* ``frame_to_status`` p50 / p99, exact (the service's own latency ring, less the warm-up's values);
* the tracker update p50; frames processed; video pictures encoded and dropped;
* CPU, % of one core: the process, the tracker thread, the video thread (its ``thread_time``:
  composing, overlay, libx264 on one thread, RTP).

The served stream goes to a UDP port this process holds open and does not read (the kernel drops
what it cannot queue), so nothing here pays for receiving it. Nothing is asserted about speed.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import os
import socket
import statistics
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.drivers import SourceStats
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.stats import nearest_rank_quantile
from flightsvc.video import VideoConfig, VideoMode
from perception.types import Frame, Modality

__all__ = ["PannedCamera", "VideoBenchConfig", "VideoBenchReport", "VideoRun", "run_video_bench"]

_TARGET = (0.45, 0.45, 0.55, 0.57)   # the target's rectangle at t = 0, normalised


@dataclass(frozen=True, slots=True)
class VideoBenchConfig:
    seconds: float = 15.0
    """Measured window per run (at most ~30 s at 30 fps: the latency ring holds 1024 values)."""
    warmup_s: float = 3.0
    width: int = 640
    height: int = 480
    fps: float = 30.0
    tracker: str = "kcf"
    rounds: int = 2
    """Runs of each mode, alternating."""
    out_size: tuple[int, int] | None = None
    """The served stream's size (``None``: the camera's)."""

    def __post_init__(self) -> None:
        if not (self.seconds > 0 and self.warmup_s >= 0 and (self.seconds + self.warmup_s) * self.fps < 1000):
            raise ValueError("need seconds > 0, warmup_s >= 0 and (seconds + warmup_s) * fps < 1000")
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")


@dataclass(frozen=True, slots=True)
class VideoRun:
    mode: str
    window_s: float
    frames: int
    frame_to_status_p50_ms: float | None
    frame_to_status_p99_ms: float | None
    statuses: int
    track_p50_ms: float | None
    process_cpu_pct: float
    perception_cpu_pct: float
    video_cpu_pct: float
    encoded: int
    dropped: int


@dataclass(frozen=True, slots=True)
class VideoBenchReport:
    config: VideoBenchConfig
    runs: list[VideoRun] = field(default_factory=list)
    load_avg: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0, 0, 0), (0, 0, 0))

    def median(self, mode: str, metric: Callable[[VideoRun], float | None]) -> float | None:
        values = [v for r in self.runs if r.mode == mode and (v := metric(r)) is not None]
        return statistics.median(values) if values else None

    def lines(self) -> list[str]:
        c = self.config
        served = f"{c.out_size[0]}x{c.out_size[1]}" if c.out_size else "at the camera size"
        out = [f"video bench: {c.width}x{c.height} @ {c.fps:g} fps, tracker {c.tracker}, served "
               f"{served}, {c.rounds} x "
               f"(off, serve) of {c.seconds:g} s; load average {self.load_avg[0][0]:.2f} → "
               f"{self.load_avg[1][0]:.2f}, {os.cpu_count()} CPUs",
               f"  {'run':<6} {'f→s p50':>8} {'p99':>7} {'track':>6} {'frames':>7} {'proc %':>7} "
               f"{'trk %':>6} {'video %':>8} {'enc':>5} {'drop':>5}"]

        def ms(v: float | None) -> str:
            return "-" if v is None else f"{v:.2f}"

        out.extend(f"  {r.mode:<6} {ms(r.frame_to_status_p50_ms):>8} {ms(r.frame_to_status_p99_ms):>7} "
                   f"{ms(r.track_p50_ms):>6} {r.frames:>7} {r.process_cpu_pct:>7.1f} "
                   f"{r.perception_cpu_pct:>6.1f} {r.video_cpu_pct:>8.1f} {r.encoded:>5} {r.dropped:>5}"
                   for r in self.runs)
        off = self.median("off", lambda r: r.frame_to_status_p50_ms)
        on = self.median("serve", lambda r: r.frame_to_status_p50_ms)
        video = self.median("serve", lambda r: r.video_cpu_pct)
        per_picture = self.median("serve", lambda r: r.video_cpu_pct / 100 * r.window_s / r.encoded * 1e3
                                  if r.encoded else None)
        if off is not None and on is not None:
            out.append(f"  frame→status p50 (median of runs): off {off:.2f} ms, serve {on:.2f} ms "
                       f"(serve - off {on - off:+.2f} ms); encoder thread {video or 0:.1f} % of one core, "
                       f"{per_picture or 0:.2f} ms CPU a picture")
        return out


class PannedCamera:
    """A paced 30 fps camera of pre-rendered frames (a source that costs next to nothing): a
    texture panning 2 px a frame, a bright target drifting across it, Gaussian noise (sigma 3) per
    frame; ``n_frames`` rendered once, then looped."""

    name = "panned"

    def __init__(self, width: int, height: int, fps: float, *, n_frames: int = 60, seed: int = 5) -> None:
        rng = np.random.default_rng(seed)
        big = cv2.GaussianBlur(rng.uniform(40, 200, (height * 2, width * 2)).astype(np.float32), (0, 0), 6)
        self._frames: list[npt.NDArray[np.uint8]] = []
        x0, y0, x1, y1 = _TARGET
        for k in range(n_frames):
            view = big[k % height: k % height + height, (2 * k) % width: (2 * k) % width + width].copy()
            dx = round(k * width * 0.002)
            view[round(y0 * height):round(y1 * height), round(x0 * width) + dx:round(x1 * width) + dx] = 235
            noisy = np.clip(view + rng.normal(0, 3, view.shape), 0, 255).astype(np.uint8)
            self._frames.append(np.asarray(cv2.cvtColor(noisy, cv2.COLOR_GRAY2BGR), dtype=np.uint8))
        self._period_us = round(1e6 / fps)
        self.stats = SourceStats()
        self.frame_arrival_ns: int | None = None

    async def __aenter__(self) -> PannedCamera:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def frames(self) -> AsyncIterator[Frame]:
        t0 = time.monotonic()
        k = 0
        while True:
            self.frame_arrival_ns = time.monotonic_ns()
            self.stats = SourceStats(frames_received=k + 1)
            yield Frame(k * self._period_us, self._frames[k % len(self._frames)], Modality.RGB)
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * self._period_us / 1e6 - time.monotonic()))


def _udp_socket(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


async def _ground_station(sock: socket.socket, port: int, fps: float,
                          counts: collections.Counter[str]) -> None:
    """Ask for 275 at the frame rate, send the track command, then count what arrives."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    loop = asyncio.get_running_loop()

    def send(command: int, *params: float) -> None:
        p = [*params] + [0.0] * (7 - len(params))
        sock.sendto(bytes(mavlink2.MAVLink_command_long_message(1, 100, command, 0, *p).pack(mav)),
                    ("127.0.0.1", port))

    send(511, 275, round(1e6 / fps))
    send(2005, *_TARGET)
    while True:
        data = await loop.sock_recv(sock, 65536)
        for msg in mav.parse_buffer(data) or []:
            counts[msg.get_type()] += 1


def _window_values(before: tuple[float, ...], after: tuple[float, ...]) -> list[float]:
    """The latencies observed between two snapshots of a ring that has not wrapped (multisets)."""
    left = collections.Counter(after)
    left.subtract(collections.Counter(before))
    return sorted(v for v, n in left.items() for _ in range(n))


async def _one_run(cfg: VideoBenchConfig, mode: str, camera: PannedCamera) -> VideoRun:
    link = _udp_socket()
    link_port = int(link.getsockname()[1])
    link.close()
    sink = _udp_socket()  # the served stream lands here, unread
    w, h = cfg.out_size or (None, None)
    video = VideoConfig(mode=VideoMode(mode), port=int(sink.getsockname()[1]), width_px=w, height_px=h)
    app = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{link_port}", system_id=1,
                                        tracker=cfg.tracker, video=video), camera)
    gcs_sock, counts = _udp_socket(), collections.Counter[str]()
    try:
        async with app:
            gcs = asyncio.create_task(_ground_station(gcs_sock, link_port, cfg.fps, counts))
            try:
                await asyncio.sleep(cfg.warmup_s)
                s0, v0 = app.stats.stage("frame_to_status").snapshot(), app.stats.stage("track").snapshot()
                f0, st0 = app.stats.counter("frames"), counts["CAMERA_TRACKING_IMAGE_STATUS"]
                t0, p0, k0 = time.monotonic(), time.process_time(), app.perceiver.cpu_s
                h0 = app.health()
                await asyncio.sleep(cfg.seconds)
                h1 = app.health()
                window = time.monotonic() - t0
                p1, k1 = time.process_time(), app.perceiver.cpu_s
                s1, v1 = app.stats.stage("frame_to_status").snapshot(), app.stats.stage("track").snapshot()
                frames = app.stats.counter("frames") - f0
                statuses = counts["CAMERA_TRACKING_IMAGE_STATUS"] - st0
            finally:
                gcs.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await gcs
    finally:
        gcs_sock.close()
        sink.close()
    f2s, trk = _window_values(s0.recent_ms, s1.recent_ms), _window_values(v0.recent_ms, v1.recent_ms)

    def cpu(h: dict[str, object], part: str) -> float:
        parts = h.get("cpu_s")
        return float(parts.get(part, 0.0)) if isinstance(parts, dict) else 0.0

    def counter(h: dict[str, object], name: str) -> int:
        c = h.get("counters")
        return int(c.get(name, 0)) if isinstance(c, dict) else 0

    return VideoRun(
        mode=mode, window_s=window, frames=frames, statuses=statuses,
        frame_to_status_p50_ms=nearest_rank_quantile(f2s, 0.5),
        frame_to_status_p99_ms=nearest_rank_quantile(f2s, 0.99), track_p50_ms=nearest_rank_quantile(trk, 0.5),
        process_cpu_pct=(p1 - p0) / window * 100, perception_cpu_pct=(k1 - k0) / window * 100,
        video_cpu_pct=(cpu(h1, "video") - cpu(h0, "video")) / window * 100,
        encoded=counter(h1, "video_encoded") - counter(h0, "video_encoded"),
        dropped=counter(h1, "video_dropped") - counter(h0, "video_dropped"))


async def run_video_bench(cfg: VideoBenchConfig,
                          progress: Callable[[str], None] = lambda _line: None) -> VideoBenchReport:
    """Alternate ``off`` and ``serve`` runs (``cfg.rounds`` each) and report each."""
    camera = PannedCamera(cfg.width, cfg.height, cfg.fps)
    load0 = os.getloadavg()
    runs: list[VideoRun] = []
    for _ in range(cfg.rounds):
        for mode in ("off", "serve"):
            run = await _one_run(cfg, mode, camera)
            runs.append(run)
            progress(f"{mode}: frame→status p50 {run.frame_to_status_p50_ms} ms, video CPU "
                     f"{run.video_cpu_pct:.1f} %, {run.frames} frames")
    return VideoBenchReport(cfg, runs, (load0, os.getloadavg()))
