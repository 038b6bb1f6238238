from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from flightsvc.cli import main
from flightsvc.lab.bench import bench_esim


def test_bench_esim_reports_consistent_numbers() -> None:
    r = bench_esim(width=96, height=72, frames=3, repeats=1)
    assert (r.width, r.height, r.frames, r.repeats) == (96, 72, 3, 1)
    # the moving car makes events on every frame: at least a few per frame on 96x72
    assert r.events_per_frame >= 5
    # adaptive stepping renders the scene inside the timed span, so it costs more than one step
    assert r.advance_ms_per_frame > r.advance_render_ms_per_frame > 0
    # the throughputs are the event counts over the timed spans (one repeat: no median mixing)
    adv_events_per_s = r.events_per_frame / ((r.advance_ms_per_frame - r.advance_render_ms_per_frame) / 1e3)
    assert r.advance_mev_s == pytest.approx(adv_events_per_s / 1e6, rel=1e-6)
    assert r.step_mev_s * 1e6 * r.step_ms_per_frame / 1e3 == pytest.approx(r.events_per_frame, rel=0.5)
    lines = r.lines()
    assert len(lines) == 3 and f"{r.step_mev_s:5.2f} M ev/s" in lines[1]


def test_bench_cli(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "esim", "--size", "64x48", "--frames", "2", "--repeats", "1"]) == 0
    assert "M ev/s" in capsys.readouterr().out
    with pytest.raises(ValueError, match="no hdr-dev scene"):
        bench_esim("nope", frames=2, repeats=1)


@pytest.mark.slow
def test_bench_service_smoke(tmp_path: Path) -> None:
    """A short end-to-end run: fields present and plausible (no assertion on speed)."""
    import asyncio

    from flightsvc.lab.bench_service import ServiceBenchConfig, run_service_bench

    cfg = ServiceBenchConfig(seconds=3.0, width=160, height=120, fps=20.0, tracker="csrt",
                             lead_s=3.0, command_scene_s=1.0, settle_s=0.5, progress_s=1.0)
    lines: list[str] = []
    report = asyncio.run(run_service_bench(cfg, lines.append))
    assert report.track_ack_result == 0
    assert 2.5 <= report.window_s < 10.0
    assert any("fps processed" in line for line in lines)
    # the GCS's COMMAND_LONGs at 10 Hz, each answered
    assert 20 <= report.commands_sent <= 40
    assert report.ack_gcs.count >= report.commands_sent - 2 - report.commands_retried
    assert report.ack_gcs.p50_ms is not None and report.ack_gcs.max_ms is not None
    assert 0 < report.ack_gcs.p50_ms <= report.ack_gcs.max_ms
    for stage in ("ack", "frame_to_status", "frame_to_gimbal", "track", "capture", "events"):
        q = report.stages[stage]
        assert q.count > 0, stage
        assert q.p50_ms is not None and q.p99_ms is not None and 0 <= q.p50_ms <= q.p99_ms, stage
    # counted between two scrapes: a frame taken just before the first one is tracked after it
    assert report.stages["track"].count <= report.frames_processed + 1
    assert report.frames_processed <= report.frames_received + 1
    assert report.frames_processed > 0 and report.frame_errors == 0
    assert report.events > 0
    assert report.status_received > 0 and report.setpoints_received > 0
    assert report.cpu_percent is not None and report.cpu_percent > 0
    assert {"perception", "source_frames", "source_events", "other"} <= set(report.cpu_parts_percent)
    assert report.peak_rss_mb is not None and report.peak_rss_mb > 50
    text = "\n".join(report.lines())
    for label in ("ACK at the GCS", "frame → tracking status", "frame → gimbal setpoint",
                  "tracker update", "peak RSS", "load average"):
        assert label in text
    out = tmp_path / "bench.json"
    report.write_json(out)
    doc = json.loads(out.read_text())
    assert doc["config"]["width"] == 160 and doc["ack_gcs"]["count"] == report.ack_gcs.count
    assert doc["stages"]["track"]["p50_ms"] == report.stages["track"].p50_ms


