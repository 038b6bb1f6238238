"""Trackers for tests that exercise the service around the tracker, not the tracker itself."""

from __future__ import annotations

from perception.types import BoxPx, Observation, TrackResult, TrackState


class EchoTracker:
    """TRACKING on the box it was started on."""

    name = "echo"

    def __init__(self) -> None:
        self.box: BoxPx | None = None

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box

    def update(self, obs: Observation) -> TrackResult:
        return TrackResult(obs.t_us, self.box, 0.75, TrackState.TRACKING)
