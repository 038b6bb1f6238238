"""Bounded hand-over between a producer (a task or a blocking SDK thread) and the event loop.

:class:`LatestFrame` is a one-slot, latest-wins mailbox: a new item replaces one the consumer has
not taken yet (counted in ``dropped``). With ``put(..., wait=True)`` (replay, as-fast-as-possible)
the producer instead waits until the slot is free, so nothing is lost and the run is
deterministic. :class:`BoundedQueue` / :class:`BoundedEvents` hold at most ``capacity`` units
(items, or events for event packets) and drop the oldest entries to make room, counting them.

Both are bound to the running loop when created (make them in ``__aenter__``). Producer threads
enter the loop through :func:`call_in_loop`, the one place where a thread crosses into asyncio
(``loop.call_soon_threadsafe``); every ``*_threadsafe`` method goes through it.
"""

from __future__ import annotations

import asyncio
import collections
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

from perception.events import EventPacket

__all__ = [
    "BoundedEvents",
    "BoundedQueue",
    "EndOfStream",
    "LatestFrame",
    "SourceStalledError",
    "call_in_loop",
]

T = TypeVar("T")


class EndOfStream(Exception):  # noqa: N818 - a signal, like StopAsyncIteration
    """The producer closed the stream and everything was taken."""


class SourceStalledError(TimeoutError):
    """No item arrived within the consumer's timeout (a camera that stopped delivering)."""

    def __init__(self, what: str, timeout_s: float) -> None:
        super().__init__(f"{what}: nothing received for {timeout_s:g} s")
        self.what = what
        self.timeout_s = timeout_s


def call_in_loop(loop: asyncio.AbstractEventLoop, fn: Callable[..., object], *args: object) -> bool:
    """Schedule ``fn(*args)`` on ``loop`` from any thread. ``False`` when the loop is closed
    (the producer thread should stop). The only thread → loop crossing in the drivers."""
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:  # loop closed: nobody is listening any more
        return False
    return True


class _Stream:
    """End-of-stream / error state and the consumer's wake-up, shared by both containers."""

    def __init__(self, what: str) -> None:
        self.what = what
        self._loop = asyncio.get_running_loop()
        self._ready = asyncio.Event()
        self._closed = False
        self._error: BaseException | None = None

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, error: BaseException | None = None) -> None:
        """End the stream (loop thread); ``error`` is raised to the consumer after the backlog."""
        if not self._closed:
            self._closed = True
            self._error = error
            self._ready.set()
            self._on_close()

    def close_threadsafe(self, error: BaseException | None = None) -> bool:
        return call_in_loop(self._loop, self.close, error)

    def _on_close(self) -> None:
        """Hook: release waiting producers."""

    def _end(self) -> EndOfStream:
        if self._error is not None:
            raise self._error
        return EndOfStream(self.what)

    async def _wait_ready(self, timeout_s: float | None) -> None:
        try:
            async with asyncio.timeout(timeout_s):
                await self._ready.wait()
        except TimeoutError:
            raise SourceStalledError(self.what, float(timeout_s or 0.0)) from None