@pytest.mark.slow
def test_bench_service_overload_smoke() -> None:
    """An event flood into a small queue and a tracker padded to 150 ms: frames and events are
    dropped and counted, the books balance within what is in flight, heartbeats are reported."""
    import asyncio

    from flightsvc.lab.bench_service import ServiceBenchConfig, run_service_bench

    capacity = 20_000
    cfg = ServiceBenchConfig(seconds=3.0, width=160, height=120, fps=20.0, tracker="csrt",
                             events=False, lead_s=3.0, command_scene_s=1.0, settle_s=0.5,
                             progress_s=1.0, tracker_period_ms=150.0,
                             source_options=(("event_flood_hz", "1e6"), ("event_capacity", str(capacity))))
    report = asyncio.run(run_service_bench(cfg))
    assert report.track_ack_result == 0
    assert "--fault-tracker-period-ms" in report.command
    x = report.extra
    assert report.frames_dropped > 0 and report.processed_fps < 8.0  # 150 ms a frame at most ~6.7
    assert x["events_received"] > 2e6 and x["events_dropped"] > 0  # ~1 M ev/s over 3 s
    assert 0 < report.events < x["events_received"]
    # in flight at a scrape (drained, not yet handed on): at most a queue's worth or, a packet
    # larger than the bound being kept alone, a packet; one of each at the two scrapes
    from flightsvc.lab.event_flood import FLOOD_PACKET_EVENTS

    assert abs(x["events_unaccounted"]) <= 2 * max(capacity, FLOOD_PACKET_EVENTS)
    assert x["heartbeats"] >= 2 and x["heartbeat_late_ms"]["max"] >= 0
    text = "\n".join(report.lines())
    assert "event queue:" in text and "camera heartbeats at the GCS" in text
    assert "tracker padded to 150 ms" in text
    with pytest.raises(ValueError, match="tracker_period_ms"):
        ServiceBenchConfig(tracker_period_ms=0.0)


def test_bench_service_config_sources() -> None:
    from flightsvc.lab.bench_service import ServiceBenchConfig

    with pytest.raises(ValueError, match="source must be"):
        ServiceBenchConfig(source="camera")
    with pytest.raises(ValueError, match="input"):
        ServiceBenchConfig(source="replay")
    with pytest.raises(ValueError, match="input"):
        ServiceBenchConfig(input=Path("x"))
    assert main(["bench", "service", "--source", "replay"]) == 2
    assert main(["bench", "service", "--source", "replay", "--input", "x", "--size", "64x48"]) == 2


