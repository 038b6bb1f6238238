"""Camera component state machine, driven by real MAVLink bytes from an independent pymavlink GCS."""

from __future__ import annotations

import logging
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    GeoStatusInput,
    StopTrackingRequest,
    TrackingMode,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
)

NAN = math.nan
ACCEPTED, DENIED, UNSUPPORTED, TEMP_REJECTED = 0, 2, 3, 1


class Gcs:
    """Ground station on a second, independent pymavlink instance (sysid 255 / compid 190)."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def cmd(self, command: int, *params: float, target: tuple[int, int] = (1, 100),
            confirmation: int = 0) -> bytes:
        p = [*params] + [0.0] * (7 - len(params))
        return self.pack(self.mav.command_long_encode(*target, command, confirmation, *p))

    def cmd_nan(self, command: int, *params: float, target: tuple[int, int] = (1, 100)) -> bytes:
        """Like MAVSDK: every parameter not given is NaN."""
        p = [*params] + [NAN] * (7 - len(params))
        return self.pack(self.mav.command_long_encode(*target, command, 0, *p))

    def parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        return [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


class Rig:
    """Component + its codec + a GCS, with an injected clock."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.cam = CameraComponent(config if config is not None else CameraConfig(system_id=1))
        self.codec = Codec(1, 100)
        self.gcs = Gcs()
        self.now_us = 1_000_000

    def _encode(self, msgs: list[object]) -> bytes:
        return b"".join(self.codec.encode(m, source=self.cam.source) for m in msgs)  # type: ignore[arg-type]

    def send(self, data: bytes, *, datagram: bool = False) -> list[mavlink2.MAVLink_message]:
        out = []
        for m in self.codec.feed(data, datagram=datagram):
            out += self.cam.handle(m, self.now_us)
        return self.gcs.parse(self._encode(out))

    def poll(self) -> list[mavlink2.MAVLink_message]:
        return self.gcs.parse(self._encode(self.cam.poll(self.now_us)))

    def run(self, seconds: float, step_us: int = 10_000) -> list[mavlink2.MAVLink_message]:
        got = []
        end = self.now_us + int(seconds * 1e6)
        while self.now_us < end:
            got += self.poll()
            self.now_us += step_us
        return got


def acks(msgs: list[mavlink2.MAVLink_message]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def of_type(msgs: list[mavlink2.MAVLink_message], name: str) -> list[mavlink2.MAVLink_message]:
    return [m for m in msgs if m.get_type() == name]


# ------------------------------------------------------------------------------ heartbeat / ids


def test_heartbeat_fields_and_1hz() -> None:
    rig = Rig()
    got = rig.run(10.0, step_us=50_000)
    hbs = of_type(got, "HEARTBEAT")
    assert len(hbs) == 10
    hb = hbs[0]
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (30, 8, 3)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 100)


def test_sysid_learned_from_autopilot_heartbeat_only() -> None:
    rig = Rig(CameraConfig(component_id=102))
    assert rig.run(2.0) == []  # nothing before the sysid is known
    assert rig.send(rig.gcs.cmd(2010, target=(0, 0))) == []
    assert rig.cam.stats.ignored_no_sysid == 1
    rig.send(rig.gcs.pack(rig.gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)))  # GCS: not a vehicle
    assert rig.cam.system_id is None
    autopilot = Gcs(sysid=7, compid=1)
    rig.send(autopilot.pack(autopilot.mav.heartbeat_encode(2, 3, 0, 0, 4)))  # quad, ArduPilot
    assert rig.cam.system_id == 7
    assert rig.cam.autopilot is not None
    assert rig.cam.autopilot.autopilot == 3
    (hb,) = of_type(rig.poll(), "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, 102)
    other = Gcs(sysid=9, compid=1)
    rig.send(other.pack(other.mav.heartbeat_encode(2, 12, 0, 0, 4)))
    assert rig.cam.system_id == 7
    assert rig.cam.stats.autopilot_conflicts == 1
    assert acks(rig.send(rig.gcs.cmd(2010, target=(7, 102)))) == [(2010, ACCEPTED)]


@pytest.mark.parametrize("compid", [0, 1, 99, 106, 154])
def test_component_id_range(compid: int) -> None:
    with pytest.raises(ValueError, match=r"100\.\.105"):
        CameraConfig(component_id=compid)


# ------------------------------------------------------------------------------ discovery


def test_discovery_request_message_ack_then_information() -> None:
    rig = Rig(CameraConfig(system_id=1, gimbal_device_id=154, resolution_h_px=1280, resolution_v_px=720))
    got = rig.send(rig.gcs.cmd_nan(512, 259))  # MAVSDK style: [259, nan x 6]
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "CAMERA_INFORMATION"]
    ack, info = got
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (512, ACCEPTED, 255, 190)
    assert info.flags == 512 | 1024 | 2048
    assert (info.resolution_h, info.resolution_v, info.gimbal_device_id) == (1280, 720, 154)
    assert bytes(info.vendor_name).rstrip(b"\0") == b"flightsvc"
    assert info.get_srcComponent() == 100