class LatestFrame(_Stream, Generic[T]):
    """One-slot latest-wins mailbox (frames). ``received`` counts puts, ``dropped`` overwrites.

    ``taken_arrival_ns`` is the ``time.monotonic_ns()`` at which the item last taken was put in
    the slot (``None`` before the first take), so a consumer can tell how long a frame waited."""

    def __init__(self, what: str = "frames") -> None:
        super().__init__(what)
        self._has = False
        self._item: T | None = None
        self._item_ns = 0
        self.taken_arrival_ns: int | None = None
        self._free = asyncio.Event()
        self._free.set()
        self._pending: collections.deque[tuple[T, threading.Event]] = collections.deque()
        self.received = 0
        self.dropped = 0

    def put_nowait(self, item: T) -> None:
        """Store ``item``, replacing (and counting) one not yet taken. Ignored once closed."""
        if self._closed:
            return
        if self._has:
            self.dropped += 1
        self._item, self._has = item, True
        self._item_ns = time.monotonic_ns()
        self.received += 1
        self._free.clear()
        self._ready.set()

    async def put(self, item: T, *, wait: bool = False, timeout_s: float | None = None) -> None:
        """Loop-side put. With ``wait`` wait (at most ``timeout_s``) until the slot is free."""
        if wait:
            try:
                async with asyncio.timeout(timeout_s):
                    while self._has and not self._closed:
                        await self._free.wait()
            except TimeoutError:
                raise SourceStalledError(f"{self.what} consumer", float(timeout_s or 0.0)) from None
        self.put_nowait(item)

    def put_threadsafe(self, item: T, *, wait: bool = False,
                       stop: threading.Event | None = None) -> bool:
        """Thread-side put. With ``wait`` block until the item is in the slot, the stream is
        closed or ``stop`` is set (checked every 0.1 s). ``False``: stop producing."""
        if not wait:
            return call_in_loop(self._loop, self.put_nowait, item)
        placed = threading.Event()
        if not call_in_loop(self._loop, self._put_when_free, item, placed):
            return False
        while not placed.wait(0.1):
            if stop is not None and stop.is_set():
                return False
        return not self._closed

    def _put_when_free(self, item: T, placed: threading.Event) -> None:
        if self._closed or not self._has:
            self.put_nowait(item)
            placed.set()
        else:
            self._pending.append((item, placed))

    def _on_close(self) -> None:
        self._free.set()
        while self._pending:
            self._pending.popleft()[1].set()

    def get_nowait(self) -> T:
        """The item in the slot; :class:`EndOfStream` when closed and empty, ``LookupError`` when
        merely empty."""
        if self._has:
            item = self._item
            self._item, self._has = None, False
            self.taken_arrival_ns = self._item_ns
            if self._pending:
                nxt, placed = self._pending.popleft()
                self.put_nowait(nxt)
                placed.set()
            else:
                self._free.set()
                if not self._closed:
                    self._ready.clear()
            return item  # type: ignore[return-value]
        if self._closed:
            raise self._end()
        raise LookupError(f"{self.what}: empty")

    async def get(self, *, timeout_s: float | None = None) -> T:
        """Wait (at most ``timeout_s``, else :class:`SourceStalledError`) for the next item."""
        while True:
            try:
                return self.get_nowait()
            except LookupError:
                await self._wait_ready(timeout_s)


class BoundedQueue(_Stream, Generic[T]):
    """FIFO holding at most ``capacity`` units (``weight(item)`` each, default 1), dropping the
    oldest items to make room. Counters: ``received``/``dropped`` items, ``received_units`` /
    ``dropped_units``; :attr:`units` is what it holds now."""

    def __init__(self, capacity: int, what: str = "queue",
                 weight: Callable[[T], int] | None = None) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        super().__init__(what)
        self.capacity = capacity
        self._weight = weight if weight is not None else (lambda _item: 1)
        self._items: collections.deque[tuple[T, int]] = collections.deque()
        self._units = 0
        self.received = 0
        self.received_units = 0
        self.dropped = 0
        self.dropped_units = 0

    def __len__(self) -> int:
        return len(self._items)

    @property
    def units(self) -> int:
        """Units (events, for :class:`BoundedEvents`) queued now."""
        return self._units

    def put_nowait(self, item: T) -> None:
        """Append ``item`` (loop thread), dropping the oldest to stay within ``capacity``; an item
        larger than the capacity is kept alone. Ignored once closed."""
        if self._closed:
            return
        w = self._weight(item)
        while self._items and self._units + w > self.capacity:
            _, old = self._items.popleft()
            self._units -= old
            self.dropped += 1
            self.dropped_units += old
        self._items.append((item, w))
        self._units += w
        self.received += 1
        self.received_units += w
        self._ready.set()

    def put_threadsafe(self, item: T) -> bool:
        return call_in_loop(self._loop, self.put_nowait, item)

    def get_nowait(self) -> T:
        """Oldest item; :class:`EndOfStream` when closed and empty, ``LookupError`` when empty."""
        if self._items:
            item, w = self._items.popleft()
            self._units -= w
            if not self._items and not self._closed:
                self._ready.clear()
            return item
        if self._closed:
            raise self._end()
        raise LookupError(f"{self.what}: empty")

    def drain(self) -> list[T]:
        """Everything queued now, oldest first (never waits, never raises end-of-stream)."""
        out = []
        while self._items:
            out.append(self.get_nowait())
        return out

    async def get(self, *, timeout_s: float | None = None) -> T:
        while True:
            try:
                return self.get_nowait()
            except LookupError:
                await self._wait_ready(timeout_s)


class BoundedEvents(BoundedQueue[EventPacket]):
    """Event packets bounded by their total number of events (drop-oldest, counted)."""

    def __init__(self, capacity_events: int = 2_000_000, what: str = "events") -> None:
        super().__init__(capacity_events, what, weight=len)
