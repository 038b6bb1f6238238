"""observe: a driver's frames (and events) → timestamped observations, with their hand-off times.

The driver's own pump fills a latest-wins frame slot and a bounded event queue (a slow tracker
drops frames, counted, and never grows memory); :class:`Intake` takes one observation at a time
and observes ``capture`` (frame arrival in the slot → taken) and ``events`` (the frame's event
packet assembled) on :class:`~flightsvc.stats.ServiceStats`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncGenerator, Callable

from flightsvc.drivers import (
    ArrivalTimedSource,
    DriverError,
    EventSource,
    FrameSource,
    SourceStalledError,
    event_role,
    observations,
)
from flightsvc.stats import ServiceStats
from perception.types import Frame, Observation

__all__ = ["Intake"]

log = logging.getLogger("flightsvc.service")


class Intake:
    """One frame source (and its event role) as a stream of observations; knows when each frame
    arrived (``origin_ns``: where the frame → output latencies start) and when it was taken."""

    def __init__(self, source: FrameSource, stats: ServiceStats, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.source = source
        self.events: EventSource | None = event_role(source)
        # resolved once: runtime Protocol checks are slow on the frame path
        self._arrival = source if isinstance(source, ArrivalTimedSource) else None
        self._stats = stats
        self._clock_ns = clock_ns
        self.taken_ns = 0
        """When the current frame was taken from the source."""
        self.origin_ns = 0
        """When the current frame arrived from the camera (its slot), else when it was taken."""
        self._last_t_us: int | None = None

    def stream(self) -> AsyncGenerator[Observation, None]:
        """The source's observations (enter the source first; ``aclose`` the stream when done)."""
        return observations(self.source, self.events, on_frame=self._on_frame)

    def _on_frame(self, frame: Frame) -> None:  # noqa: ARG002 - observations() callback
        self.taken_ns = self._clock_ns()
        arrival = self._arrival.frame_arrival_ns if self._arrival is not None else None
        if arrival is not None and arrival <= self.taken_ns:
            self._stats.observe("capture", (self.taken_ns - arrival) / 1e6)
            self.origin_ns = arrival
        else:
            self.origin_ns = self.taken_ns

    async def next(self, stream: AsyncGenerator[Observation, None]) -> Observation | None:
        """The next observation (``None``: the source ended); a stalled source is a ``DriverError``.
        A frame not later than the one before (a clock jump back, a repeated frame) is dropped and
        counted (``frames_out_of_order``): the tracker never sees time run backwards."""
        while True:
            try:
                obs = await anext(stream, None)
            except SourceStalledError as exc:
                raise DriverError(self.source.name, str(exc)) from None
            if obs is None or self._last_t_us is None or obs.t_us > self._last_t_us:
                break
            self._stats.inc("frames_out_of_order")
            if self._stats.counter("frames_out_of_order") <= 5:  # the count is in health and metrics
                log.warning("frame at %d us dropped: not after the previous one (%d us)", obs.t_us,
                            self._last_t_us)
        if obs is not None:
            self._last_t_us = obs.t_us
            self._stats.inc("frames")
            if obs.events is not None:
                self._stats.observe("events", (self._clock_ns() - self.taken_ns) / 1e6)
                self._stats.inc("events", len(obs.events))
        return obs