def test_discovery_legacy_521() -> None:
    rig = Rig(CameraConfig(system_id=1, advertise_geo_status=False))
    got = rig.send(rig.gcs.cmd(521, 1))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "CAMERA_INFORMATION"]
    assert got[0].result == ACCEPTED
    assert got[1].flags == 512 | 1024


def test_broadcast_discovery_is_answered() -> None:
    rig = Rig()
    got = rig.send(rig.gcs.cmd(512, 259, target=(0, 0)))
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "CAMERA_INFORMATION"]


# ------------------------------------------------------------------------------ tracking commands


def test_track_rectangle_accepted_and_surfaced() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd_nan(2005, 0.4, 0.3, 0.6, 0.7))) == [(2005, ACCEPTED)]
    (req,) = rig.cam.drain_requests()
    assert isinstance(req, TrackRectangleRequest)
    assert req.source == (255, 190)
    assert req.box_norm == pytest.approx((0.4, 0.3, 0.2, 0.4))
    assert rig.cam.drain_requests() == []


def test_track_point_accepted_radius_nan_is_unset() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(2004, 0.25, 0.75, 0.05))) == [(2004, ACCEPTED)]
    assert acks(rig.send(rig.gcs.cmd_nan(2004, 0.5, 0.5))) == [(2004, ACCEPTED)]
    first, second = rig.cam.drain_requests()
    assert isinstance(first, TrackPointRequest)
    assert (first.x, first.y) == (0.25, 0.75)
    assert first.radius == pytest.approx(0.05)
    assert isinstance(second, TrackPointRequest)
    assert second.radius is None


def test_stop_tracking_all_nan_accepted() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd_nan(2010))) == [(2010, ACCEPTED)]
    (req,) = rig.cam.drain_requests()
    assert isinstance(req, StopTrackingRequest)


def test_command_int_track_rectangle() -> None:
    rig = Rig()
    data = rig.gcs.pack(rig.gcs.mav.command_int_encode(1, 100, 0, 2005, 0, 0, 0.1, 0.1, 0.3, 0.3, 0, 0, 0.0))
    assert acks(rig.send(data)) == [(2005, ACCEPTED)]
    assert len(rig.cam.drain_requests()) == 1


@pytest.mark.parametrize(("command", "params"), [
    (2005, (0.4, 0.4, 1.2, 0.6)),          # out of range
    (2005, (-0.1, 0.4, 0.6, 0.6)),
    (2005, (0.6, 0.4, 0.4, 0.6)),          # inverted
    (2005, (0.4, 0.4, 0.4, 0.6)),          # zero width
    (2005, (0.4, 0.4, 0.4005, 0.6)),       # narrower than one pixel at 640 px
    (2005, (NAN, 0.4, 0.6, 0.6)),          # NaN where a value is required
    (2005, (0.4, 0.4, 0.6, 0.6, 5)),       # wrong camera id
    (2005, (0.4, 0.4, 0.6, 0.6, 101)),     # another camera's compid
    (2004, (1.5, 0.5, 0.1, NAN)),          # as MAVSDK sent it in the reference experiment
    (2004, (NAN, 0.5, 0.1)),
    (2004, (0.5, 0.5, 2.0)),               # radius out of range
    (2004, (0.5, 0.5, math.inf)),
    (2004, (0.5, 0.5, 0.1, 0.5)),          # non-integer camera id
    (2010, (3,)),
    (2010, (-1,)),
])
def test_bad_parameters_denied(command: int, params: tuple[float, ...]) -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd_nan(command, *params))) == [(command, DENIED)]
    assert rig.cam.drain_requests() == []
    assert rig.cam.stats.denied_bad_input == 1


