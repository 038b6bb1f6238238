"""Tracker latency benchmark: ``update()`` p50/p99 for the fusion tracker modes, CSRT and KCF side by side.

Synthetic input (TRACKING.md §4/§8 conditions): 640x480 BGR frames of a multi-scale textured
background with a textured square target on a Lissajous path (~``speed_px`` px/frame), and an
event stream of ~``events_per_s``: ESIM-like signal events from thresholded log-frame
differences (``floor(|dL|/C)`` events per pixel at uniform times in the frame interval), topped
up with uniform background-activity events to the requested rate. Frames and events are
generated step by step outside the timed region; each tracker runs alone over its own copy of the
same seeded stream (so one tracker's cache footprint does not slow the next).

What is timed: ``tracker.update(obs)`` only, with ``time.perf_counter``; for the fusion tracker
that includes voxelisation of the search region, cropping, the net, the DCF and the model update.
``torch.set_num_threads(threads)`` and ``cv2.setNumThreads(threads)`` are set for the run.
Peak RSS is the process's ``ru_maxrss``: before any tracker, after each tracker's pass (the
fusion modes run first, so their figure is the process peak of a fusion-only run) and at the end.
"""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.boxes import iou
from perception.events import EventPacket, make_events
from perception.tracking import Tracker
from perception.types import BoxPx, Frame, Modality, Observation

__all__ = ["BenchConfig", "BenchReport", "TrackerTiming", "format_report", "run_tracker_bench"]


@dataclass(frozen=True, slots=True)
class BenchConfig:
    """Benchmark settings (defaults: the issue's 640x480, ~1 M ev/s, >= 300 updates, 1 thread)."""

    width: int = 640
    height: int = 480
    fps: float = 30.0
    events_per_s: float = 1.0e6
    n_updates: int = 300
    warmup: int = 10
    target_px: int = 40
    speed_px: float = 2.0
    contrast_threshold: float = 0.15
    trackers: tuple[str, ...] = ("fusion", "fusion-star", "frames", "events", "csrt", "kcf")
    """Registry names (:data:`flightsvc.trackers.PRESETS`), each timed as the service runs it."""
    options: Mapping[str, object] = field(default_factory=dict)
    """Options laid over every fusion preset (e.g. ``{"crop_px": 96}``; checked by the registry)."""
    threads: int = 1
    seed: int = 0


@dataclass(frozen=True, slots=True)
class TrackerTiming:
    """``update()`` latency of one tracker over the timed steps (ms), and its mean IoU to the truth."""

    name: str
    n: int
    p50_ms: float
    p99_ms: float
    mean_ms: float
    max_ms: float
    mean_iou: float
    peak_rss_mib: float
    """Process ``ru_maxrss`` right after this tracker's pass (cumulative over earlier passes)."""


@dataclass(frozen=True, slots=True)
class BenchReport:
    config: BenchConfig
    timings: tuple[TrackerTiming, ...]
    events_per_s: float
    """Measured mean event rate of the generated stream."""
    rss_before_mib: float
    peak_rss_mib: float
    load_avg: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))


