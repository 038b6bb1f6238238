"""Event floods for the overload bench: a sensor in a flickering or very bright scene can emit tens
of millions of events per second, far more than the tracker can use. :class:`EventFlood` adds
``rate_hz`` events per second, spread evenly in time and uniformly over the sensor with random
polarity (seeded), to a window's packet, so the service's bounded event queue, its drop counters
and the cost of a full queue can be measured (``--option event_flood_hz=2e7`` of the synthetic
driver, ``flightsvc bench overload``).

The coordinates come from a pool drawn once, reused cyclically: drawing 50 M random triples per
second would measure the random generator, not the service.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt

from perception.events import EVENT_DTYPE, EventPacket

EventArray = npt.NDArray[np.void]

__all__ = ["FLOOD_PACKET_EVENTS", "EventFlood", "merge_by_time"]

_POOL = 1 << 21
"""Pooled (x, y, p) triples: 2 M, 26 MB."""

FLOOD_PACKET_EVENTS = 250_000
"""Most events in one flooded packet (:meth:`EventFlood.windows`): a camera driver delivers small
packets, and the service's queue bound (in events) can only drop whole packets."""


def merge_by_time(a: EventArray, b: EventArray) -> EventArray:
    """The events of ``a`` and ``b`` (each sorted by ``t``) in one array sorted by ``t``; on equal
    times ``a``'s come first. Linear: no sort."""
    if not b.size:
        return a
    if not a.size:
        return b
    pos = np.searchsorted(a["t"], b["t"], side="right") + np.arange(b.size)
    out = np.empty(a.size + b.size, dtype=EVENT_DTYPE)
    keep = np.ones(out.size, dtype=bool)
    keep[pos] = False
    out[pos] = b
    out[keep] = a
    return out


class EventFlood:
    """``rate_hz`` extra events per second on a ``width`` x ``height`` sensor. Not thread-safe:
    one producer. :attr:`generated` counts the events added so far."""

    def __init__(self, rate_hz: float, width: int, height: int, *, seed: int = 0,
                 pool: int = _POOL) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"event_flood_hz must be finite and > 0, got {rate_hz}")
        if width <= 0 or height <= 0 or pool < 1:
            raise ValueError(f"bad flood sensor {width}x{height} or pool {pool}")
        rng = np.random.default_rng(seed)
        self.rate_hz = float(rate_hz)
        self.width, self.height = int(width), int(height)
        self._pool = np.zeros(pool, dtype=EVENT_DTYPE)
        self._pool["x"] = rng.integers(0, width, pool)
        self._pool["y"] = rng.integers(0, height, pool)
        self._pool["p"] = rng.choice(np.array([-1, 1], dtype=np.int8), pool)
        self._next = 0
        self._owed = 0.0
        self.generated = 0

    def windows(self, t0_us: int, t1_us: int,
                max_events: int = FLOOD_PACKET_EVENTS) -> list[tuple[int, int]]:
        """``[t0_us, t1_us)`` cut evenly into windows of at most about ``max_events`` flood events
        each (one window at least, however short)."""
        n = self.rate_hz * max(0, t1_us - t0_us) / 1e6
        k = max(1, min(math.ceil(n / max_events), max(1, t1_us - t0_us)))
        edges = [t0_us + (t1_us - t0_us) * i // k for i in range(k + 1)]
        return list(itertools.pairwise(edges))

    def events(self, t0_us: int, t1_us: int) -> EventArray:
        """The flood's events of ``[t0_us, t1_us)``, sorted, evenly spaced (the fraction of an
        event a window does not take is carried to the next)."""
        span = t1_us - t0_us
        if span <= 0:
            return np.empty(0, dtype=EVENT_DTYPE)
        exact = self.rate_hz * span / 1e6 + self._owed
        n = int(exact)
        self._owed = exact - n
        out = np.empty(n, dtype=EVENT_DTYPE)
        size = EVENT_DTYPE.itemsize  # copied as bytes: 3x faster than field by field
        dst, src = out.view(np.uint8), self._pool.view(np.uint8)
        done = 0
        while done < n:  # the pool, cyclically
            take = min(n - done, self._pool.size - self._next)
            dst[done * size:(done + take) * size] = src[self._next * size:(self._next + take) * size]
            done += take
            self._next = (self._next + take) % self._pool.size
        out["t"] = t0_us + (np.arange(n, dtype=np.int64) * span) // max(n, 1)
        self.generated += n
        return out

    def add(self, packet: EventPacket | None, t0_us: int, t1_us: int) -> EventPacket:
        """``packet`` (the scene's events of the window, or ``None``) with the flood's merged in."""
        flood = self.events(t0_us, t1_us)
        scene = packet.events if packet is not None else np.empty(0, dtype=EVENT_DTYPE)
        return EventPacket(merge_by_time(scene, flood), self.width, self.height, t0_us, t1_us)