@pytest.mark.parametrize("camera_id", [0, 100, NAN])
def test_accepted_camera_ids(camera_id: float) -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(2005, 0.1, 0.1, 0.9, 0.9, camera_id))) == [(2005, ACCEPTED)]


@pytest.mark.parametrize("target", [(1, 101), (2, 100), (2, 0), (1, 1)])
def test_commands_for_others_get_no_ack(target: tuple[int, int]) -> None:
    rig = Rig()
    assert rig.send(rig.gcs.cmd(2005, 0.1, 0.1, 0.9, 0.9, target=target)) == []
    assert rig.send(rig.gcs.cmd(400, 1, target=target)) == []
    assert rig.cam.drain_requests() == []
    assert rig.cam.stats.ignored_other_target == 2


def test_unknown_command_unsupported_but_broadcast_ignored() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(400, 1))) == [(400, UNSUPPORTED)]  # ARM addressed to us
    assert rig.send(rig.gcs.cmd(400, 1, target=(1, 0))) == []          # ARM broadcast: not ours
    assert rig.send(rig.gcs.cmd(512, 33, target=(0, 0))) == []         # someone else's message
    assert acks(rig.send(rig.gcs.cmd(512, 33))) == [(512, UNSUPPORTED)]
    assert rig.cam.stats.ignored_broadcast == 2


def test_own_echo_and_allow_list_ignored() -> None:
    rig = Rig(CameraConfig(system_id=1, allowed_system_ids=frozenset({255})))
    me = Gcs(sysid=1, compid=100)
    assert rig.send(me.cmd(2010)) == []
    stranger = Gcs(sysid=42, compid=190)
    assert rig.send(stranger.cmd(2010)) == []
    assert (rig.cam.stats.ignored_own_echo, rig.cam.stats.ignored_not_allowed) == (1, 1)
    assert acks(rig.send(rig.gcs.cmd(2010))) == [(2010, ACCEPTED)]


def test_retransmission_acked_again_without_restarting() -> None:
    rig = Rig()
    first = rig.send(rig.gcs.cmd(2005, 0.4, 0.4, 0.6, 0.6, confirmation=0))
    rig.now_us += 200_000
    second = rig.send(rig.gcs.cmd(2005, 0.4, 0.4, 0.6, 0.6, confirmation=1))
    assert acks(first) == acks(second) == [(2005, ACCEPTED)]
    assert len(rig.cam.drain_requests()) == 1
    assert rig.cam.stats.duplicates == 1
    # a fresh command (confirmation 0 again) is a new operator action
    rig.send(rig.gcs.cmd(2005, 0.4, 0.4, 0.6, 0.6, confirmation=0))
    assert len(rig.cam.drain_requests()) == 1
    # a denied command retransmitted is denied again, once per transmission
    d1 = rig.send(rig.gcs.cmd(2005, 0.4, 0.4, 2.0, 0.6, confirmation=0))
    d2 = rig.send(rig.gcs.cmd(2005, 0.4, 0.4, 2.0, 0.6, confirmation=1))
    assert acks(d1) == acks(d2) == [(2005, DENIED)]


# ------------------------------------------------------------------------------ streams


def _count_status(rig: Rig, seconds: float = 3.0) -> int:
    return len(of_type(rig.run(seconds), "CAMERA_TRACKING_IMAGE_STATUS"))


@pytest.mark.parametrize(("interval_us", "expected"), [(100_000, 30), (500_000, 6), (0, 6), (33_333, 90)])
def test_set_message_interval_rates(interval_us: int, expected: int) -> None:
    rig = Rig()
    assert _count_status(rig) == 0  # nothing until requested
    assert acks(rig.send(rig.gcs.cmd(511, 275, interval_us))) == [(511, ACCEPTED)]
    n = _count_status(rig)
    assert abs(n - expected) <= max(1, 0.1 * expected)
    assert acks(rig.send(rig.gcs.cmd(511, 275, -1))) == [(511, ACCEPTED)]
    assert _count_status(rig) == 0
    assert rig.cam.stream_interval_us(275) is None


