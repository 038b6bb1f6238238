"""Video streams of the camera component (VIDEO_STREAM_INFORMATION / _STATUS, HAS_VIDEO_STREAM) and the
stream ↔ tracker-image coordinates, driven by real MAVLink bytes from an independent pymavlink GCS."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    Fit,
    Placement,
    TrackingMode,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
    VideoStream,
    VideoStreamType,
    fit_placement,
)

ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3
REQUEST_MESSAGE, REQ_VIDEO_INFO, REQ_VIDEO_STATUS, TRACK_RECT, TRACK_POINT = 512, 2504, 2505, 2005, 2004


def rtp_stream(placement: Placement | None = None, **kw: object) -> VideoStream:
    size = (placement.stream_w, placement.stream_h) if placement is not None else (640, 480)
    args: dict[str, object] = {
        "name": "tracker", "stream_type": VideoStreamType.RTPUDP, "uri": "5600", "width_px": size[0],
        "height_px": size[1], "framerate_hz": 30.0, "bitrate_bps": 2_000_000, "hfov_deg": 62.4,
        "placement": placement, **kw}
    return VideoStream(**args)  # type: ignore[arg-type]


class Rig:
    """Component + codec + an independent pymavlink GCS (255/190), injected clock."""

    def __init__(self, *streams: VideoStream) -> None:
        self.cam = CameraComponent(CameraConfig(system_id=1, video_streams=streams))
        self.codec = Codec(1, 100)
        self.gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.gcs.robust_parsing = True
        self.now_us = 1_000_000

    def cmd(self, command: int, *params: float, target: tuple[int, int] = (1, 100)) -> list[object]:
        p = [*params] + [0.0] * (7 - len(params))
        data = bytes(self.gcs.command_long_encode(*target, command, 0, *p).pack(self.gcs))
        self.gcs.seq = (self.gcs.seq + 1) % 256
        out = []
        for m in self.codec.feed(data):
            out += self.cam.handle(m, self.now_us)
        self.now_us += 10_000
        raw = b"".join(self.codec.encode(m, source=self.cam.source) for m in out)
        return [m for m in (self.gcs.parse_buffer(raw) or []) if m.get_type() != "BAD_DATA"]


def acks(msgs: list[object]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]  # type: ignore[attr-defined]


def of_type(msgs: list[object], name: str) -> list[object]:
    return [m for m in msgs if m.get_type() == name]  # type: ignore[attr-defined]


def camera_flags(rig: Rig) -> int:
    (info,) = of_type(rig.cmd(REQUEST_MESSAGE, 259), "CAMERA_INFORMATION")
    return int(info.flags)  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------ no video


def test_without_video_no_flag_and_requests_unsupported() -> None:
    rig = Rig()
    assert not camera_flags(rig) & 256
    assert acks(rig.cmd(REQUEST_MESSAGE, 269)) == [(REQUEST_MESSAGE, UNSUPPORTED)]
    assert acks(rig.cmd(REQUEST_MESSAGE, 270, 1)) == [(REQUEST_MESSAGE, UNSUPPORTED)]
    assert acks(rig.cmd(REQ_VIDEO_INFO, 0)) == [(REQ_VIDEO_INFO, UNSUPPORTED)]
    assert rig.cmd(REQ_VIDEO_STATUS, 0, target=(0, 0)) == []  # broadcast: not ours to refuse


# ------------------------------------------------------------------------------ one stream


def test_has_video_stream_flag_with_a_stream() -> None:
    assert camera_flags(Rig(rtp_stream())) & (256 | 512 | 1024) == 256 | 512 | 1024


@pytest.mark.parametrize("request_", [(REQUEST_MESSAGE, 269, 0), (REQUEST_MESSAGE, 269, 1),
                                      (REQUEST_MESSAGE, 269, math.nan),  # MAVSDK: unused params NaN
                                      (REQ_VIDEO_INFO, 0), (REQ_VIDEO_INFO, 1)])
def test_video_stream_information_fields(request_: tuple[int, ...]) -> None:
    rig = Rig(rtp_stream())
    got = rig.cmd(*request_)
    assert acks(got) == [(request_[0], ACCEPTED)]
    assert got[0].get_type() == "COMMAND_ACK"  # type: ignore[attr-defined]  # ACK first, then the message
    (info,) = of_type(got, "VIDEO_STREAM_INFORMATION")
    assert (info.stream_id, info.count, info.type, info.flags) == (1, 1, 1, 1)  # type: ignore[attr-defined]
    assert (info.resolution_h, info.resolution_v, info.framerate) == (640, 480, 30.0)  # type: ignore[attr-defined]
    assert (info.bitrate, info.hfov, info.rotation, info.encoding) == (2_000_000, 62, 0, 1)  # type: ignore[attr-defined]
    assert (info.name, info.uri) == ("tracker", "5600")  # type: ignore[attr-defined]
    assert (info.get_srcSystem(), info.get_srcComponent()) == (1, 100)  # type: ignore[attr-defined]


@pytest.mark.parametrize("request_", [(REQUEST_MESSAGE, 270, 0), (REQ_VIDEO_STATUS, 1)])
def test_video_stream_status_fields_and_running_flag(request_: tuple[int, ...]) -> None:
    rig = Rig(rtp_stream())
    (status,) = of_type(rig.cmd(*request_), "VIDEO_STREAM_STATUS")
    assert (status.stream_id, status.flags, status.resolution_h, status.resolution_v) == (1, 1, 640, 480)  # type: ignore[attr-defined]
    assert (status.framerate, status.bitrate, status.hfov) == (30.0, 2_000_000, 62)  # type: ignore[attr-defined]
    rig.cam.set_video_running(1, False)
    (status,) = of_type(rig.cmd(*request_), "VIDEO_STREAM_STATUS")
    assert status.flags == 0  # type: ignore[attr-defined]
    (info,) = of_type(rig.cmd(REQUEST_MESSAGE, 269, 1), "VIDEO_STREAM_INFORMATION")
    assert info.flags == 0  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="no video stream 2"):
        rig.cam.set_video_running(2, True)


@pytest.mark.parametrize("request_", [(REQUEST_MESSAGE, 269, 2), (REQUEST_MESSAGE, 270, 1.5),
                                      (REQ_VIDEO_INFO, 3), (REQ_VIDEO_STATUS, -1)])
def test_a_stream_id_we_do_not_have_is_denied(request_: tuple[float, ...]) -> None:
    rig = Rig(rtp_stream())
    got = rig.cmd(int(request_[0]), *request_[1:])
    assert acks(got) == [(int(request_[0]), DENIED)]
    assert not of_type(got, "VIDEO_STREAM_INFORMATION") and not of_type(got, "VIDEO_STREAM_STATUS")


def test_two_streams_ids_from_one_and_zero_means_all() -> None:
    rtsp = VideoStream(name="gimbal rtsp", stream_type=VideoStreamType.RTSP,
                       uri="rtsp://192.0.2.10:8554/main", width_px=1920, height_px=1080, framerate_hz=25.0)
    rig = Rig(rtp_stream(), rtsp)
    infos = of_type(rig.cmd(REQUEST_MESSAGE, 269, 0), "VIDEO_STREAM_INFORMATION")
    assert [(i.stream_id, i.count, i.type) for i in infos] == [(1, 2, 1), (2, 2, 0)]  # type: ignore[attr-defined]
    (second,) = of_type(rig.cmd(REQ_VIDEO_INFO, 2), "VIDEO_STREAM_INFORMATION")
    assert (second.uri, second.resolution_h, second.bitrate, second.hfov) == (  # type: ignore[attr-defined]
        "rtsp://192.0.2.10:8554/main", 1920, 0, 0)
    statuses = of_type(rig.cmd(REQ_VIDEO_STATUS, 0), "VIDEO_STREAM_STATUS")
    assert [s.stream_id for s in statuses] == [1, 2]  # type: ignore[attr-defined]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"uri": "udp://0.0.0.0:5600"}, "uri is its UDP port"),
    ({"uri": ""}, "uri must be"),
    ({"uri": "9" * 161, "stream_type": VideoStreamType.RTSP}, "uri must be"),
    ({"name": "n" * 33}, "name must be"),
    ({"width_px": 0}, "resolution"),
    ({"framerate_hz": math.nan}, "framerate"),
    ({"hfov_deg": -1.0}, "hfov"),
    ({"bitrate_bps": 2**32}, "bitrate"),
    ({"placement": Placement.identity(320, 240), "width_px": 640}, "placement is for a 320x240 stream"),
])
def test_video_stream_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        rtp_stream(**kwargs)


def test_a_placement_of_another_image_size_is_refused() -> None:
    with pytest.raises(ValueError, match="places a 320x240 image"):
        CameraConfig(video_streams=(rtp_stream(fit_placement(320, 240, 640, 480, Fit.STRETCH)),))


# ------------------------------------------------------------------------------ placement (pure)


def test_letterbox_layout() -> None:
    p = fit_placement(640, 480, 1280, 720, Fit.LETTERBOX)  # 4:3 into 16:9: bars left and right
    assert (p.x, p.y, p.w, p.h) == (160, 0, 960, 720)
    assert p.stream_norm_to_image_norm(160 / 1280, 0.0) == (0.0, 0.0)
    assert p.stream_norm_to_image_norm(1120 / 1280, 1.0) == (1.0, 1.0)
    assert p.visible_image_fraction == (1.0, 1.0)
    q = fit_placement(640, 480, 640, 360, Fit.LETTERBOX)
    assert (q.x, q.y, q.w, q.h) == (80, 0, 480, 360)
    tall = fit_placement(640, 360, 640, 480, Fit.LETTERBOX)  # 16:9 into 4:3: bars top and bottom
    assert (tall.x, tall.y, tall.w, tall.h) == (0, 60, 640, 360)


def test_crop_and_stretch_layout() -> None:
    c = fit_placement(640, 480, 1280, 720, Fit.CROP)  # cover: top and bottom cut off
    assert (c.x, c.y, c.w, c.h) == (0, -120, 1280, 960)
    assert c.visible_image_fraction == (1.0, 0.75)
    assert c.stream_norm_to_image_norm(0.5, 0.0) == (0.5, 0.125)
    s = fit_placement(640, 480, 1280, 720, Fit.STRETCH)
    assert (s.x, s.y, s.w, s.h) == (0, 0, 1280, 720)
    assert fit_placement(640, 480, 640, 480, Fit.CROP).is_identity


_sizes = st.integers(min_value=16, max_value=4096)


@given(_sizes, _sizes, _sizes, _sizes, st.sampled_from(list(Fit)),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_placement_round_trip_and_bounds(iw: int, ih: int, sw: int, sh: int, fit: Fit, u: float,
                                         v: float) -> None:
    p = fit_placement(iw, ih, sw, sh, fit)
    su, sv = p.image_norm_to_stream_norm(u, v)
    bu, bv = p.stream_norm_to_image_norm(su, sv)
    assert bu == pytest.approx(u, abs=1e-12) and bv == pytest.approx(v, abs=1e-12)
    if fit is Fit.LETTERBOX:  # inside the frame, one axis filling it
        assert p.x >= 0 and p.y >= 0 and p.x + p.w <= sw and p.y + p.h <= sh
        assert p.w == sw or p.h == sh
        assert 0.0 <= su <= 1.0 and 0.0 <= sv <= 1.0
    elif fit is Fit.CROP:  # covers the frame
        assert p.x <= 0 and p.y <= 0 and p.x + p.w >= sw and p.y + p.h >= sh
        assert p.w == sw or p.h == sh
    else:
        assert (p.x, p.y, p.w, p.h) == (0, 0, sw, sh)


# ------------------------------------------------------------------------------ TRACK_* in stream coords


LETTERBOX = fit_placement(640, 480, 1280, 720, Fit.LETTERBOX)  # image at x 160..1120 of 1280


def test_track_rectangle_in_stream_coordinates_maps_to_the_image() -> None:
    rig = Rig(rtp_stream(LETTERBOX))
    # the image's (0.25, 0.25)-(0.75, 0.5) as the GCS sees it in the letterboxed stream
    tl = LETTERBOX.image_norm_to_stream_norm(0.25, 0.25)
    br = LETTERBOX.image_norm_to_stream_norm(0.75, 0.5)
    assert tl == (400 / 1280, 0.25)
    assert acks(rig.cmd(TRACK_RECT, *tl, *br)) == [(TRACK_RECT, ACCEPTED)]
    (req,) = rig.cam.drain_requests()
    assert isinstance(req, TrackRectangleRequest)
    assert req.box_norm == pytest.approx((0.25, 0.25, 0.5, 0.25), abs=1e-12)


def test_a_rectangle_over_a_letterbox_bar_is_clipped_to_the_image() -> None:
    rig = Rig(rtp_stream(LETTERBOX))
    assert acks(rig.cmd(TRACK_RECT, 0.0, 0.2, 0.25, 0.4)) == [(TRACK_RECT, ACCEPTED)]  # x 0..320 px
    (req,) = rig.cam.drain_requests()
    assert isinstance(req, TrackRectangleRequest)
    assert req.top_left_x == 0.0
    assert req.bottom_right_x == pytest.approx((320 - 160) / 960)
    # wholly on the bar: nothing of the image in it
    assert acks(rig.cmd(TRACK_RECT, 0.0, 0.2, 0.1, 0.4)) == [(TRACK_RECT, DENIED)]


def test_track_point_in_stream_coordinates_and_on_the_bar() -> None:
    rig = Rig(rtp_stream(LETTERBOX))
    assert acks(rig.cmd(TRACK_POINT, 0.5, 0.5, 20 / 1280)) == [(TRACK_POINT, ACCEPTED)]  # QGC: 20 px
    (req,) = rig.cam.drain_requests()
    assert (req.x, req.y) == (0.5, 0.5)  # type: ignore[union-attr]
    assert req.radius == pytest.approx(20 / 960)  # type: ignore[union-attr]  # 20 stream px = 20/960 of the image
    assert acks(rig.cmd(TRACK_POINT, 0.05, 0.5, 0.01)) == [(TRACK_POINT, DENIED)]


def test_tracking_status_is_in_stream_coordinates() -> None:
    rig = Rig(rtp_stream(LETTERBOX))
    rig.cam.update_track(TrackStatusInput(rig.now_us, TrackState.ACTIVE, (0.25, 0.25, 0.5, 0.25)))
    (status,) = of_type(rig.cmd(REQUEST_MESSAGE, 275), "CAMERA_TRACKING_IMAGE_STATUS")
    got = (status.rec_top_x, status.rec_top_y, status.rec_bottom_x, status.rec_bottom_y)  # type: ignore[attr-defined]
    assert got == pytest.approx((400 / 1280, 0.25, 880 / 1280, 0.5), abs=1e-6)  # float32 on the wire
    rig.cam.update_track(TrackStatusInput(rig.now_us, TrackState.ACTIVE, (0.4, 0.4, 0.2, 0.2),
                                          mode=TrackingMode.POINT, point_norm=(0.5, 0.5), radius_norm=0.1))
    (status,) = of_type(rig.cmd(REQUEST_MESSAGE, 275), "CAMERA_TRACKING_IMAGE_STATUS")
    assert (status.point_x, status.point_y) == (0.5, 0.5)  # type: ignore[attr-defined]
    assert status.radius == pytest.approx(0.1 * 960 / 1280)  # type: ignore[attr-defined]


def test_identity_placement_keeps_coordinates_bit_for_bit() -> None:
    rig = Rig(rtp_stream(Placement.identity(640, 480)))
    assert rig.cam.config.tracking_placement is None
    rig.cmd(TRACK_RECT, 0.125, 0.25, 0.625, 0.875)  # exact in float32, as on the wire
    (req,) = rig.cam.drain_requests()
    assert (req.top_left_x, req.top_left_y, req.bottom_right_x, req.bottom_right_y) == (  # type: ignore[union-attr]
        0.125, 0.25, 0.625, 0.875)
