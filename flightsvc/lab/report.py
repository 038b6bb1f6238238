"""Closed-loop flight report: summary numbers, plots and an overlay video of the tracked view."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.lab.closed_loop import ClosedLoopResult, FlightRecord
from perception.metrics import score_sequence
from perception.types import Frame, TrackState

__all__ = ["OverlayVideo", "draw_overlay", "summary", "tracking_accuracy", "write_plots", "write_report"]

GREEN = (0, 220, 0)
RED = (0, 0, 255)
YELLOW = (0, 220, 255)
CYAN = (255, 220, 0)


class OverlayVideo:
    """MP4 of the rendered view as the tracker saw it: ground truth green, tracker red, image
    centre and ±5 % band; a search region the tracker repaired (seed A's enhancement) is shown
    repaired, framed in cyan."""

    def __init__(self, path: Path, width: int, height: int, fps: float, scale: int = 2) -> None:
        self.path = path
        self.scale = scale
        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps,
                                       (width * scale, height * scale))
        if not self._writer.isOpened():
            raise OSError(f"cannot open video writer for {path}")
        self.frames = 0

    def __call__(self, frame: Frame, record: FlightRecord) -> None:
        self._writer.write(draw_overlay(frame, record, self.scale))
        self.frames += 1

    def close(self) -> None:
        self._writer.release()


def draw_overlay(frame: Frame, record: FlightRecord, scale: int) -> npt.NDArray[np.uint8]:
    """One overlay picture (:class:`OverlayVideo`): BGR, ``scale`` times the frame."""
    img = frame.image
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img
    s = scale
    out = cv2.resize(bgr, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    h, w = out.shape[:2]
    band = round(0.05 * w)
    cv2.circle(out, (w // 2, h // 2), band, YELLOW, 1, cv2.LINE_AA)
    cv2.drawMarker(out, (w // 2, h // 2), YELLOW, cv2.MARKER_CROSS, 12, 1)
    if record.enhanced_region is not None:
        x, y, bw, bh = (round(v * s) for v in record.enhanced_region)
        cv2.rectangle(out, (x, y), (x + bw, y + bh), CYAN, 1)
        cv2.putText(out, "enhanced", (x + 2, max(y - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.35, CYAN, 1,
                    cv2.LINE_AA)
    for box, colour in ((record.truth_box, GREEN), (record.track_box, RED)):
        if box is not None:
            x, y, bw, bh = (round(v * s) for v in box)
            cv2.rectangle(out, (x, y), (x + bw, y + bh), colour, 1)
    text = (f"t={record.t_us / 1e6:5.2f}s {record.state.name:<10} "
            f"yaw={math.degrees(record.gimbal_yaw_rad):6.1f} "
            f"pitch={math.degrees(record.gimbal_pitch_rad):6.1f} {record.process_ms:4.0f}ms")
    cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.ascontiguousarray(out)


def _series(result: ClosedLoopResult) -> dict[str, npt.NDArray[np.float64]]:
    recs = result.records
    cx, cy = (result.width - 1) / 2.0, (result.height - 1) / 2.0
    t = np.array([(r.t_us - result.command_t_us) / 1e6 for r in recs])
    err = np.array([math.hypot(r.truth_centre_px[0] - cx, r.truth_centre_px[1] - cy) / result.width
                    if r.truth_centre_px is not None else np.nan for r in recs])
    return {
        "t_s": t, "error": err,
        "yaw_deg": np.degrees([r.gimbal_yaw_rad for r in recs]),
        "pitch_deg": np.degrees([r.gimbal_pitch_rad for r in recs]),
        "process_ms": np.array([r.process_ms for r in recs]),
    }


def tracking_accuracy(result: ClosedLoopResult) -> dict[str, float | int]:
    """The tracker's boxes against the scene's truth from the command frame on (OTB-style: the
    command frame, where the tracker starts, and frames without the target in view are not
    scored; a frame with no tracker box scores IoU 0)."""
    recs = [r for r in result.records if r.t_us >= result.command_t_us]
    nan = (math.nan,) * 4
    pred = np.array([r.track_box or nan for r in recs], dtype=np.float64).reshape(-1, 4)
    gt = np.array([r.truth_box or nan for r in recs], dtype=np.float64).reshape(-1, 4)
    scores = score_sequence(pred, gt)
    return {"success_auc": scores.auc, "precision_20px": scores.precision_20,
            "success_rate_iou50": scores.success_rate, "frames": scores.n_frames}


def summary(result: ClosedLoopResult) -> dict[str, Any]:
    """The numbers the demo prints: loop metrics, tracking accuracy, time on target, latencies,
    message counts (MAVLink in the mock autopilot's log, MQTT published)."""
    s = _series(result)
    t = s["t_s"]
    dt = np.diff(t, append=t[-1])
    on_target = (t >= 0) & (s["error"] <= result.metrics.band)
    tracking = [r.state in (TrackState.TRACKING, TrackState.REDETECTED)
                for r in result.records if r.t_us >= result.command_t_us]
    ms = s["process_ms"][t >= 0]  # while tracking: before the command no tracker runs
    return {
        "flavour": result.flavour.name.lower(),
        "ack_result": result.ack_result,
        "ack_latency_ms": result.ack_latency_ms,
        "loop": asdict(result.metrics),
        "tracking_accuracy": tracking_accuracy(result),
        "time_on_target_s": float(dt[on_target].sum()),
        "flight_after_command_s": float(t[-1]) if t.size else 0.0,
        "tracking_fraction": float(np.mean(tracking)) if tracking else math.nan,
        "frame_processing_ms": {"p50": float(np.percentile(ms, 50)),
                                "p99": float(np.percentile(ms, 99))},
        "status_rate_hz": result.status_rate_hz,
        "messages": result.message_counts,
        "mqtt": (None if result.mqtt is None else
                 {f.name: getattr(result.mqtt, f.name) for f in fields(result.mqtt)}),
    }


def write_plots(result: ClosedLoopResult, out_dir: Path) -> list[Path]:
    """error_over_time.png, gimbal_angles.png, latency_hist.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    s = _series(result)
    paths = []
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(s["t_s"], s["error"], lw=1.2, label="target centre error")
    ax.axhline(result.metrics.band, color="g", ls="--", lw=1, label=f"±{result.metrics.band:.0%} band")
    ax.axvline(0, color="k", lw=0.8, label="track command")
    ax.axvline(3, color="grey", ls=":", lw=0.8, label="command + 3 s")
    ax.set(xlabel="time since track command (s)", ylabel="|error| / image width",
           title=f"Closed loop ({result.flavour.name.lower()}): target offset from image centre")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(out_dir / "error_over_time.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(s["t_s"], s["yaw_deg"], label="yaw (vehicle frame)")
    ax.plot(s["t_s"], s["pitch_deg"], label="pitch")
    ax.axvline(0, color="k", lw=0.8)
    ax.set(xlabel="time since track command (s)", ylabel="deg", title="Gimbal attitude (reported)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(out_dir / "gimbal_angles.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(s["process_ms"][s["t_s"] >= 0], bins=40)
    ax.set(xlabel="frame → status/gimbal command latency (ms)", ylabel="frames",
           title="Frame processing latency after the track command")
    ax.grid(alpha=0.3)
    paths.append(out_dir / "latency_hist.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def write_report(result: ClosedLoopResult, out_dir: Path) -> dict[str, Any]:
    """summary.json + plots; returns the summary."""
    doc = summary(result)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc["plots"] = [str(p) for p in write_plots(result, out_dir)]
    (out_dir / "summary.json").write_text(json.dumps(doc, indent=2, default=str) + "\n",
                                          encoding="utf-8")
    return doc
