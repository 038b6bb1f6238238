"""What the live fuzz is asked and what it reports (private to :mod:`flightsvc.lab.fuzz`; import the
names from :mod:`flightsvc.lab.fuzz.live`, which measures them).

:class:`LiveFuzzConfig` (every default in one place, checked), :class:`PhaseFigures` (the ground
station's view of one window: tracking-status rate and gaps, heartbeats, COMMAND_ACK latency of its
probes; the service's frame rate, decoded messages and CPU), :class:`LogSummary` (the service's log
read back: tracebacks, errors and warnings, the distinct messages), :class:`PostChecks` (what must
still work after the flood) and :class:`LiveFuzzReport` (the printed lines, the JSON document and
the verdict).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from flightsvc.lab.bench_service_report import Quantiles

PHASES: Final = ("before", "during", "after")

_LEVEL = re.compile(r"^\S+ \S+ (DEBUG|INFO|WARNING|ERROR|CRITICAL)\s+(\S+): (.*)$")
_NUMBER = re.compile(r"\d+(?:\.\d+)?")


@dataclass(frozen=True, slots=True)
class LiveFuzzConfig:
    datagrams: int = 100_000
    """Hostile datagrams to send (fewer if ``seconds`` runs out first)."""
    rate_hz: float = 4_000.0
    """Send rate of the flooder (datagrams per second)."""
    seconds: float = 120.0
    """Cap on the flood's duration."""
    phase_s: float = 10.0
    """Length of the windows before and after the flood."""
    seed: int = 0
    """Seed of the hostile datagrams (and of nothing else: the scene has its own)."""
    flood_nice: int = 10
    """Niceness of the flooder process (the service runs at normal priority)."""
    width: int = 320
    height: int = 240
    fps: float = 15.0
    events: bool = False
    tracker: str = "fusion"
    flavour: str = "ardupilot"
    scene_seed: int = 7
    status_hz: float = 10.0
    """CAMERA_TRACKING_IMAGE_STATUS rate the ground station asks for with its track command."""
    probe_hz: float = 5.0
    """REQUEST_MESSAGE(CAMERA_INFORMATION) probes per second, whose ACK latency is measured."""
    check_s: float = 5.0
    """After the fresh track command: how long its ACK and ACTIVE statuses may take."""
    lead_s: float = 5.0
    """Scene time 0 is this long after the service is spawned."""
    command_scene_s: float = 2.0
    startup_timeout_s: float = 90.0
    allow_list: bool = False
    """Run the service with ``--allow-sysid`` of the ground station: hostile commands from other
    system ids are refused (counted and logged rate-limited) instead of obeyed."""
    log: Path | None = None
    """Keep the service's log there (it is read back either way)."""

    def __post_init__(self) -> None:
        positive = {"rate_hz": self.rate_hz, "seconds": self.seconds, "phase_s": self.phase_s,
                    "fps": self.fps, "status_hz": self.status_hz, "probe_hz": self.probe_hz,
                    "check_s": self.check_s, "lead_s": self.lead_s,
                    "startup_timeout_s": self.startup_timeout_s}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.datagrams < 1:
            raise ValueError(f"datagrams must be >= 1, got {self.datagrams}")
        if not 0 <= self.flood_nice <= 19:
            raise ValueError(f"flood_nice must be 0..19, got {self.flood_nice}")
        if self.status_hz > 100 or self.probe_hz > 50:
            raise ValueError("status_hz must be <= 100 and probe_hz <= 50")
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size must be at least 16x16, got {self.width}x{self.height}")


