"""``flightsvc bench service``: what the bench is asked (:class:`ServiceBenchConfig`) and what it
reports (:class:`ServiceBenchReport`: the printed lines and the JSON document).

The measuring is :func:`flightsvc.lab.bench_service.run_service_bench` (see that module for what is
measured and how); import these names from there.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightsvc.stats import HistogramSnapshot

__all__ = ["SOURCES", "Quantiles", "ServiceBenchConfig", "ServiceBenchReport"]

SOURCES = ("synthetic", "replay")
_PART_LABELS = {
    "synthetic": {"source_frames": "camera rendering", "source_events": "event simulation"},
    "replay": {"source_frames": "frame decoding", "source_events": "event-file reading"},
}


@dataclass(frozen=True, slots=True)
class ServiceBenchConfig:
    seconds: float = 20.0
    """Length of the measured steady window."""
    width: int = 640
    height: int = 480
    fps: float = 30.0
    events: bool = True
    tracker: str = "fusion"
    flavour: str = "ardupilot"
    seed: int = 7
    command_hz: float = 10.0
    """COMMAND_LONGs per second the GCS sends while tracking."""
    status_hz: float | None = None
    """CAMERA_TRACKING_IMAGE_STATUS rate the GCS asks for with the track command (default: fps)."""
    settle_s: float = 2.0
    """Wait after the track command's ACK before the window starts."""
    lead_s: float = 5.0
    """Scene time 0 is this long after the child is spawned (its start-up)."""
    command_scene_s: float = 2.0
    """Earliest scene time of the track command (the mock's gimbal is aimed for it)."""
    offset_norm: float = 0.2
    """How far off the image centre the target is at ``command_scene_s`` (fraction of the width)."""
    startup_timeout_s: float = 90.0
    progress_s: float = 2.0
    source_options: tuple[tuple[str, str], ...] = ()
    """Extra ``--option KEY=VALUE`` for the driver, e.g. ``("esim_substeps", "16")``."""
    source: str = "synthetic"
    """``synthetic`` (the live camera renders the scene) or ``replay`` (``input`` played back in
    real time; size, rate and events are the recording's)."""
    input: Path | None = None
    """The recording ``source="replay"`` plays (``flightsvc sim record`` / ``run --record``)."""
    profile: Path | None = None
    """Run the service under cProfile and write its stats here (main thread: the event loop)."""
    record: Path | None = None
    """Record the flight there (``flightsvc run --record``): the recorder's cost is measured too."""
    tracker_period_ms: float | None = None
    """Fault injection: every tracker update takes at least this long (``run
    --fault-tracker-period-ms``; 200 = a 5 fps tracker)."""

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if (self.source == "replay") != (self.input is not None):
            raise ValueError("input is the recording of source 'replay' (and only of it)")
        positive = {"seconds": self.seconds, "fps": self.fps, "command_hz": self.command_hz,
                    "lead_s": self.lead_s, "startup_timeout_s": self.startup_timeout_s,
                    "progress_s": self.progress_s}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size must be at least 16x16, got {self.width}x{self.height}")
        if self.tracker_period_ms is not None and not (math.isfinite(self.tracker_period_ms)
                                                       and self.tracker_period_ms > 0):
            raise ValueError(f"tracker_period_ms must be finite and > 0, got {self.tracker_period_ms}")
        if self.status_hz is not None and not 0 < self.status_hz <= 100:
            raise ValueError(f"status_hz must be in (0, 100], got {self.status_hz}")
        if not (self.settle_s >= 0 and self.command_scene_s >= 0):
            raise ValueError("settle_s and command_scene_s must be >= 0")


