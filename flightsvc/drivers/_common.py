"""Shared machinery of the built-in sources: queues, the producer, the iterators, the stats."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import threading
from collections.abc import AsyncIterator
from types import TracebackType
from typing import ClassVar, Self

from flightsvc.drivers._queues import BoundedEvents, EndOfStream, LatestFrame
from flightsvc.drivers.base import DriverError, SourceStats
from flightsvc.errors import FlightsvcError
from perception.events import EventPacket
from perception.types import Frame

__all__ = ["QueuedSource", "ThreadedSource"]

log = logging.getLogger("flightsvc.drivers")

_JOIN_TIMEOUT_S = 2.0


class QueuedSource:
    """A source whose producer coroutine :meth:`_produce` fills a latest-wins frame slot and (if
    ``with_events``) a bounded event queue. Subclasses set ``driver_name`` and implement
    :meth:`_produce`; :meth:`_open` / :meth:`_close` for resources (called in enter/exit)."""

    driver_name: ClassVar[str] = "source"

    def __init__(self, *, with_events: bool, timeout_s: float, event_capacity: int,
                 sensor_size: tuple[int, int] | None = None) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self._with_events = with_events
        self._timeout_s = float(timeout_s)
        self._event_capacity = int(event_capacity)
        self._sensor_size = sensor_size
        self._frame_slot: LatestFrame[Frame] | None = None
        self._event_queue: BoundedEvents | None = None
        self._task: asyncio.Task[None] | None = None
        self._before = SourceStats()
        """What the queues counted before the last :meth:`restart`."""

    # ------------------------------------------------------------------ the Source protocol

    @property
    def name(self) -> str:
        return self.driver_name

    @property
    def has_events(self) -> bool:
        """Whether :meth:`events` delivers anything (two-role drivers with events switched off)."""
        return self._with_events

    @property
    def sensor_size(self) -> tuple[int, int]:
        if self._sensor_size is None:
            raise DriverError(self.driver_name, "this source has no event sensor")
        return self._sensor_size

    @property
    def stats(self) -> SourceStats:
        f, e, b = self._frame_slot, self._event_queue, self._before
        return SourceStats(
            frames_received=b.frames_received + (f.received if f is not None else 0),
            frames_dropped=b.frames_dropped + (f.dropped if f is not None else 0),
            event_packets_received=b.event_packets_received + (e.received if e is not None else 0),
            event_packets_dropped=b.event_packets_dropped + (e.dropped if e is not None else 0),
            events_dropped=b.events_dropped + (e.dropped_units if e is not None else 0),
            events_received=b.events_received + (e.received_units if e is not None else 0),
            events_queued=e.units if e is not None else 0,
        )

    @property
    def frame_arrival_ns(self) -> int | None:
        """``time.monotonic_ns()`` at which the frame :meth:`frames` yielded last arrived in the
        latest-wins slot (``None`` before the first)."""
        slot = self._frame_slot
        return slot.taken_arrival_ns if slot is not None else None

    async def __aenter__(self) -> Self:
        if self._frame_slot is not None:
            raise DriverError(self.driver_name, "source entered twice")
        self._frame_slot = LatestFrame(f"{self.driver_name} frames")
        if self._with_events:
            self._event_queue = BoundedEvents(self._event_capacity, f"{self.driver_name} events")
        await self._open()
        self._start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        try:
            await self._stop()
        finally:
            await self._close()

    @property
    def restartable(self) -> bool:
        """Whether :meth:`restart` can help (a live device); ``False`` here, drivers say."""
        return False

    async def restart(self) -> None:
        """Close the device and open it again inside the same ``async with`` (after a failure or
        a stall); the counters carry on. Iterators taken before end; take new ones. Raises what
        :meth:`_open` raises while the device is still away (the source stays closed: call again)."""
        self._slot()
        await self._stop()
        await self._close()
        self._end_streams(None)
        st = self.stats  # events still queued are lost with the old queue: count them dropped
        self._before = dataclasses.replace(st, events_dropped=st.events_dropped + st.events_queued,
                                           events_queued=0)
        self._frame_slot = LatestFrame(f"{self.driver_name} frames")
        self._event_queue = (BoundedEvents(self._event_capacity, f"{self.driver_name} events")
                             if self._with_events else None)
        await self._open()
        self._start()

    def _start(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"driver:{self.driver_name}")

    async def _stop(self) -> None:
        task, self._task = self._task, None
        if task is not None and not task.done():
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                current = asyncio.current_task()
                if current is not None and current.cancelling():
                    raise  # we are being cancelled ourselves: let it propagate

    async def _run(self) -> None:
        error: BaseException | None = None
        try:
            await self._produce()
        except asyncio.CancelledError:
            raise
        except FlightsvcError as exc:  # an expected failure (a corrupt file): the consumer reports it
            error = exc
        except Exception as exc:  # the one boundary: hand the failure to the consumer
            log.exception("driver %s failed", self.driver_name)
            error = exc
        finally:
            self._end_streams(error)

    def _end_streams(self, error: BaseException | None) -> None:
        for q in (self._frame_slot, self._event_queue):
            if q is not None:
                q.close(error)

    # ------------------------------------------------------------------ iterators

    def _slot(self) -> LatestFrame[Frame]:
        if self._frame_slot is None:
            raise DriverError(self.driver_name, "use the source inside 'async with'")
        return self._frame_slot

    def _queue(self) -> BoundedEvents:
        self._slot()
        if self._event_queue is None:
            raise DriverError(self.driver_name, "events are not enabled on this source")
        return self._event_queue

    async def frames(self) -> AsyncIterator[Frame]:
        """Frames until the source ends; :class:`SourceStalledError` after ``timeout_s`` of none."""
        slot = self._slot()
        while True:
            try:
                frame = await slot.get(timeout_s=self._timeout_s)
            except EndOfStream:
                return
            yield frame

    async def events(self) -> AsyncIterator[EventPacket]:
        """Event packets until the source ends (same timeout rule as :meth:`frames`)."""
        queue = self._queue()
        while True:
            try:
                packet = await queue.get(timeout_s=self._timeout_s)
            except EndOfStream:
                return
            yield packet

    def drain_events(self) -> list[EventPacket]:
        return self._queue().drain()

    # ------------------------------------------------------------------ for subclasses

    async def _open(self) -> None:
        """Acquire resources (loop thread); raise :class:`DriverUnavailableError` if absent."""

    async def _close(self) -> None:
        """Release what :meth:`_open` acquired."""

    async def _produce(self) -> None:
        raise NotImplementedError


class ThreadedSource(QueuedSource):
    """A source fed by a blocking SDK call in a daemon thread (:meth:`_thread_main`), which
    enters the loop only through the queues' ``*_threadsafe`` methods. Exit sets ``_stop_flag``
    and waits at most 2 s for the thread (an SDK stuck in a read is left behind, daemonised)."""

    def __init__(self, *, with_events: bool, timeout_s: float, event_capacity: int,
                 sensor_size: tuple[int, int] | None = None) -> None:
        super().__init__(with_events=with_events, timeout_s=timeout_s,
                         event_capacity=event_capacity, sensor_size=sensor_size)
        self._stop_flag = threading.Event()
        self._thread: threading.Thread | None = None

    def _start(self) -> None:
        self._stop_flag.clear()
        self._thread = threading.Thread(target=self._thread_run, name=f"driver:{self.driver_name}",
                                        daemon=True)
        self._thread.start()

    def _thread_run(self) -> None:
        error: BaseException | None = None
        try:
            self._thread_main()
        except FlightsvcError as exc:  # expected (a camera that stopped): the consumer reports it
            error = exc
        except Exception as exc:  # the one boundary on the thread side
            log.exception("driver %s thread failed", self.driver_name)
            error = exc
        finally:
            for q in (self._frame_slot, self._event_queue):
                if q is not None:
                    q.close_threadsafe(error)

    async def _stop(self) -> None:
        self._stop_flag.set()
        thread, self._thread = self._thread, None
        if thread is None:
            return
        await asyncio.to_thread(thread.join, _JOIN_TIMEOUT_S)
        if thread.is_alive():
            log.warning("driver %s thread did not stop within %.1f s", self.driver_name,
                        _JOIN_TIMEOUT_S)
        self._end_streams(None)

    def _thread_main(self) -> None:
        raise NotImplementedError
