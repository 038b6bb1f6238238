"""Health and metrics: per-stage latency histograms, counters and gauges, the 1 Hz health snapshot
and an optional Prometheus endpoint (``flightsvc run --metrics HOST:PORT``).

One :class:`ServiceStats` per service holds everything:

- **stages**: a :class:`LatencyHistogram` each (milliseconds in, fixed log-spaced buckets from
  0.05 ms to 5 s), fed with :meth:`ServiceStats.observe` or the :meth:`ServiceStats.timed`
  context manager;
- **counters** (monotonic): :meth:`ServiceStats.inc` for events this service counts itself,
  :meth:`ServiceStats.set_counter` to mirror a counter another object owns (the MAVLink codec,
  the MQTT publisher, the driver queues), typically from a collector registered with
  :meth:`ServiceStats.add_collector` that runs just before every snapshot and scrape;
- **gauges**: link up/down per link, the tracker state, queue depths;
- **CPU time** by part (:meth:`ServiceStats.set_cpu_seconds`: the whole process, the tracker's
  worker thread, a simulated camera's rendering), so a reader can tell where the CPU goes.

:meth:`ServiceStats.snapshot` is the small JSON-ready dict for the health message (p50/p99 exact
over the most recent observations of each stage); :meth:`ServiceStats.render_prometheus` is the
text exposition format 0.0.4; :func:`serve_prometheus` serves it on ``GET /metrics``.
:func:`scrape_metrics` and :class:`MetricsReading` read an endpoint back (``flightsvc bench
service`` takes the service's stage histograms from its child process that way).

Threads: every method may be called from any thread (the perception worker observes from its own
thread while the event loop renders). Histograms and the registry take a short lock per call, so a
reader never sees a half-applied observation (the ``+Inf`` bucket always equals the count).
Collectors run on the thread that asks for the snapshot or the exposition (the event loop).

Importing this module does nothing but define things.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import ipaddress
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Final, Self

from perception.types import TrackState

__all__ = [
    "BUCKET_BOUNDS_MS",
    "CONTENT_TYPE",
    "DEFAULT_COUNTERS",
    "DEFAULT_STAGES",
    "DEFAULT_WINDOW",
    "HistogramSnapshot",
    "LatencyHistogram",
    "MetricsEndpoint",
    "MetricsReading",
    "PrometheusServer",
    "ServiceStats",
    "bucket_quantile",
    "nearest_rank_quantile",
    "parse_metrics_endpoint",
    "scrape_metrics",
    "serve_prometheus",
]

log = logging.getLogger(__name__)

# ------------------------------------------------------------------------------------------------
# buckets


def _renard_bounds(lo_ms: float, hi_ms: float) -> tuple[tuple[float, str], ...]:
    """R10 preferred numbers (10 per decade, ratio ≤ 1.28) in ``[lo_ms, hi_ms]``: (ms, le label in s).

    Built from decimal strings so that both the millisecond bound and its label in seconds are
    the floats nearest to round decimals (``0.0315`` ms, not ``0.031499999999999993``).
    """
    mantissas = ("1", "1.25", "1.6", "2", "2.5", "3.15", "4", "5", "6.3", "8")
    out = []
    for exp in range(-3, 5):
        for m in mantissas:
            ms = float(f"{m}e{exp}")
            if lo_ms <= ms <= hi_ms:
                out.append((ms, repr(float(f"{m}e{exp - 3}"))))
    return tuple(out)


_BOUNDS: Final = _renard_bounds(0.05, 5000.0)
BUCKET_BOUNDS_MS: Final[tuple[float, ...]] = tuple(ms for ms, _ in _BOUNDS)
"""Upper bounds (inclusive, Prometheus ``le``) of the finite buckets, ms: 0.05, 0.063, 0.08, …, 5000."""
_LE_LABELS: Final[tuple[str, ...]] = (*(label for _, label in _BOUNDS), "+Inf")

DEFAULT_WINDOW: Final = 1024
"""Observations kept per stage for the exact p50/p99 of the health message."""

# ------------------------------------------------------------------------------------------------
# quantiles (pure)


def nearest_rank_quantile(sorted_values: tuple[float, ...] | list[float], q: float) -> float | None:
    """The ``q`` quantile of ascending ``sorted_values`` by the inverse of the empirical CDF
    (numpy's ``method="inverted_cdf"``): the smallest value with at least ``q`` of the data at or
    below it. ``None`` for no values."""
    _check_q(q)
    n = len(sorted_values)
    if n == 0:
        return None
    k = min(max(math.ceil(n * q - 1), 0), n - 1)
    return sorted_values[k]


def bucket_quantile(bucket_counts: tuple[int, ...] | list[int], q: float) -> float | None:
    """The ``q`` quantile estimated from per-bucket (not cumulative) counts over
    :data:`BUCKET_BOUNDS_MS` plus a last ``+Inf`` bucket, in ms; ``None`` for no observations.

    Like Prometheus' ``histogram_quantile``: linear interpolation inside the bucket that holds the
    rank ``q * count`` (the first bucket's lower edge is 0); a rank in the ``+Inf`` bucket gives the
    highest finite bound (5000 ms). The estimate lies in the same bucket as the true quantile.
    """
    _check_q(q)
    if len(bucket_counts) != len(_LE_LABELS):
        raise ValueError(f"expected {len(_LE_LABELS)} bucket counts, got {len(bucket_counts)}")
    total = sum(bucket_counts)
    if total == 0:
        return None
    rank = q * total
    below = 0
    for i, in_bucket in enumerate(bucket_counts):
        if in_bucket and below + in_bucket >= rank:
            if i == len(BUCKET_BOUNDS_MS):
                return BUCKET_BOUNDS_MS[-1]
            lower = BUCKET_BOUNDS_MS[i - 1] if i else 0.0
            upper = BUCKET_BOUNDS_MS[i]
            return lower + (upper - lower) * max(rank - below, 0.0) / in_bucket
        below += in_bucket
    raise AssertionError("unreachable: the last non-empty bucket reaches every rank")


def _check_q(q: float) -> None:
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {q!r}")


# ------------------------------------------------------------------------------------------------
# histogram


@dataclass(frozen=True, slots=True)
class HistogramSnapshot:
    """A consistent copy of one :class:`LatencyHistogram`."""

    bucket_counts: tuple[int, ...]
    """Per bucket, not cumulative: ``len(BUCKET_BOUNDS_MS) + 1`` entries, the last is ``+Inf``."""
    count: int
    """Valid observations since start (``== sum(bucket_counts)``)."""
    sum_ms: float
    invalid: int
    """Observations refused: NaN, negative or infinite."""
    recent_ms: tuple[float, ...]
    """The last (up to) ``window`` valid observations, ascending."""

    def cumulative(self) -> tuple[int, ...]:
        """Cumulative counts per ``le`` bound, the last (``+Inf``) equal to :attr:`count`."""
        out, running = [], 0
        for c in self.bucket_counts:
            running += c
            out.append(running)
        return tuple(out)

    def quantile(self, q: float) -> float | None:
        """Estimate over all observations since start, from the buckets (see :func:`bucket_quantile`)."""
        return bucket_quantile(self.bucket_counts, q)

    def recent_quantile(self, q: float) -> float | None:
        """Exact over the recent window (see :func:`nearest_rank_quantile`)."""
        return nearest_rank_quantile(self.recent_ms, q)

    def since(self, earlier: HistogramSnapshot) -> HistogramSnapshot:
        """The observations made after ``earlier`` (a snapshot of the same histogram): per-bucket
        differences, so :meth:`quantile` estimates a time window (``recent_ms`` is left empty)."""
        if len(earlier.bucket_counts) != len(self.bucket_counts) or earlier.count > self.count:
            raise ValueError("not an earlier snapshot of the same histogram")
        counts = tuple(a - b for a, b in zip(self.bucket_counts, earlier.bucket_counts, strict=True))
        if min(counts) < 0:
            raise ValueError("not an earlier snapshot of the same histogram")
        return HistogramSnapshot(counts, self.count - earlier.count, self.sum_ms - earlier.sum_ms,
                                 self.invalid - earlier.invalid, ())


class LatencyHistogram:
    """Latencies in milliseconds: cumulative-style buckets over :data:`BUCKET_BOUNDS_MS`, count,
    sum, a count of invalid observations and a ring of the last ``window`` valid values.

    :meth:`observe` is constant time (a bisection of the fixed 51-entry bound table and a ring
    write under an uncontended lock) and never raises: NaN, negative and infinite values (and
    non-numbers) are counted in ``invalid`` and otherwise ignored. Values above 5 s land in ``+Inf``.
    Safe for any number of writer and reader threads.
    """

    __slots__ = ("_count", "_counts", "_invalid", "_lock", "_ring", "_ring_next", "_sum_ms")

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        self._lock = threading.Lock()
        self._counts = [0] * len(_LE_LABELS)
        self._count = 0
        self._sum_ms = 0.0
        self._invalid = 0
        self._ring = [0.0] * window
        self._ring_next = 0  # valid observations written to the ring so far (index = n % window)

    def observe(self, ms: float) -> None:
        """Record one latency in milliseconds (anything that is not a finite ``float() >= 0`` is
        counted as invalid)."""
        try:
            ms = float(ms)
        except (TypeError, ValueError):
            ms = math.nan
        if not 0.0 <= ms < math.inf:  # NaN fails every comparison
            with self._lock:
                self._invalid += 1
            return
        i = bisect.bisect_left(BUCKET_BOUNDS_MS, ms)  # first bound >= ms: Prometheus "le"
        with self._lock:
            self._counts[i] += 1
            self._count += 1
            self._sum_ms += ms
            self._ring[self._ring_next % len(self._ring)] = ms
            self._ring_next += 1

    def snapshot(self) -> HistogramSnapshot:
        with self._lock:
            counts = tuple(self._counts)
            count, sum_ms, invalid = self._count, self._sum_ms, self._invalid
            recent = self._ring[: self._ring_next] if self._ring_next < len(self._ring) else list(self._ring)
        recent.sort()
        return HistogramSnapshot(counts, count, sum_ms, invalid, tuple(recent))

    @property
    def count(self) -> int:
        with self._lock:
            return self._count

    @property
    def invalid(self) -> int:
        with self._lock:
            return self._invalid

    def quantile(self, q: float) -> float | None:
        """Bucket estimate over all observations (ms), ``None`` when empty."""
        with self._lock:
            counts = tuple(self._counts)
        return bucket_quantile(counts, q)

    def recent_quantile(self, q: float) -> float | None:
        """Exact over the last ``window`` observations (ms), ``None`` when empty."""
        return self.snapshot().recent_quantile(q)


# ------------------------------------------------------------------------------------------------
# the registry

DEFAULT_STAGES: Final[tuple[str, ...]] = (
    "capture",          # frame (and events) taken from the source
    "events",           # event packet → tracker input (slicing, voxel grid)
    "track",            # tracker update
    "frame_to_status",  # frame timestamp → CAMERA_TRACKING_IMAGE_STATUS sent
    "frame_to_gimbal",  # frame timestamp → gimbal setpoint sent
    "ack",              # command received → its COMMAND_ACK sent
)

DEFAULT_COUNTERS: Final[Mapping[str, str]] = {
    "frames": "Frames taken from the frame source.",
    "frames_received": "Frames the source delivered (taken or overwritten).",
    "frames_dropped": "Frames overwritten in the latest-wins slot before the tracker took them "
                      "(a simulated camera also counts frames it could not render in time).",
    "frame_errors": "Frames whose processing raised.",
    "event_packets": "Event packets taken from the event source.",
    "events": "Events handed to the tracker.",
    "event_packets_dropped": "Event packets dropped by the bounded event queue.",
    "events_dropped": "Events in the dropped event packets.",
    "mavlink_decoded": "MAVLink messages decoded.",
    "mavlink_bad_crc": "MAVLink frames with a bad checksum, length or header.",
    "mavlink_garbage_bytes": "Bytes skipped while looking for a MAVLink frame.",
    "mavlink_unsigned_refused": "Unsigned MAVLink frames refused while signing is on.",
    "mqtt_published": "MQTT messages handed to the broker connection.",
    "mqtt_dropped": "Outgoing MQTT messages discarded (queue full or lost in flight).",
    "mqtt_reconnects": "MQTT connections re-established after the first.",
    "commands": "Tracking commands handled (MAVLink and MQTT).",
    "recorder_dropped": "Items the recorder dropped because its queue was full.",
}

_PREFIX: Final = "flightsvc_"
_COUNTER_NAME_RE: Final = re.compile(r"[a-z][a-z0-9_]*")
_LATENCY: Final = f"{_PREFIX}stage_latency_seconds"


class ServiceStats:
    """The service's metrics registry: named latency stages, counters and gauges.

    Stages and counters are fixed at construction (a typo is a ``KeyError``, not a new series);
    link and queue names are free-form and appear when first set.
    """

    def __init__(self, stages: Iterable[str] = DEFAULT_STAGES,
                 counters: Mapping[str, str] = DEFAULT_COUNTERS, *, window: int = DEFAULT_WINDOW) -> None:
        names = tuple(stages)
        if len(set(names)) != len(names) or not all(names):
            raise ValueError(f"stage names must be unique and non-empty, got {names}")
        for name in counters:
            if not _COUNTER_NAME_RE.fullmatch(name) or name.endswith("_total"):
                raise ValueError(f"counter name {name!r} must be lower_snake_case without '_total'")
        self._stages = {name: LatencyHistogram(window) for name in names}
        self._help = dict(counters)
        self._lock = threading.Lock()
        self._counters = dict.fromkeys(counters, 0)
        self._links: dict[str, bool] = {}
        self._queues: dict[str, int] = {}
        self._tracker_state = TrackState.IDLE
        self._cpu_s: dict[str, float] = {}
        self._collectors: list[Callable[[], None]] = []
        self._collector_failed: set[int] = set()  # indices of collectors that raised before

    # --- writing -------------------------------------------------------------------------------

    def stage(self, name: str) -> LatencyHistogram:
        """The histogram of one stage (hold on to it in a hot loop)."""
        try:
            return self._stages[name]
        except KeyError:
            raise KeyError(f"unknown stage {name!r}; known: {sorted(self._stages)}") from None

    def observe(self, stage: str, ms: float) -> None:
        """Record one latency of ``stage`` in milliseconds."""
        self.stage(stage).observe(ms)

    @contextlib.contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        """Time the ``with`` body (monotonic clock) into ``stage``; a body that raises is not recorded."""
        hist = self.stage(stage)
        t0 = time.perf_counter_ns()
        yield
        hist.observe((time.perf_counter_ns() - t0) / 1e6)

    def inc(self, name: str, n: int = 1) -> None:
        """Add ``n`` (≥ 0) to a counter."""
        if n < 0:
            raise ValueError(f"counter {name!r} cannot go down (inc by {n})")
        with self._lock:
            self._check_counter(name)
            self._counters[name] += n

    def set_counter(self, name: str, value: int) -> None:
        """Mirror a monotonic counter another object owns (a lower value reads as a counter reset)."""
        if value < 0:
            raise ValueError(f"counter {name!r} cannot be negative ({value})")
        with self._lock:
            self._check_counter(name)
            self._counters[name] = int(value)

    def set_link(self, name: str, up: bool) -> None:
        """Link state, e.g. ``set_link("mavlink", True)`` once the autopilot's heartbeat is seen."""
        with self._lock:
            self._links[name] = bool(up)

    def set_queue_depth(self, name: str, depth: int) -> None:
        with self._lock:
            self._queues[name] = int(depth)

    def set_tracker_state(self, state: TrackState) -> None:
        with self._lock:
            self._tracker_state = TrackState(state)

    def set_cpu_seconds(self, part: str, seconds: float) -> None:
        """CPU time used so far by one part, e.g. ``"process"``, ``"perception"`` (monotonic)."""
        value = float(seconds)
        if not 0.0 <= value < math.inf:
            raise ValueError(f"CPU seconds of {part!r} must be finite and >= 0, got {seconds!r}")
        with self._lock:
            self._cpu_s[part] = value

    def add_collector(self, collect: Callable[[], None]) -> None:
        """Run ``collect`` before every :meth:`snapshot` and :meth:`render_prometheus` (on the
        caller's thread) to refresh mirrored counters and gauges. One that raises is logged (with
        a traceback the first time) and skipped; the snapshot goes on."""
        self._collectors.append(collect)

    # --- reading -------------------------------------------------------------------------------

    def counter(self, name: str) -> int:
        with self._lock:
            self._check_counter(name)
            return self._counters[name]

    def snapshot(self) -> dict[str, object]:
        """The health message's metrics: plain JSON types, no NaN (missing quantiles are ``None``)::

            {"latency_ms": {"track": {"count": 812, "invalid": 0, "p50_ms": 4.2, "p99_ms": 9.8}, ...},
             "counters": {"frames": 812, "frames_dropped": 3, ...},
             "links": {"mavlink": true, "mqtt": false},
             "tracker_state": "tracking",
             "queues": {"recorder": 0},
             "cpu_s": {"process": 41.2, "perception": 12.9}}

        ``count``/``invalid`` are since start; ``p50_ms``/``p99_ms`` are exact over the last
        ``window`` observations of that stage, rounded to the microsecond; ``cpu_s`` to the ms.
        """
        self._collect()
        latency: dict[str, object] = {}
        for name, hist in self._stages.items():
            snap = hist.snapshot()
            latency[name] = {"count": snap.count, "invalid": snap.invalid,
                             "p50_ms": _round_ms(snap.recent_quantile(0.5)),
                             "p99_ms": _round_ms(snap.recent_quantile(0.99))}
        with self._lock:
            return {"latency_ms": latency, "counters": dict(self._counters), "links": dict(self._links),
                    "tracker_state": self._tracker_state.value, "queues": dict(self._queues),
                    "cpu_s": {k: round(v, 3) for k, v in self._cpu_s.items()}}

    def render_prometheus(self) -> str:
        """Everything in the Prometheus text exposition format 0.0.4 (metric names: docs/ARCHITECTURE.md).

        Latencies are exported in seconds (Prometheus' base unit), buckets cumulative with the
        ``+Inf`` bucket equal to ``_count``; every counter is ``flightsvc_<name>_total``.
        """
        self._collect()
        snaps = [(name, hist.snapshot()) for name, hist in self._stages.items()]
        with self._lock:
            counters = dict(self._counters)
            links = dict(self._links)
            queues = dict(self._queues)
            state = self._tracker_state
            cpu = dict(self._cpu_s)
        lines: list[str] = []
        _family(lines, _LATENCY, "histogram", "Latency of each service stage in seconds.")
        for name, snap in snaps:
            label = f'stage="{_escape_label_value(name)}"'
            for le, cum in zip(_LE_LABELS, snap.cumulative(), strict=True):
                lines.append(f'{_LATENCY}_bucket{{{label},le="{le}"}} {cum}')
            lines.append(f"{_LATENCY}_sum{{{label}}} {_format_value(snap.sum_ms / 1000.0)}")
            lines.append(f"{_LATENCY}_count{{{label}}} {snap.count}")
        invalid = f"{_PREFIX}stage_latency_invalid_total"
        _family(lines, invalid, "counter", "Latency observations refused (NaN, negative or infinite).")
        lines.extend(f'{invalid}{{stage="{_escape_label_value(n)}"}} {s.invalid}' for n, s in snaps)
        for name, value in counters.items():
            metric = f"{_PREFIX}{name}_total"
            _family(lines, metric, "counter", self._help[name])
            lines.append(f"{metric} {value}")
        if links:
            metric = f"{_PREFIX}link_up"
            _family(lines, metric, "gauge", "1 while the link is up, 0 while it is down.")
            lines.extend(f'{metric}{{link="{_escape_label_value(n)}"}} {int(up)}' for n, up in links.items())
        metric = f"{_PREFIX}tracker_state"
        _family(lines, metric, "gauge", "1 for the tracker's current state, 0 for the others.")
        lines.extend(f'{metric}{{state="{s.value}"}} {int(s is state)}' for s in TrackState)
        if queues:
            metric = f"{_PREFIX}queue_depth"
            _family(lines, metric, "gauge", "Items waiting in each bounded queue.")
            lines.extend(f'{metric}{{queue="{_escape_label_value(n)}"}} {d}' for n, d in queues.items())
        if cpu:
            metric = f"{_PREFIX}cpu_seconds_total"
            _family(lines, metric, "counter", "CPU time used by each part of the service, seconds.")
            lines.extend(f'{metric}{{part="{_escape_label_value(n)}"}} {_format_value(v)}'
                         for n, v in cpu.items())
        return "\n".join(lines) + "\n"

    # --- internals -----------------------------------------------------------------------------

    def _check_counter(self, name: str) -> None:
        if name not in self._counters:
            raise KeyError(f"unknown counter {name!r}; known: {sorted(self._counters)}")

    def _collect(self) -> None:
        for i, collect in enumerate(self._collectors):
            try:
                collect()
            except Exception:
                first = i not in self._collector_failed
                self._collector_failed.add(i)
                log.log(logging.WARNING if first else logging.DEBUG, "metrics collector %r failed",
                        collect, exc_info=first)


def _round_ms(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


def _escape_label_value(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _escape_help(text: str) -> str:
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def _family(lines: list[str], name: str, kind: str, help_text: str) -> None:
    lines.append(f"# HELP {name} {_escape_help(help_text)}")
    lines.append(f"# TYPE {name} {kind}")


def _format_value(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return repr(float(value))


# ------------------------------------------------------------------------------------------------
# the --metrics option

_HOST_RE: Final = re.compile(r"(?=.{1,253}\Z)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                             r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_PORT_RE: Final = re.compile(r"[0-9]{1,5}")


@dataclass(frozen=True, slots=True)
class MetricsEndpoint:
    """Where :func:`serve_prometheus` listens."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_metrics_endpoint(value: str) -> MetricsEndpoint:
    """``HOST:PORT`` of ``--metrics``: HOST an IPv4 address, a DNS name or a bracketed IPv6 address
    (``[::1]:9108``); PORT 1..65535. ``0.0.0.0:9108`` listens on every interface. Anything else
    is a ``ValueError`` that says what is wrong."""
    usage = "expected HOST:PORT, e.g. 127.0.0.1:9108 or [::1]:9108"
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        raise ValueError(f"bad metrics address {value!r}: {usage} (no spaces)")
    host, sep, port_text = value.rpartition(":")
    if not sep or not host:
        raise ValueError(f"bad metrics address {value!r}: {usage}")
    if not _PORT_RE.fullmatch(port_text) or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"bad metrics address {value!r}: port must be a number 1..65535")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ValueError(f"bad metrics address {value!r}: bad IPv6 address {host!r}") from None
    elif ":" in host or "[" in host or "]" in host:
        raise ValueError(f"bad metrics address {value!r}: write an IPv6 address in brackets, [::1]:9108")
    elif not _HOST_RE.fullmatch(host):
        raise ValueError(f"bad metrics address {value!r}: bad host name {host!r}")
    elif all(part.isdigit() for part in host.split(".")):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"bad metrics address {value!r}: bad IPv4 address {host!r}") from None
    return MetricsEndpoint(host, int(port_text))


# ------------------------------------------------------------------------------------------------
# the HTTP endpoint

CONTENT_TYPE: Final = "text/plain; version=0.0.4; charset=utf-8"
MAX_REQUEST_BYTES: Final = 8192
"""Longest request head (request line + headers) read; longer gets 431."""

_REASONS: Final = {200: "OK", 400: "Bad Request", 404: "Not Found", 405: "Method Not Allowed",
                   408: "Request Timeout", 431: "Request Header Fields Too Large",
                   500: "Internal Server Error", 503: "Service Unavailable"}
_TOKEN_RE: Final = re.compile(r"[!#$%&'*+\-.^_`|~0-9A-Za-z]+")
_VERSION_RE: Final = re.compile(r"HTTP/1\.[0-9]")


def _response(status: int, body: bytes = b"", content_type: str = "text/plain; charset=utf-8",
              extra: tuple[str, ...] = ()) -> bytes:
    if not body and status != 200:
        body = f"{status} {_REASONS[status]}\n".encode()
    head = [f"HTTP/1.1 {status} {_REASONS[status]}", f"Content-Type: {content_type}",
            f"Content-Length: {len(body)}", "Connection: close", *extra]
    return ("\r\n".join(head) + "\r\n\r\n").encode("ascii") + body


class PrometheusServer:
    """``GET /metrics`` → :meth:`ServiceStats.render_prometheus`, one request per connection.

    Use as an async context manager: entering binds (an ``OSError`` if it cannot: the flag was
    asked for, so that is a start-up error); leaving stops listening and drops open connections.
    In between nothing raises out of it: each connection is served by its own handler that never
    lets an exception escape. Other paths get 404, other methods 405, a malformed request 400,
    a head over :data:`MAX_REQUEST_BYTES` 431, a client too slow to send its request within
    ``timeout_s`` 408; more than ``max_clients`` connections at once get 503.
    """

    def __init__(self, stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                 max_clients: int = 8) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not timeout_s > 0 or max_clients < 1:
            raise ValueError("timeout_s must be > 0 and max_clients >= 1")
        self._stats = stats
        self._host = host
        self._port = port
        self._timeout_s = timeout_s
        self._max_clients = max_clients
        self._server: asyncio.Server | None = None
        self._clients: dict[asyncio.Task[None], asyncio.StreamWriter] = {}
        self.requests = 0
        """Requests answered (any status)."""

    @property
    def port(self) -> int:
        """The bound port (the real one when 0 was asked for)."""
        if self._server is None or not self._server.sockets:
            raise RuntimeError("the metrics server is not listening")
        return int(self._server.sockets[0].getsockname()[1])

    async def __aenter__(self) -> Self:
        self._server = await asyncio.start_server(self._handle, self._host, self._port,
                                                  limit=MAX_REQUEST_BYTES)
        log.info("Prometheus metrics on http://%s/metrics", MetricsEndpoint(self._host, self.port))
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        # abort, not cancel: each handler then finishes normally on the lost connection
        for writer in self._clients.values():
            writer.transport.abort()
        if self._clients:
            await asyncio.wait(list(self._clients), timeout=self._timeout_s)
        await server.wait_closed()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is None:  # asyncio runs every client callback in a task
            raise RuntimeError("metrics handler outside a task")
        clean = False
        busy = len(self._clients) >= self._max_clients
        self._clients[task] = writer
        try:
            if busy:
                response: bytes | None = _response(503, extra=("Retry-After: 1",))
            else:
                try:
                    async with asyncio.timeout(self._timeout_s):
                        head = await self._read_head(reader)
                except TimeoutError:
                    response = _response(408)
                else:
                    response = self._respond(head) if isinstance(head, str) else head
            if response is not None:
                self.requests += 1
                writer.write(response)
                async with asyncio.timeout(self._timeout_s):
                    await writer.drain()
                    # lingering close: FIN after the response, then discard whatever the client
                    # still sends until it closes; closing with unread bytes would send a reset
                    # that can destroy the response before the client has read it
                    if writer.can_write_eof():
                        writer.write_eof()
                    while await reader.read(4096):
                        pass
            writer.close()
            clean = True
        except OSError as exc:  # includes ConnectionError and TimeoutError (a client that stops reading)
            log.debug("metrics client dropped: %r", exc)
        except Exception:
            log.exception("metrics request failed")
        finally:
            del self._clients[task]
            if not clean:
                writer.transport.abort()

    @staticmethod
    async def _read_head(reader: asyncio.StreamReader) -> str | bytes | None:
        """The request head as text, a ready error response, or ``None`` (closed, nothing to answer)."""
        try:
            raw = await reader.readuntil(b"\r\n\r\n")
        except asyncio.LimitOverrunError:
            return _response(431)
        except asyncio.IncompleteReadError as exc:
            return _response(400) if exc.partial.strip() else None
        return raw.lstrip(b"\r\n").decode("latin-1")

    def _respond(self, head: str) -> bytes:
        parts = head.split("\r\n", 1)[0].split(" ")
        if len(parts) != 3 or not _TOKEN_RE.fullmatch(parts[0]) or not _VERSION_RE.fullmatch(parts[2]) \
                or not parts[1].startswith("/"):
            return _response(400)
        method, target, _ = parts
        if method != "GET":
            return _response(405, extra=("Allow: GET",))
        if target.split("?", 1)[0] != "/metrics":
            return _response(404)
        try:
            body = self._stats.render_prometheus().encode()
        except Exception:
            log.exception("rendering the metrics failed")
            return _response(500)
        return _response(200, body, CONTENT_TYPE)


def serve_prometheus(stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                     max_clients: int = 8) -> PrometheusServer:
    """The Prometheus endpoint for ``stats`` on ``host:port`` (0 = a free port), to enter::

        async with serve_prometheus(stats, endpoint.host, endpoint.port) as metrics:
            log.info("scrape http://%s:%d/metrics", endpoint.host, metrics.port)
            ...  # run the service
    """
    return PrometheusServer(stats, host, port, timeout_s=timeout_s, max_clients=max_clients)


# ------------------------------------------------------------------------------------------------
# reading an endpoint back

_SAMPLE_RE: Final = re.compile(r"([a-zA-Z_:][a-zA-Z0-9_:]*)(?:\{(.*)\})? (\S+)")
_LABEL_RE: Final = re.compile(r'([a-zA-Z_][a-zA-Z0-9_]*)="((?:[^"\\]|\\.)*)"(?:,|$)')


def _unescape_label_value(text: str) -> str:
    return re.sub(r"\\(.)", lambda m: "\n" if m[1] == "n" else m[1], text)


class MetricsReading:
    """One scrape of a ``flightsvc`` endpoint (the text of :meth:`ServiceStats.render_prometheus`),
    parsed: counters, stage histograms, links, tracker state and CPU seconds by part.

    ``ValueError`` for a line that is not a comment or a sample.
    """

    def __init__(self, text: str) -> None:
        self.samples: list[tuple[str, dict[str, str], float]] = []
        for line in text.splitlines():
            if not line or line.startswith("#"):
                continue
            m = _SAMPLE_RE.fullmatch(line)
            if m is None:
                raise ValueError(f"not a Prometheus sample line: {line!r}")
            labels = {k: _unescape_label_value(v) for k, v in _LABEL_RE.findall(m[2] or "")}
            self.samples.append((m[1], labels, float(m[3])))

    def _values(self, name: str, label: str) -> dict[str, float]:
        return {labels[label]: v for n, labels, v in self.samples if n == name and label in labels}

    def counter(self, name: str) -> int:
        """``flightsvc_<name>_total``; ``KeyError`` when the scrape has no such counter."""
        metric = f"{_PREFIX}{name}_total"
        for n, labels, value in self.samples:
            if n == metric and not labels:
                return int(value)
        raise KeyError(f"no counter {metric} in the scrape")

    def histogram(self, stage: str) -> HistogramSnapshot:
        """A stage's histogram (per-bucket counts from the cumulative ones; no recent window)."""
        cumulative: dict[str, int] = {}
        count = sum_s = None
        for n, labels, value in self.samples:
            if labels.get("stage") != stage:
                continue
            if n == f"{_LATENCY}_bucket":
                cumulative[labels["le"]] = int(value)
            elif n == f"{_LATENCY}_count":
                count = int(value)
            elif n == f"{_LATENCY}_sum":
                sum_s = value
        if count is None or sum_s is None or set(cumulative) != set(_LE_LABELS):
            raise KeyError(f"no complete histogram for stage {stage!r} in the scrape")
        cum = [cumulative[le] for le in _LE_LABELS]
        per_bucket = tuple(c - p for c, p in zip(cum, [0, *cum[:-1]], strict=True))
        invalid = self._values(f"{_PREFIX}stage_latency_invalid_total", "stage").get(stage, 0.0)
        return HistogramSnapshot(per_bucket, count, sum_s * 1000.0, int(invalid), ())

    def links(self) -> dict[str, bool]:
        return {k: v != 0 for k, v in self._values(f"{_PREFIX}link_up", "link").items()}

    def tracker_state(self) -> TrackState | None:
        states = [k for k, v in self._values(f"{_PREFIX}tracker_state", "state").items() if v]
        return TrackState(states[0]) if len(states) == 1 else None

    def cpu_seconds(self) -> dict[str, float]:
        return self._values(f"{_PREFIX}cpu_seconds_total", "part")


async def scrape_metrics(host: str, port: int, *, timeout_s: float = 5.0) -> MetricsReading:
    """``GET http://host:port/metrics`` and parse it; ``OSError`` (``TimeoutError`` included) when
    the endpoint cannot be reached or answers with anything but 200."""
    async with asyncio.timeout(timeout_s):
        reader, writer = await asyncio.open_connection(host, port)
        try:
            writer.write(f"GET /metrics HTTP/1.1\r\nHost: {MetricsEndpoint(host, port)}\r\n"
                         "Connection: close\r\n\r\n".encode("ascii"))
            await writer.drain()
            raw = await reader.read()
        finally:
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
    head, _, body = raw.partition(b"\r\n\r\n")
    status = head.split(b"\r\n", 1)[0].split(b" ")
    if len(status) < 2 or status[1] != b"200":
        raise OSError(f"metrics endpoint {host}:{port} answered {head[:60]!r}")
    return MetricsReading(body.decode("utf-8"))