@dataclass(frozen=True, slots=True)
class Quantiles:
    count: int
    p50_ms: float | None
    p99_ms: float | None
    max_ms: float | None = None
    """Exact maximum where the samples are known (GCS side); ``None`` for histograms."""

    @classmethod
    def of_values(cls, values_ms: list[float]) -> Quantiles:
        from flightsvc.stats import nearest_rank_quantile

        v = sorted(values_ms)
        return cls(len(v), nearest_rank_quantile(v, 0.5), nearest_rank_quantile(v, 0.99),
                   v[-1] if v else None)

    @classmethod
    def of_histogram(cls, h: HistogramSnapshot) -> Quantiles:
        return cls(h.count, h.quantile(0.5), h.quantile(0.99))

    def cells(self) -> str:
        def f(v: float | None) -> str:
            return "     -" if v is None else f"{v:6.1f}" if v >= 10 else f"{v:6.2f}"

        out = f"{f(self.p50_ms)} {f(self.p99_ms)}"
        return out + (f" {f(self.max_ms)}" if self.max_ms is not None else "       ") + f" {self.count:7d}"


@dataclass(frozen=True, slots=True)
class ServiceBenchReport:
    config: ServiceBenchConfig
    command: list[str]
    window_s: float
    load_avg_start: tuple[float, float, float]
    load_avg_end: tuple[float, float, float]
    track_ack_result: int | None
    track_ack_ms: float | None
    ack_gcs: Quantiles
    """Send → COMMAND_ACK at the GCS for the window's COMMAND_LONGs (first attempts)."""
    commands_sent: int
    commands_retried: int
    commands_timed_out: int
    stages: dict[str, Quantiles]
    """The service's stage histograms over the window (bucket estimates)."""
    frames_processed: int
    frames_received: int
    frames_dropped: int
    frame_errors: int
    events: int
    cpu_percent: float | None
    """Service process CPU over the window, % of one core (/proc)."""
    cpu_parts_percent: dict[str, float]
    """By the service's own account: source_frames, source_events, perception, other."""
    peak_rss_mb: float | None
    bench_cpu_percent: float
    """This process (mock autopilot + GCS) over the window, % of one core."""
    tracker_state_end: str | None
    status_received: int
    """CAMERA_TRACKING_IMAGE_STATUS messages the GCS received in the window."""
    setpoints_received: int
    """Gimbal-manager setpoints the mock received in the window."""
    gimbal_rate_deg_s: float | None
    """Mean angular speed of the mock gimbal over the window (its attitude status): a slewing
    view makes the event camera, and so the simulator, far busier (replay: the view does not
    follow the gimbal)."""
    status_active: int = 0
    """Of ``status_received``, those with the ACTIVE flag (the tracker reports the target)."""
    status_on_target: int | None = None
    """Replay: of ``status_active``, those whose box centre lies in the recorded true box of the
    frame due one frame period before the status arrived (``None``: synthetic)."""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def processed_fps(self) -> float:
        return self.frames_processed / self.window_s

    @property
    def delivered_fps(self) -> float:
        return self.frames_received / self.window_s

    @property
    def events_per_s(self) -> float:
        return self.events / self.window_s

    def lines(self) -> list[str]:
        c = self.config
        la0, la1 = self.load_avg_start, self.load_avg_end
        source = (f"replay of {c.input} (real time)" if c.source == "replay"
                  else "synthetic camera (live rendering)")
        out = [
            f"service bench: {c.width}x{c.height} @ {c.fps:g} fps, events {'on' if c.events else 'off'}, "
            f"tracker {c.tracker}, {c.flavour}, {self.window_s:.1f} s window, "
            f"{c.command_hz:g} Hz COMMAND_LONG"
            + "".join(f", {k}={v}" for k, v in c.source_options)
            + (f", tracker padded to {c.tracker_period_ms:g} ms (fault injection)"
               if c.tracker_period_ms is not None else ""),
            f"  source: {source}",
            f"  load average {la0[0]:.2f} → {la1[0]:.2f} (1 min), {os.cpu_count()} CPUs",
            f"  track command: ACK result {self.track_ack_result} in "
            + (f"{self.track_ack_ms:.1f} ms" if self.track_ack_ms is not None else "-"),
            f"  {'latency (ms)':<34} {'p50':>6} {'p99':>6} {'max':>6} {'count':>7}",
            f"  {'ACK at the GCS (send → ACK)':<34} {self.ack_gcs.cells()}",
        ]
        names = {"ack": "ACK in the service (rx → ACK sent)",
                 "frame_to_status": "frame → tracking status sent",
                 "frame_to_gimbal": "frame → gimbal setpoint sent",
                 "capture": "  driver hand-off (arrival → taken)", "events": "  event packet assembly",
                 "track": "  tracker update", "voxelise": "    of which voxelisation",
                 "act": "  status, gimbal, geo, MAVLink send", "mqtt": "  MQTT track queued",
                 "record": "  recorder queue", "record_write": "recorder thread: frame written"}
        for stage, label in names.items():
            if stage in self.stages:
                out.append(f"  {label:<34} {self.stages[stage].cells()}")
        out += [
            f"  commands: {self.commands_sent} sent, {self.commands_retried} retried, "
            f"{self.commands_timed_out} timed out",
            f"  frames: {self.frames_processed} processed ({self.processed_fps:.1f} fps), "
            f"{self.frames_received} delivered by the source ({self.delivered_fps:.1f} fps of "
            f"{c.fps:g}), {self.frames_dropped} dropped, {self.frame_errors} errors",
            f"  events: {self.events_per_s / 1e3:.1f} k ev/s; status messages "
            f"{self.status_received / self.window_s:.1f}/s, gimbal setpoints "
            f"{self.setpoints_received / self.window_s:.1f}/s; tracker {self.tracker_state_end}; "
            "gimbal moving at " + ("-" if self.gimbal_rate_deg_s is None
                                   else f"{self.gimbal_rate_deg_s:.1f} deg/s on average")
            + (" (the replayed view does not follow it)" if c.source == "replay" else ""),
        ]
        out += self._overload_lines()
        if self.status_received:
            line = (f"  tracking statuses: {self.status_active} of {self.status_received} ACTIVE "
                    f"({self.status_active / self.status_received:.0%})")
            if self.status_on_target is not None and self.status_active:
                line += (f"; box centre in the recorded true box on {self.status_on_target} "
                         f"({self.status_on_target / self.status_active:.0%})")
            out.append(line)
        cpu = "-" if self.cpu_percent is None else f"{self.cpu_percent:.0f} %"
        labels = _PART_LABELS.get(c.source, {})
        parts = ", ".join(f"{labels.get(k, k)} {v:.0f} %" for k, v in self.cpu_parts_percent.items())
        rss = "-" if self.peak_rss_mb is None else f"{self.peak_rss_mb:.0f} MB"
        out += [f"  service CPU {cpu} of one core ({parts}); peak RSS {rss}",
                f"  bench process (mock autopilot + GCS) CPU {self.bench_cpu_percent:.0f} %"]
        return out

    def _overload_lines(self) -> list[str]:
        x = self.extra
        lines = []
        if "heartbeat_late_ms" in x:
            late: dict[str, float] = x["heartbeat_late_ms"]
            lines.append(f"  camera heartbeats at the GCS: {x['heartbeats']}, lateness over 1 s p99 "
                         f"{late['p99']:.1f} ms, max {late['max']:.1f} ms")
        if x.get("events_received"):
            lines.append(
                f"  event queue: {x['events_received'] / self.window_s / 1e6:.2f} M ev/s received, "
                f"{self.events_per_s / 1e6:.2f} M ev/s to the tracker, "
                f"{x['events_dropped'] / self.window_s / 1e6:.2f} M ev/s dropped; unaccounted "
                f"{x['events_unaccounted']:,} (received - handed on - dropped - queue growth: the "
                "events of the next frame held back), queue "
                f"{x['events_queued_end']:,} events at the end")
        return lines

    def to_json(self) -> dict[str, Any]:
        doc = dataclasses.asdict(self)
        doc["config"] = {k: str(v) if isinstance(v, Path) else v for k, v in doc["config"].items()}
        doc["processed_fps"] = self.processed_fps
        doc["delivered_fps"] = self.delivered_fps
        doc["events_per_s"] = self.events_per_s
        return doc

    def write_json(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8")
