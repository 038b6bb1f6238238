"""The tracker contract: ``initialize(obs, box)`` then ``update(obs) -> TrackResult`` per step."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

from perception.types import BoxPx, Observation, TrackResult


@runtime_checkable
class PhaseTimed(Protocol):
    """A tracker that reports where its last ``update`` spent its time (ms by phase, e.g.
    ``{"voxelise": 0.4}``), for the service's per-stage latency breakdown."""

    last_phase_ms: Mapping[str, float]


@runtime_checkable
class Tracker(Protocol):
    """A single-target tracker. ``name`` identifies it in tables and plots."""

    name: str

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        """Start tracking the target inside ``box`` in ``obs``, from scratch: nothing of an earlier
        track survives (the service reuses a tracker it warmed up)."""

    def update(self, obs: Observation) -> TrackResult:
        """Advance to ``obs`` and report where the target is (or that it is not found)."""
