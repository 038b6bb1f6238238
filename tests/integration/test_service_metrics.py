"""The service's metrics: per-stage latencies, counters and gauges in the health message and on a
Prometheus endpoint scraped over HTTP while the service flies against the mock autopilot."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
from typing import Any

import pytest
from prometheus_client import REGISTRY

from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.stats import (
    DEFAULT_COUNTERS,
    DEFAULT_STAGES,
    MetricsEndpoint,
    MetricsReading,
    scrape_metrics,
)
from perception.types import TrackState
from sim.mock_autopilot import Flavour, MockAutopilot, MockAutopilotRunner

CAMERA = (1, 100)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _flight() -> dict[str, Any]:
    spec = closed_loop_spec(width=160, height=120)
    mock = MockAutopilot(closed_loop_mock_config(spec, Flavour.ARDUPILOT))
    port = _free_port(socket.SOCK_DGRAM)
    metrics_port = _free_port(socket.SOCK_STREAM)
    source = SyntheticSource(spec=spec, events=True)
    app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}", tracker="csrt",
                                        health_interval_s=0.2),
                        source, metrics=MetricsEndpoint("127.0.0.1", metrics_port))
    out: dict[str, Any] = {}
    async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{port}") as runner:
        flight = asyncio.create_task(app.run(duration_s=30.0))
        try:
            assert mock.gcs is not None
            gcs = mock.gcs
            await runner.wait_until(lambda: app.metrics_port is not None and bool(app.records)
                                    and source.annotation(app.records[-1].t_us) is not None
                                    and (cam := gcs.cameras.get(CAMERA)) is not None
                                    and cam.discovered, 15.0)
            assert app.metrics_port == metrics_port
            out["before"] = await scrape_metrics("127.0.0.1", metrics_port)
            truth = source.annotation(app.records[-1].t_us)
            assert truth is not None
            x, y, w, h = truth.as_tuple()
            W, H = spec.width_px, spec.height_px
            handle = gcs.track_rectangle(CAMERA, x / W, y / H, (x + w) / W, (y + h) / H)
            await runner.wait_command(handle, timeout_s=5.0)
            out["ack_result"] = handle.result
            n = len(app.records)
            await runner.wait_until(lambda: len(app.records) >= n + 15, 15.0)
            await asyncio.sleep(0.5)  # a few status messages and setpoints after the last frame
            out["after"] = await scrape_metrics("127.0.0.1", metrics_port)
            out["health"] = json.loads(json.dumps(app.health(), allow_nan=False))
            out["last_health"] = app.last_health
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
    out["port_after"] = app.metrics_port
    out["own_registry"] = app.stats.registry is not REGISTRY
    return out


def test_metrics_endpoint_histograms_and_counters_during_a_tracked_flight() -> None:
    out = asyncio.run(_flight())
    assert out["ack_result"] == 0
    before: MetricsReading = out["before"]
    after: MetricsReading = out["after"]
    # before the command: frames, events and discovery ACKs, but no tracker update yet
    assert before.histogram("track").count == 0
    assert before.histogram("ack").count >= 1  # REQUEST_MESSAGE(CAMERA_INFORMATION)
    assert before.counter("commands") == 0
    track = after.histogram("track")
    assert track.count >= 15 and track.sum_ms > 0
    ack = after.histogram("ack")
    assert ack.count >= before.histogram("ack").count + 2  # TRACK_RECTANGLE, SET_MESSAGE_INTERVAL
    unused = {"voxelise", "enhance", "mqtt", "record", "record_write"}  # CSRT, no broker, no recording
    for stage in DEFAULT_STAGES:
        h = after.histogram(stage)
        assert h.count == sum(h.bucket_counts) and h.invalid == 0, stage
        assert (h.count == 0) if stage in unused else (h.count >= 1), stage
        assert h.count >= before.histogram(stage).count, stage
        window = h.since(before.histogram(stage))
        assert window.count == h.count - before.histogram(stage).count
    frames = after.counter("frames")
    received = after.counter("frames_received")
    # every frame taken was received; every frame arrived through the slot, so each one was timed
    assert 0 < frames <= received
    assert after.histogram("capture").count == frames
    assert after.histogram("events").count == frames
    assert after.counter("event_packets") >= frames - 1  # the first frame carries no packet
    assert after.counter("events") > 0
    # the event queue's books: every event received was handed on, dropped or is still queued
    # (or held back for the next frame, those at or after the last frame's time)
    held = (after.counter("events_received") - after.counter("events") - after.counter("events_dropped")
            - after.queue_depths()["events"])
    assert held >= 0 and after.counter("events_dropped") == 0
    runtime = after.runtime_objects()
    assert set(runtime) == {"asyncio_tasks", "python_threads"}
    assert runtime["asyncio_tasks"] >= 3 and runtime["python_threads"] >= 1  # the loop's, the worker
    assert after.histogram("track").count <= frames
    assert after.counter("commands") == 1
    assert after.counter("frame_errors") == 0
    assert after.counter("mavlink_decoded") > before.counter("mavlink_decoded") > 0
    assert after.links() == {"mavlink": True}
    assert after.tracker_state() not in (None, TrackState.IDLE)  # tracking (or lost it: any tracker)
    cpu = after.cpu_seconds()
    assert set(cpu) == {"process", "perception", "source_frames", "source_events"}
    assert 0 < cpu["perception"] < cpu["process"]
    assert cpu["source_frames"] + cpu["source_events"] + cpu["perception"] <= cpu["process"]
    # the health message carries the same snapshot (and keeps its older fields)
    health = out["health"]
    assert {"state", "frames", "process_ms_p50", "frame_errors", "source", "mavlink", "gimbal",
            "recorder_dropped"} <= set(health)
    assert set(health["latency_ms"]) == set(DEFAULT_STAGES)
    assert set(health["counters"]) == set(DEFAULT_COUNTERS)
    assert health["counters"]["frames"] >= frames
    assert health["latency_ms"]["track"]["p99_ms"] >= health["latency_ms"]["track"]["p50_ms"] > 0
    assert health["links"] == {"mavlink": True}
    assert health["tracker_state"] == health["state"] != "idle"
    assert out["last_health"] is not None and "latency_ms" in out["last_health"]
    assert out["port_after"] is None  # the endpoint closed with the service
    # the scrape came from the service's own registry: only its families, no prometheus_client extras
    assert out["own_registry"]
    names = {name for name, _, _ in after.samples}
    assert all(n.startswith("flightsvc_") and not n.endswith("_created") for n in names), names
    assert {"flightsvc_stage_latency_seconds_bucket", "flightsvc_frames_total", "flightsvc_link_up",
            "flightsvc_tracker_state", "flightsvc_cpu_seconds_total"} <= names


def test_run_with_a_port_that_cannot_be_bound_is_one_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        run = subprocess.run(
            [sys.executable, "-m", "flightsvc", "run", "--source", "synthetic", "--size", "64x48",
             "--mavlink", f"udpout://127.0.0.1:{_free_port(socket.SOCK_DGRAM)}",
             "--metrics", f"127.0.0.1:{port}", "--duration", "5"],
            capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 2, run.stderr
    assert "config metrics.listen: cannot serve metrics on 127.0.0.1:" in run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("value", ["9108", "localhost:99999", "::1:9108"])
def test_bad_metrics_addresses_are_config_errors(value: str) -> None:
    from flightsvc.cli import main

    assert main(["config", "show", "--metrics", value]) == 2


def test_config_show_includes_the_metrics_address(capsys: pytest.CaptureFixture[str]) -> None:
    from flightsvc.cli import main

    assert main(["config", "show", "--metrics", "[::1]:9108"]) == 0
    assert '[metrics]\nlisten = "[::1]:9108"\n' in capsys.readouterr().out
