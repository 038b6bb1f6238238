"""Link loss and return at the service level: the autopilot's TCP link is reset and stays away, the
service flies on without it, reconnects on its own, and the ground station gets tracking status
again within a second of the link's return (issue #18: faults)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav

from flightsvc.lab._proc import free_port
from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.service import ComponentConfig, FlightService
from sim.mock_autopilot import Direction, Flavour, MockAutopilot, MockAutopilotRunner

CAMERA = (1, 100)
DOWN_S = 4.0
"""Past the heartbeat freshness (3 s); with the old 5 s back-off cap the next attempt after this
came 2.3 s after the return."""


class _TcpToUdp(asyncio.DatagramProtocol):
    """The UDP side of one relayed TCP connection: datagrams from the mock go back down the TCP."""

    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if not self.writer.is_closing():
            self.writer.write(data)


class Relay:
    """A TCP autopilot port in front of the mock's UDP one (a mavlink-router in miniature): the
    TCP byte stream is cut into whole MAVLink frames, one datagram each, as the mock expects."""

    def __init__(self, tcp_port: int, udp_port: int) -> None:
        self.tcp_port, self.udp_port = tcp_port, udp_port
        self.server: asyncio.Server | None = None
        self.writers: list[asyncio.StreamWriter] = []
        self.connections = 0

    async def start(self) -> None:
        self.server = await asyncio.start_server(self._client, "127.0.0.1", self.tcp_port)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self.writers.append(writer)
        loop = asyncio.get_running_loop()
        udp, _ = await loop.create_datagram_endpoint(lambda: _TcpToUdp(writer),
                                                     remote_addr=("127.0.0.1", self.udp_port))
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        try:
            while data := await reader.read(4096):
                for msg in parser.parse_buffer(data) or []:
                    udp.sendto(msg.get_msgbuf())
        except ConnectionError:
            pass
        finally:
            udp.close()

    async def cut(self) -> None:
        """Reset every connection (RST: SO_LINGER 0) and stop listening."""
        assert self.server is not None
        self.server.close()
        for w in self.writers:
            w.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                                  struct.pack("ii", 1, 0))
            w.close()
        self.writers.clear()
        await self.server.wait_closed()


async def _flight() -> dict[str, Any]:
    spec = closed_loop_spec(width=160, height=120, fps=15.0)
    mock = MockAutopilot(closed_loop_mock_config(spec, Flavour.ARDUPILOT))
    gcs = mock.gcs
    assert gcs is not None
    udp_port, tcp_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    relay = Relay(tcp_port, udp_port)
    source = SyntheticSource(spec=spec, endless=True)
    app = FlightService(ComponentConfig(mavlink_url=f"tcpout://127.0.0.1:{tcp_port}", tracker="csrt"),
                        source)
    out: dict[str, Any] = {}
    async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{udp_port}") as runner:
        await relay.start()
        flight = asyncio.create_task(app.run(duration_s=60.0))
        try:
            await runner.wait_until(lambda: bool(app.records)
                                    and source.annotation(app.records[-1].t_us) is not None
                                    and (cam := gcs.cameras.get(CAMERA)) is not None
                                    and cam.discovered, 20.0)
            truth = source.annotation(app.records[-1].t_us)
            assert truth is not None
            x, y, w, h = truth.as_tuple()
            W, H = spec.width_px, spec.height_px
            handle = gcs.track_rectangle(CAMERA, x / W, y / H, (x + w) / W, (y + h) / H)
            await runner.wait_command(handle, timeout_s=5.0)
            out["ack"] = handle.result

            def statuses(since_us: int) -> list[Any]:
                return mock.recorder.messages("CAMERA_TRACKING_IMAGE_STATUS", Direction.RX,
                                              since_us=since_us)

            t_cmd = round(time.monotonic() * 1e6)
            await runner.wait_until(lambda: len(statuses(t_cmd)) >= 3, 5.0)
            # the link goes: reset, and nobody listens for DOWN_S
            await relay.cut()
            frames_at_cut = len(app.records)
            await asyncio.sleep(DOWN_S)
            out["frames_while_down"] = len(app.records) - frames_at_cut
            out["link_up_while_down"] = app.stats.snapshot()["links"].get("mavlink")
            # ... and comes back
            await relay.start()
            t_back = round(time.monotonic() * 1e6)
            await runner.wait_until(lambda: bool(statuses(t_back)), 5.0)
            out["resumed_s"] = (statuses(t_back)[0].t_us - t_back) / 1e6
            out["active_after"] = int(statuses(t_back)[0].msg.tracking_status) & 1
            out["reconnects"] = app.stats.snapshot()["counters"]["mavlink_reconnects"]  # type: ignore[index]
            out["connections"] = relay.connections
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
            with contextlib.suppress(Exception):
                await relay.cut()
    return out


@pytest.mark.slow
def test_tracking_status_resumes_within_a_second_of_the_tcp_link_returning() -> None:
    out = asyncio.run(_flight())
    assert out["ack"] == 0
    assert out["frames_while_down"] > 10  # 3 s at 15 fps: the service flew on without the link
    assert out["link_up_while_down"] is False  # the autopilot's heartbeat went stale: reported
    assert out["connections"] == 2 and out["reconnects"] == 1
    print(f"tracking status {out['resumed_s'] * 1e3:.0f} ms after the link returned")
    assert out["resumed_s"] <= 1.0, out["resumed_s"]
    assert out["active_after"] == 1  # still tracking: the outage did not stop the track
