"""Any tracker with the search-region enhancement in front (:class:`EnhancedTracker`)."""

from __future__ import annotations

import time
from collections.abc import Mapping

from perception.enhance.region import RegionEnhancer
from perception.tracking.base import Tracker
from perception.types import BoxPx, Observation, TrackResult

__all__ = ["EnhancedTracker"]


class EnhancedTracker:
    """``inner`` fed with observations whose search region :class:`RegionEnhancer` repaired. The
    region follows ``inner``'s last box; while it reports no box (LOST) nothing is enhanced.
    ``last_phase_ms`` is ``inner``'s plus ``enhance`` (every frame: the visibility check costs too)."""

    def __init__(self, inner: Tracker, enhancer: RegionEnhancer) -> None:
        self.inner = inner
        self.enhancer = enhancer
        self.name = f"{inner.name}+{enhancer.config.method}"
        self.last_phase_ms: Mapping[str, float] = {}
        self.last_input: Observation | None = None
        """The observation ``inner`` got on the last update (repaired or not)."""
        self.last_region: tuple[int, int, int, int] | None = None
        """The region repaired on the last update, ``(x, y, w, h)`` pixels (``None``: none)."""
        self._box: BoxPx | None = None

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.enhancer.reset()
        self.enhancer(obs, box)  # joins the window, the first view of the region is the anchor
        self.inner.initialize(obs, box)
        self._box = box
        self.last_phase_ms = {}

    def update(self, obs: Observation) -> TrackResult:
        start = time.perf_counter()
        seen = self.enhancer(obs, self._box)
        spent = (time.perf_counter() - start) * 1e3
        last = self.enhancer.last
        r = last.region if seen is not obs and last is not None else None
        self.last_input, self.last_region = seen, None if r is None else (r.x0, r.y0, r.w, r.h)
        result = self.inner.update(seen)
        self._box = result.box
        inner_phases: Mapping[str, float] = getattr(self.inner, "last_phase_ms", {})
        self.last_phase_ms = {**inner_phases, "enhance": spent}
        return result