def _fresh_results(rig: Rig, seconds: float, result_every_us: int) -> tuple[list[int], list[int]]:
    """Results every ``result_every_us`` (with the poll every 10 ms); (result times, send times)."""
    results, sent = [], []
    end = rig.now_us + int(seconds * 1e6)
    next_result = rig.now_us
    while rig.now_us < end:
        rig.now_us += 10_000
        if rig.now_us >= next_result:
            rig.cam.update_track(TrackStatusInput(rig.now_us, TrackState.ACTIVE, (0.1, 0.1, 0.2, 0.2)))
            results.append(rig.now_us)
            next_result += result_every_us
        if of_type(rig.poll(), "CAMERA_TRACKING_IMAGE_STATUS"):
            sent.append(rig.now_us)
    return results, sent


def test_fresh_results_go_out_at_once_at_the_requested_rate() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(511, 275, 100_000))) == [(511, ACCEPTED)]
    rig.run(0.35)                                   # on schedule, no results yet
    results, sent = _fresh_results(rig, 3.0, 100_000)  # results at the stream's own rate
    assert 29 <= len(sent) <= 31                    # the requested 10 Hz, no stale repeats between
    assert set(results[1:]) <= set(sent)            # each result sent at the poll it arrived on
    # results twice as fast as the GCS asked: the rate stays the requested one (bucket of 2)
    results, sent = _fresh_results(rig, 3.0, 50_000)
    assert len(results) in (60, 61) and 29 <= len(sent) <= 32
    # results 4x slower than asked: each goes out at once, repeats fill in at the stream's rate
    results, sent = _fresh_results(rig, 3.0, 400_000)
    assert 28 <= len(sent) <= 32 and set(results[1:]) <= set(sent)  # the first may repay a debt


def test_stream_burst_is_validated() -> None:
    with pytest.raises(ValueError, match="stream_burst"):
        CameraConfig(stream_burst=0.5)


@pytest.mark.parametrize("interval", [-2, 5, 9_999, 1e12, NAN, 1234.5])
def test_absurd_intervals_denied(interval: float) -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(511, 275, interval))) == [(511, DENIED)]
    assert rig.cam.stream_interval_us(275) is None


def test_interval_for_messages_we_do_not_stream() -> None:
    rig = Rig(CameraConfig(system_id=1, advertise_geo_status=False))
    assert acks(rig.send(rig.gcs.cmd(511, 30, 100_000))) == [(511, UNSUPPORTED)]
    assert acks(rig.send(rig.gcs.cmd(511, 276, 100_000))) == [(511, UNSUPPORTED)]
    assert rig.send(rig.gcs.cmd(511, 30, 100_000, target=(1, 0))) == []


def test_stream_on_track_option() -> None:
    rig = Rig(CameraConfig(system_id=1, stream_on_track=True))
    rig.send(rig.gcs.cmd(2005, 0.1, 0.1, 0.9, 0.9))
    assert _count_status(rig, 2.0) == 4  # default 500 ms
    rig.send(rig.gcs.cmd(2010))
    assert _count_status(rig, 2.0) == 0


def test_image_status_contents() -> None:
    rig = Rig()

    def one_shot() -> mavlink2.MAVLink_message:
        got = rig.send(rig.gcs.cmd(512, 275))
        assert acks(got) == [(512, ACCEPTED)]
        (status,) = of_type(got, "CAMERA_TRACKING_IMAGE_STATUS")
        return status

    idle = one_shot()
    assert (idle.tracking_status, idle.tracking_mode, idle.target_data) == (0, 0, 0)
    assert all(math.isnan(getattr(idle, f)) for f in ("point_x", "radius", "rec_top_x", "rec_bottom_y"))

    rig.cam.update_track(TrackStatusInput(1, TrackState.ACTIVE, box_norm=(0.4, 0.3, 0.2, 0.1)))
    s = one_shot()
    assert (s.tracking_status, s.tracking_mode, s.target_data) == (1, 2, 4)
    assert (s.rec_top_x, s.rec_top_y, s.rec_bottom_x, s.rec_bottom_y) == pytest.approx((0.4, 0.3, 0.6, 0.4))
    assert math.isnan(s.point_x)
    assert s.camera_device_id == 0

    rig.cam.update_track(TrackStatusInput(2, TrackState.COASTING, box_norm=(0.9, 0.9, 0.3, 0.3)))
    s = one_shot()
    assert s.tracking_status == 8
    assert (s.rec_bottom_x, s.rec_bottom_y) == (1.0, 1.0)  # clipped to the image

    rig.cam.update_track(TrackStatusInput(3, TrackState.ACTIVE, point_norm=(0.2, 0.8), radius_norm=0.05,
                                          mode=TrackingMode.POINT))
    s = one_shot()
    assert (s.tracking_status, s.tracking_mode) == (1, 1)
    assert (s.point_x, s.point_y, s.radius) == pytest.approx((0.2, 0.8, 0.05))
    assert math.isnan(s.rec_top_x)

    rig.cam.update_track(TrackStatusInput(4, TrackState.ERROR))
    assert one_shot().tracking_status == 2


