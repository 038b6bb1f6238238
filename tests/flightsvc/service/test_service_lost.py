"""LOST and REDETECTED through the service's stages: a scripted stub tracker, a fake link, a fake
clock and a fake autopilot that ACKs the gimbal's CONFIGUREs; no sockets, no threads.

The script: TRACKING, LOST for ``k`` frames, REDETECTED, TRACKING. Frames are 50 ms apart on the
simulated clock; everything is asserted on frame indices, message counts and simulated time.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from service_fakes import FakeLink, H, InlineExecutor, W, fake_actuator, received

from flightsvc.mqtt import encode_track
from flightsvc.recording import Recorder, read_tracks
from flightsvc.service.act import Actuator
from flightsvc.service.perceive import Perceiver
from flightsvc.stats import ServiceStats
from mav_bridge.messages import MavCmd, MavMessage, MsgId
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState

T, L, R = TrackState.TRACKING, TrackState.LOST, TrackState.REDETECTED
FRAME_US = 50_000
START_BOX = BoxPx(110, 55, 10, 10)   # right of the image centre: the gimbal yaws right on it
IDLE = mavlink2.CAMERA_TRACKING_STATUS_FLAGS_IDLE
ACTIVE = mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
ERROR = mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ERROR
SETPOINT = "GIMBAL_MANAGER_SET_PITCHYAW"  # the fake autopilot's heartbeat says ArduPilot


def _obs(t_us: int) -> Observation:
    return Observation(t_us, Frame(t_us, np.zeros((H, W), np.uint8), Modality.GRAY), None)


def _actuator(now_us: int, **cfg: Any) -> tuple[Actuator, FakeLink]:
    """An actuator on a fake link at ``now_us`` that has seen an ArduPilot quadrotor's heartbeat."""
    return fake_actuator(lambda: now_us, **cfg)


def script(k: int, before: int = 5, after: int = 5) -> list[TrackState]:
    """TRACKING x ``before``, LOST x ``k``, REDETECTED, TRACKING x ``after``."""
    return [T] * before + [L] * k + [R] + [T] * after


class ScriptedTracker:
    """Reports the states of ``states`` in turn (TRACKING after them); its box moves 1 px right per
    update while it has one; LOST carries no box. Updates whose index is in ``fail_on`` raise."""

    def __init__(self, states: Sequence[TrackState], fail_on: frozenset[int] = frozenset(),
                 lost_box: bool = False) -> None:
        self.name = "scripted"
        self.states, self.fail_on, self.lost_box = list(states), fail_on, lost_box
        self.box = START_BOX
        self.updates = 0
        self.initialized: list[BoxPx] = []

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box
        self.initialized.append(box)

    def update(self, obs: Observation) -> TrackResult:
        i, self.updates = self.updates, self.updates + 1
        if i in self.fail_on:
            raise RuntimeError("numerical trouble")
        state = self.states[i] if i < len(self.states) else T
        self.box = BoxPx(self.box.x + 1, self.box.y, self.box.w, self.box.h)
        if state is L:  # a tracker may hand its stale box along with LOST: the service drops it
            return TrackResult(obs.t_us, self.box if self.lost_box else None, 0.1, L)
        return TrackResult(obs.t_us, self.box, 0.8, state)


def _perceiver(tracker: ScriptedTracker) -> Perceiver:
    p = Perceiver("scripted", lambda _name: tracker, ServiceStats(), executor=InlineExecutor(),
                  threads=None)
    p.start()
    return p


# ------------------------------------------------------------------------------ perceive


def test_a_lost_result_has_no_box_and_is_never_the_reliable_box() -> None:
    tracker = ScriptedTracker(script(3), lost_box=True)
    p = _perceiver(tracker)
    p.command(START_BOX)
    results = [asyncio.run(p.process(_obs(i * FRAME_US)))[0] for i in range(11)]
    states = [r.state if r is not None else None for r in results]
    assert states == [T, T, T, T, T, T, L, L, L, R, T]   # the command frame, then the script
    assert all(r is not None and r.box is None for r in results[6:9])  # the stale box dropped
    assert p.last is not None and p.last.state is T and not p.gave_up


