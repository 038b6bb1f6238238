"""Closed loop over real MAVLink bytes on loopback: camera component + mock autopilot (+ its GCS)."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from flightsvc.lab.closed_loop import FlightRecord, loop_metrics, run_closed_loop
from flightsvc.trackers import make_tracker
from mav_bridge.geo import ned_offset_to_latlon
from perception.tracking import Tracker
from perception.types import BoxPx, Observation, TrackResult, TrackState
from sim.mock_autopilot import Flavour


def _rec(t_s: float, u: float | None) -> FlightRecord:
    return FlightRecord(
        t_us=round(t_s * 1e6), truth_box=None,
        truth_centre_px=None if u is None else (u, 49.5), truth_offset_ned_m=None, track_box=None,
        state=TrackState.TRACKING, gimbal_pitch_rad=0.0, gimbal_yaw_rad=0.0, process_ms=0.0,
        geo_lat_lon=None, enhanced_region=None,
    )


def test_loop_metrics_hand_computed() -> None:
    # 100 px wide image, centre u = 49.5. Errors (fraction of width): 0.30, 0.10, -0.02, 0.01, 0.0
    us = [79.5, 59.5, 47.5, 50.5, 49.5]
    recs = [_rec(t, u) for t, u in zip([1.0, 2.0, 4.0, 5.0, 6.0], us, strict=True)]
    m = loop_metrics(recs, command_t_us=1_000_000, width=100, height=100)
    assert m.initial_offset == pytest.approx(0.30)
    assert m.settling_s == pytest.approx(3.0)      # first in band at t=4 s (3 s after command)
    assert m.settling_frames == 2                  # the 3rd frame after the command
    assert m.overshoot == pytest.approx(0.02)      # crossed to the other side by 2 px
    assert m.within_band_after_3s == pytest.approx(1.0)
    # one frame just past the band (5.5 %) later does not un-settle it; 8 % (past 1.5x) does
    jitter = loop_metrics([*recs, _rec(7.0, 49.5 + 5.5)], 1_000_000, 100, 100)
    assert jitter.settling_s == pytest.approx(3.0) and jitter.within_band_after_3s == pytest.approx(3 / 4)
    kicked = loop_metrics([*recs, _rec(7.0, 49.5 + 8.0), _rec(8.0, 49.5)], 1_000_000, 100, 100)
    assert kicked.settling_s == pytest.approx(7.0) and kicked.settling_frames == 6
    # losing the target (out of view) counts as outside the band and un-settles
    m2 = loop_metrics([*recs, _rec(7.0, None)], 1_000_000, 100, 100)
    assert math.isnan(m2.settling_s) and m2.settling_frames is None
    assert m2.within_band_after_3s == pytest.approx(3 / 4)


@pytest.mark.slow
@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_closed_loop_centres_the_target(flavour: Flavour) -> None:
    result = asyncio.run(run_closed_loop(flavour, duration_s=9.0))
    m = result.metrics
    assert result.ack_result == 0  # MAV_RESULT_ACCEPTED
    assert m.initial_offset >= 0.25
    assert m.within_band_after_3s >= 0.9, m
    # settled within 60 processed frames (3 s at the scene's 20 fps): counted in frames, not in
    # wall-clock seconds, so a loaded machine that processes fewer frames per second does not fail it
    assert m.settling_frames is not None and m.settling_frames <= 60, m
    counts = result.message_counts
    setpoint = ("GIMBAL_MANAGER_SET_PITCHYAW" if flavour is Flavour.ARDUPILOT
                else "GIMBAL_MANAGER_SET_ATTITUDE")
    assert counts.get(setpoint, 0) > 100
    assert "FOLLOW_TARGET" not in counts  # optional target outputs are off by default
    assert "LANDING_TARGET" not in counts
    # the GCS asked for CAMERA_TRACKING_IMAGE_STATUS every 500000 us (as QGC does): 2 Hz +-10 %
    assert result.status_span_s >= 3.0
    assert result.status_rate_hz == pytest.approx(2.0, rel=0.1)
    # the gimbal really moved: yaw changed by more than the initial offset angle
    yaws = [r.gimbal_yaw_rad for r in result.records if r.t_us >= result.command_t_us]
    assert max(yaws) - min(yaws) > math.radians(10)
    # the target moved in the world while it was held in the centre
    offsets = np.array([r.truth_offset_ned_m for r in result.records if r.truth_offset_ned_m])
    assert np.ptp(offsets[:, 0]) + np.ptp(offsets[:, 1]) > 5.0
    # geolocation of the tracked target against the scene's truth (perfect vehicle state)
    home = (47.397742, 8.545594)  # mock default home = the vehicle's position
    errs = []
    for r in result.records:
        if r.geo_lat_lon is None or r.truth_offset_ned_m is None:
            continue
        lat, lon = ned_offset_to_latlon(home[0], home[1], 488.0, r.truth_offset_ned_m[0],
                                        r.truth_offset_ned_m[1])
        dn = (r.geo_lat_lon[0] - lat) * 111_195.0
        de = (r.geo_lat_lon[1] - lon) * 111_195.0 * math.cos(math.radians(lat))
        errs.append(math.hypot(dn, de))
    assert len(errs) > 50
    # the target's top surface is ~1.5 m above the ground the ray is intersected with, and the
    # scene's hovering vehicle wanders by a few decimetres the mock does not: a few metres at most
    assert float(np.median(errs)) < 4.0


@pytest.mark.slow
def test_follow_and_landing_target_outputs() -> None:
    from sim.mock_autopilot import Direction

    result = asyncio.run(run_closed_loop(Flavour.ARDUPILOT, duration_s=5.0, follow_target_sysid=42,
                                         landing_target=True))
    follow = result.recorder.messages("FOLLOW_TARGET", Direction.RX)
    assert len(follow) > 5
    assert all(m.src_system == 42 for m in follow)  # a second sysid, as ArduPilot's FOLL_SYSID needs
    assert all(m.msg.lat != 0 and m.msg.lon != 0 for m in follow)
    landing = result.recorder.messages("LANDING_TARGET", Direction.RX)
    assert len(landing) > 5
    assert all(m.src_system == 1 and m.msg.frame == 12 for m in landing)  # MAV_FRAME_BODY_FRD
    first_follow_us = follow[0].t_us
    ack = result.recorder.messages("COMMAND_ACK", Direction.RX, command=2005)
    assert ack and first_follow_us > ack[0].t_us  # nothing before the operator started tracking


class _SlowTracker:
    """A real tracker whose updates take ``delay_s`` longer, as on a machine whose other core is
    busy: the frames it processes are ``delay_s`` or more apart."""

    def __init__(self, inner: Tracker, delay_s: float) -> None:
        self._inner, self._delay_s = inner, delay_s
        self.name = f"slow-{inner.name}"

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self._inner.initialize(obs, box)

    def update(self, obs: Observation) -> TrackResult:
        time.sleep(self._delay_s)
        return self._inner.update(obs)


@pytest.mark.slow
@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_closed_loop_keeps_the_target_when_the_tracker_is_slow(flavour: Flavour) -> None:
    # ~6 processed frames/s instead of 20: the gimbal must not slew the target out of the tracker's
    # search region between two updates (what lost it on a loaded machine)
    result = asyncio.run(run_closed_loop(
        flavour, duration_s=8.0,
        tracker_factory=lambda name: _SlowTracker(make_tracker(name), 0.15)))
    after = [r for r in result.records if r.t_us > result.command_t_us]
    assert len(after) > 20
    assert all(r.track_box is not None for r in after), "the tracker lost the target"
    # held near the centre: CSRT's box drifts by a few px at this rate, so a wider band than the
    # 5 % the full-rate loop holds; without the rate cap the target leaves the view at once
    m = loop_metrics(result.records, result.command_t_us, result.width, result.height, band=0.15)
    assert m.within_band_after_3s >= 0.9, m