def _texture(rng: np.random.Generator, h: int, w: int) -> npt.NDArray[np.float64]:
    """Multi-scale value noise in [0, 1]."""
    acc = np.zeros((h, w))
    for cell, amp in ((64, 0.5), (16, 0.3), (4, 0.2)):
        small = rng.random((max(2, h // cell), max(2, w // cell)))
        acc += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    lo, hi = float(acc.min()), float(acc.max())
    out: npt.NDArray[np.float64] = (acc - lo) / (hi - lo + 1e-12)
    return out


class _Stream:
    """Frames and events of the synthetic scene, one step at a time."""

    def __init__(self, cfg: BenchConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        bg = 0.15 + 0.7 * _texture(self.rng, cfg.height, cfg.width)
        self.bg = np.stack([bg, 0.9 * bg, 1.1 * bg], axis=2).clip(0, 1)
        side = cfg.target_px
        cells = np.where(self.rng.random((8, 8, 3)) > 0.5, 0.9, 0.1)
        self.tgt = cv2.resize(cells, (side, side), interpolation=cv2.INTER_NEAREST)
        self.dt_us = round(1e6 / cfg.fps)
        self.prev_log: npt.NDArray[np.float64] | None = None
        self.n_events = 0

    def position(self, k: int) -> tuple[float, float]:
        """Lissajous path; its peak speed is about ``speed_px`` per frame."""
        cfg = self.cfg
        ax, ay = 0.3 * cfg.width, 0.3 * cfg.height
        wx = cfg.speed_px / ax
        wy = 0.7 * cfg.speed_px / ay
        cx = cfg.width / 2 + ax * np.sin(wx * k)
        cy = cfg.height / 2 + ay * np.sin(wy * k + 0.5)
        return float(cx), float(cy)

    def _render(self, k: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64], int, int]:
        """The BGR frame at step ``k``, its log intensity and the target's top-left corner."""
        cx, cy = self.position(k)
        side = self.cfg.target_px
        x0, y0 = round(cx - side / 2), round(cy - side / 2)
        img = self.bg.copy()
        img[y0:y0 + side, x0:x0 + side] = self.tgt
        bgr = (img * 255.0).astype(np.uint8)
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float64) / 255.0
        return bgr, np.log(gray + 1e-3), x0, y0

    def step(self, k: int) -> tuple[Observation, BoxPx]:
        cfg = self.cfg
        side = cfg.target_px
        bgr, log_img, x0, y0 = self._render(k)
        t1 = (k + 1) * self.dt_us
        t0 = t1 - self.dt_us
        if self.prev_log is None:
            # The first packet holds the motion since the step before it, as a running event
            # camera's would when the track starts (not noise alone).
            self.prev_log = self._render(k - 1)[1]
        diff = log_img - self.prev_log
        self.prev_log = log_img
        counts = np.floor(np.abs(diff) / cfg.contrast_threshold).astype(np.int64)
        ys, xs = np.nonzero(counts)
        reps = counts[ys, xs]
        sig_y, sig_x = np.repeat(ys, reps), np.repeat(xs, reps)
        sig_p = np.sign(diff[sig_y, sig_x])
        n_total = round(cfg.events_per_s * self.dt_us * 1e-6)
        n_noise = max(0, n_total - sig_y.size)
        xs_all = np.concatenate([sig_x, self.rng.integers(0, cfg.width, n_noise)])
        ys_all = np.concatenate([sig_y, self.rng.integers(0, cfg.height, n_noise)])
        ps_all = np.concatenate([sig_p, self.rng.choice([-1.0, 1.0], n_noise)])
        ts = self.rng.integers(t0, t1, xs_all.size)
        order = np.argsort(ts, kind="stable")
        events = make_events(ts[order], xs_all[order], ys_all[order], ps_all[order])
        self.n_events += events.size
        packet = EventPacket(events, cfg.width, cfg.height, t0, t1)
        frame = Frame(t1, bgr, Modality.RGB)
        return Observation(t1, frame, packet), BoxPx(x0, y0, side, side)


def _factories(cfg: BenchConfig) -> list[tuple[str, Callable[[], Tracker]]]:
    """Each tracker as the registry builds it for the service (shipped nets, box net where the
    preset has it), with ``cfg.options`` over the fusion presets."""
    from flightsvc.trackers import PRESETS, make_tracker

    def factory(name: str) -> Callable[[], Tracker]:
        options = cfg.options if PRESETS[name].opencv is None else {}
        make_tracker(name, options)  # a bad name or option fails here, before any timing
        return lambda: make_tracker(name, options)

    return [(name, factory(name)) for name in cfg.trackers]


def _rss_mib() -> float:
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024.0 if sys.platform != "darwin" else kib / 2**20


def _steps(stream: _Stream, n: int) -> Iterator[tuple[Observation, BoxPx]]:
    for k in range(n):
        yield stream.step(k)


def _run_one(cfg: BenchConfig, name: str, factory: Callable[[], Tracker]) -> TrackerTiming:
    """One tracker alone over a fresh copy of the (seeded, so identical) stream."""
    stream = _Stream(cfg)
    steps = _steps(stream, 1 + cfg.warmup + cfg.n_updates)
    obs0, box0 = next(steps)
    tracker = factory()
    tracker.initialize(obs0, box0)
    times: list[float] = []
    ious: list[float] = []
    for i, (obs, truth) in enumerate(steps):
        start = time.perf_counter()
        res = tracker.update(obs)
        elapsed = time.perf_counter() - start
        if i >= cfg.warmup:
            times.append(elapsed * 1e3)
            ious.append(0.0 if res.box is None else iou(res.box, truth))
    t = np.asarray(times)
    return TrackerTiming(
        name=name, n=int(t.size), p50_ms=float(np.percentile(t, 50)),
        p99_ms=float(np.percentile(t, 99)), mean_ms=float(t.mean()), max_ms=float(t.max()),
        mean_iou=float(np.mean(ious)), peak_rss_mib=_rss_mib(),
    )


def run_tracker_bench(config: BenchConfig | None = None) -> BenchReport:
    """Time ``update()`` of every configured tracker, one after the other on the same stream."""
    cfg = config if config is not None else BenchConfig()
    if cfg.n_updates < 1 or cfg.warmup < 0:
        raise ValueError("n_updates must be >= 1 and warmup >= 0")
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(cfg.threads)
    factories = _factories(cfg)
    rss_before = _rss_mib()
    timings = tuple(_run_one(cfg, name, factory) for name, factory in factories)
    probe = _Stream(cfg)
    n_steps = 1 + cfg.warmup + cfg.n_updates
    for k in range(min(n_steps, 30)):
        probe.step(k)
    rate = probe.n_events / (min(n_steps, 30) * probe.dt_us * 1e-6)
    return BenchReport(cfg, timings, rate, rss_before, _rss_mib(), _load_avg())


def _load_avg() -> tuple[float, float, float]:
    try:
        with open("/proc/loadavg", encoding="ascii") as fh:
            a, b, c = (float(v) for v in fh.read().split()[:3])
    except OSError:
        return (0.0, 0.0, 0.0)
    return (a, b, c)


def format_report(report: BenchReport) -> str:
    """A plain-text table of the report."""
    cfg = report.config
    lines = [
        f"tracker update() latency, {cfg.width}x{cfg.height} @ {cfg.fps:g} fps, "
        f"{report.events_per_s / 1e6:.2f} M ev/s, {cfg.threads} thread(s), "
        f"{report.timings[0].n if report.timings else 0} timed updates, "
        f"load avg {report.load_avg[0]:.2f}; registry presets"
        + (f" with {', '.join(f'{k}={v}' for k, v in cfg.options.items())}" if cfg.options else ""),
        f"{'tracker':<20} {'p50 ms':>8} {'p99 ms':>8} {'mean ms':>8} {'max ms':>8} {'mIoU':>6}"
        f" {'RSS MiB':>8}",
    ]
    lines += [
        f"{t.name:<20} {t.p50_ms:8.2f} {t.p99_ms:8.2f} {t.mean_ms:8.2f} {t.max_ms:8.2f} {t.mean_iou:6.3f}"
        f" {t.peak_rss_mib:8.0f}"
        for t in report.timings
    ]
    lines.append(f"peak RSS {report.peak_rss_mib:.0f} MiB (before any tracker: "
                 f"{report.rss_before_mib:.0f} MiB; RSS column: process peak after that tracker's pass)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flightsvc.lab.bench_tracker [N_UPDATES]`` prints the table."""
    args = list(sys.argv[1:] if argv is None else argv)
    cfg = BenchConfig(n_updates=int(args[0])) if args else BenchConfig()
    print(format_report(run_tracker_bench(cfg)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