def test_geo_status_hook() -> None:
    rig = Rig()
    assert acks(rig.send(rig.gcs.cmd(512, 276))) == [(512, TEMP_REJECTED)]
    assert acks(rig.send(rig.gcs.cmd(511, 276, 200_000))) == [(511, ACCEPTED)]
    assert of_type(rig.run(1.0), "CAMERA_TRACKING_GEO_STATUS") == []  # nothing to report yet
    rig.cam.update_track(TrackStatusInput(1, TrackState.ACTIVE, box_norm=(0.4, 0.4, 0.2, 0.2)))
    rig.cam.update_geo(GeoStatusInput(1, lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0))
    geo = of_type(rig.run(1.0), "CAMERA_TRACKING_GEO_STATUS")
    assert len(geo) == 5
    assert (geo[0].lat, geo[0].lon, geo[0].tracking_status) == (473977420, 85455940, 1)
    assert math.isnan(geo[0].h_acc)


@pytest.mark.parametrize("kwargs", [
    {"state": TrackState.ACTIVE},                                              # no geometry
    {"state": TrackState.ACTIVE, "box_norm": (0.1, 0.1, -0.1, 0.1)},
    {"state": TrackState.ACTIVE, "box_norm": (NAN, 0.1, 0.1, 0.1)},
    {"state": TrackState.ACTIVE, "point_norm": (0.1, 0.1)},                    # rectangle mode, no box
    {"state": TrackState.IDLE, "radius_norm": -1.0},
])
def test_track_status_input_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match=r"track status|box_norm|radius|RECTANGLE"):
        TrackStatusInput(0, **kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ robustness


@pytest.mark.parametrize("datagram", [False, True])
def test_garbage_and_truncated_frames_between_commands(datagram: bool) -> None:
    rig = Rig()
    good = rig.gcs.cmd(2005, 0.1, 0.1, 0.9, 0.9)
    stop = rig.gcs.cmd(2010)
    truncated = rig.gcs.cmd(2004, 0.5, 0.5)[:15]
    junk = bytes(range(256))  # contains both start bytes, and 0xFE 0xFF claims a 263-byte v1 frame
    replies = rig.send(good + b"noise" + truncated + stop + junk + good, datagram=datagram)
    if datagram:  # nothing held back: everything valid in the datagram is answered now
        assert acks(replies) == [(2005, ACCEPTED), (2010, ACCEPTED), (2005, ACCEPTED)]
        assert rig.codec.pending_bytes == 0
        assert rig.codec.stats.truncated > 0
    # a stream link may hold frames behind a spurious long header until more bytes arrive
    for _ in range(10):
        replies += rig.send(rig.gcs.cmd(2010), datagram=datagram)
    assert acks(replies).count((2005, ACCEPTED)) == 2
    assert acks(replies).count((2010, ACCEPTED)) == 11
    assert rig.cam.stats.acks["ACCEPTED"] == 13
    assert rig.codec.stats.garbage_bytes > 0
    assert rig.codec.stats.bad_crc + rig.codec.stats.bad_header + rig.codec.stats.unknown_msgid > 0
    got = rig.run(1.5)
    assert of_type(got, "HEARTBEAT")  # still alive


def test_signed_link_end_to_end() -> None:
    from mav_bridge import SigningConfig, signing_timestamp

    key = b"k" * 32
    ts = signing_timestamp(1_767_225_600.0)
    rig = Rig()
    rig.codec = Codec(1, 100, signing=SigningConfig(key, link_id=0, initial_timestamp=ts))
    assert rig.send(rig.gcs.cmd(2010)) == []  # unsigned GCS: refused before the component sees it
    assert rig.codec.stats.unsigned_refused == 1
    signer = Gcs()
    signer.mav.signing.secret_key = key
    signer.mav.signing.timestamp = ts
    signer.mav.signing.sign_outgoing = True
    rig.gcs = signer
    got = rig.send(signer.cmd(2010))
    assert acks(got) == [(2010, ACCEPTED)]
    assert got[0].get_signed()


@pytest.mark.parametrize(("x", "y", "radius"), [
    (0.0, 0.5, 0.0),        # the hostile point seen in the wild: 0 x 0 px at the left edge
    (0.5, 0.5, 0.001),      # 0.64 px across
    (0.0, 0.0, 0.002),      # in the corner: a quarter of a 2.6 px box lies in the image
])
def test_a_point_too_small_to_track_is_denied(x: float, y: float, radius: float) -> None:
    rig = Rig()
    (ack,) = rig.send(rig.gcs.cmd(2004, x, y, radius))
    assert ack.result == DENIED
    assert rig.cam.drain_requests() == []
    assert rig.cam.stats.denied_bad_input == 1
    (ok,) = rig.send(rig.gcs.cmd(2004, 0.5, 0.5, 0.01))  # 12.8 px across: accepted
    assert ok.result == ACCEPTED


def test_a_rectangle_narrower_than_min_target_px_is_denied() -> None:
    rig = Rig(CameraConfig(system_id=1, min_target_px=4.0))
    (ack,) = rig.send(rig.gcs.cmd(2005, 0.5, 0.5, 0.5 + 3.0 / 640, 0.6))
    assert ack.result == DENIED
    (ok,) = rig.send(rig.gcs.cmd(2005, 0.5, 0.5, 0.5 + 5.0 / 640, 0.6))
    assert ok.result == ACCEPTED


def test_refusals_are_logged_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    rig = Rig(CameraConfig(system_id=1, refusal_log_burst=3, refusal_log_interval_us=1_000_000))
    with caplog.at_level(logging.INFO, logger="mav_bridge.camera"):
        for k in range(200):                       # a flood: 200 hostile commands in 0.2 s
            rig.now_us += 1_000
            (ack,) = rig.send(rig.gcs.cmd(2005, NAN, k / 1000, 0.2, 0.2))  # each one different
            assert ack.result == DENIED           # every one answered and counted
        refused = [r for r in caplog.records if "-> DENIED" in r.getMessage()]
        assert len(refused) == 3                   # the first few, one line each
        rig.now_us += 1_000_000                    # the next interval: a summary, then lines again
        rig.send(rig.gcs.cmd(2005, NAN, 0.1, 0.2, 0.2))
    summaries = [r for r in caplog.records if "more commands refused" in r.getMessage()]
    assert [r.getMessage().split()[0] for r in summaries] == ["197"]
    assert rig.cam.stats.denied_bad_input == 201


def test_allow_list_refusals_are_logged_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    """``fuzz live --allow-list``: every hostile command from a stranger wrote one INFO line (1,721
    lines for 4,000 datagrams); they are refusals like the others, counted and rate-limited."""
    rig = Rig(CameraConfig(system_id=1, allowed_system_ids=frozenset({255}), refusal_log_burst=3,
                           refusal_log_interval_us=1_000_000))
    stranger = Gcs(sysid=42, compid=190)
    with caplog.at_level(logging.INFO, logger="mav_bridge.camera"):
        for k in range(200):
            rig.now_us += 1_000
            assert rig.send(stranger.cmd(2005, 0.1, k / 1000, 0.2, 0.2)) == []  # ignored: no ACK
        lines = [r for r in caplog.records if "not in allow-list" in r.getMessage()]
        assert len(lines) == 3
        rig.now_us += 1_000_000
        rig.send(stranger.cmd(2010))
    summaries = [r for r in caplog.records if "more commands refused" in r.getMessage()]
    assert [r.getMessage().split()[0] for r in summaries] == ["197"]
    assert rig.cam.stats.ignored_not_allowed == 201
    assert acks(rig.send(rig.gcs.cmd(2010))) == [(2010, ACCEPTED)]  # the allowed GCS still obeyed
