"""The service's metrics: :class:`ServiceStats` (stages, counters, gauges, CPU time, collectors),
its health snapshot and the Prometheus metric families of its own ``CollectorRegistry``."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Final

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector

from flightsvc.stats.histogram import _LE_LABELS, DEFAULT_WINDOW, LatencyHistogram
from perception.types import TrackState

__all__ = ["DEFAULT_COUNTERS", "DEFAULT_STAGES", "ServiceStats"]

log = logging.getLogger("flightsvc.stats")  # the package's logger, as before the split into modules


DEFAULT_STAGES: Final[tuple[str, ...]] = (
    "capture",          # frame (and events) taken from the source
    "events",           # the frame's event packet assembled
    "track",            # tracker update (in the perception worker)
    "voxelise",         # of which: events → voxel patches (trackers that report it)
    "enhance",          # of which: search-region enhancement (trackers with enhance.method on)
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
    "source_failures": "Times a live frame source failed or stalled and was restarted.",
    "tracker_errors": "Tracker updates or restarts that raised (restarted on the last reliable box).",
    "event_packets": "Event packets taken from the event source.",
    "events": "Events handed to the tracker.",
    "event_packets_dropped": "Event packets dropped by the bounded event queue.",
    "events_dropped": "Events in the dropped event packets.",
    "events_received": "Events the event source delivered (handed to the tracker, dropped or "
                       "still queued).",
    "mavlink_decoded": "MAVLink messages decoded.",
    "mavlink_bad_crc": "MAVLink frames with a bad checksum, length or header.",
    "mavlink_garbage_bytes": "Bytes skipped while looking for a MAVLink frame.",
    "mavlink_unsigned_refused": "Unsigned MAVLink frames refused while signing is on.",
    "mavlink_reconnects": "MAVLink links (TCP, serial) reopened after they were lost.",
    "mavlink_link_down_dropped": "MAVLink messages not sent because the link was down.",
    "mqtt_published": "MQTT messages handed to the broker connection.",
    "mqtt_dropped": "Outgoing MQTT messages discarded (queue full or lost in flight).",
    "mqtt_reconnects": "MQTT connections re-established after the first.",
    "commands": "Tracking commands handled (MAVLink and MQTT).",
    "recorder_dropped": "Items the recorder dropped because its queue was full.",
    "video_encoded": "Pictures of the served video stream encoded and sent.",
    "video_dropped": "Frames the video encoder skipped because it was behind (latest wins).",
    "video_errors": "Served video frames whose composing, encoding or sending raised.",
}

_PREFIX: Final = "flightsvc_"
_COUNTER_NAME_RE: Final = re.compile(r"[a-z][a-z0-9_]*")
_LATENCY: Final = f"{_PREFIX}stage_latency_seconds"
_INVALID: Final = f"{_PREFIX}stage_latency_invalid_total"
_LINK_UP: Final = f"{_PREFIX}link_up"
_TRACKER_STATE: Final = f"{_PREFIX}tracker_state"
_QUEUE_DEPTH: Final = f"{_PREFIX}queue_depth"
_RUNTIME: Final = f"{_PREFIX}runtime_objects"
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
        self._runtime: dict[str, int] = {}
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

    def set_runtime_objects(self, kind: str, count: int) -> None:
        """Live objects of the process that a leak would grow, e.g. ``("asyncio_tasks", 14)``."""
        with self._lock:
            self._runtime[kind] = int(count)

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
            runtime = dict(self._runtime)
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
        if runtime:
            out.append(_gauge(_RUNTIME, "Live asyncio tasks and Python threads of the service (a leak "
                              "shows as growth).", "kind", runtime))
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
