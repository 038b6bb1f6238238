"""A tracker that loses its target and finds it again, against the real mock autopilot over UDP
loopback: the gimbal rates the autopilot receives go to zero while the tracker reports LOST, the
gimbal is handed back after ``release_after_lost_s`` and taken again on REDETECTED, and steering
resumes; the ground station sees IDLE (no target) meanwhile and the recording says ``lost``.

The tracker is a scripted stub injected through ``FlightService(tracker_factory=...)``: its
script counts its own updates, so a loaded machine that processes fewer frames per second only
stretches the flight. Assertions are on counts and on the order of events on the one monotonic
clock the stub, the service and the mock autopilot's recorder share.
"""

from __future__ import annotations

import asyncio
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.recording import read_tracks
from flightsvc.service import ComponentConfig, FlightService
from perception.types import BoxPx, Observation, TrackResult, TrackState
from sim.mock_autopilot import Direction, Flavour, MockAutopilot, MockAutopilotRunner, RecordedMessage

CAMERA = (1, 100)
W, H = 160, 120
BEFORE, LOST = 20, 30                 # updates: 1 s of TRACKING, 1.5 s of LOST at 20 fps
AFTER = 15                            # TRACKING updates after the REDETECTED one
RELEASE_AFTER_LOST_S = 1.0
T, L, R = TrackState.TRACKING, TrackState.LOST, TrackState.REDETECTED


def _now_us() -> int:
    return time.monotonic_ns() // 1000  # the mock runner's clock


class ScriptedTracker:
    """From its last ``initialize``: TRACKING x BEFORE, LOST x LOST, REDETECTED, then TRACKING, on
    a fixed box right of the image centre (so the gimbal yaws right while it steers); no box while
    LOST. Logs when each update returned, with its state."""

    name = "scripted"

    def __init__(self) -> None:
        self.box = BoxPx(0.7 * W - 5, 0.5 * H - 5, 10, 10)
        self.log: list[tuple[int, TrackState]] = []

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.log = []  # warm-up and the operator's command both restart the script

    def update(self, obs: Observation) -> TrackResult:
        i = len(self.log)
        state = T if i < BEFORE else L if i < BEFORE + LOST else R if i == BEFORE + LOST else T
        self.log.append((_now_us(), state))
        return TrackResult(obs.t_us, None if state is L else self.box, 0.8, state)


@dataclass
class Outcome:
    log: list[tuple[int, TrackState]]
    rx: list[RecordedMessage]         # what the mock autopilot (and its GCS) received
    primary: tuple[int, int]          # the mock gimbal manager's primary control after the script
    recording: Path


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _flight(flavour: Flavour, record_dir: Path) -> Outcome:
    spec = closed_loop_spec(width=W, height=H)
    mock = MockAutopilot(closed_loop_mock_config(spec, flavour))
    port = _free_udp_port()
    built: list[ScriptedTracker] = []

    def factory(_name: str) -> ScriptedTracker:
        built.append(ScriptedTracker())
        return built[-1]

    app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}", tracker="scripted",
                                        release_after_lost_s=RELEASE_AFTER_LOST_S),
                        SyntheticSource(spec=spec), tracker_factory=factory, record_dir=record_dir)
    async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{port}") as runner:
        flight = asyncio.create_task(app.run(duration_s=60.0), name="camera-app")
        try:
            gcs = mock.gcs
            assert gcs is not None
            await runner.wait_until(lambda: bool(app.records) and app.perceiver.ready
                                    and (cam := gcs.cameras.get(CAMERA)) is not None and cam.discovered
                                    and app.gimbal.flavour is not None, 20.0)
            handle = gcs.track_rectangle(CAMERA, 0.65, 0.45, 0.75, 0.55)
            await runner.wait_command(handle, timeout_s=5.0)
            assert handle.result == 0  # ACCEPTED
            await runner.wait_until(lambda: app.perceiver.tracker is not None, 5.0)  # the next frame
            tracker = app.perceiver.tracker
            assert isinstance(tracker, ScriptedTracker)
            await runner.wait_until(lambda: len(tracker.log) >= BEFORE + LOST + 1 + AFTER, 30.0)
            await asyncio.sleep(0.2)   # the last setpoints and statuses arrive
            log = list(tracker.log)
            assert mock.gimbal is not None
            primary = mock.gimbal.primary  # before the service's exit hands the gimbal back
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
    return Outcome(log, mock.recorder.messages(direction=Direction.RX), primary, record_dir)


