"""Interop with a ground station nobody here wrote: MAVSDK 4.x (native binding) over UDP loopback."""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import pytest

from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.service import ComponentConfig, FlightService

mavsdk = pytest.importorskip("mavsdk.asyncio", reason="mavsdk 4.x (native binding) not installed")

T = TypeVar("T")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _poll(fn: Callable[[], Awaitable[T]], ok: Callable[[T], bool], timeout_s: float) -> T:
    async with asyncio.timeout(timeout_s):
        while True:
            value = await fn()
            if ok(value):
                return value
            await asyncio.sleep(0.1)


async def _scenario() -> dict[str, Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.camera import CameraAsync
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.plugins.camera import CameraError
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    port = _free_udp_port()
    out: dict[str, Any] = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}", system_id=1),
                        SyntheticSource())
        flight = asyncio.create_task(app.run(duration_s=30.0))
        try:
            systems = await _poll(sdk.get_systems, lambda s: len(s) > 0, 10.0)
            system = systems[0]
            camera = CameraAsync(system)
            direct = MavlinkDirectAsync(system)
            cams = await _poll(camera.camera_list, lambda c: len(c.cameras) > 0, 10.0)
            info = cams.cameras[0]
            out["camera_component_id"] = info.component_id
            out["resolution"] = (info.horizontal_resolution_px, info.vertical_resolution_px)
            out["rectangle"] = await camera.track_rectangle(100, 0.4, 0.4, 0.6, 0.6)

            statuses: list[dict[str, Any]] = []

            async def collect() -> None:
                async for msg in direct.subscribe_message("CAMERA_TRACKING_IMAGE_STATUS"):
                    statuses.append(json.loads(msg.fields_json))
                    if len(statuses) >= 3:
                        return

            collector = asyncio.create_task(collect())
            fields = {"target_system": 1, "target_component": 100, "command": 511, "confirmation": 0,
                      "param1": 275, "param2": 100000, "param3": 0, "param4": 0, "param5": 0,
                      "param6": 0, "param7": 0}
            await direct.send_command(MavlinkMessage(
                message_name="COMMAND_LONG", system_id=245, component_id=190, target_system_id=1,
                target_component_id=100, fields_json=json.dumps(fields)))
            await asyncio.wait_for(collector, 10.0)
            out["statuses"] = statuses
            try:
                await camera.track_point(100, 1.5, 0.5, 0.1)  # x out of 0..1
                out["point_out_of_range"] = "accepted"
            except CameraError as exc:
                out["point_out_of_range"] = str(exc)
            out["stop"] = await camera.track_stop(100)
            out["app_stats"] = app.component.stats
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
    return out


@pytest.mark.slow
def test_mavsdk_ground_station_tracks_through_our_camera() -> None:
    from mavsdk.plugins.camera import CameraResult

    out = asyncio.run(_scenario())
    assert out["camera_component_id"] == 100
    assert out["resolution"] == (320, 240)
    assert out["rectangle"] == CameraResult.SUCCESS
    assert "DENIED" in out["point_out_of_range"].upper()
    assert out["stop"] == CameraResult.SUCCESS
    for status in out["statuses"]:
        assert status["tracking_status"] in (1, 8)  # ACTIVE (or COASTING)
        assert status["tracking_mode"] == 2          # RECTANGLE
        assert status["target_data"] == 4            # IN_STATUS
        assert status["point_x"] is None             # unused fields are NaN → null in MAVSDK's JSON
        assert 0.0 <= status["rec_top_x"] < status["rec_bottom_x"] <= 1.0
