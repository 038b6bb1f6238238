from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightsvc.lab.closed_loop import ClosedLoopResult, FlightRecord, loop_metrics
from flightsvc.lab.report import CYAN, OverlayVideo, draw_overlay, summary, write_report
from flightsvc.lab.synthetic import SyntheticCamera
from perception.types import TrackState
from sim.mock_autopilot import Flavour, Recorder


def _result(n: int = 40) -> ClosedLoopResult:
    recs = []
    for i in range(n):
        u = 49.5 + 30.0 * math.exp(-i / 5.0)  # 100 px image: error decays from 0.30 of the width
        recs.append(FlightRecord(
            t_us=i * 100_000, truth_box=(u - 5, 45, 10, 10), truth_centre_px=(u, 49.5),
            truth_offset_ned_m=(10.0, 0.0, 40.0), track_box=(u - 5, 45, 10, 10),
            state=TrackState.TRACKING, gimbal_pitch_rad=-0.9, gimbal_yaw_rad=0.01 * i,
            process_ms=10.0 + i % 3, geo_lat_lon=None,
            enhanced_region=(20, 20, 30, 30) if i == 5 else None))
    return ClosedLoopResult(
        recorder=Recorder(), flavour=Flavour.PX4, ack_result=0, records=recs, command_t_us=0,
        width=100, height=100, message_counts={"HEARTBEAT": 4},
        metrics=loop_metrics(recs, 0, 100, 100), status_rate_hz=2.0, status_span_s=3.5)


def test_summary_numbers() -> None:
    doc = summary(_result())
    # error 0.30·exp(-i/5) <= 0.05 from i = 9 (0.30·e^-1.8 = 0.0496): settled at 0.9 s
    assert doc["loop"]["settling_s"] == pytest.approx(0.9)
    # frames 9..39 are on target, each 0.1 s except the last (no interval after it): 3.0 s
    assert doc["time_on_target_s"] == pytest.approx(3.0)
    assert doc["frame_processing_ms"]["p50"] == pytest.approx(11.0)
    assert doc["tracking_fraction"] == 1.0
    # tracker box = truth on every frame: every IoU is 1 (> t for 20 of the 21 thresholds)
    acc = doc["tracking_accuracy"]
    assert acc["frames"] == 39  # the command frame, where the tracker starts, is not scored
    assert acc["precision_20px"] == 1.0
    assert acc["success_rate_iou50"] == 1.0
    assert acc["success_auc"] == pytest.approx(20 / 21)
    assert doc["mqtt"] is None  # no broker in this flight
    assert math.isnan(doc["ack_latency_ms"])


def test_write_report_files(tmp_path: Path) -> None:
    doc = write_report(_result(), tmp_path)
    for name in ("error_over_time.png", "gimbal_angles.png", "latency_hist.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None
        assert img.shape[0] > 100
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["flavour"] == "px4"
    assert saved["loop"]["settling_s"] == doc["loop"]["settling_s"]


def test_overlay_video_is_readable(tmp_path: Path) -> None:
    from flightsvc.lab.scenario import closed_loop_spec

    cam = SyntheticCamera(closed_loop_spec(width=64, height=48))
    video = OverlayVideo(tmp_path / "v.mp4", 64, 48, 10.0)
    result = _result(5)
    for i, rec in enumerate(result.records):
        video(cam.capture(i * 100_000).frame, rec)
    video.close()
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    frames = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames += 1
        assert img.shape == (96, 128, 3)  # scaled x2
        assert np.any(img[..., 1] > 200)  # the drawn overlay is there
    assert frames == 5


def test_overlay_frames_the_repaired_region_in_cyan() -> None:
    from perception.types import Frame, Modality

    recs = _result(6).records
    frame = Frame(0, np.full((100, 100), 90, np.uint8), Modality.GRAY)
    plain, marked = draw_overlay(frame, recs[4], 2), draw_overlay(frame, recs[5], 2)  # 5 is enhanced
    cyan = lambda img: int(np.all(img == np.array(CYAN, np.uint8), axis=2).sum())  # noqa: E731
    assert cyan(plain) == 0 and cyan(marked) > 3 * 60  # the region's outline, 60 px a side at x2
