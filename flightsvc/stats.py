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
over the most recent observations of each stage). The Prometheus side is ``prometheus_client``:
each :class:`ServiceStats` owns a fresh ``CollectorRegistry`` (:attr:`ServiceStats.registry`,
never the global one) whose collector yields the families under their fixed names;
:meth:`ServiceStats.render_prometheus` is ``generate_latest``, :func:`serve_prometheus` serves
``make_wsgi_app`` on a threaded ``wsgiref`` server, and :func:`scrape_metrics` /
:class:`MetricsReading` read an endpoint back (``flightsvc bench service`` takes the service's
stage histograms from its child process that way).

Threads: every method may be called from any thread (the perception worker observes from its own
thread while the event loop renders). Histograms and the registry take a short lock per call, so a
reader never sees a half-applied observation (the ``+Inf`` bucket always equals the count).
Collectors run on the thread that asks for the snapshot or the exposition, except that a scrape
(an HTTP thread) runs them on the event loop that entered the endpoint.

Importing this module does nothing but define things.
"""

from __future__ import annotations

import asyncio
import bisect
import concurrent.futures
import contextlib
import ipaddress
import logging
import math
import re
import socket
import threading
import time
import urllib.request
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from socketserver import TCPServer, ThreadingMixIn
from types import TracebackType
from typing import Any, Final, Self
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer

from prometheus_client import CollectorRegistry, generate_latest, make_wsgi_app
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.registry import Collector

from perception.types import TrackState

__all__ = [
    "BUCKET_BOUNDS_MS",
    "CONTENT_TYPE",
    "DEFAULT_COUNTERS",
    "DEFAULT_HOST",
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
    "events",           # the frame's event packet assembled
    "track",            # tracker update (in the perception worker)
    "voxelise",         # of which: events → voxel patches (trackers that report it)
    "act",              # result → tracking status, gimbal step, geolocation, MAVLink encode + send
    "mqtt",             # result → MQTT track message queued
    "record",           # frame, events, result → recorder queue
    "record_write",     # one frame written by the recorder thread (events, PNG, tracks)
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
    "frames_out_of_order": "Frames dropped because their time was not after the previous frame's.",
    "tracker_errors": "Tracker updates or restarts that raised (restarted on the last reliable box).",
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
_INVALID: Final = f"{_PREFIX}stage_latency_invalid_total"
_LINK_UP: Final = f"{_PREFIX}link_up"
_TRACKER_STATE: Final = f"{_PREFIX}tracker_state"
_QUEUE_DEPTH: Final = f"{_PREFIX}queue_depth"
_CPU: Final = f"{_PREFIX}cpu_seconds_total"


class ServiceStats:
    """The service's metrics: named latency stages, counters and gauges.

    Stages and counters are fixed at construction (a typo is a ``KeyError``, not a new series);
    link and queue names are free-form and appear when first set. :attr:`registry` exports them
    all to ``prometheus_client``.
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
        self._home: tuple[asyncio.AbstractEventLoop, int, float] | None = None  # while served
        self.registry = CollectorRegistry()
        """This instance's own registry (never ``prometheus_client.REGISTRY``): everything above,
        under the names of :meth:`render_prometheus`; collecting it runs the collectors first."""
        self.registry.register(_Exporter(self))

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
        """Run ``collect`` before every :meth:`snapshot` and every collection of :attr:`registry`
        (:meth:`render_prometheus`, a scrape) to refresh mirrored counters and gauges. One that
        raises is logged (with a traceback the first time) and skipped; the snapshot goes on."""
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
        self._run_collectors()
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
        """Everything in the Prometheus text exposition format 0.0.4 (``generate_latest`` of
        :attr:`registry`; metric names: docs/ARCHITECTURE.md).

        Latencies are exported in seconds (Prometheus' base unit), buckets cumulative with the
        ``+Inf`` bucket equal to ``_count``; every counter is ``flightsvc_<name>_total``.
        """
        return generate_latest(self.registry).decode("utf-8")

    # --- internals -----------------------------------------------------------------------------

    def _families(self) -> list[Metric]:
        """The metric families, after the collectors ran (what :attr:`registry` collects)."""
        self._refresh()
        snaps = [(name, hist.snapshot()) for name, hist in self._stages.items()]
        with self._lock:
            counters = dict(self._counters)
            links = dict(self._links)
            queues = dict(self._queues)
            state = self._tracker_state
            cpu = dict(self._cpu_s)
        latency = HistogramMetricFamily(_LATENCY, "Latency of each service stage in seconds.",
                                        labels=["stage"])
        invalid = CounterMetricFamily(_INVALID, "Latency observations refused (NaN, negative or infinite).",
                                      labels=["stage"])
        for name, snap in snaps:
            latency.add_metric([name], list(zip(_LE_LABELS, snap.cumulative(), strict=True)),
                               snap.sum_ms / 1000.0)
            invalid.add_metric([name], snap.invalid)
        out: list[Metric] = [latency, invalid]
        out.extend(CounterMetricFamily(f"{_PREFIX}{name}_total", self._help[name], value=value)
                   for name, value in counters.items())
        if links:
            out.append(_gauge(_LINK_UP, "1 while the link is up, 0 while it is down.", "link",
                              {n: float(up) for n, up in links.items()}))
        out.append(_gauge(_TRACKER_STATE, "1 for the tracker's current state, 0 for the others.", "state",
                          {s.value: float(s is state) for s in TrackState}))
        if queues:
            out.append(_gauge(_QUEUE_DEPTH, "Items waiting in each bounded queue.", "queue", queues))
        if cpu:
            family = CounterMetricFamily(_CPU, "CPU time used by each part of the service, seconds.",
                                         labels=["part"])
            for part, seconds in cpu.items():
                family.add_metric([part], seconds)
            out.append(family)
        return out

    def _serve_on(self, loop: asyncio.AbstractEventLoop | None, timeout_s: float = 5.0) -> None:
        """While ``loop`` is set, collections from other threads run the collectors on it."""
        self._home = None if loop is None else (loop, threading.get_ident(), timeout_s)

    def _refresh(self) -> None:
        """Run the collectors: here, or on the serving event loop when called from another thread
        (a scrape), waiting at most its timeout (a loop that gives them no turn: the last values)."""
        home = self._home
        if home is None or home[1] == threading.get_ident() or not home[0].is_running():
            self._run_collectors()
            return
        done: concurrent.futures.Future[None] = concurrent.futures.Future()

        def run() -> None:
            if done.set_running_or_notify_cancel():
                self._run_collectors()
                done.set_result(None)

        try:
            home[0].call_soon_threadsafe(run)
            done.result(home[2])
        except (RuntimeError, TimeoutError):  # the loop closed or is stuck
            done.cancel()

    def _check_counter(self, name: str) -> None:
        if name not in self._counters:
            raise KeyError(f"unknown counter {name!r}; known: {sorted(self._counters)}")

    def _run_collectors(self) -> None:
        for i, collect in enumerate(self._collectors):
            try:
                collect()
            except Exception:
                first = i not in self._collector_failed
                self._collector_failed.add(i)
                log.log(logging.WARNING if first else logging.DEBUG, "metrics collector %r failed",
                        collect, exc_info=first)


