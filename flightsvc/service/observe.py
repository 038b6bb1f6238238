"""observe: a driver's frames (and events) → timestamped observations, with their hand-off times.

The driver's own pump fills a latest-wins frame slot and a bounded event queue (a slow tracker
drops frames, counted, and never grows memory); :class:`Intake` takes one observation at a time
and observes ``capture`` (frame arrival in the slot → taken) and ``events`` (the frame's event
packet assembled) on :class:`~flightsvc.stats.ServiceStats`.

A live source (:class:`~flightsvc.drivers.RestartableSource` with ``restartable`` set: a camera
device, a stream) that fails or stalls is restarted inside the same run with back-off (0.5 s
doubling to 10 s) until it delivers again; ``on_down(reason)`` is called once per outage (the
service reports ERROR and stops the track: nothing is tracked on a picture that is not there),
:attr:`Intake.down` says why while it is away, :attr:`Intake.restarts` counts the returns. A
frame from before the outage is never taken as new (the out-of-order rule). Other sources end the
run with a :class:`~flightsvc.drivers.DriverError` as before.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncGenerator, Callable

from flightsvc.drivers import (
    ArrivalTimedSource,
    DriverError,
    EventSource,
    FrameSource,
    RestartableSource,
    SourceStalledError,
    event_role,
    observations,
)
from flightsvc.stats import ServiceStats
from perception.types import Frame, Observation

__all__ = ["RESTART_FIRST_S", "RESTART_MAX_S", "Intake"]

RESTART_FIRST_S = 0.5
RESTART_MAX_S = 10.0
"""Back-off between attempts to restart a failed live source: the first wait, doubled up to this."""

log = logging.getLogger("flightsvc.service")


class Intake:
    """One frame source (and its event role) as a stream of observations; knows when each frame
    arrived (``origin_ns``: where the frame → output latencies start) and when it was taken."""

    def __init__(self, source: FrameSource, stats: ServiceStats, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 on_down: Callable[[str], None] | None = None,
                 restart_delays_s: tuple[float, float] = (RESTART_FIRST_S, RESTART_MAX_S)) -> None:
        self.source = source
        self._restartable = (source if isinstance(source, RestartableSource) and source.restartable
                             else None)
        self._on_down = on_down
        self._delays = restart_delays_s
        self._replacement: AsyncGenerator[Observation, None] | None = None
        self.down: str | None = None
        """Why the source is away while it is being restarted (``None`` while it delivers)."""
        self.restarts = 0
        """Times a failed live source came back."""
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
        """The next observation (``None``: the source ended). A live source that fails or stalls
        is restarted here (module docstring; this waits until it is back); any other stalled
        source is a ``DriverError``, any other failure is raised. A frame not later than the one
        before (a clock jump back, a repeated frame) is dropped and counted
        (``frames_out_of_order``): the tracker never sees time run backwards."""
        while True:
            stream = self._replacement or stream
            try:
                obs = await anext(stream, None)
            except Exception as exc:  # a stalled or failed source
                if self._restartable is None:
                    if isinstance(exc, SourceStalledError):
                        raise DriverError(self.source.name, str(exc)) from None
                    raise
                await self._restart(stream, exc)
                continue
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

    async def _restart(self, stream: AsyncGenerator[Observation, None], exc: Exception) -> None:
        """Restart the live source after ``exc``, backing off until it opens again."""
        assert self._restartable is not None
        self.down = str(exc) or type(exc).__name__
        log.error("source %s failed: %s; restarting it", self.source.name, self.down)
        self._stats.inc("source_failures")
        if self._on_down is not None:
            self._on_down(self.down)
        with contextlib.suppress(Exception):
            await stream.aclose()
        delay, most = self._delays
        while True:
            await asyncio.sleep(delay)
            try:
                await self._restartable.restart()
            except Exception as again:
                log.warning("source %s is still away: %s (next try in %.1f s)", self.source.name, again,
                            min(delay * 2.0, most))
                delay = min(delay * 2.0, most)
                continue
            break
        self._replacement = self.stream()
        self.restarts += 1
        log.info("source %s is back after %s", self.source.name, self.down)
        self.down = None

    async def aclose(self) -> None:
        """Close the stream a restart opened (the caller closes the one it took)."""
        if self._replacement is not None:
            await self._replacement.aclose()
