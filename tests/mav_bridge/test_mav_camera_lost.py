"""The camera component's LOST state: a track command in effect, the target out of view.

Reported as CAMERA_TRACKING_STATUS_FLAGS_IDLE with mode NONE, no target data and NaN geometry
(what QGroundControl shows as no box), distinct from ERROR (a failed tracker); the stream goes on,
and re-detection (ACTIVE again) brings the rectangle back. Checked on real bytes decoded by an
independent pymavlink ground station.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import CameraComponent, CameraConfig, Codec, GeoStatusInput, TrackState, TrackStatusInput
from mav_bridge.messages import MavMessage

GEOMETRY = ("point_x", "point_y", "radius", "rec_top_x", "rec_top_y", "rec_bottom_x", "rec_bottom_y")


class Gcs:
    """A pymavlink ground station (255/190) talking to the component through its codec."""

    def __init__(self) -> None:
        self.cam = CameraComponent(CameraConfig(system_id=1))
        self.codec = Codec(1, 100)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.now_us = 1_000_000

    def _parse(self, msgs: list[MavMessage]) -> list[mavlink2.MAVLink_message]:
        data = b"".join(self.codec.encode(m, source=self.cam.source) for m in msgs)
        return [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def command(self, command: int, *params: float) -> list[mavlink2.MAVLink_message]:
        p = [*params] + [0.0] * (7 - len(params))
        data = bytes(self.mav.command_long_encode(1, 100, command, 0, *p).pack(self.mav))
        out: list[MavMessage] = []
        for m in self.codec.feed(data):
            out += self.cam.handle(m, self.now_us)
        return self._parse(out)

    def status(self) -> mavlink2.MAVLink_message:
        """REQUEST_MESSAGE(275): the status as of now."""
        (s,) = [m for m in self.command(512, 275) if m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"]
        return s

    def streamed(self, seconds: float, name: str) -> list[mavlink2.MAVLink_message]:
        got = []
        end = self.now_us + int(seconds * 1e6)
        while self.now_us < end:
            got += [m for m in self._parse(self.cam.poll(self.now_us)) if m.get_type() == name]
            self.now_us += 10_000
        return got


def _no_target(s: mavlink2.MAVLink_message, flags: int) -> bool:
    return ((s.tracking_status, s.tracking_mode, s.target_data) == (flags, 0, 0)
            and all(math.isnan(getattr(s, f)) for f in GEOMETRY))


def test_lost_is_idle_with_no_target_data_and_redetection_brings_the_box_back() -> None:
    gcs = Gcs()
    gcs.cam.update_track(TrackStatusInput(1, TrackState.ACTIVE, box_norm=(0.4, 0.3, 0.2, 0.1)))
    assert gcs.status().tracking_status == mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    gcs.cam.update_track(TrackStatusInput(2, TrackState.LOST))  # no geometry needed
    assert _no_target(gcs.status(), mavlink2.CAMERA_TRACKING_STATUS_FLAGS_IDLE)
    gcs.cam.update_track(TrackStatusInput(3, TrackState.ACTIVE, box_norm=(0.5, 0.3, 0.2, 0.1)))
    s = gcs.status()
    assert (s.tracking_status, s.tracking_mode, s.target_data) == (1, 2, 4)
    assert (s.rec_top_x, s.rec_bottom_x) == pytest.approx((0.5, 0.7))
    gcs.cam.update_track(TrackStatusInput(4, TrackState.ERROR))  # a failed tracker is not "lost"
    assert _no_target(gcs.status(), mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ERROR)


def test_the_stream_goes_on_while_lost_and_geo_status_stops_with_the_geolocation() -> None:
    gcs = Gcs()
    for msg_id in (275, 276):
        gcs.command(511, msg_id, 200_000)  # 5 Hz each
    gcs.cam.update_track(TrackStatusInput(gcs.now_us, TrackState.ACTIVE, box_norm=(0.4, 0.4, 0.2, 0.2)))
    gcs.cam.update_geo(GeoStatusInput(gcs.now_us, lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0))
    assert len(gcs.streamed(1.0, "CAMERA_TRACKING_GEO_STATUS")) == 5
    gcs.cam.update_track(TrackStatusInput(gcs.now_us, TrackState.LOST))
    gcs.cam.update_geo(None)                # what the service does on a LOST frame
    statuses = gcs.streamed(1.0, "CAMERA_TRACKING_IMAGE_STATUS")
    assert len(statuses) == 5 and all(_no_target(s, 0) for s in statuses)
    assert gcs.streamed(1.0, "CAMERA_TRACKING_GEO_STATUS") == []
    one_shot = gcs.command(512, 276)        # nothing to report: TEMPORARILY_REJECTED, no message
    assert [(m.command, m.result) for m in one_shot if m.get_type() == "COMMAND_ACK"] == [(512, 1)]


def test_a_geolocation_fed_while_lost_is_reported_as_not_tracking() -> None:
    gcs = Gcs()
    gcs.command(511, 276, 200_000)
    gcs.cam.update_track(TrackStatusInput(gcs.now_us, TrackState.LOST))
    gcs.cam.update_geo(GeoStatusInput(gcs.now_us, lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0))
    geo = gcs.streamed(0.5, "CAMERA_TRACKING_GEO_STATUS")
    assert geo and all(m.tracking_status == mavlink2.CAMERA_TRACKING_STATUS_FLAGS_IDLE for m in geo)
