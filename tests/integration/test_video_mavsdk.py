"""MAVSDK 4.x (native binding), a ground station nobody here wrote, lists our video stream: it sees
HAS_VIDEO_STREAM in CAMERA_INFORMATION, asks for VIDEO_STREAM_INFORMATION / _STATUS itself and
reports the URI and parameters we advertise (UDP loopback)."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import pytest

from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.video import VideoConfig, VideoMode

T = TypeVar("T")
mavsdk = pytest.importorskip("mavsdk.asyncio", reason="mavsdk 4.x (native binding) not installed")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _poll(fn: Callable[[], Awaitable[T]], ok: Callable[[T], bool]) -> T:
    while True:
        value = await fn()
        if ok(value):
            return value
        await asyncio.sleep(0.1)


async def _stream_info(video: VideoConfig) -> Any:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.camera import CameraAsync

    port = _free_udp_port()
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}", system_id=1,
                                            video=video), SyntheticSource(width=160, height=120))
        flight = asyncio.create_task(app.run(duration_s=40.0))
        try:
            async with asyncio.timeout(30.0):
                systems = await _poll(sdk.get_systems, lambda s: len(s) > 0)
                camera = CameraAsync(systems[0])
                await _poll(camera.camera_list, lambda c: len(c.cameras) > 0)
                # MAVSDK asks for the stream itself once CAMERA_INFORMATION says HAS_VIDEO_STREAM
                async for update in camera.subscribe_video_stream_info():
                    if update.component_id == 100 and update.video_stream_info.settings.uri:
                        return update.video_stream_info
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)


@pytest.mark.slow
def test_mavsdk_lists_the_served_stream() -> None:
    from mavsdk.plugins.camera import VideoStreamInfo

    info = asyncio.run(_stream_info(VideoConfig(mode=VideoMode.SERVE, host="127.0.0.1",
                                                 port=_free_udp_port(), bitrate_kbps=800, fps=15.0)))
    s = info.settings
    assert info.stream_id == 1
    assert s.uri.isdigit()                        # RTP/UDP: the UDP port the ground station listens on
    assert (s.horizontal_resolution_pix, s.vertical_resolution_pix) == (160, 120)  # the synthetic camera
    assert s.frame_rate_hz == 15.0
    assert s.bit_rate_b_s == 800_000
    assert s.horizontal_fov_deg == pytest.approx(round(s.horizontal_fov_deg)) and s.horizontal_fov_deg > 0
    assert info.status == VideoStreamInfo.VideoStreamStatus.IN_PROGRESS   # RUNNING
    assert info.spectrum == VideoStreamInfo.VideoStreamSpectrum.VISIBLE_LIGHT


@pytest.mark.slow
def test_mavsdk_lists_the_cameras_own_stream_in_passthrough() -> None:
    uri = "rtsp://192.0.2.7:8554/main"
    info = asyncio.run(_stream_info(VideoConfig(mode=VideoMode.PASSTHROUGH, uri=uri)))
    assert info.settings.uri == uri
    assert (info.settings.horizontal_resolution_pix, info.settings.vertical_resolution_pix) == (160, 120)
