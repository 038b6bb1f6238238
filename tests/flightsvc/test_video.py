"""``[video]``: the config section, the stream it advertises, the served picture (pure) and the
stream ↔ tracker-image mapping end to end (a TRACK_RECTANGLE drawn on the served picture starts the
tracker on the same pixels)."""

from __future__ import annotations

import asyncio
import io
import json
import math
import urllib.request
import wsgiref.util

import numpy as np
import pytest

from flightsvc.config import component_config, parse_config
from flightsvc.drivers import CameraModel
from flightsvc.errors import ConfigError
from flightsvc.service.act import operator_commands
from flightsvc.stats import ServiceStats, serve_prometheus
from flightsvc.video import (
    PreviewApp,
    PreviewFeed,
    VideoConfig,
    VideoConfigError,
    VideoMode,
    advertised_stream,
    box_in_stream_px,
    compose,
    passthrough_type_and_uri,
    point_box_norm,
    render,
    sdp_text,
    serve_placement,
)
from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    Fit,
    Placement,
    VideoStreamEncoding,
    VideoStreamType,
    fit_placement,
)
from mav_bridge.messages import command_long
from perception.types import BoxNorm, BoxPx, Frame, Modality, TrackResult, TrackState

CAMERA = CameraModel.from_hfov(640, 480, 60.0, 30.0, Modality.RGB)

# ------------------------------------------------------------------------------ config


def test_the_default_is_off_and_advertises_nothing() -> None:
    cfg = component_config(parse_config(""))
    assert cfg.video == VideoConfig()
    assert cfg.video.mode is VideoMode.OFF
    assert advertised_stream(cfg.video, CAMERA) is None


def test_a_video_section_decodes_to_the_consumers_settings() -> None:
    cfg = component_config(parse_config("""
[video]
mode = "serve"
host = "192.0.2.1"
port = 5602
width_px = 1280
height_px = 720
fit = "crop"
fps = 15.0
bitrate_kbps = 4000
overlay = false
"""))
    v = cfg.video
    assert (v.mode, v.host, v.port, v.width_px, v.height_px, v.fit) == (
        VideoMode.SERVE, "192.0.2.1", 5602, 1280, 720, Fit.CROP)
    assert (v.fps, v.serve_bitrate_bps, v.overlay) == (15.0, 4_000_000, False)