def _rates(m: RecordedMessage) -> tuple[float, float]:
    """(yaw, pitch) rate of a setpoint: SET_PITCHYAW (ArduPilot) or SET_ATTITUDE (PX4)."""
    msg: Any = m.msg
    if m.name == "GIMBAL_MANAGER_SET_PITCHYAW":
        return float(msg.yaw_rate), float(msg.pitch_rate)
    return float(msg.angular_velocity_z), float(msg.angular_velocity_y)


def _between(msgs: list[RecordedMessage], t0: int, t1: int) -> list[RecordedMessage]:
    return [m for m in msgs if t0 <= m.t_us < t1]


@pytest.mark.slow
@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_gimbal_rate_goes_to_zero_while_lost_and_steering_resumes_after_redetection(
        flavour: Flavour, tmp_path: Path) -> None:
    out = asyncio.run(_flight(flavour, tmp_path / "rec"))
    times = {state: [t for t, s in out.log if s is state] for state in (T, L, R)}
    assert len(times[L]) == LOST and len(times[R]) == 1
    t_lost, t_redetected = times[L][0], times[R][0]
    t_end = out.log[BEFORE + LOST + 10][0]   # ten TRACKING updates after the re-detection
    name = "GIMBAL_MANAGER_SET_PITCHYAW" if flavour is Flavour.ARDUPILOT else "GIMBAL_MANAGER_SET_ATTITUDE"
    ours = [m for m in out.rx if (m.src_system, m.src_component) == CAMERA]
    setpoints = [m for m in ours if m.name == name]

    steering = _between(setpoints, times[T][5], t_lost)   # after the first few TRACKING updates
    assert sum(_rates(m)[0] > 0 for m in steering) >= len(steering) // 2 > 0  # yawing right

    # LOST: zero from the next setpoint on (one or two may have been on their way), then held
    lost = _between(setpoints, t_lost, t_redetected)
    moving = [i for i, m in enumerate(lost) if _rates(m) != (0.0, 0.0)]
    assert moving == list(range(len(moving))) and len(moving) <= 2, [_rates(m) for m in lost]
    assert len(lost) - len(moving) >= 10                  # zero-rate setpoints, not silence

    # released once, after RELEASE_AFTER_LOST_S of LOST, before the re-detection
    configures = [m for m in ours if m.name == "COMMAND_LONG" and m.command == 1001]
    releases = [m for m in _between(configures, t_lost, t_redetected) if m.msg.param1 == -3]
    assert len(releases) == 1
    assert releases[0].t_us - t_lost >= RELEASE_AFTER_LOST_S * 1e6
    assert _between(setpoints, releases[0].t_us + 1, t_redetected) == []  # handed back: silent

    # REDETECTED: control taken again and steering resumes
    takes = [m for m in _between(configures, t_redetected, t_end) if m.msg.param1 == CAMERA[0]]
    assert len(takes) == 1
    resumed = _between(setpoints, t_redetected, t_end)
    assert sum(_rates(m)[0] > 0 for m in resumed) >= 3
    assert out.primary == CAMERA                          # in control again (PX4 obeys only it)

    # the ground station (QGC-like, 2 Hz) saw no target while lost and the rectangle after
    statuses = [m for m in ours if m.name == "CAMERA_TRACKING_IMAGE_STATUS"]
    while_lost = [int(m.msg.tracking_status) for m in _between(statuses, times[L][1], t_redetected)]
    assert while_lost and set(while_lost) == {0}
    after = [int(m.msg.tracking_status) for m in _between(statuses, t_redetected, t_end + 500_000)]
    assert 1 in after

    # the recording: LOST frames as lost with a nan box, the re-detection as redetected
    tracks = read_tracks(out.recording)
    states = list(tracks.states)
    assert states.count(L) == LOST and states.count(R) == 1
    for state, box in zip(states, tracks.boxes, strict=True):
        if state is L:
            assert np.isnan(box).all()
        elif state in (T, R):
            assert np.isfinite(box).all()