@dataclass(frozen=True, slots=True)
class PhaseFigures:
    """One window, ``[t0_s, t1_s)`` on CLOCK_MONOTONIC."""

    t0_s: float
    t1_s: float
    status: int
    """CAMERA_TRACKING_IMAGE_STATUS from the camera at the GCS."""
    status_active: int
    status_max_gap_ms: float | None
    """Longest silence between two statuses (from the window's start to its end included)."""
    heartbeats: int
    """Camera HEARTBEATs at the GCS."""
    ack: Quantiles
    """Probe send → COMMAND_ACK at the GCS, from the first transmission, of the probes sent in the
    window that were answered (retransmissions included)."""
    probes: int
    probes_retried: int
    probes_unanswered: int
    fps: float | None
    """Frames the service processed per second (its metrics, read at the window's ends; ``None``:
    no reading)."""
    decoded_hz: float | None
    """MAVLink messages the service decoded per second (the flood's that parsed, and the peers')."""
    cpu_percent: float | None
    """Service process CPU, % of one core."""

    @property
    def seconds(self) -> float:
        return self.t1_s - self.t0_s

    @property
    def status_hz(self) -> float:
        return self.status / self.seconds if self.seconds > 0 else math.nan

    @property
    def heartbeat_hz(self) -> float:
        return self.heartbeats / self.seconds if self.seconds > 0 else math.nan

    def cells(self) -> list[str]:
        def f(v: float | None, spec: str = ".1f") -> str:
            return "-" if v is None or not math.isfinite(v) else format(v, spec)

        fps, dec = self.fps, self.decoded_hz
        return [f(self.seconds), f(self.status_hz), f(100 * self.status_active / max(1, self.status), ".0f"),
                f(self.status_max_gap_ms, ".0f"), f(self.heartbeat_hz, ".2f"), f(self.ack.p50_ms),
                f(self.ack.p99_ms), f(self.ack.max_ms), f"{self.probes}/{self.probes_retried}/"
                f"{self.probes_unanswered}", f(fps), f(dec, ".0f"), f(self.cpu_percent, ".0f")]


@dataclass(frozen=True, slots=True)
class LogSummary:
    lines: int
    tracebacks: int
    by_level: dict[str, int]
    messages: list[tuple[str, int]]
    """WARNING and worse, digits masked, with their counts (most frequent first, at most 12)."""
    info_lines: int

    @classmethod
    def of(cls, text: str) -> LogSummary:
        levels: Counter[str] = Counter()
        messages: Counter[str] = Counter()
        lines = text.splitlines()
        for line in lines:
            m = _LEVEL.match(line)
            if m is None:
                continue
            levels[m[1]] += 1
            if m[1] in ("WARNING", "ERROR", "CRITICAL"):
                messages[f"{m[1]} {m[2]}: {_NUMBER.sub('N', m[3])[:160]}"] += 1
        return cls(lines=len(lines), tracebacks=text.count("Traceback (most recent call last)"),
                   by_level=dict(levels), messages=messages.most_common(12),
                   info_lines=levels["INFO"])

    @property
    def exceptions(self) -> int:
        """Tracebacks, and ERROR / CRITICAL lines (an exception the service caught and logged is a
        finding as much as one that escaped)."""
        return self.tracebacks + self.by_level.get("ERROR", 0) + self.by_level.get("CRITICAL", 0)


@dataclass(frozen=True, slots=True)
class PostChecks:
    alive: bool
    """The service was still running when the flood and the after-window were over."""
    heartbeats: int
    """Camera heartbeats at the GCS in the after-window."""
    track_result: int | None
    """MAV_RESULT of the fresh track command (0 = ACCEPTED; ``None``: no ACK)."""
    track_ack_ms: float | None
    track_box: tuple[float, float, float, float]
    """The normalised rectangle sent."""
    track_on_truth: bool
    """Whether it was the target's true box (else the image centre: the target was out of view)."""
    active_after: int
    """ACTIVE tracking statuses received within ``check_s`` of the ACK."""
    metrics_up: bool
    """The metrics endpoint answered at the end."""

    @property
    def ok(self) -> bool:
        return (self.alive and self.heartbeats > 0 and self.track_result == 0 and self.active_after > 0
                and self.metrics_up)