@pytest.mark.parametrize(("toml", "key"), [
    ('mode = "passthrough"', "video.uri"),
    ('mode = "passthrough"\nuri = "http://cam/stream"', "video.uri"),
    ('mode = "passthrough"\nuri = "udp://0.0.0.0"', "video.uri"),        # RTP/UDP needs its port
    ('mode = "serve"\nwidth_px = 641\nheight_px = 480', "video.width_px"),  # H.264 4:2:0: even
    ("width_px = 640", "video.width_px"),
    ('host = "not a host"', "video.host"),
    ('mode = "stream"', "video.mode"),
    ("port = 0", "video.port"),
    ("fps = 0.0", "video.fps"),
    ('fit = "zoom"', "video.fit"),
    ("colour = 1", "video.colour"),
])
def test_bad_video_settings_name_their_key(toml: str, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(f"[video]\n{toml}\n")
    assert err.value.key == key


def test_video_config_refuses_what_a_key_cannot_say() -> None:
    with pytest.raises(VideoConfigError, match="even size") as err:
        VideoConfig(mode=VideoMode.SERVE, width_px=640, height_px=481)
    assert err.value.field == "width_px"


# ------------------------------------------------------------------------------ the advertised stream


@pytest.mark.parametrize(("uri", "kind", "advertised"), [
    ("rtsp://192.0.2.7:8554/main", VideoStreamType.RTSP, "rtsp://192.0.2.7:8554/main"),
    ("udp://192.0.2.9:5600", VideoStreamType.RTPUDP, "5600"),
    ("rtp://0.0.0.0:5601", VideoStreamType.RTPUDP, "5601"),
    ("tcp://192.0.2.7:5000", VideoStreamType.TCP_MPEG, "tcp://192.0.2.7:5000"),
    ("mpegts://0.0.0.0:5602", VideoStreamType.MPEG_TS, "5602"),
])
def test_passthrough_uri_types(uri: str, kind: VideoStreamType, advertised: str) -> None:
    assert passthrough_type_and_uri(uri) == (kind, advertised)


def test_passthrough_advertises_the_cameras_stream_at_the_cameras_geometry() -> None:
    s = advertised_stream(VideoConfig(mode=VideoMode.PASSTHROUGH, uri="rtsp://192.0.2.7:8554/main",
                                      encoding=VideoStreamEncoding.H265), CAMERA)
    assert s is not None
    assert (s.stream_type, s.uri, s.width_px, s.height_px, s.framerate_hz) == (
        VideoStreamType.RTSP, "rtsp://192.0.2.7:8554/main", 640, 480, 30.0)
    assert (s.bitrate_bps, s.encoding, s.hfov_deg) == (0, VideoStreamEncoding.H265, pytest.approx(60.0))
    assert s.placement is not None and s.placement.is_identity


def test_passthrough_of_a_larger_camera_stream_maps_through_its_size() -> None:
    # the camera streams 1920x1080, the driver hands the tracker 640x360 frames of it
    cam = CameraModel.from_hfov(640, 360, 80.0, 30.0, Modality.RGB)
    s = advertised_stream(VideoConfig(mode=VideoMode.PASSTHROUGH, uri="rtsp://192.0.2.7/main",
                                      width_px=1920, height_px=1080), cam)
    assert s is not None and s.placement is not None
    assert (s.placement.x, s.placement.y, s.placement.w, s.placement.h) == (0, 0, 1920, 1080)
    assert s.placement.stream_norm_to_image_norm(0.25, 0.5) == (0.25, 0.5)


def test_serve_advertises_rtp_udp_on_its_port_at_the_served_size() -> None:
    s = advertised_stream(VideoConfig(mode=VideoMode.SERVE, port=5604, width_px=1280, height_px=720,
                                      fps=60.0), CAMERA)
    assert s is not None and s.placement is not None
    assert (s.stream_type, s.uri, s.width_px, s.height_px) == (VideoStreamType.RTPUDP, "5604", 1280, 720)
    assert s.framerate_hz == 30.0  # no more than the camera gives
    assert (s.bitrate_bps, s.encoding) == (2_000_000, VideoStreamEncoding.H264)
    assert (s.placement.x, s.placement.w) == (160, 960)  # letterboxed
    assert s.hfov_deg == pytest.approx(60.0)


def test_a_cropped_stream_advertises_the_narrower_field_of_view() -> None:
    s = advertised_stream(VideoConfig(mode=VideoMode.SERVE, width_px=640, height_px=240, fit=Fit.CROP),
                          CameraModel.from_hfov(640, 480, 60.0, 30.0, Modality.RGB))
    assert s is not None and s.placement is not None
    assert s.placement.visible_image_fraction == (1.0, 0.5)
    assert s.hfov_deg == pytest.approx(60.0)       # the width is all there
    s = advertised_stream(VideoConfig(mode=VideoMode.SERVE, width_px=320, height_px=480, fit=Fit.CROP),
                          CameraModel.from_hfov(640, 480, 60.0, 30.0, Modality.RGB))
    assert s is not None
    assert s.hfov_deg == pytest.approx(math.degrees(2 * math.atan(0.5 * math.tan(math.radians(30)))))


def test_serve_of_an_odd_sized_camera_rounds_down_to_even() -> None:
    p = serve_placement(VideoConfig(mode=VideoMode.SERVE), 321, 241)
    assert (p.stream_w, p.stream_h) == (320, 240)


def test_sdp_names_payload_type_96_h264_at_90_khz() -> None:
    sdp = sdp_text("127.0.0.1", 5600)
    assert "m=video 5600 RTP/AVP 96\r\n" in sdp
    assert "a=rtpmap:96 H264/90000\r\n" in sdp
    assert "c=IN IP4 127.0.0.1" in sdp
    assert "c=IN IP6 ::1" in sdp_text("::1", 5600)


# ------------------------------------------------------------------------------ the picture


def _image(w: int = 640, h: int = 480) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.integers(40, 200, size=(h, w, 3), dtype=np.uint8)


def test_compose_letterbox_puts_the_image_between_black_bars() -> None:
    img = _image()
    p = fit_placement(640, 480, 1280, 720, Fit.LETTERBOX)
    out = compose(img, p)
    assert out.shape == (720, 1280, 3)
    assert not out[:, :160].any() and not out[:, 1120:].any()
    assert out[:, 160:1120].mean() == pytest.approx(img.mean(), abs=1.0)
    assert (img == _image()).all()  # the input untouched


def test_compose_crop_and_identity_and_gray() -> None:
    img = _image()
    crop = compose(img, fit_placement(640, 480, 640, 240, Fit.CROP))
    assert crop.shape == (240, 640, 3)
    assert (crop == img[120:360]).all()  # same scale: a crop is a slice
    same = compose(img, Placement.identity(640, 480))
    assert (same == img).all() and same is not img
    gray = compose(img[..., 0].copy(), Placement.identity(640, 480))
    assert gray.shape == (480, 640, 3) and (gray[..., 1] == img[..., 0]).all()
    with pytest.raises(ValueError, match="placement's image"):
        compose(img[:100], Placement.identity(640, 480))


def test_render_draws_the_box_in_its_states_colour_where_the_tracker_has_it() -> None:
    img = np.full((480, 640, 3), 100, np.uint8)
    p = fit_placement(640, 480, 1280, 720, Fit.LETTERBOX)
    box = BoxPx(100.0, 80.0, 40.0, 20.0)
    out = render(img, p, box=box, state=TrackState.TRACKING, score=0.5, frame_no=7)
    x0, y0, x1, y1 = box_in_stream_px(box, p)
    assert (x0, y0, x1, y1) == (160 + 150, 120, 160 + 210 - 1, 150 - 1)
    assert tuple(out[y0, (x0 + x1) // 2]) == (0, 255, 0)       # top edge green
    assert tuple(out[(y0 + y1) // 2, x1]) == (0, 255, 0)       # right edge
    assert tuple(out[(y0 + y1) // 2, (x0 + x1) // 2]) == (100, 100, 100)  # inside untouched
    coasting = render(img, p, box=box, state=TrackState.COASTING)
    assert tuple(coasting[y0, (x0 + x1) // 2]) == (0, 255, 255)
    lost = render(img, p, box=box, state=TrackState.LOST)
    assert tuple(lost[y0, (x0 + x1) // 2]) == (100, 100, 100)   # no box while lost
    plain = render(img, p, box=box, state=TrackState.TRACKING, overlay=False)
    assert (plain == compose(img, p)).all()


# ------------------------------------------------------------------------------ coordinates, end to end


@pytest.mark.parametrize(("out_w", "out_h", "fit"), [
    (1280, 720, Fit.LETTERBOX), (640, 360, Fit.LETTERBOX), (800, 800, Fit.LETTERBOX),
    (640, 240, Fit.CROP), (1280, 720, Fit.CROP), (320, 240, Fit.STRETCH), (1024, 600, Fit.STRETCH),
])
def test_a_rectangle_drawn_on_the_served_picture_starts_the_tracker_on_the_same_pixels(
        out_w: int, out_h: int, fit: Fit) -> None:
    """Draw a white target into the tracker's frame, compose the served picture, find the target
    there as an operator would (its pixel extent), send that as TRACK_RECTANGLE normalised to the
    picture through a real codec, and turn the accepted request into the tracker's box: the box
    is the target's, to within the stream's own pixel size."""
    target = BoxPx(280.0, 200.0, 64.0, 48.0)
    img = np.zeros((480, 640), np.uint8)
    img[200:248, 280:344] = 255
    p = fit_placement(640, 480, out_w, out_h, fit)
    picture = compose(img, p)
    ys, xs = np.nonzero(picture[..., 0] > 127)
    rect = (xs.min() / out_w, ys.min() / out_h, (xs.max() + 1) / out_w, (ys.max() + 1) / out_h)
    stream = advertised_stream(VideoConfig(mode=VideoMode.SERVE, width_px=out_w, height_px=out_h, fit=fit),
                               CameraModel.from_hfov(640, 480, 60.0, 30.0, Modality.GRAY))
    assert stream is not None and stream.placement == p
    cam = CameraComponent(CameraConfig(system_id=1, resolution_h_px=640, resolution_v_px=480,
                                       video_streams=(stream,)))
    gcs, ours = Codec(255, 190), Codec(1, 100)
    wire = gcs.encode(command_long(target_system=1, target_component=100, command=2005, params=rect))
    for msg in ours.feed(wire):
        cam.handle(msg, 1_000_000)
    ((box, point),) = operator_commands(cam.drain_requests(), 640, 480, default_radius=0.05)
    assert box is not None and not point
    px_x, px_y = 640 / p.w, 480 / p.h  # one stream pixel, in image pixels
    assert box.x == pytest.approx(target.x, abs=px_x) and box.y == pytest.approx(target.y, abs=px_y)
    assert box.w == pytest.approx(target.w, abs=2 * px_x) and box.h == pytest.approx(target.h, abs=2 * px_y)


# ------------------------------------------------------------------------------ the browser preview (WSGI)


def _call(app: PreviewApp, method: str, path: str, body: bytes = b"") -> tuple[str, dict[str, str], bytes]:
    environ: dict[str, object] = {"REQUEST_METHOD": method, "PATH_INFO": path,
                                  "CONTENT_LENGTH": str(len(body)), "wsgi.input": io.BytesIO(body)}
    wsgiref.util.setup_testing_defaults(environ)
    got: dict[str, object] = {}

    def start_response(status: str, headers: list[tuple[str, str]]) -> None:
        got["status"], got["headers"] = status, dict(headers)

    out = b"".join(app(environ, start_response))
    return str(got["status"]), got["headers"], out  # type: ignore[return-value]


def _preview() -> tuple[PreviewApp, PreviewFeed, list[BoxNorm | None]]:
    feed, commands = PreviewFeed(), []
    app = PreviewApp(feed, commands.append)
    return app, feed, commands


def test_preview_routes_and_state() -> None:
    app, feed, _ = _preview()
    status, _, body = _call(app, "GET", "/preview/state")
    assert status.startswith("200") and json.loads(body)["frame"] is None
    assert _call(app, "GET", "/preview/frame.jpg")[0].startswith("503")
    feed.offer(Frame(5, np.full((48, 64, 3), 90, np.uint8)), TrackResult(5, BoxPx(8, 8, 16, 12), 0.5,
                                                                            TrackState.COASTING))
    state = json.loads(_call(app, "GET", "/preview/state")[2])
    assert state | {"box_norm": None} == {"frame": 1, "t_us": 5, "state": "coasting", "score": 0.5,
                                          "box_norm": None, "width": 64, "height": 48, "commands": 0}
    assert state["box_norm"] == [0.125, 8 / 48, 0.25, 0.25]
    status, headers, jpeg = _call(app, "GET", "/preview/frame.jpg")
    assert headers["Content-Type"] == "image/jpeg" and jpeg[:2] == b"\xff\xd8"
    page = _call(app, "GET", "/preview/")
    assert page[1]["Content-Type"].startswith("text/html") and b"stream.mjpg" in page[2]
    assert _call(app, "GET", "/preview/nope")[0].startswith("404")
    assert _call(app, "GET", "/preview/track")[0].startswith("405")


def test_preview_commands_a_rectangle_a_click_and_a_stop() -> None:
    app, feed, commands = _preview()
    assert _call(app, "POST", "/preview/track", b'{"x": 0.5, "y": 0.5}')[0].startswith("400")  # no frame
    feed.offer(Frame(0, np.zeros((480, 640, 3), np.uint8)), None)
    status, _, body = _call(app, "POST", "/preview/track", b'{"x0": 0.6, "y0": 0.5, "x1": 0.4, "y1": 0.25}')
    assert status.startswith("202")
    box = commands[-1]
    assert box is not None and box.as_tuple() == pytest.approx((0.4, 0.25, 0.2, 0.25))
    assert json.loads(body)["box_norm"] == pytest.approx([0.4, 0.25, 0.2, 0.25])
    assert _call(app, "POST", "/preview/track", b'{"x": 0.5, "y": 0.5}')[0].startswith("202")
    assert commands[-1] == point_box_norm(0.5, 0.5, 0.1, 640, 480)
    assert _call(app, "POST", "/preview/stop")[0].startswith("202")
    assert commands[-1] is None
    for bad in (b'{"x": 1.5, "y": 0.5}', b'{"x": true, "y": 0.5}', b"[1, 2]", b"not json", b"{}",
                b'{"x0": 0.1, "y0": 0.1, "x1": 0.1, "y1": 0.5}'):
        assert _call(app, "POST", "/preview/track", bad)[0].startswith("400"), bad
    assert len(commands) == 3 and app.commands == 3


def test_a_click_near_the_edge_is_clipped_to_the_image() -> None:
    box = point_box_norm(0.99, 0.01, 0.1, 640, 480)
    assert (box.x, box.y) == (pytest.approx(0.94), 0.0)
    assert box.x + box.w == 1.0 and box.h == pytest.approx(0.01 + 0.1 * 640 / 480 / 2)


def test_the_preview_needs_the_metrics_endpoint() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config("[video]\npreview = true\n")
    assert err.value.key == "video.preview"
    cfg = component_config(parse_config('[video]\npreview = true\n[metrics]\nlisten = "127.0.0.1:9108"\n'))
    assert cfg.video.preview


def test_apps_are_mounted_beside_metrics_on_one_server() -> None:
    async def fetch() -> tuple[bytes, bytes]:
        app, feed, _ = _preview()
        feed.offer(Frame(0, np.zeros((48, 64, 3), np.uint8)), None)
        async with serve_prometheus(ServiceStats(), "127.0.0.1", 0, apps={"/preview": app}) as server:
            base = f"http://127.0.0.1:{server.port}"

            def get(path: str) -> bytes:
                with urllib.request.urlopen(base + path, timeout=10) as resp:
                    return bytes(resp.read())

            return await asyncio.to_thread(get, "/metrics"), await asyncio.to_thread(get, "/preview/state")

    metrics, state = asyncio.run(fetch())
    assert b"flightsvc_frames_total" in metrics
    assert json.loads(state)["width"] == 64
    with pytest.raises(ValueError, match="mount prefixes"):
        serve_prometheus(ServiceStats(), "127.0.0.1", 0, apps={"/metrics": lambda e, s: []})