def test_a_failure_while_lost_gives_the_target_up_instead_of_restarting_on_a_stale_box() -> None:
    tracker = ScriptedTracker(script(4), fail_on=frozenset({7}))  # the third LOST update raises
    p = _perceiver(tracker)
    p.command(START_BOX)
    results = [asyncio.run(p.process(_obs(i * FRAME_US)))[0] for i in range(9)]
    failed = results[8]
    assert failed is not None and failed.state is L and failed.box is None
    assert p.tracker is None and p.gave_up and p.failures == 1
    assert tracker.initialized == [START_BOX]  # never restarted on the box from before the loss
    assert asyncio.run(p.process(_obs(9 * FRAME_US)))[0] is None  # given up: no more results
    p.command(START_BOX)                       # the next command starts afresh
    assert not p.gave_up


def test_a_failure_after_redetection_restarts_on_the_redetected_box() -> None:
    tracker = ScriptedTracker(script(3, before=1), fail_on=frozenset({5}))  # 1 T, 3 L, R, then raises
    p = _perceiver(tracker)
    p.command(START_BOX)
    results = [asyncio.run(p.process(_obs(i * FRAME_US)))[0] for i in range(8)]
    redetected, coasting, restarted = results[5], results[6], results[7]
    assert redetected is not None and redetected.state is R and redetected.box is not None
    assert coasting is not None and coasting.state is TrackState.COASTING
    assert coasting.box == redetected.box      # held on the re-detected box, not a stale one
    assert restarted is not None and tracker.initialized == [START_BOX, redetected.box]
    assert not p.gave_up


# ------------------------------------------------------------------------------ act


@dataclass
class FrameLog:
    """What one processed frame produced."""

    state: TrackState | None
    msgs: list[Any]             # pymavlink messages (fields as attributes)
    status: Any                 # CAMERA_TRACKING_IMAGE_STATUS asked for right after the frame
    payload: dict[str, Any]     # the MQTT track message of the frame
    moving: bool                # the gimbal's rate command after the frame
    geo: bool                   # a geolocation was reported for the frame

    def named(self, name: str) -> list[Any]:
        return [m for m in self.msgs if m.get_type() == name]


@dataclass
class Flight:
    frames: list[FrameLog] = field(default_factory=list)
    release_frames: list[int] = field(default_factory=list)  # frames that sent a release CONFIGURE
    take_frames: list[int] = field(default_factory=list)     # frames that sent a take CONFIGURE
    first_lost_us: int | None = None
    release_us: int | None = None


def _telemetry(t_ms: int) -> list[Any]:
    """A vehicle hovering 100 m above home with its gimbal 60 degrees down (fresh each frame)."""
    half = math.radians(-60.0) / 2
    return [
        mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink2.MAVLink_global_position_int_message(t_ms, 473977420, 85455940, 588_000, 100_000,
                                                     0, 0, 0, 0),
        mavlink2.MAVLink_gimbal_device_attitude_status_message(
            1, 100, t_ms, 0, [math.cos(half), 0.0, math.sin(half), 0.0], math.nan, math.nan,
            math.nan, 0, math.nan, math.nan, 0),
    ]


def _ask(act: Actuator, clock: int, *params: float) -> list[MavMessage]:
    """A ground station's COMMAND_LONG to the camera; the component's replies."""
    cmd = mavlink2.MAVLink_command_long_message(1, 100, int(params[0]), 0, *params[1:])
    replies: list[MavMessage] = []
    for msg in received(cmd, src=(255, 190)):
        replies += act.on_message(msg, clock, clock, live=True)[0]
    return replies


def _status_now(act: Actuator, clock: int) -> Any:
    """REQUEST_MESSAGE(275): what the camera component reports at this moment."""
    replies = _ask(act, clock, MavCmd.REQUEST_MESSAGE, MsgId.CAMERA_TRACKING_IMAGE_STATUS, 0, 0, 0, 0, 0, 0)
    (status,) = [m for m in replies if m.get_msgId() == MsgId.CAMERA_TRACKING_IMAGE_STATUS]
    return status


