"""Fault injection for the hardening benches: a tracker made slow on purpose.

``flightsvc run --fault-tracker-period-ms 200`` makes every update of the configured tracker take at
least 200 ms (a 5 fps tracker: a starved CPU, a model too big for the computer), so the overload
bench can show that frames are dropped and counted, memory stays bounded and the event loop
(heartbeats, ACKs, the gimbal loop) keeps its rate while the tracker lags.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from perception.tracking import Tracker
from perception.types import BoxPx, Observation, TrackResult

__all__ = ["SlowedTracker", "slowed_factory"]


class SlowedTracker:
    """``inner`` with every :meth:`initialize` and :meth:`update` padded (sleeping, so the GIL is
    free) to at least ``period_s``. Anything else is ``inner``'s."""

    def __init__(self, inner: Tracker, period_s: float,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"the slowed tracker's period must be finite and > 0, got {period_s}")
        self.inner, self.period_s, self._sleep = inner, float(period_s), sleep
        self.name = inner.name

    def _pad(self, t0: float) -> None:
        rest = self.period_s - (time.perf_counter() - t0)
        if rest > 0:
            self._sleep(rest)

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        t0 = time.perf_counter()
        self.inner.initialize(obs, box)
        self._pad(t0)

    def update(self, obs: Observation) -> TrackResult:
        t0 = time.perf_counter()
        result = self.inner.update(obs)
        self._pad(t0)
        return result

    def __getattr__(self, name: str) -> object:  # the wrapped tracker's extras (seen, stats, ...)
        if name == "inner":  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def slowed_factory(factory: Callable[[str], Tracker], period_s: float) -> Callable[[str], Tracker]:
    """``factory`` whose trackers are :class:`SlowedTracker` of ``period_s``."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"the slowed tracker's period must be finite and > 0, got {period_s}")
    return lambda spec: SlowedTracker(factory(spec), period_s)
