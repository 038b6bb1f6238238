"""``flightsvc bench video``: the window arithmetic, the report, and one short real run of each mode."""

from __future__ import annotations

import asyncio

import pytest

from flightsvc.lab.bench_video import (
    VideoBenchConfig,
    VideoBenchReport,
    VideoRun,
    _window_values,
    run_video_bench,
)


def test_window_values_are_the_multiset_difference() -> None:
    assert _window_values((1.0, 2.0, 2.0), (1.0, 2.0, 2.0, 2.0, 3.0, 0.5)) == [0.5, 2.0, 3.0]


def test_config_keeps_the_window_inside_the_latency_ring() -> None:
    with pytest.raises(ValueError, match="fps < 1000"):
        VideoBenchConfig(seconds=40.0, fps=30.0)


def _run(mode: str, p50: float, video: float, encoded: int) -> VideoRun:
    return VideoRun(mode=mode, window_s=10.0, frames=300, frame_to_status_p50_ms=p50,
                    frame_to_status_p99_ms=2 * p50, statuses=300, track_p50_ms=1.0, process_cpu_pct=30.0,
                    perception_cpu_pct=10.0, video_cpu_pct=video, encoded=encoded, dropped=0)


def test_report_compares_medians_of_the_modes() -> None:
    report = VideoBenchReport(VideoBenchConfig(rounds=2), [
        _run("off", 5.0, 0.0, 0), _run("serve", 5.5, 12.0, 300),
        _run("off", 7.0, 0.0, 0), _run("serve", 6.5, 12.0, 300)])
    assert report.median("off", lambda r: r.frame_to_status_p50_ms) == 6.0
    last = report.lines()[-1]
    assert "serve - off +0.00 ms" in last and "12.0 % of one core" in last and "4.00 ms CPU a picture" in last


@pytest.mark.slow
def test_a_short_bench_runs_both_modes() -> None:
    cfg = VideoBenchConfig(seconds=1.5, warmup_s=1.0, width=320, height=240, rounds=1)
    report = asyncio.run(run_video_bench(cfg))
    off, serve = report.runs
    assert (off.mode, serve.mode) == ("off", "serve")
    assert off.encoded == 0 and serve.encoded > 0
    assert off.frame_to_status_p50_ms is not None and serve.frame_to_status_p50_ms is not None
