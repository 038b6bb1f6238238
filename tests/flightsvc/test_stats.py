"""flightsvc.stats: histogram buckets and quantiles against numpy, thread safety, the health
snapshot, the Prometheus exposition (its family names pinned) parsed back, and the /metrics
endpoint over loopback."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import re
import sys
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from prometheus_client import REGISTRY, generate_latest

from flightsvc.mqtt import encode_health
from flightsvc.stats import (
    BUCKET_BOUNDS_MS,
    CONTENT_TYPE,
    DEFAULT_COUNTERS,
    DEFAULT_HOST,
    DEFAULT_STAGES,
    LatencyHistogram,
    MetricsEndpoint,
    MetricsReading,
    ServiceStats,
    bucket_quantile,
    nearest_rank_quantile,
    parse_metrics_endpoint,
    scrape_metrics,
    serve_prometheus,
)
from perception.types import TrackState

BOUNDS = np.asarray(BUCKET_BOUNDS_MS)

# ------------------------------------------------------------------------------------------------
# a small parser for the text exposition format 0.0.4 (independent of the renderer)

_NAME = r"[a-zA-Z_:][a-zA-Z0-9_:]*"
_LABEL = r'([a-zA-Z_][a-zA-Z0-9_]*)="((?:[^"\\\n]|\\[\\"n])*)"'
_SAMPLE_RE = re.compile(rf"({_NAME})(?:\{{((?:{_LABEL},?)*)\}})? (\S+)")
_HELP_RE = re.compile(rf"# HELP ({_NAME}) (.*)")
_TYPE_RE = re.compile(rf"# TYPE ({_NAME}) (counter|gauge|histogram|summary|untyped)")
_SUFFIXES = {"histogram": ("_bucket", "_sum", "_count"), "counter": ("",), "gauge": ("",)}


def _unescape(text: str) -> str:
    return re.sub(r"\\([\\\"n])", lambda m: {"\\": "\\", '"': '"', "n": "\n"}[m.group(1)], text)


@dataclass
class Family:
    type: str
    help: str
    samples: list[tuple[str, dict[str, str], float]] = field(default_factory=list)


def parse_exposition(text: str) -> dict[str, Family]:
    """Families by name; asserts the format rules the renderer must follow."""
    assert text.endswith("\n"), "the last line must end with a line feed"
    families: dict[str, Family] = {}
    helps: dict[str, str] = {}
    current: str | None = None
    seen_lines: set[tuple[str, tuple[tuple[str, str], ...]]] = set()
    for line in text.split("\n")[:-1]:
        if m := _HELP_RE.fullmatch(line):
            assert m[1] not in helps and m[1] not in families, f"second HELP or HELP after TYPE: {line}"
            helps[m[1]] = _unescape(m[2])
            continue
        if m := _TYPE_RE.fullmatch(line):
            assert m[1] not in families, f"second TYPE for {m[1]}"
            families[m[1]] = Family(m[2], helps.get(m[1], ""))
            current = m[1]
            continue
        m = _SAMPLE_RE.fullmatch(line)
        assert m is not None, f"not a sample line: {line!r}"
        name, labels_text, value = m[1], m[2] or "", m[5]
        assert current is not None, f"sample before any TYPE: {line}"
        suffixes = _SUFFIXES[families[current].type]
        assert any(name == current + s for s in suffixes), f"{name} outside its family's group ({current})"
        labels = {k: _unescape(v) for k, v in re.findall(_LABEL, labels_text)}
        key = (name, tuple(sorted(labels.items())))
        assert key not in seen_lines, f"duplicate series {key}"
        seen_lines.add(key)
        families[current].samples.append((name, labels, float(value)))
    return families


@dataclass
class Series:
    le: list[float] = field(default_factory=list)
    buckets: list[float] = field(default_factory=list)
    sum: float = math.nan
    count: float = math.nan


def _histogram_series(fam: Family) -> dict[str, Series]:
    """stage → its buckets (in exposition order), sum and count, of a histogram family."""
    out: dict[str, Series] = {}
    for name, labels, value in fam.samples:
        series = out.setdefault(labels["stage"], Series())
        if name.endswith("_bucket"):
            series.le.append(float(labels["le"]))
            series.buckets.append(value)
        elif name.endswith("_sum"):
            series.sum = value
        else:
            series.count = value
    return out


# ------------------------------------------------------------------------------------------------
# buckets and quantiles


def test_buckets_are_log_spaced_from_50_us_to_5_s() -> None:
    assert BUCKET_BOUNDS_MS[0] == 0.05
    assert BUCKET_BOUNDS_MS[-1] == 5000.0
    ratios = BOUNDS[1:] / BOUNDS[:-1]
    assert np.all(ratios > 1.2) and np.all(ratios <= 1.28)
    assert len(BUCKET_BOUNDS_MS) == 51


def _samples(rng: np.random.Generator, n: int) -> np.ndarray:
    # mostly milliseconds, a long tail past 5 s, some below the first bound, the bounds themselves
    return np.concatenate([rng.lognormal(np.log(5.0), 1.2, n), rng.uniform(0.0, 0.05, n // 50),
                           rng.uniform(5000.0, 9000.0, n // 100), BOUNDS, np.nextafter(BOUNDS, np.inf)])


def test_bucket_counts_match_numpy_le_counts() -> None:
    rng = np.random.default_rng(7)
    x = _samples(rng, 20_000)
    hist = LatencyHistogram()
    for v in x:
        hist.observe(float(v))
    snap = hist.snapshot()
    expected = [int(np.count_nonzero(x <= b)) for b in BOUNDS] + [len(x)]
    assert list(snap.cumulative()) == expected
    assert snap.count == len(x) == sum(snap.bucket_counts)
    assert snap.sum_ms == pytest.approx(float(x.sum()), rel=1e-9)
    assert snap.invalid == 0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_quantile_estimates_fall_in_the_bucket_of_numpy_quantile(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.lognormal(np.log(rng.uniform(0.5, 50.0)), rng.uniform(0.3, 1.5), 5000)
    x = x[x < BOUNDS[-1]]
    hist = LatencyHistogram(window=len(x))
    for v in x:
        hist.observe(float(v))
    for q in (0.0, 0.01, 0.1, 0.5, 0.9, 0.99, 0.999, 1.0):
        exact = float(np.quantile(x, q, method="inverted_cdf"))
        est = hist.quantile(q)
        assert est is not None
        i = int(np.searchsorted(BOUNDS, exact, side="left"))
        lower = BOUNDS[i - 1] if i else 0.0
        assert lower <= est <= BOUNDS[i], (q, exact, est)
        assert abs(est - exact) <= 0.28 * exact
        # the window holds everything here, so the recent quantile is numpy's exactly
        assert hist.recent_quantile(q) == exact


def test_quantile_past_the_top_bound_is_the_top_bound_and_the_window_is_exact() -> None:
    hist = LatencyHistogram()
    for v in (6000.0, 7000.0, 8000.0):
        hist.observe(v)
    assert hist.quantile(0.5) == 5000.0
    assert hist.recent_quantile(0.5) == 7000.0


def test_window_keeps_the_most_recent_observations() -> None:
    rng = np.random.default_rng(11)
    x = rng.exponential(3.0, 2500)
    hist = LatencyHistogram(window=300)
    for v in x:
        hist.observe(float(v))
    snap = hist.snapshot()
    assert snap.recent_ms == tuple(sorted(x[-300:].tolist()))
    for q in (0.5, 0.99):
        assert snap.recent_quantile(q) == float(np.quantile(x[-300:], q, method="inverted_cdf"))
    assert snap.count == 2500


def test_empty_and_bad_quantile_arguments() -> None:
    hist = LatencyHistogram()
    assert hist.quantile(0.5) is None and hist.recent_quantile(0.99) is None
    for q in (-0.1, 1.5, math.nan):
        with pytest.raises(ValueError, match="quantile"):
            hist.quantile(q)
    with pytest.raises(ValueError, match="bucket counts"):
        bucket_quantile([1, 2, 3], 0.5)
    with pytest.raises(ValueError, match="window"):
        LatencyHistogram(window=0)
    assert nearest_rank_quantile([], 0.5) is None


def test_invalid_observations_are_counted_never_raised() -> None:
    hist = LatencyHistogram()
    bad: list[object] = [math.nan, -1.0, -1e-9, math.inf, -math.inf, None, "fast", np.float32("nan")]
    for v in bad:
        hist.observe(v)  # type: ignore[arg-type]
    hist.observe(0.0)
    hist.observe(-0.0)
    hist.observe(np.float32(2.5))  # type: ignore[arg-type]
    snap = hist.snapshot()
    assert snap.invalid == len(bad)
    assert snap.count == 3 and snap.bucket_counts[0] == 2
    assert all(type(v) is float for v in snap.recent_ms)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.floats(0.0, 6000.0), max_size=80),
       st.integers(1, 20))
@example([8.988465674311579e307, 8.98846567431158e307], 1)  # a sum past the largest float
def test_histogram_invariants_hold_for_any_input(values: list[float], window: int) -> None:
    hist = LatencyHistogram(window=window)
    for v in values:
        hist.observe(v)
    snap = hist.snapshot()
    valid = [v for v in values if 0.0 <= v < math.inf]
    assert snap.count == len(valid) == sum(snap.bucket_counts)
    assert snap.invalid == len(values) - len(valid)
    assert snap.cumulative()[-1] == snap.count
    # The running sum saturates at +inf once it passes the largest float (fsum raises there).
    total = math.fsum(valid) if math.isfinite(sum(valid)) else math.inf
    assert snap.sum_ms == pytest.approx(total, rel=1e-9, abs=1e-9)
    recent = valid[-window:]
    assert snap.recent_ms == tuple(sorted(recent))
    for q in (0.0, 0.5, 0.99, 1.0):
        got = snap.recent_quantile(q)
        assert got == (float(np.quantile(recent, q, method="inverted_cdf")) if recent else None)
        est = snap.quantile(q)
        assert (est is None) == (not valid)
        if est is not None:
            assert 0.0 <= est <= BUCKET_BOUNDS_MS[-1]


def test_one_writer_thread_and_concurrent_readers_see_consistent_state() -> None:
    stats = ServiceStats(window=64)
    hist = stats.stage("track")
    n = 60_000
    rng = np.random.default_rng(5)
    values = rng.lognormal(0.0, 1.5, n).tolist()
    errors: list[BaseException] = []

    def writer() -> None:
        try:
            for v in values:
                hist.observe(v)
                stats.inc("frames")
        except BaseException as exc:
            errors.append(exc)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        thread = threading.Thread(target=writer, name="perception")
        thread.start()
        last = 0
        renders = 0
        while thread.is_alive():
            snap = hist.snapshot()
            assert sum(snap.bucket_counts) == snap.count == snap.cumulative()[-1]
            assert len(snap.recent_ms) == min(snap.count, 64)
            assert snap.count >= last
            last = snap.count
            if renders < 20:
                renders += 1
                fam = parse_exposition(stats.render_prometheus())["flightsvc_stage_latency_seconds"]
                series = _histogram_series(fam)["track"]
                assert series.buckets[-1] == series.count
        thread.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors
    assert hist.count == n and stats.counter("frames") == n


# ------------------------------------------------------------------------------------------------
# the registry and the health snapshot


def test_registry_refuses_unknown_names_and_bad_values() -> None:
    stats = ServiceStats()
    with pytest.raises(KeyError, match="unknown stage"):
        stats.observe("trak", 1.0)
    with pytest.raises(KeyError, match="unknown counter"):
        stats.inc("frame")
    with pytest.raises(ValueError, match="cannot go down"):
        stats.inc("frames", -1)
    with pytest.raises(ValueError, match="negative"):
        stats.set_counter("frames", -5)
    with pytest.raises(ValueError, match="lower_snake_case"):
        ServiceStats(counters={"Frames": "x"})
    with pytest.raises(ValueError, match="lower_snake_case"):
        ServiceStats(counters={"frames_total": "x"})
    with pytest.raises(ValueError, match="unique"):
        ServiceStats(stages=("a", "a"))


def test_snapshot_is_small_strict_json_and_fits_the_health_message() -> None:
    stats = ServiceStats()
    for v in (1.0, 2.0, 3.0, 4.0, 100.0):
        stats.observe("ack", v)
    stats.observe("ack", math.nan)
    stats.inc("frames", 3)
    stats.set_counter("mavlink_decoded", 42)
    stats.set_link("mavlink", True)
    stats.set_link("mqtt", False)
    stats.set_tracker_state(TrackState.COASTING)
    stats.set_queue_depth("recorder", 2)
    raw = stats.snapshot()
    text = json.dumps(raw, allow_nan=False)
    assert len(text) < 2000
    snap: dict[str, Any] = json.loads(text)
    assert snap == raw
    assert snap["latency_ms"]["ack"] == {"count": 5, "invalid": 1, "p50_ms": 3.0, "p99_ms": 100.0}
    assert snap["latency_ms"]["track"] == {"count": 0, "invalid": 0, "p50_ms": None, "p99_ms": None}
    assert set(snap["latency_ms"]) == set(DEFAULT_STAGES)
    assert snap["counters"]["frames"] == 3 and snap["counters"]["mavlink_decoded"] == 42
    assert set(snap["counters"]) == set(DEFAULT_COUNTERS)
    assert snap["links"] == {"mavlink": True, "mqtt": False}
    assert snap["tracker_state"] == "coasting"
    assert snap["queues"] == {"recorder": 2}
    payload = json.loads(encode_health(raw, t_us=1))
    assert payload["latency_ms"]["ack"]["p99_ms"] == 100.0


def test_timed_records_the_body_and_skips_a_failing_one() -> None:
    stats = ServiceStats()
    with stats.timed("track"):
        sum(range(1000))
    with pytest.raises(RuntimeError), stats.timed("track"):
        raise RuntimeError("tracker blew up")
    hist = stats.stage("track")
    assert hist.count == 1
    p50 = hist.recent_quantile(0.5)
    assert p50 is not None and 0.0 < p50 < 1000.0


def test_collectors_refresh_before_each_read_and_a_failing_one_is_skipped(
        caplog: pytest.LogCaptureFixture) -> None:
    stats = ServiceStats()
    source = {"decoded": 0}
    calls = []

    def broken() -> None:
        calls.append(1)
        raise ZeroDivisionError

    stats.add_collector(broken)
    stats.add_collector(lambda: stats.set_counter("mavlink_decoded", source["decoded"]))
    source["decoded"] = 7
    counters: Any = stats.snapshot()["counters"]
    assert counters["mavlink_decoded"] == 7
    source["decoded"] = 9
    assert "flightsvc_mavlink_decoded_total 9.0\n" in stats.render_prometheus()
    assert len(calls) == 2
    warnings = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and warnings[0].exc_info is not None


# ------------------------------------------------------------------------------------------------
# the exposition


def test_exposition_parses_back_with_cumulative_buckets_and_inf_equal_to_count() -> None:
    stats = ServiceStats()
    rng = np.random.default_rng(3)
    x = _samples(rng, 3000)
    for v in x:
        stats.observe("frame_to_status", float(v))
    stats.observe("frame_to_status", -3.0)
    stats.inc("commands", 4)
    stats.set_link('weird "link"\\ \nname', True)
    stats.set_link("mqtt", False)
    stats.set_queue_depth("events", 12)
    stats.set_tracker_state(TrackState.TRACKING)
    fams = parse_exposition(stats.render_prometheus())

    assert all(name.startswith("flightsvc_") for name in fams)
    assert all(f.help for f in fams.values())
    lat = fams["flightsvc_stage_latency_seconds"]
    assert lat.type == "histogram"
    series = _histogram_series(lat)
    assert set(series) == set(DEFAULT_STAGES)
    for stage, s in series.items():
        assert s.le[-1] == math.inf and s.le == sorted(s.le)
        assert np.allclose(np.asarray(s.le[:-1]) * 1000.0, BOUNDS, rtol=1e-12)
        assert all(a <= b for a, b in itertools.pairwise(s.buckets))
        assert s.buckets[-1] == s.count, stage
    s = series["frame_to_status"]
    assert s.count == len(x)
    assert s.sum == pytest.approx(float(x.sum()) / 1000.0, rel=1e-9)
    expected = [float(np.count_nonzero(x <= b)) for b in BOUNDS] + [float(len(x))]
    assert s.buckets == expected

    inv = {labels["stage"]: v for _, labels, v in fams["flightsvc_stage_latency_invalid_total"].samples}
    assert inv["frame_to_status"] == 1 and inv["track"] == 0
    assert fams["flightsvc_commands_total"].type == "counter"
    assert fams["flightsvc_commands_total"].samples == [("flightsvc_commands_total", {}, 4.0)]
    for name in DEFAULT_COUNTERS:
        assert f"flightsvc_{name}_total" in fams
    links = {labels["link"]: v for _, labels, v in fams["flightsvc_link_up"].samples}
    assert links == {'weird "link"\\ \nname': 1.0, "mqtt": 0.0}
    states = {labels["state"]: v for _, labels, v in fams["flightsvc_tracker_state"].samples}
    assert states == {s.value: float(s is TrackState.TRACKING) for s in TrackState}
    assert fams["flightsvc_queue_depth"].samples == [("flightsvc_queue_depth", {"queue": "events"}, 12.0)]


def test_help_text_and_stage_labels_are_escaped() -> None:
    stats = ServiceStats(stages=('a"b', "c\\d\ne"), counters={"x": "line one\nback\\slash"})
    text = stats.render_prometheus()
    assert "# HELP flightsvc_x_total line one\\nback\\\\slash\n" in text
    fams = parse_exposition(text)
    assert fams["flightsvc_x_total"].help == "line one\nback\\slash"
    assert set(_histogram_series(fams["flightsvc_stage_latency_seconds"])) == {'a"b', "c\\d\ne"}


# The /metrics families as they were before the move to prometheus_client (captured from a
# populated ServiceStats): name → (TYPE, label names per sample name). Dashboards and alerts use
# these names; a change here is a breaking change, not a refactor.
PINNED_FAMILIES: dict[str, tuple[str, dict[str, set[str]]]] = {
    "flightsvc_stage_latency_seconds": ("histogram", {
        "flightsvc_stage_latency_seconds_bucket": {"stage", "le"},
        "flightsvc_stage_latency_seconds_sum": {"stage"},
        "flightsvc_stage_latency_seconds_count": {"stage"}}),
    "flightsvc_stage_latency_invalid_total": ("counter", {
        "flightsvc_stage_latency_invalid_total": {"stage"}}),
    **{f"flightsvc_{name}_total": ("counter", {f"flightsvc_{name}_total": set()}) for name in (
        "frames", "frames_received", "frames_dropped", "frame_errors", "frames_out_of_order",
        "source_failures",
        "tracker_errors", "event_packets",
        "events",
        "event_packets_dropped", "events_dropped", "events_received", "mavlink_decoded", "mavlink_bad_crc",
        "mavlink_garbage_bytes", "mavlink_unsigned_refused", "mavlink_reconnects",
        "mavlink_link_down_dropped", "mqtt_published", "mqtt_dropped",
        "mqtt_reconnects", "commands", "recorder_dropped", "video_encoded", "video_dropped",
        "video_errors")},
    "flightsvc_link_up": ("gauge", {"flightsvc_link_up": {"link"}}),
    "flightsvc_tracker_state": ("gauge", {"flightsvc_tracker_state": {"state"}}),
    "flightsvc_queue_depth": ("gauge", {"flightsvc_queue_depth": {"queue"}}),
    "flightsvc_runtime_objects": ("gauge", {"flightsvc_runtime_objects": {"kind"}}),
    "flightsvc_cpu_seconds_total": ("counter", {"flightsvc_cpu_seconds_total": {"part"}}),
}


def _populated_stats() -> ServiceStats:
    stats = ServiceStats()
    for stage in DEFAULT_STAGES:
        stats.observe(stage, 2.0)
    for name in DEFAULT_COUNTERS:
        stats.inc(name)
    stats.set_link("mavlink", True)
    stats.set_queue_depth("recorder", 1)
    stats.set_runtime_objects("asyncio_tasks", 9)
    stats.set_tracker_state(TrackState.TRACKING)
    stats.set_cpu_seconds("process", 1.25)
    return stats


def test_metric_family_names_types_and_labels_are_pinned() -> None:
    fams = parse_exposition(_populated_stats().render_prometheus())
    assert len(PINNED_FAMILIES) == 33  # the 23 of session 6 + tracker_errors, frames_out_of_order (s7)
    # + video_encoded, video_dropped, video_errors (the served stream)
    # + mavlink_reconnects, mavlink_link_down_dropped, source_failures (s9: loss and return)
    # + events_received (s11: the event queue's books under a flood), runtime_objects (s11: soak)
    got = {name: (fam.type, {n: set(labels) for n, labels, _ in fam.samples}) for name, fam in fams.items()}
    assert got == PINNED_FAMILIES
    # no extra series from prometheus_client's own metric objects (``_created``, process or GC collectors)
    assert not any(name.endswith("_created") for name in fams)


def test_families_that_only_appear_once_set() -> None:
    fams = parse_exposition(ServiceStats().render_prometheus())
    assert set(PINNED_FAMILIES) - set(fams) == {"flightsvc_link_up", "flightsvc_queue_depth",
                                                "flightsvc_cpu_seconds_total",
                                                "flightsvc_runtime_objects"}


def test_each_service_has_its_own_registry_and_the_global_one_stays_empty() -> None:
    a, b = ServiceStats(), ServiceStats()
    assert a.registry is not b.registry and a.registry is not REGISTRY
    a.inc("commands", 2)
    assert "flightsvc_commands_total 2.0\n" in a.render_prometheus()
    assert "flightsvc_commands_total 0.0\n" in b.render_prometheus()
    assert generate_latest(a.registry).decode() == a.render_prometheus()
    assert b"flightsvc_" not in generate_latest(REGISTRY)


def test_a_reading_parses_the_exposition_back() -> None:
    stats = _populated_stats()
    rng = np.random.default_rng(9)
    x = _samples(rng, 500)
    for v in x:
        stats.observe("track", float(v))
    stats.observe("track", math.inf)
    stats.set_counter("mavlink_decoded", 1234)
    stats.set_link("mqtt", False)
    reading = MetricsReading(stats.render_prometheus())
    hist, snap = reading.histogram("track"), stats.stage("track").snapshot()
    assert hist.bucket_counts == snap.bucket_counts and hist.count == snap.count == len(x) + 1
    assert hist.sum_ms == pytest.approx(snap.sum_ms, rel=1e-12)
    assert hist.invalid == 1
    assert hist.quantile(0.99) == snap.quantile(0.99)
    assert reading.counter("mavlink_decoded") == 1234 and reading.counter("frames") == 1
    assert reading.links() == {"mavlink": True, "mqtt": False}
    assert reading.tracker_state() is TrackState.TRACKING
    assert reading.cpu_seconds() == {"process": 1.25}
    with pytest.raises(KeyError, match="no counter"):
        reading.counter("nope")
    with pytest.raises(KeyError, match="no complete histogram"):
        reading.histogram("nope")
    with pytest.raises(ValueError):  # noqa: PT011 - the parser's own message
        MetricsReading("this is not an exposition\n")


# ------------------------------------------------------------------------------------------------
# --metrics HOST:PORT


@pytest.mark.parametrize(("text", "host", "port"), [
    ("127.0.0.1:9108", "127.0.0.1", 9108),
    ("0.0.0.0:65535", "0.0.0.0", 65535),
    ("localhost:1", "localhost", 1),
    ("drone-7.local:9108", "drone-7.local", 9108),
    ("[::1]:9108", "::1", 9108),
    ("[::]:80", "::", 80),
])
def test_parse_metrics_endpoint(text: str, host: str, port: int) -> None:
    ep = parse_metrics_endpoint(text)
    assert ep == MetricsEndpoint(host, port)
    assert str(ep) == text


@pytest.mark.parametrize("text", [
    "", "9108", ":9108", "127.0.0.1", "127.0.0.1:", "127.0.0.1:0", "127.0.0.1:65536", "127.0.0.1:x",
    "127.0.0.1:+80", "127.0.0.1:٩١", " 127.0.0.1:80", "127.0.0.1 :80", "::1:9108", "[::1:9108",
    "[nothex]:9108", "[127.0.0.1]:80", "999.1.1.1:80", "bad_host:80", "-host:80", "http://h:80",
])
def test_parse_metrics_endpoint_refuses_bad_values(text: str) -> None:
    with pytest.raises(ValueError, match="bad metrics address"):
        parse_metrics_endpoint(text)




# ------------------------------------------------------------------------------------------------
# the HTTP endpoint over loopback (prometheus_client's WSGI app on a wsgiref server)

TEST_TIMEOUT_S = 10.0


def _run(fn: Callable[[], Awaitable[None]]) -> None:
    async def bounded() -> None:
        async with asyncio.timeout(TEST_TIMEOUT_S):
            await fn()

    asyncio.run(bounded())


@dataclass
class Reply:
    status: int
    headers: dict[str, str]
    body: bytes


async def _exchange(port: int, request: bytes) -> bytes:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(request)
        await writer.drain()
        return await reader.read()  # the server closes after one response
    finally:
        writer.close()
        await writer.wait_closed()


def _parse_reply(raw: bytes) -> Reply:
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("ascii").split("\r\n")
    version, status, _ = lines[0].split(" ", 2)
    assert version in ("HTTP/1.0", "HTTP/1.1")
    headers = {k.lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:])}
    if "content-length" in headers:
        assert int(headers["content-length"]) == len(body)
    return Reply(int(status), headers, body)


def _busy_stats() -> ServiceStats:
    stats = ServiceStats()
    for v in (0.2, 1.0, 7.5, 40.0):
        stats.observe("ack", v)
    stats.set_link("mavlink", True)
    return stats


def test_get_metrics_over_loopback() -> None:
    async def main() -> None:
        stats = _busy_stats()
        async with serve_prometheus(stats, "127.0.0.1", 0) as server:
            assert server.port > 0 and server.host == "127.0.0.1"
            reply = _parse_reply(await _exchange(server.port, b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n"))
            assert reply.status == 200
            assert reply.headers["content-type"] == CONTENT_TYPE == "text/plain; version=0.0.4; charset=utf-8"
            fams = parse_exposition(reply.body.decode("utf-8"))
            assert _histogram_series(fams["flightsvc_stage_latency_seconds"])["ack"].count == 4
            stats.observe("ack", 1.0)
            again = _parse_reply(await _exchange(server.port, b"GET /metrics?x=1 HTTP/1.0\r\n\r\n"))
            assert again.status == 200
            assert b'flightsvc_stage_latency_seconds_count{stage="ack"} 5.0\n' in again.body
            reading = await scrape_metrics("127.0.0.1", server.port)
            assert reading.histogram("ack").count == 5 and reading.links() == {"mavlink": True}

    _run(main)


def test_the_endpoint_binds_loopback_when_given_no_host() -> None:
    async def main() -> None:
        async with serve_prometheus(_busy_stats(), "", 0) as server:
            assert server.host == DEFAULT_HOST == "127.0.0.1"
            assert (await scrape_metrics("127.0.0.1", server.port)).histogram("ack").count == 4

    _run(main)


def test_a_scrape_runs_the_collectors_on_the_event_loop_thread() -> None:
    async def main() -> None:
        stats = _busy_stats()
        threads: list[int] = []
        stats.add_collector(lambda: threads.append(threading.get_ident()))
        stats.add_collector(lambda: stats.set_counter("commands", len(threads)))
        async with serve_prometheus(stats, "127.0.0.1", 0) as server:
            first = await scrape_metrics("127.0.0.1", server.port)
            second = await scrape_metrics("127.0.0.1", server.port)
        assert threads == [threading.get_ident()] * 2
        assert (first.counter("commands"), second.counter("commands")) == (1, 2)
        # once the endpoint is gone the caller's thread runs them again
        await asyncio.to_thread(stats.render_prometheus)
        assert len(threads) == 3 and threads[-1] != threading.get_ident()

    _run(main)


@pytest.mark.parametrize(("request_bytes", "status"), [
    (b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\n\r\n", 405),
    (b"HEAD /metrics HTTP/1.1\r\n\r\n", 405),
    (b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03garbage\r\n\r\n", None),
    (b"GET\r\n\r\n", None),
    (b"GET /metrics HTTP/2.0\r\n\r\n", None),
    (b"GET /metrics HTTP/1.1\r\nX: " + b"a" * 70_000 + b"\r\n\r\n", None),
])
def test_bad_requests_get_no_metrics_and_the_server_stays_up(request_bytes: bytes,
                                                             status: int | None) -> None:
    async def main() -> None:
        async with serve_prometheus(_busy_stats(), "127.0.0.1", 0) as server:
            try:
                raw = await _exchange(server.port, request_bytes)
            except ConnectionResetError:  # refused with unread bytes still in flight
                raw = b""
            assert b"flightsvc_" not in raw
            if status is not None:
                reply = _parse_reply(raw)
                assert reply.status == status and "GET" in reply.headers["allow"]
            ok = _parse_reply(await _exchange(server.port, b"GET /metrics HTTP/1.1\r\n\r\n"))
            assert ok.status == 200 and b"flightsvc_link_up" in ok.body

    _run(main)


def test_silent_and_slow_clients_time_out_without_blocking_others() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        async with serve_prometheus(_busy_stats(), "127.0.0.1", 0, timeout_s=0.3) as server:
            silent_r, silent_w = await asyncio.open_connection("127.0.0.1", server.port)
            slow_r, slow_w = await asyncio.open_connection("127.0.0.1", server.port)
            slow_w.write(b"GET /metr")
            await slow_w.drain()
            t0 = loop.time()
            # both are still connected while another client is served
            ok = _parse_reply(await _exchange(server.port, b"GET /metrics HTTP/1.1\r\n\r\n"))
            assert ok.status == 200
            for reader, writer in ((silent_r, silent_w), (slow_r, slow_w)):
                assert await reader.read() == b""  # dropped without an answer
                writer.close()
                await writer.wait_closed()
            assert 0.2 < loop.time() - t0 < 3.0
            assert _parse_reply(await _exchange(server.port, b"GET /metrics HTTP/1.1\r\n\r\n")).status == 200

    _run(main)


def test_too_many_clients_are_closed_and_leaving_stops_listening() -> None:
    async def main() -> None:
        async with serve_prometheus(_busy_stats(), "127.0.0.1", 0, timeout_s=5.0, max_clients=1) as server:
            port = server.port
            _, idle_w = await asyncio.open_connection("127.0.0.1", port)
            await asyncio.sleep(0.3)  # let the server take the first connection
            extra_r, extra_w = await asyncio.open_connection("127.0.0.1", port)
            assert await extra_r.read() == b""  # closed unanswered while the slot is taken
            extra_w.close()
            idle_w.close()  # frees the slot
            await idle_w.wait_closed()
            await asyncio.sleep(0.3)
            ok = _parse_reply(await _exchange(port, b"GET /metrics HTTP/1.1\r\n\r\n"))
            assert ok.status == 200
        with pytest.raises(ConnectionRefusedError):
            await asyncio.open_connection("127.0.0.1", port)
        with pytest.raises(OSError):  # noqa: PT011 - whatever the connection error
            await scrape_metrics("127.0.0.1", port, timeout_s=2.0)

    _run(main)


def test_bind_failure_is_an_oserror_at_start() -> None:
    async def main() -> None:
        async with serve_prometheus(ServiceStats(), "127.0.0.1", 0) as first:
            with pytest.raises(OSError, match=r"(?i)in use"):
                async with serve_prometheus(ServiceStats(), "127.0.0.1", first.port):
                    pass
        with pytest.raises(RuntimeError, match="not listening"):
            _ = first.port

    _run(main)
