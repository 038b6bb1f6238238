"""The overload bench's event flood, the event queue's books under it, and the slowed tracker."""

from __future__ import annotations

import asyncio
import itertools
import time

import numpy as np
import pytest

from flightsvc.drivers import observations
from flightsvc.lab.event_flood import FLOOD_PACKET_EVENTS, EventFlood, merge_by_time
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.trackers.faults import SlowedTracker, slowed_factory
from perception.events import EVENT_DTYPE, EventPacket, make_events
from perception.types import BoxPx, Observation, TrackResult, TrackState


def test_the_flood_keeps_its_rate_its_window_and_its_seed() -> None:
    flood = EventFlood(1_234_567.0, 64, 48, seed=3, pool=1000)
    edges = [0, 1, 33_334, 66_667, 70_000, 1_000_000]  # uneven windows, one of 1 µs
    packets = [flood.events(a, b) for a, b in itertools.pairwise(edges)]
    for (a, b), ev in zip(itertools.pairwise(edges), packets, strict=True):
        assert ev.dtype == EVENT_DTYPE
        if ev.size:
            assert a <= ev["t"].min() and ev["t"].max() < b and (np.diff(ev["t"]) >= 0).all()
        assert ev["x"].max(initial=0) < 64 and ev["y"].max(initial=0) < 48
        assert set(np.unique(ev["p"])) <= {-1, 1}
    # the fractions a window does not take are owed to the next: the second holds its rate exactly
    assert flood.generated == sum(p.size for p in packets) == int(1_234_567.0)
    again = EventFlood(1_234_567.0, 64, 48, seed=3, pool=1000)
    assert np.array_equal(again.events(0, 1_000_000)["x"], np.concatenate(packets)["x"])
    assert flood.events(5, 5).size == 0
    # a long window (rendering fell seconds behind) comes as many small packets, never one huge
    big = EventFlood(2e7, 64, 48, pool=1000)
    wins = big.windows(0, 2_000_000)
    assert wins[0][0] == 0 and wins[-1][1] == 2_000_000
    assert all(b == c for (_, b), (c, _) in itertools.pairwise(wins))
    assert max(big.events(a, b).size for a, b in wins) <= FLOOD_PACKET_EVENTS
    assert big.windows(10, 11) == [(10, 11)] and EventFlood(1.0, 8, 8).windows(0, 5) == [(0, 5)]
    with pytest.raises(ValueError, match="event_flood_hz"):
        EventFlood(float("nan"), 64, 48)


def test_merge_by_time_equals_a_stable_sort() -> None:
    rng = np.random.default_rng(0)
    a = make_events(np.sort(rng.integers(0, 100, 50)), rng.integers(0, 8, 50), rng.integers(0, 8, 50),
                    np.ones(50))
    b = make_events(np.sort(rng.integers(0, 100, 70)), rng.integers(0, 8, 70), rng.integers(0, 8, 70),
                    -np.ones(70))
    both = np.concatenate([a, b])
    expect = both[np.argsort(both["t"], kind="stable")]
    assert np.array_equal(merge_by_time(a, b), expect)
    assert merge_by_time(a, b[:0]) is a and merge_by_time(a[:0], b) is b


def test_a_flooded_queue_drops_oldest_and_its_books_balance() -> None:
    """A consumer slower than the camera under 2 M events/s with a 30,000-event queue: events are
    dropped, and every event received was handed on, dropped or is still queued."""
    src = SyntheticSource(width=64, height=48, fps=20.0, duration_s=1.0, realtime=True,
                          event_flood_hz=2e6, event_capacity=30_000)
    assert src.has_events and src.sensor_size == (64, 48)

    async def main() -> tuple[int, int]:
        handed = frames = 0
        async with src:
            async for obs in observations(src, src):
                frames += 1
                handed += len(obs.events) if obs.events is not None else 0
                await asyncio.sleep(0.15)  # a 6-7 fps tracker
        return handed, frames

    handed, frames = asyncio.run(main())
    st = src.stats
    assert frames < 15 and st.frames_dropped > 0
    assert st.events_dropped > 0 and st.event_packets_dropped > 0
    assert st.events_received == handed + st.events_dropped + st.events_queued
    assert st.events_received >= 1.5e6  # ~2 M over the second (the first frame has none)


def test_the_synthetic_flood_merges_with_simulated_events() -> None:
    src = SyntheticSource(width=64, height=48, fps=20.0, duration_s=0.3, realtime=False,
                          events=True, event_flood_hz=1e5)
    plain = SyntheticSource(width=64, height=48, fps=20.0, duration_s=0.3, realtime=False, events=True)

    async def packets(s: SyntheticSource) -> list[int]:
        async with s:
            return [len(o.events) for o in [o async for o in observations(s, s)][1:]
                    if o.events is not None]

    flooded, base = asyncio.run(packets(src)), asyncio.run(packets(plain))
    assert [f - b for f, b in zip(flooded, base, strict=True)] == [5000] * len(base)


class _Counting:
    name = "counting"

    def __init__(self) -> None:
        self.updates = 0
        self.extra = "kept"

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        pass

    def update(self, obs: Observation) -> TrackResult:
        self.updates += 1
        return TrackResult(obs.t_us, None, 0.0, TrackState.LOST)


def test_the_slowed_tracker_pads_every_call_to_its_period() -> None:
    slept: list[float] = []
    inner = _Counting()
    slow = SlowedTracker(inner, 0.2, sleep=slept.append)
    obs = Observation(0, events=EventPacket(np.empty(0, dtype=EVENT_DTYPE), 4, 4, 0, 0))
    slow.initialize(obs, BoxPx(0, 0, 4, 4))
    assert slow.update(obs).state is TrackState.LOST and inner.updates == 1
    assert len(slept) == 2 and all(0.19 < s <= 0.2 for s in slept)
    assert slow.name == "counting" and slow.extra == "kept"  # the wrapped tracker's attributes
    real = SlowedTracker(_Counting(), 0.02)
    t0 = time.perf_counter()
    real.update(obs)
    assert time.perf_counter() - t0 >= 0.02  # a lower bound only: sleeping never ends early
    assert isinstance(slowed_factory(lambda _spec: _Counting(), 0.1)("x"), SlowedTracker)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="period"):
            SlowedTracker(_Counting(), bad)