@pytest.mark.slow
def test_bench_service_replay_smoke(tmp_path: Path) -> None:
    """``sim record`` a tiny flight, then the bench on its real-time replay: the GCS draws the
    recorded true box, the service tracks it; fields present and plausible (no speed asserted)."""
    import asyncio

    from flightsvc.lab.bench_service import BenchError, ServiceBenchConfig, run_service_bench

    rec = tmp_path / "rec"
    assert main(["sim", "record", str(rec), "--size", "160x120", "--fps", "20", "--duration", "6",
                 "-q"]) == 0
    short = ServiceBenchConfig(seconds=20.0, source="replay", input=rec)
    with pytest.raises(BenchError, match="long; the bench needs"):
        asyncio.run(run_service_bench(short))
    cfg = ServiceBenchConfig(seconds=2.0, tracker="csrt", source="replay", input=rec,
                             width=999, height=999, fps=99.0, lead_s=3.0, command_scene_s=0.5,
                             settle_s=0.5, progress_s=1.0)
    lines: list[str] = []
    report = asyncio.run(run_service_bench(cfg, lines.append))
    c = report.config
    assert (c.width, c.height, c.fps, c.events) == (160, 120, 20.0, True)  # the recording's
    assert "--source" in report.command and "replay" in report.command
    assert report.track_ack_result == 0
    assert 2.0 <= report.window_s < 6.0
    assert 12 <= report.commands_sent <= 30
    assert report.ack_gcs.count >= report.commands_sent - 2 - report.commands_retried
    for stage in ("ack", "frame_to_status", "frame_to_gimbal", "track", "capture", "events"):
        assert report.stages[stage].count > 0, stage
    assert 0 < report.frames_processed <= report.frames_received + 1
    assert report.frame_errors == 0 and report.events > 0
    assert 0 < report.status_active <= report.status_received
    assert report.status_on_target is not None and report.status_on_target > 0
    assert {"perception", "source_frames", "source_events", "other"} <= set(report.cpu_parts_percent)
    assert report.peak_rss_mb is not None and report.peak_rss_mb > 50
    text = "\n".join(report.lines())
    for label in ("replay of", "frame decoding", "event-file reading", "tracking statuses",
                  "ACK at the GCS", "peak RSS"):
        assert label in text
    out = tmp_path / "bench.json"
    report.write_json(out)
    doc = json.loads(out.read_text())
    assert doc["config"]["input"] == str(rec) and doc["config"]["source"] == "replay"


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Z-Y-X Euler angles (rad) → unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def test_gimbal_turn_is_measured_without_the_euler_singularity() -> None:
    from flightsvc.lab._bench_gcs import rotation_between

    # a 10-degree pitch change is 10 degrees
    assert math.degrees(rotation_between(_quat(0, -0.5, 0.3), _quat(0, -0.5 + math.radians(10), 0.3))) \
        == pytest.approx(10.0, rel=1e-6)
    # looking 0.1 degree short of straight down, then 0.1 degree past it: a 0.2-degree turn, but the
    # Euler angles jump by 180 degrees in yaw (and roll). Summing Euler differences is how the bench
    # printed "gimbal moving at 1427.7 deg/s" near nadir; the rotation angle has no such jump
    p = -math.pi / 2 + math.radians(0.1)
    assert math.degrees(rotation_between(_quat(0, p, 0), _quat(math.pi, p, math.pi))) \
        == pytest.approx(0.2, rel=1e-6)
    assert rotation_between(_quat(0.1, 0.2, 0.3), _quat(0.1, 0.2, 0.3)) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.slow
def test_soak_samples_the_service_and_reads_its_recording_back(tmp_path: Path) -> None:
    """A 20 s soak (the hour-long one is `flightsvc bench soak`): samples from /proc and the
    metrics, MQTT messages come back from a real broker, the recording opens, the plot is drawn."""
    import asyncio

    from flightsvc.lab.soak import SoakConfig, SoakError, run_soak
    from tests.mosquitto import find_mosquitto

    find_mosquitto()  # skips without the broker
    cfg = SoakConfig(out=tmp_path / "soak", minutes=20 / 60, width=160, height=120, fps=10.0,
                     tracker="csrt", sample_s=2.0, retarget_s=8.0, warmup_s=4.0)
    report = asyncio.run(run_soak(cfg))
    assert report.exit_code == 0 and report.recording_error is None
    assert len(report.samples) >= 6 and report.retargets >= 2 and report.retargets_accepted >= 1
    last = report.samples[-1]
    assert last.frames > 50 and last.rss_mb > 50 and last.fds > 3 and last.tasks >= 3
    assert last.mqtt_received > 0 and last.mqtt_published >= last.mqtt_received - 5
    assert report.recorded_frames is not None and report.recorded_frames >= last.frames
    assert report.rss_growth_pct is not None and set(report.ranges()) == {
        "threads", "fds", "tasks", "python_threads"}
    js, png = report.write(cfg.out)
    assert json.loads(js.read_text())["samples"][0]["t_s"] >= 0 and png.stat().st_size > 10_000
    assert any("RSS" in line for line in report.lines())
    with pytest.raises(SoakError, match="exists"):
        asyncio.run(run_soak(cfg))
