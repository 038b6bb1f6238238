"""What the service keeps of each processed frame, and the per-frame hook the lab attaches to."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from perception.types import Frame, TrackState

__all__ = ["FrameRecord", "FrameSink"]


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """What happened on one frame (health, summaries, plots, tests). Only what the service itself
    knows: a simulated scene's ground truth is the lab's to join on ``t_us``."""

    t_us: int
    track_box: tuple[float, float, float, float] | None
    state: TrackState
    gimbal_pitch_rad: float
    """The gimbal attitude last reported by the autopilot when the frame was processed (NaN: none)."""
    gimbal_yaw_rad: float
    process_ms: float
    geo_lat_lon: tuple[float, float] | None
    enhanced_region: tuple[int, int, int, int] | None
    """The search region the tracker repaired on this frame, ``(x, y, w, h)`` pixels (``None``:
    none; ``enhance.method`` off)."""


FrameSink = Callable[[Frame, FrameRecord], None]
"""Sees every processed frame with its record, in order, in a worker thread (the demo's video)."""
