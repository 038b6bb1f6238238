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

Modules: :mod:`~flightsvc.stats.histogram` (buckets, quantiles, :class:`LatencyHistogram`),
:mod:`~flightsvc.stats.registry` (:class:`ServiceStats` and its Prometheus families),
:mod:`~flightsvc.stats.endpoint` (the ``--metrics`` option), :mod:`~flightsvc.stats.server` (the
HTTP endpoint) and :mod:`~flightsvc.stats.scrape` (reading one back); import the names from here.

Importing this package does nothing but define things.
"""

from flightsvc.stats.endpoint import MetricsEndpoint, parse_metrics_endpoint
from flightsvc.stats.histogram import (
    BUCKET_BOUNDS_MS,
    DEFAULT_WINDOW,
    HistogramSnapshot,
    LatencyHistogram,
    bucket_quantile,
    nearest_rank_quantile,
)
from flightsvc.stats.registry import DEFAULT_COUNTERS, DEFAULT_STAGES, ServiceStats
from flightsvc.stats.scrape import MetricsReading, scrape_metrics
from flightsvc.stats.server import CONTENT_TYPE, DEFAULT_HOST, PrometheusServer, serve_prometheus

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