def _ack_configures(act: Actuator, link: FakeLink, since: int, clock: int) -> tuple[bool, bool]:
    """The fake autopilot ACKs every DO_GIMBAL_MANAGER_CONFIGURE sent since ``since``; returns
    whether a take (our ids) and a release (-3) were among them."""
    took = released = False
    sent: list[Any] = [m for m, _ in link.sent[since:]]
    for msg in sent:
        if msg.get_type() == "COMMAND_LONG" and msg.command == MavCmd.DO_GIMBAL_MANAGER_CONFIGURE:
            released |= msg.param1 == -3
            took |= msg.param1 == 1
            ack = mavlink2.MAVLink_command_ack_message(msg.command, 0, 0, 0, 1, 100)
            for m in received(ack):
                act.on_message(m, clock, clock, live=True)
    return took, released


@dataclass
class Rig:
    act: Actuator
    link: FakeLink
    perceiver: Perceiver
    recorder: Recorder


def _rig(states: Sequence[TrackState], tmp_path: Path, release_after_lost_s: float, now: int) -> Rig:
    """The stages after the GCS asked for the 275/276 streams at 20 Hz and commanded START_BOX
    (the fake autopilot has ACKed the gimbal's take-control)."""
    act, link = _actuator(now, release_after_lost_s=release_after_lost_s,
                          follow_target_sysid=42, landing_target=True)
    for msg_id in (MsgId.CAMERA_TRACKING_IMAGE_STATUS, MsgId.CAMERA_TRACKING_GEO_STATUS):
        _ask(act, now, MavCmd.SET_MESSAGE_INTERVAL, msg_id, FRAME_US, 0, 0, 0, 0, 0)
    p = _perceiver(ScriptedTracker(states))
    p.command(START_BOX)
    act.track_started(START_BOX, now, point=False)
    _ack_configures(act, link, 0, now)
    rec = Recorder(tmp_path / "rec", width=W, height=H, modality=Modality.GRAY, fps=20.0)
    rec.open()
    return Rig(act, link, p, rec)


