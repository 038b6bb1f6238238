"""The mock ground station discovers a camera's video streams as QGroundControl does: after a
CAMERA_INFORMATION with HAS_VIDEO_STREAM, REQUEST_MESSAGE(269, 0) for all streams, then
REQUEST_MESSAGE(270, id) per stream; against mav_bridge's camera component, over real MAVLink
bytes (sans-IO: both sides pumped on one clock)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import CameraComponent, CameraConfig, Codec, VideoStream, VideoStreamType
from sim.mock_autopilot import GcsConfig, GcsRole

REQUEST_MESSAGE = 512


def _stream(name: str, uri: str) -> VideoStream:
    kind = VideoStreamType.RTSP if uri.startswith("rtsp://") else VideoStreamType.RTPUDP
    return VideoStream(name=name, stream_type=kind, uri=uri, width_px=640, height_px=480,
                       framerate_hz=30.0, bitrate_bps=2_000_000, hfov_deg=62.4)


def _fly(cam: CameraComponent, gcs: GcsRole, seconds: float = 3.0) -> list[tuple[int, ...]]:
    """Pump both sides every 10 ms; the COMMAND_LONGs the camera received (command, param1, param2)."""
    codec = Codec(1, 100)
    packer = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    commands: list[tuple[int, ...]] = []
    to_gcs: list[object] = []
    now = 1_000_000
    for _ in range(round(seconds * 100)):
        now += 10_000
        raw = b"".join(codec.encode(m, source=cam.source) for m in [*to_gcs, *cam.poll(now)])
        to_gcs = []
        out = [o for m in (parser.parse_buffer(raw) or []) if m.get_type() != "BAD_DATA"
               for o in gcs.handle(m, now)]
        out += gcs.poll(now)
        for o in out:
            for m in codec.feed(bytes(o.msg.pack(packer))):
                if m.get_type() == "COMMAND_LONG":
                    commands.append((int(m.command), round(m.param1), round(m.param2)))
                to_gcs += cam.handle(m, now)
    return commands


def test_the_gcs_lists_the_streams_and_their_status_like_qgc() -> None:
    cam = CameraComponent(CameraConfig(system_id=1, video_streams=(
        _stream("tracker", "5600"), _stream("raw", "rtsp://10.0.0.2:8554/raw"))))
    gcs = GcsRole(GcsConfig())
    commands = _fly(cam, gcs)
    record = gcs.cameras[(1, 100)]
    assert record.discovered and int(record.information.flags) & 256  # type: ignore[union-attr]
    assert sorted(record.streams) == [1, 2]
    assert record.streams[1].uri == "5600" and record.streams[2].uri == "rtsp://10.0.0.2:8554/raw"
    assert (record.streams[1].resolution_h, record.streams[1].resolution_v) == (640, 480)
    assert sorted(record.stream_status) == [1, 2]
    requests = [(p1, p2) for c, p1, p2 in commands if c == REQUEST_MESSAGE]
    assert requests[:2] == [(259, 0), (269, 0)]  # camera, then all its streams
    assert sorted(requests[2:]) == [(270, 1), (270, 2)]  # then each stream's status, once
    assert all(h.accepted for h in gcs.commands)


def test_no_video_requests_to_a_camera_without_streams_or_when_switched_off() -> None:
    for cam, config in ((CameraComponent(CameraConfig(system_id=1)), GcsConfig()),
                        (CameraComponent(CameraConfig(system_id=1, video_streams=(_stream("t", "5600"),))),
                         GcsConfig(discover_video=False))):
        gcs = GcsRole(config)
        commands = _fly(cam, gcs, seconds=2.0)
        assert gcs.cameras[(1, 100)].discovered
        assert [(p1, p2) for c, p1, p2 in commands if c == REQUEST_MESSAGE] == [(259, 0)]
        assert not gcs.cameras[(1, 100)].streams
