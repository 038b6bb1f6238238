"""The service's stages on their own: a fake link, a fake clock, a stub tracker, no sockets or threads."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from service_fakes import FakeLink, FakeSource, H, InlineExecutor, W, fake_actuator, received

from flightsvc.drivers import DriverError, SourceStats
from flightsvc.recording import CommandKind
from flightsvc.service.act import Actuator, Outbox
from flightsvc.service.observe import Intake
from flightsvc.service.perceive import Perceiver
from flightsvc.service.publish import Vitals, collect_stats, health
from flightsvc.stats import ServiceStats
from mav_bridge import Codec
from mav_bridge.messages import MsgId
from mav_bridge.transport import TransportStats
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState


class StubTracker:
    """Moves the box 1 px right per update; records what it was given."""

    def __init__(self, serial: int) -> None:
        self.name = f"stub-{serial}"
        self.serial = serial
        self.box: BoxPx | None = None
        self.seen: list[int] = []
        self.on_initialize: Callable[[], None] | None = None

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box
        if self.on_initialize is not None:
            self.on_initialize()

    def update(self, obs: Observation) -> TrackResult:
        assert self.box is not None
        self.seen.append(int(obs.frame.image[0, 0]) if obs.frame is not None else -1)
        self.box = BoxPx(self.box.x + 1, self.box.y, self.box.w, self.box.h)
        return TrackResult(obs.t_us, self.box, 0.9, TrackState.TRACKING)


def _obs(t_us: int, value: int = 0) -> Observation:
    return Observation(t_us, Frame(t_us, np.full((H, W), value, np.uint8), Modality.GRAY), None)


def _perceiver(**kw: Any) -> tuple[Perceiver, list[StubTracker]]:
    built: list[StubTracker] = []

    def factory(name: str) -> StubTracker:
        assert name == "stub"
        built.append(StubTracker(len(built)))
        return built[-1]

    p = Perceiver("stub", factory, kw.pop("stats", ServiceStats()), executor=InlineExecutor(), threads=None,
                  **kw)
    p.start()
    return p, built


# ------------------------------------------------------------------------------ perceive

def test_a_command_takes_effect_on_the_next_frame_then_the_tracker_updates() -> None:
    stats = ServiceStats()
    p, built = _perceiver(stats=stats)
    assert asyncio.run(p.process(_obs(0))) == (None, None)  # not tracking: no result
    box = BoxPx(10, 20, 8, 6)
    p.command(box)
    result, command = asyncio.run(p.process(_obs(100)))
    assert command is not None and command.kind is CommandKind.RECTANGLE and command.t_us == 100
    assert result == TrackResult(100, box, 1.0, TrackState.TRACKING)  # the commanded box itself
    result, command = asyncio.run(p.process(_obs(200)))
    assert command is None and result is not None and result.box == BoxPx(11, 20, 8, 6)
    p.command(None)
    result, command = asyncio.run(p.process(_obs(300)))
    assert result is None and command is not None and command.kind is CommandKind.STOP
    assert p.last is None and p.tracker is None
    assert stats.stage("track").count == 1      # the one update, timed in the worker
    assert len(built) == 2                      # the tracker, and a fresh spare for the next command


def test_a_stop_while_the_tracker_starts_wins() -> None:
    p, _ = _perceiver()
    p.command(BoxPx(10, 20, 8, 6))

    def stop_arrives() -> None:  # the operator's stop lands while initialize() runs
        p.command(None)

    real_factory = p._factory

    def factory(name: str) -> StubTracker:
        t = real_factory(name)
        assert isinstance(t, StubTracker)
        t.on_initialize = stop_arrives
        return t

    p._factory = factory
    asyncio.run(p.process(_obs(0)))
    assert p.tracker is None  # not installed: a stop came after the command
    assert asyncio.run(p.process(_obs(100)))[0] is None


def test_warm_up_runs_a_tracker_that_then_starts_the_first_command() -> None:
    p, built = _perceiver()
    p.warm_up(_obs(0, value=7))
    assert len(built) == 1                     # one build, as without warm-up
    assert built[0].seen == [7, 7]             # initialised and updated twice on the first frame
    p.command(BoxPx(10, 20, 8, 6))
    asyncio.run(p.process(_obs(100)))
    assert p.tracker is built[0]               # the warmed-up tracker, started afresh on the command
    assert p.tracker.box == BoxPx(10, 20, 8, 6)
    assert len(built) == 2                     # and a fresh spare for the next command is on its way
    p.command(BoxPx(50, 20, 8, 6))
    asyncio.run(p.process(_obs(200)))
    assert p.tracker is built[1]


def test_a_tracker_that_repairs_its_input_shows_the_perceiver_what_it_saw() -> None:
    from perception.enhance import EnhanceConfig, EnhancedTracker, RegionEnhancer

    rng = np.random.default_rng(0)
    scene = cv2.resize(rng.uniform(60, 200, (H // 8, W // 8)).astype(np.uint8), (W, H),
                       interpolation=cv2.INTER_NEAREST)
    dark = np.clip(((scene / 255.0) ** 2.2 / 50) ** (1 / 2.2) * 255, 0, 255).astype(np.uint8)
    stubs: list[StubTracker] = []

    def factory(name: str) -> EnhancedTracker:
        stubs.append(StubTracker(len(stubs)))
        return EnhancedTracker(stubs[-1], RegionEnhancer(EnhanceConfig(method="classical", keypoints="rgb")))

    p = Perceiver("stub", factory, ServiceStats(), executor=InlineExecutor(), threads=None)
    p.start()
    frame = lambda t, img: Observation(t, Frame(t, img, Modality.GRAY), None)  # noqa: E731
    p.command(BoxPx(20, 10, 12, 10))
    asyncio.run(p.process(frame(0, scene)))
    assert p.seen is None  # a start, not an update
    for t in (100, 200, 300):
        asyncio.run(p.process(frame(t, scene)))
        assert p.seen is not None and p.seen.region is None  # well exposed: nothing repaired
    asyncio.run(p.process(frame(400, dark)))
    assert p.seen is not None and p.seen.region is not None
    x, y, w, h = p.seen.region
    assert p.seen.obs.frame is not None
    repaired = p.seen.obs.frame.image[y:y + h, x:x + w].astype(float)
    truth = scene[y:y + h, x:x + w].astype(float)
    assert np.abs(repaired - truth).mean() < 0.3 * np.abs(dark[y:y + h, x:x + w] - truth).mean()


# ------------------------------------------------------------------------------ act

def _actuator(clock: list[int], **cfg: Any) -> tuple[Actuator, FakeLink, list[tuple[str, float]]]:
    observed: list[tuple[str, float]] = []
    act, link = fake_actuator(lambda: clock[0], lambda stage, ms: observed.append((stage, ms)), **cfg)
    return act, link, observed


def test_actuator_steers_the_gimbal_on_a_tracked_box_and_times_the_status() -> None:
    clock = [1_000_000]
    act, link, observed = _actuator(clock)
    ask = mavlink2.MAVLink_command_long_message(1, 100, 511, 0, 275, 50_000, 0, 0, 0, 0, 0)
    for msg in received(ask, src=(255, 190)):  # SET_MESSAGE_INTERVAL 275 at 20 Hz, as QGC does
        act.on_message(msg, clock[0], clock[0], live=True)
    act.track_started(BoxPx(100, 50, 10, 10), clock[0], point=False)
    assert "COMMAND_LONG" in link.types()       # DO_GIMBAL_MANAGER_CONFIGURE: take control
    for _ in range(5):
        clock[0] += 50_000
        act.publish(TrackResult(clock[0], BoxPx(100, 50, 10, 10), 0.9, TrackState.TRACKING),
                    clock[0], clock[0], clock[0], origin_ns=(clock[0] - 20_000) * 1000)
        act.tick(clock[0])
    rates = [m for m, _ in link.sent if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]
    assert rates and rates[-1].yaw_rate > 0     # target right of centre: yaw right
    statuses = [m for m, _ in link.sent if m.get_msgId() == MsgId.CAMERA_TRACKING_IMAGE_STATUS]
    assert len(statuses) >= 4                   # the GCS asked for the 275 stream at 20 Hz
    assert statuses[-1].tracking_status == mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    timed = [ms for stage, ms in observed if stage == "frame_to_status"]
    assert timed and all(ms == pytest.approx(20.0) for ms in timed)  # frame arrival 20 ms earlier


def test_actuator_stops_steering_when_lost_and_releases_after_the_timeout() -> None:
    clock = [1_000_000]
    act, _, _ = _actuator(clock, release_after_lost_s=1.0)
    act.track_started(BoxPx(100, 50, 10, 10), clock[0], point=False)
    act.publish(TrackResult(clock[0], BoxPx(100, 50, 10, 10), 0.9, TrackState.TRACKING),
                clock[0], clock[0], clock[0], origin_ns=0)
    assert act.gimbal.command.moving
    clock[0] += 50_000
    act.publish(TrackResult(clock[0], None, 0.0, TrackState.LOST), clock[0], clock[0], clock[0], 0)
    assert not act.gimbal.command.moving        # zero rates at once
    released_before = act.gimbal.stats.release_sent
    clock[0] += 1_100_000                       # past release_after_lost_s
    act.publish(TrackResult(clock[0], None, 0.0, TrackState.LOST), clock[0], clock[0], clock[0], 0)
    assert act.gimbal.stats.release_sent == released_before + 1


def test_outbox_times_the_first_status_after_a_result_once() -> None:
    now = [5_000]
    observed: list[tuple[str, float]] = []
    out = Outbox(lambda stage, ms: observed.append((stage, ms)), clock_ns=lambda: now[0] * 1000)
    link = FakeLink()
    out.link = link
    (status,) = received(mavlink2.MAVLink_camera_tracking_image_status_message(
        0, 0, 0, math.nan, math.nan, math.nan, 0.1, 0.1, 0.2, 0.2))
    out.frame_result(origin_ns=1_000 * 1000)
    out.send([status], (1, 100))
    out.send([status], (1, 100))                # the second carries no new result
    assert observed == [("frame_to_status", pytest.approx(4.0))]
    assert len(link.sent) == 2
    out.link = None
    out.send([status], (1, 100))                # no link: nothing sent, nothing raised
    assert len(link.sent) == 2


# ------------------------------------------------------------------------------ observe



def test_intake_times_the_hand_off_from_the_driver_slot() -> None:
    stats = ServiceStats()
    frames = [Frame(t, np.zeros((H, W), np.uint8), Modality.GRAY) for t in (0, 50_000)]
    src = FakeSource(frames, arrival_ns=1_000_000)
    intake = Intake(src, stats, clock_ns=lambda: 4_000_000)  # taken 3 ms after arrival

    async def take() -> list[Observation | None]:
        stream = intake.stream()
        return [await intake.next(stream) for _ in range(3)]

    got = asyncio.run(take())
    assert [o.t_us if o is not None else None for o in got] == [0, 50_000, None]
    assert intake.origin_ns == 1_000_000
    assert stats.stage("capture").count == 2
    assert stats.stage("capture").quantile(0.5) == pytest.approx(3.0, rel=0.1)
    assert stats.counter("frames") == 2


def test_intake_turns_a_stalled_source_into_a_driver_error() -> None:
    src = FakeSource([], arrival_ns=None, stall=True)
    intake = Intake(src, ServiceStats())

    async def take() -> None:
        await intake.next(intake.stream())

    with pytest.raises(DriverError, match="nothing received for 2 s"):
        asyncio.run(take())


# ------------------------------------------------------------------------------ publish

def test_health_reports_the_parts() -> None:
    stats = ServiceStats()
    src = FakeSource([], arrival_ns=None)
    src.stats = SourceStats(frames_received=10, frames_dropped=3)
    v = Vitals(source=src, codec=Codec(1, 100), frame_errors=2,  # type: ignore[arg-type]
               last=TrackResult(0, None, 0.0, TrackState.LOST), perception_cpu_s=1.5,
               link_configured=True, autopilot_hb_ns=0)
    collect_stats(stats, v, now_ns=10**9)       # heartbeat 1 s old: link up
    doc = health(stats, v, [], 0)
    assert doc["state"] == "lost" and doc["frame_errors"] == 2
    assert doc["source"] == {"name": "fake", "frames_received": 10, "frames_dropped": 3,
                             "event_packets_dropped": 0, "events_dropped": 0, "down": None,
                             "restarts": 0}
    assert stats.counter("frames_dropped") == 3
    collect_stats(stats, v, now_ns=10 * 10**9)  # 10 s old: down
    assert health(stats, v, [], 0)["links"] == {"mavlink": False}
    assert health(stats, v, [], 0)["mavlink"]["link_up"] is None  # no transport yet
    # a TCP/serial transport that lost its link twice and dropped 3 messages meanwhile
    v.link = SimpleNamespace(link_up=False, stats=TransportStats(reconnects=2, tx_dropped_link_down=3))  # type: ignore[assignment]
    collect_stats(stats, v, now_ns=10 * 10**9)
    doc = health(stats, v, [], 0)
    assert doc["mavlink"]["link_up"] is False and doc["mavlink"]["reconnects"] == 2
    assert stats.counter("mavlink_reconnects") == 2 and stats.counter("mavlink_link_down_dropped") == 3


def test_a_tracker_that_times_its_phases_feeds_the_voxelise_stage() -> None:
    stats = ServiceStats()
    p, built = _perceiver(stats=stats)
    p.command(BoxPx(10, 20, 8, 6))
    asyncio.run(p.process(_obs(0)))
    tracker = p.tracker
    assert isinstance(tracker, StubTracker)
    tracker.last_phase_ms = {"voxelise": 1.5}  # type: ignore[attr-defined]
    asyncio.run(p.process(_obs(100)))
    assert stats.stage("voxelise").count == 1
    assert stats.stage("voxelise").quantile(0.5) == pytest.approx(1.5, rel=0.3)
    assert built  # built by the factory, as the service builds them


class FlakyTracker(StubTracker):
    """Raises on the updates whose index is in ``fail_on``."""

    fail_on: frozenset[int] = frozenset()

    def update(self, obs: Observation) -> TrackResult:
        if len(self.seen) in self.fail_on:
            self.seen.append(-2)
            raise RuntimeError("numerical trouble")
        return super().update(obs)


def test_a_tracker_that_raises_is_restarted_on_its_last_reliable_box(
        caplog: pytest.LogCaptureFixture) -> None:
    built: list[StubTracker] = []

    def factory(name: str) -> StubTracker:
        t = FlakyTracker(len(built))
        t.fail_on = frozenset({1, 2}) if not built else frozenset()
        built.append(t)
        return t

    p = Perceiver("flaky", factory, ServiceStats(), executor=InlineExecutor(), threads=None)
    p.start()
    p.command(BoxPx(10, 20, 8, 6))
    asyncio.run(p.process(_obs(0)))              # initialise
    first = asyncio.run(p.process(_obs(100)))[0]  # update 0: fine, box moved to x = 11
    assert first is not None and first.box == BoxPx(11, 20, 8, 6)
    with caplog.at_level("DEBUG", logger="flightsvc.service.perceive"):
        failed = asyncio.run(p.process(_obs(200)))[0]  # update 1 raises
        assert failed is not None and failed.state is TrackState.COASTING
        assert failed.box == BoxPx(11, 20, 8, 6)      # held on the last reliable box
        restarted = asyncio.run(p.process(_obs(300)))[0]  # a fresh tracker on that box
        assert restarted is not None and restarted.state is TrackState.COASTING
        assert p.tracker is not built[0] and isinstance(p.tracker, StubTracker)
        assert p.tracker.box == BoxPx(11, 20, 8, 6)
        after = asyncio.run(p.process(_obs(400)))[0]  # and it tracks on
    assert after is not None and after.state is TrackState.TRACKING and after.box == BoxPx(12, 20, 8, 6)
    assert p.failures == 1
    tracebacks = [r for r in caplog.records if r.exc_info is not None]
    assert len(tracebacks) == 1                      # logged once, with the traceback


def test_a_tracker_that_fails_before_it_tracked_anything_gives_the_target_up() -> None:
    def factory(name: str) -> StubTracker:
        t = FlakyTracker(0)
        t.fail_on = frozenset({0})
        return t

    p = Perceiver("flaky", factory, ServiceStats(), executor=InlineExecutor(), threads=None)
    p.start()
    p.command(BoxPx(10, 20, 8, 6))
    asyncio.run(p.process(_obs(0)))
    # the command box itself counts as reliable: restarted there
    failed = asyncio.run(p.process(_obs(100)))[0]
    assert failed is not None and failed.state is TrackState.COASTING and p.failures == 1


def test_intake_drops_frames_whose_time_runs_backwards() -> None:
    stats = ServiceStats()
    times = [0, 50_000, 50_000, 30_000, 100_000]  # a repeat and a clock jump back
    src = FakeSource([Frame(t, np.zeros((H, W), np.uint8), Modality.GRAY) for t in times], arrival_ns=None)
    intake = Intake(src, stats)

    async def take() -> list[int]:
        stream = intake.stream()
        out = []
        while (obs := await intake.next(stream)) is not None:
            out.append(obs.t_us)
        return out

    assert asyncio.run(take()) == [0, 50_000, 100_000]
    assert stats.counter("frames_out_of_order") == 2 and stats.counter("frames") == 3
