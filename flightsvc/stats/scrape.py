"""Reading an endpoint back: :func:`scrape_metrics` fetches ``/metrics``, :class:`MetricsReading`
parses it (``flightsvc bench service`` takes the service's stage histograms this way)."""

from __future__ import annotations

import asyncio
import urllib.request
from typing import Final

from prometheus_client.parser import text_string_to_metric_families

from flightsvc.stats.endpoint import MetricsEndpoint
from flightsvc.stats.histogram import _LE_LABELS, HistogramSnapshot
from flightsvc.stats.registry import (
    _CPU,
    _INVALID,
    _LATENCY,
    _LINK_UP,
    _PREFIX,
    _QUEUE_DEPTH,
    _RUNTIME,
    _TRACKER_STATE,
)
from perception.types import TrackState

__all__ = ["MetricsReading", "scrape_metrics"]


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

    def runtime_objects(self) -> dict[str, int]:
        """``asyncio_tasks``, ``python_threads``: what the service reports alive."""
        return {k: int(v) for k, v in self._values(_RUNTIME, "kind").items()}

    def queue_depths(self) -> dict[str, int]:
        """Items (events, for ``events``) in each queue the service reports."""
        return {k: int(v) for k, v in self._values(_QUEUE_DEPTH, "queue").items()}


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