@dataclass(frozen=True, slots=True)
class LiveFuzzReport:
    config: LiveFuzzConfig
    command: list[str]
    flood: dict[str, Any]
    """The flooder's account: sent, by_kind, bytes, blocked, redrawn, t_start, t_end."""
    phases: dict[str, PhaseFigures]
    crashes: int
    """Times the service process ended on its own (it must not)."""
    exit_code: int | None
    """Its exit code after SIGTERM at the end (``None``: it had to be killed)."""
    log: LogSummary
    post: PostChecks
    counters: dict[str, int]
    """The service's counters over the whole run (its metrics endpoint)."""
    udp_drops: int | None
    """Datagrams the kernel dropped at the service's socket during the flood (/proc/net/udp)."""
    load_avg: tuple[float, float]
    """1-minute load average at the start and the end."""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def exceptions(self) -> int:
        return self.log.exceptions

    @property
    def ok(self) -> bool:
        return self.crashes == 0 and self.exceptions == 0 and self.post.ok and self.exit_code == 0

    def lines(self) -> list[str]:
        c, fl = self.config, self.flood
        span = fl["t_end"] - fl["t_start"] if "t_end" in fl else math.nan
        kinds = ", ".join(f"{k} {n}" for k, n in fl.get("by_kind", {}).items())
        out = [
            f"live fuzz: {fl.get('sent', 0)} hostile datagrams ({fl.get('bytes', 0) / 1e6:.1f} MB) in "
            f"{span:.1f} s ({fl.get('sent', 0) / span if span > 0 else math.nan:.0f}/s; asked "
            f"{c.datagrams} at {c.rate_hz:g}/s, flooder nice {c.flood_nice}), seed {c.seed}",
            f"  by kind: {kinds}",
            f"  service: {c.width}x{c.height} @ {c.fps:g} fps, events {'on' if c.events else 'off'}, "
            f"tracker {c.tracker}, {c.flavour}, "
            f"{'allow-list: the GCS only' if c.allow_list else 'no allow-list'}; load average "
            f"{self.load_avg[0]:.2f} → {self.load_avg[1]:.2f}",
            f"  crashes {self.crashes}, exit code {self.exit_code}, exceptions in the log "
            f"{self.exceptions} ({self.log.tracebacks} tracebacks), log {self.log.lines} lines "
            f"({', '.join(f'{k} {v}' for k, v in sorted(self.log.by_level.items()))})",
            f"  kernel drops at the service's socket during the flood: "
            f"{'-' if self.udp_drops is None else self.udp_drops}",
            "  phase    s      275/s  act%  gap ms  hb/s  ACK p50  p99    max    probes/retry/lost"
            "  fps   rx/s  cpu%",
        ]
        for name, ph in self.phases.items():
            cells = ph.cells()
            out.append(f"  {name:<7} {cells[0]:>5} {cells[1]:>7} {cells[2]:>5} {cells[3]:>7} {cells[4]:>5} "
                       f"{cells[5]:>7} {cells[6]:>6} {cells[7]:>6}  {cells[8]:>16} {cells[9]:>5} "
                       f"{cells[10]:>6} {cells[11]:>5}")
        p = self.post
        out += [
            f"  after the flood: service {'alive' if p.alive else 'GONE'}, {p.heartbeats} heartbeats in "
            f"the after-window, fresh track command ({'the target' if p.track_on_truth else 'image centre'})"
            f" → result {p.track_result}"
            + (f" in {p.track_ack_ms:.1f} ms" if p.track_ack_ms is not None else "")
            + f", {p.active_after} ACTIVE statuses within {c.check_s:g} s, metrics "
            f"{'up' if p.metrics_up else 'DOWN'}",
            "  service counters: " + ", ".join(f"{k} {v}" for k, v in self.counters.items()),
        ]
        out += [f"  log: {n} x {msg}" for msg, n in self.log.messages]
        out.append(f"  verdict: {'OK' if self.ok else 'FAILED'}")
        return out

    def to_json(self) -> dict[str, Any]:
        def phase(ph: PhaseFigures) -> dict[str, Any]:
            doc = dataclasses.asdict(ph)
            doc.update(seconds=ph.seconds, status_hz=ph.status_hz, heartbeat_hz=ph.heartbeat_hz)
            return doc

        cfg = dataclasses.asdict(self.config)
        cfg["log"] = None if self.config.log is None else str(self.config.log)
        return {
            "config": cfg, "command": self.command, "flood": self.flood,
            "phases": {k: phase(v) for k, v in self.phases.items()}, "crashes": self.crashes,
            "exceptions": self.exceptions, "exit_code": self.exit_code,
            "log": dataclasses.asdict(self.log),
            "post": {**dataclasses.asdict(self.post), "ok": self.post.ok},
            "counters": self.counters, "udp_drops": self.udp_drops, "load_avg": list(self.load_avg),
            "extra": self.extra, "ok": self.ok,
        }

    def write_json(self, path: Path) -> None:
        path.write_text(json.dumps(_finite(self.to_json()), indent=2, allow_nan=False) + "\n")


def _finite(value: Any) -> Any:
    """``value`` with NaN and infinities as ``None`` (JSON has neither), tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