class _Exporter(Collector):
    """The one collector in :attr:`ServiceStats.registry`: custom families, so that the names stay
    what they always were (``flightsvc_<name>_total``, no ``_created`` series)."""

    def __init__(self, stats: ServiceStats) -> None:
        self._stats = stats

    def collect(self) -> Iterable[Metric]:
        return self._stats._families()


def _gauge(name: str, help_text: str, label: str, values: Mapping[str, float]) -> GaugeMetricFamily:
    family = GaugeMetricFamily(name, help_text, labels=[label])
    for key, value in values.items():
        family.add_metric([key], value)
    return family


def _round_ms(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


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
# the HTTP endpoint: prometheus_client's WSGI app on a threaded wsgiref server

CONTENT_TYPE: Final = CONTENT_TYPE_PLAIN_0_0_4
"""What a plain ``GET /metrics`` answers with (``text/plain; version=0.0.4; charset=utf-8``)."""
DEFAULT_HOST: Final = "127.0.0.1"
"""Where :func:`serve_prometheus` listens when given no host (``""``): loopback, never every interface."""


class _Handler(WSGIRequestHandler):
    """``wsgiref``'s handler with the server's socket timeout and its log at debug level."""

    def setup(self) -> None:
        if isinstance(self.server, _Server):
            self.request.settimeout(self.server.client_timeout_s)
        super().setup()

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("metrics client %s: %s", self.address_string(), format % args)


class _Server(ThreadingMixIn, WSGIServer):
    """A daemon thread per connection, at most ``max_clients`` at once (more are closed unanswered)."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], family: socket.AddressFamily, timeout_s: float,
                 max_clients: int) -> None:
        self.address_family = family
        self.client_timeout_s = timeout_s
        self._slots = threading.BoundedSemaphore(max_clients)
        super().__init__(address, _Handler)

    def server_bind(self) -> None:  # HTTPServer's, without its reverse DNS lookup of the address
        TCPServer.server_bind(self)
        self.server_name, self.server_port = str(self.server_address[0]), int(self.server_address[1])
        self.setup_environ()

    def verify_request(self, *_: Any) -> bool:
        return self._slots.acquire(blocking=False)

    def process_request_thread(self, *args: Any) -> None:
        try:
            super().process_request_thread(*args)
        finally:
            self._slots.release()

    def handle_error(self, _request: object, client_address: Any) -> None:
        # called in the handler's except block: a client that timed out or went away
        log.debug("metrics client %s dropped", client_address, exc_info=True)  # noqa: LOG014


class PrometheusServer:
    """``GET /metrics`` → :attr:`ServiceStats.registry`, answered by ``prometheus_client.make_wsgi_app``
    (any path but ``/favicon.ico``; other methods than GET/OPTIONS get 405; OpenMetrics or gzip
    when the scraper asks for them).

    Use as an async context manager: entering binds (an ``OSError`` if it cannot: the flag was
    asked for, so that is a start-up error) and serves on a daemon thread per connection; leaving
    stops listening. A client silent for ``timeout_s`` is dropped; connections past
    ``max_clients`` at once are closed unanswered.
    """

    def __init__(self, stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                 max_clients: int = 8) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if not timeout_s > 0 or max_clients < 1:
            raise ValueError("timeout_s must be > 0 and max_clients >= 1")
        self._stats = stats
        self._host = host or DEFAULT_HOST
        self._port = port
        self._timeout_s = timeout_s
        self._max_clients = max_clients
        self._server: _Server | None = None

    @property
    def port(self) -> int:
        """The bound port (the real one when 0 was asked for)."""
        return int(self._listening().server_address[1])

    @property
    def host(self) -> str:
        """The bound address (:data:`DEFAULT_HOST` when the host given was empty)."""
        return str(self._listening().server_address[0])

    def _listening(self) -> _Server:
        if self._server is None:
            raise RuntimeError("the metrics server is not listening")
        return self._server

    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        family, *_, address = (await loop.getaddrinfo(self._host, self._port, type=socket.SOCK_STREAM,
                                                      flags=socket.AI_PASSIVE))[0]
        server = _Server((str(address[0]), self._port), family, self._timeout_s, self._max_clients)
        server.set_app(make_wsgi_app(self._stats.registry))
        self._stats._serve_on(loop, self._timeout_s)
        self._server = server
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                         name=f"metrics-{self.port}", daemon=True).start()
        log.info("Prometheus metrics on http://%s/metrics", MetricsEndpoint(self._host, self.port))
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        try:
            await asyncio.to_thread(server.shutdown)  # the loop keeps running scrapes' collectors
        finally:
            server.server_close()
            self._stats._serve_on(None)


def serve_prometheus(stats: ServiceStats, host: str, port: int, *, timeout_s: float = 5.0,
                     max_clients: int = 8) -> PrometheusServer:
    """The Prometheus endpoint for ``stats`` on ``host:port`` (0 = a free port; an empty host is
    :data:`DEFAULT_HOST`, loopback), to enter::

        async with serve_prometheus(stats, endpoint.host, endpoint.port) as metrics:
            log.info("scrape http://%s:%d/metrics", endpoint.host, metrics.port)
            ...  # run the service
    """
    return PrometheusServer(stats, host, port, timeout_s=timeout_s, max_clients=max_clients)


# ------------------------------------------------------------------------------------------------
# reading an endpoint back

_LE_VALUES: Final = {float(le): i for i, le in enumerate(_LE_LABELS)}


class MetricsReading:
    """One scrape of a ``flightsvc`` endpoint (the text of :meth:`ServiceStats.render_prometheus`),
    parsed with ``prometheus_client.parser``: counters, stage histograms, links, tracker state and
    CPU seconds by part.

    ``ValueError`` for text that is not the Prometheus text format.
    """

    def __init__(self, text: str) -> None:
        self.samples: list[tuple[str, dict[str, str], float]] = [
            (s.name, s.labels, s.value) for family in text_string_to_metric_families(text)
            for s in family.samples]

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
        cumulative: dict[int, int] = {}
        count = sum_s = None
        for n, labels, value in self.samples:
            if labels.get("stage") != stage:
                continue
            if n == f"{_LATENCY}_bucket":
                i = _LE_VALUES.get(float(labels["le"]))
                if i is not None:
                    cumulative[i] = int(value)
            elif n == f"{_LATENCY}_count":
                count = int(value)
            elif n == f"{_LATENCY}_sum":
                sum_s = value
        if count is None or sum_s is None or len(cumulative) != len(_LE_LABELS):
            raise KeyError(f"no complete histogram for stage {stage!r} in the scrape")
        cum = [cumulative[i] for i in range(len(_LE_LABELS))]
        per_bucket = tuple(c - p for c, p in zip(cum, [0, *cum[:-1]], strict=True))
        invalid = self._values(_INVALID, "stage").get(stage, 0.0)
        return HistogramSnapshot(per_bucket, count, sum_s * 1000.0, int(invalid), ())

    def links(self) -> dict[str, bool]:
        return {k: v != 0 for k, v in self._values(_LINK_UP, "link").items()}

    def tracker_state(self) -> TrackState | None:
        states = [k for k, v in self._values(_TRACKER_STATE, "state").items() if v]
        return TrackState(states[0]) if len(states) == 1 else None

    def cpu_seconds(self) -> dict[str, float]:
        return self._values(_CPU, "part")


_OPENER: Final = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never via a proxy


def _fetch(url: str, timeout_s: float) -> str:
    with _OPENER.open(url, timeout=timeout_s) as response:  # HTTPError (an OSError) unless 2xx
        if response.status != 200:
            raise OSError(f"{url} answered {response.status} {response.reason}")
        body: bytes = response.read()
    return body.decode("utf-8")


async def scrape_metrics(host: str, port: int, *, timeout_s: float = 5.0) -> MetricsReading:
    """``GET http://host:port/metrics`` and parse it; ``OSError`` (``TimeoutError`` included) when
    the endpoint cannot be reached or answers with anything but 200."""
    url = f"http://{MetricsEndpoint(host, port)}/metrics"
    async with asyncio.timeout(timeout_s):
        text = await asyncio.to_thread(_fetch, url, timeout_s)
    return MetricsReading(text)