def _frame(rig: Rig, now: int, i: int, flight: Flight) -> FrameLog:
    """Frame ``i`` at ``now``: telemetry in, perceive → act → MQTT encode → recorder, exactly as
    the service's frame loop chains them, then the periodic output; notes the gimbal CONFIGUREs."""
    act, since = rig.act, len(rig.link.sent)
    for msg in received(*_telemetry(now // 1000)):
        act.on_message(msg, now, now, live=True)
    act.take_live_telemetry()
    result, _ = asyncio.run(rig.perceiver.process(_obs(now)))
    assert result is not None and rig.perceiver.tracker is not None
    act.publish(result, now, now, now, origin_ns=now * 1000)
    act.tick(now)
    act.gimbal_tick(now, live=True)
    took, released = _ack_configures(act, rig.link, since, now)
    if released:
        flight.release_frames.append(i)
        flight.release_us = now
    if took:
        flight.take_frames.append(i)
    if result.state is L and flight.first_lost_us is None:
        flight.first_lost_us = now
    rig.recorder.write_track(result)
    return FrameLog(result.state, [m for m, _ in rig.link.sent[since:]], _status_now(act, now),
                    json.loads(encode_track(result, W, H, act.last_geo)), act.gimbal.command.moving,
                    act.last_geo is not None)


def fly(states: Sequence[TrackState], tmp_path: Path, *, release_after_lost_s: float = 1.0) -> Flight:
    """Command START_BOX, then the command frame and one frame per scripted state, ``FRAME_US``
    apart on the simulated clock."""
    now = 1_000_000
    rig = _rig(states, tmp_path, release_after_lost_s, now)
    flight = Flight()
    for i in range(len(states) + 1):
        now += FRAME_US
        flight.frames.append(_frame(rig, now, i, flight))
    rig.recorder.close()
    return flight


def _phase(flight: Flight, state: TrackState) -> list[FrameLog]:
    return [f for f in flight.frames if f.state is state]


def _no_target(status: Any) -> bool:
    return (status.tracking_status == IDLE and status.tracking_mode == 0 and status.target_data == 0
            and all(math.isnan(v) for v in (status.rec_top_x, status.rec_top_y, status.rec_bottom_x,
                                             status.rec_bottom_y, status.point_x, status.point_y)))


def test_lost_reports_no_target_and_redetected_reports_the_box_again(tmp_path: Path) -> None:
    k = 10
    flight = fly(script(k), tmp_path)
    tracking, lost, redetected = _phase(flight, T), _phase(flight, L), _phase(flight, R)
    assert len(lost) == k and len(redetected) == 1
    for f in tracking + redetected:  # ACTIVE, the rectangle in the status (target_data IN_STATUS)
        assert f.status.tracking_status == ACTIVE and f.status.tracking_mode == 2
        assert f.status.target_data == 4 and 0.0 < f.status.rec_top_x < f.status.rec_bottom_x <= 1.0
    assert all(_no_target(f.status) for f in lost)  # IDLE, mode NONE, no target data, NaN geometry
    # the 275 stream (20 Hz) carries the same: nothing but IDLE while lost, ACTIVE at re-detection
    streamed = [m for f in lost for m in f.named("CAMERA_TRACKING_IMAGE_STATUS")]
    assert len(streamed) >= k - 1 and all(_no_target(m) for m in streamed)
    assert [m.tracking_status for m in redetected[0].named("CAMERA_TRACKING_IMAGE_STATUS")] == [ACTIVE]


def test_lost_stops_geolocation_and_the_target_outputs(tmp_path: Path) -> None:
    flight = fly(script(10), tmp_path)
    tracking, lost = _phase(flight, T), _phase(flight, L)
    assert all(f.geo for f in tracking[1:])           # the set-up is good: fixes while tracking
    assert not any(f.geo for f in lost)
    for name in ("CAMERA_TRACKING_GEO_STATUS", "FOLLOW_TARGET", "LANDING_TARGET"):
        assert sum(len(f.named(name)) for f in tracking) > 0, name
        assert sum(len(f.named(name)) for f in lost) == 0, name
    after = flight.frames[-3:]                         # fixes again once re-detected
    assert all(f.geo for f in after) and any(f.named("CAMERA_TRACKING_GEO_STATUS") for f in after)


def test_lost_zeroes_the_gimbal_rates_at_once_and_redetected_steers_again(tmp_path: Path) -> None:
    flight = fly(script(10), tmp_path)
    frames = flight.frames
    first_lost = next(i for i, f in enumerate(frames) if f.state is L)
    redetected = next(i for i, f in enumerate(frames) if f.state is R)
    before = [m for f in frames[1:first_lost] for m in f.named(SETPOINT)]
    assert before and all(m.yaw_rate > 0 for m in before)   # steering right, onto the target
    assert not frames[first_lost].moving                    # zero from the first LOST frame on
    during = [m for f in frames[first_lost:redetected] for m in f.named(SETPOINT)]
    assert len(during) >= redetected - first_lost - 1       # held (zero setpoints), not silent
    assert all(m.yaw_rate == 0.0 and m.pitch_rate == 0.0 for m in during)
    assert frames[redetected].moving                        # steering at once on the re-detection
    again = [m for f in frames[redetected:redetected + 2] for m in f.named(SETPOINT)]
    assert again and again[-1].yaw_rate > 0
    assert flight.release_frames == [] and flight.take_frames == []  # 0.5 s lost < 1 s: kept


def test_the_gimbal_is_released_after_release_after_lost_s_and_taken_back_on_redetection(
        tmp_path: Path) -> None:
    k = 30  # 1.5 s of LOST frames with release_after_lost_s = 1.0
    flight = fly(script(k), tmp_path, release_after_lost_s=1.0)
    assert len(flight.release_frames) == 1                  # once, at the first frame past 1.0 s
    assert flight.first_lost_us is not None and flight.release_us is not None
    assert flight.release_us - flight.first_lost_us == 1_050_000  # the first frame > 1.0 s lost
    frames = flight.frames
    released = flight.release_frames[0]
    assert frames[released].state is L
    redetected = next(i for i, f in enumerate(frames) if f.state is R)
    assert not any(f.named(SETPOINT) for f in frames[released + 1:redetected])  # handed back
    assert flight.take_frames == [redetected]               # taken again on the re-detection
    again = [m for f in frames[redetected:redetected + 2] for m in f.named(SETPOINT)]
    assert again and again[-1].yaw_rate > 0


def test_a_short_coasting_gap_restarts_the_lost_timer(tmp_path: Path) -> None:
    states = [T] * 3 + [L] * 15 + [TrackState.COASTING] + [L] * 15 + [R] + [T] * 3
    flight = fly(states, tmp_path, release_after_lost_s=1.0)
    assert flight.release_frames == []                      # never 1 s of *continuous* LOST


def test_mqtt_payloads_and_recorded_lines_say_lost_and_redetected(tmp_path: Path) -> None:
    k = 4
    flight = fly(script(k), tmp_path)
    payloads = [f.payload for f in flight.frames]
    # the command frame, 5 TRACKING updates, k LOST, REDETECTED, 5 TRACKING
    assert [p["state"] for p in payloads] == ["tracking"] * 6 + ["lost"] * k + ["redetected"] + \
        ["tracking"] * 5
    for p in payloads:
        lost = p["state"] == "lost"
        assert (p["box_px"] is None) is lost and (p["box_norm"] is None) is lost
        assert (p["geo"] is None) is lost
    redetected = payloads[6 + k]
    assert redetected["box_px"] == [110.0 + 5 + k + 1, 55.0, 10.0, 10.0]  # moved 1 px per update
    assert redetected["geo"] is not None
    lines = (tmp_path / "rec" / "tracks.txt").read_text().splitlines()
    states = [line.split(",")[1] for line in (tmp_path / "rec" / "track_state.txt").read_text().splitlines()]
    assert states == [p["state"] for p in payloads]
    assert [line == "nan,nan,nan,nan" for line in lines] == [s == "lost" for s in states]
    tracks = read_tracks(tmp_path / "rec")
    assert tracks.states[6 + k] is R and not math.isnan(tracks.boxes[6 + k][0])


def test_a_tracker_given_up_reports_error_and_releases_the_gimbal() -> None:
    clock = [1_000_000]
    act, _ = _actuator(clock[0])
    act.track_started(START_BOX, clock[0], point=False)
    p = _perceiver(ScriptedTracker(script(5, before=2), fail_on=frozenset({4})))
    p.command(START_BOX)
    for _ in range(6):
        clock[0] += FRAME_US
        result, _ = asyncio.run(p.process(_obs(clock[0])))
        assert result is not None
        if p.tracker is not None:
            act.publish(result, clock[0], clock[0], clock[0], 0)
        elif p.gave_up:  # what the service's frame loop does (FlightService._act_on)
            act.track_failed(clock[0])
    assert p.gave_up and act.gimbal.stats.release_sent == 1
    status = _status_now(act, clock[0])
    assert status.tracking_status == ERROR and status.tracking_mode == 0 and status.target_data == 0
    assert act.last_geo is None


@pytest.mark.parametrize("state", [L, R])
def test_encode_track_of_the_long_term_states(state: TrackState) -> None:
    box = BoxPx(10, 20, 30, 40)
    payload = json.loads(encode_track(TrackResult(7, box, 0.5, state), W, H))
    assert payload["state"] == state.value
    if state is L:   # a LOST result never carries a box, even one a tracker left on it
        assert payload["box_px"] is None and payload["box_norm"] is None
    else:
        assert payload["box_px"] == [10.0, 20.0, 30.0, 40.0]
