"""The asyncio transport on real loopback sockets (bounded: < 2 s)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import Callable
from pathlib import Path

import pytest

from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    LinkKind,
    SocketConfig,
    open_transport,
    parse_link_url,
)
from mav_bridge.messages import command_long, heartbeat


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _exchange(server_url: str, client_url: str) -> tuple[list[str], list[str]]:
    cam = CameraComponent(CameraConfig(system_id=1))
    async with (open_transport(parse_link_url(server_url), Codec(1, 100)) as cam_link,
                open_transport(parse_link_url(client_url), Codec(255, 190)) as gcs_link):
        async with asyncio.timeout(1.5):
            gcs_link.send(heartbeat(mav_type=6))
            gcs_link.send(command_long(target_system=1, target_component=100, command=512, params=(259,)))
            seen: list[str] = []
            while "COMMAND_LONG" not in seen:
                msg = await cam_link.recv()
                seen.append(msg.get_type())
                for out in cam.handle(msg, 0):
                    assert cam_link.send(out, source=cam.source)
            replies = [(await gcs_link.recv()).get_type() for _ in range(2)]
    return seen, replies


@pytest.mark.parametrize(("server", "client", "kind"), [
    ("udpin", "udpout", socket.SOCK_DGRAM),
    ("tcpin", "tcpout", socket.SOCK_STREAM),
])
def test_loopback_discovery(server: str, client: str, kind: int) -> None:
    port = _free_port(kind)
    seen, replies = asyncio.run(_exchange(f"{server}://127.0.0.1:{port}", f"{client}://127.0.0.1:{port}"))
    assert seen == ["HEARTBEAT", "COMMAND_LONG"]
    assert replies == ["COMMAND_ACK", "CAMERA_INFORMATION"]


def test_udpin_without_peer_drops_and_counts() -> None:
    async def go() -> int:
        cfg = SocketConfig(LinkKind.UDP_IN, "127.0.0.1", _free_port(socket.SOCK_DGRAM))
        async with open_transport(cfg, Codec(1, 100)) as link:
            assert not link.send(heartbeat())
            return link.stats.tx_dropped_no_peer
    assert asyncio.run(go()) == 1


async def _serial_round_trip() -> tuple[str, bytes]:
    import os

    from pymavlink.dialects.v20 import common as mavlink2

    master, slave = os.openpty()  # a real tty pair: the "autopilot" writes to the master end
    path = os.ttyname(slave)
    try:
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        async with open_transport(parse_link_url(f"serial://{path}:57600"), Codec(1, 100)) as link:
            hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
            os.write(master, b"\x00garbage" + hb.pack(ap))
            async with asyncio.timeout(2.0):
                got = await link.recv()
            assert link.send(mavlink2.MAVLink_heartbeat_message(30, 8, 0, 0, 0, 3), source=(1, 100))
            await asyncio.sleep(0.05)
            echoed = os.read(master, 4096)
        return got.get_type(), echoed
    finally:
        os.close(master)
        os.close(slave)


def test_serial_link_over_a_pty() -> None:
    name, echoed = asyncio.run(_serial_round_trip())
    assert name == "HEARTBEAT"
    assert echoed[:1] == b"\xfd"  # MAVLink 2 frame written to the tty


def test_serial_missing_device_is_a_clear_error() -> None:
    async def go() -> None:
        async with open_transport(parse_link_url("serial:///dev/ttyNOPE0:57600"), Codec(1, 100)):
            pass

    with pytest.raises(OSError, match="cannot open serial device /dev/ttyNOPE0"):
        asyncio.run(go())


# ------------------------------------------------------------------------------ link loss (issue 18)

async def _until(condition: Callable[[], bool], timeout_s: float) -> None:
    """Poll ``condition`` (the transport has no event for its link state) until true."""
    async with asyncio.timeout(timeout_s):
        while not condition():  # noqa: ASYNC110 - polling a property
            await asyncio.sleep(0.01)


def _heartbeat_bytes(seq: int = 0) -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2

    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    ap.seq = seq
    return bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(ap))


@pytest.mark.parametrize("how", ["close", "reset"])
def test_a_tcp_link_that_drops_is_reconnected(how: str) -> None:
    """The autopilot's TCP server drops us (FIN, or RST with SO_LINGER 0) and goes away for a
    while; sends while down are counted, the link comes back on its own and carries data."""
    import struct

    async def go() -> tuple[int, int, bool, bool]:
        port = _free_port(socket.SOCK_STREAM)
        clients: list[asyncio.StreamWriter] = []

        async def on_client(_: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            clients.append(writer)
            writer.write(_heartbeat_bytes(len(clients)))
            await writer.drain()

        server = await asyncio.start_server(on_client, "127.0.0.1", port)
        async with open_transport(parse_link_url(f"tcpout://127.0.0.1:{port}"), Codec(1, 100)) as link:
            async with asyncio.timeout(2.0):
                await link.recv()
            server.close()
            await server.wait_closed()
            sock = clients[0].get_extra_info("socket")
            if how == "reset":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            clients[0].close()
            await _until(lambda: not link.link_up, 2.0)
            sent_while_down = link.send(heartbeat())
            await asyncio.sleep(0.4)  # the autopilot is away; the link keeps trying
            server = await asyncio.start_server(on_client, "127.0.0.1", port)
            async with asyncio.timeout(5.0):
                await link.recv()  # the new connection's heartbeat
            up = link.link_up and link.send(heartbeat())
        server.close()
        for writer in clients:
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()
        await server.wait_closed()
        return link.stats.reconnects, link.stats.tx_dropped_link_down, sent_while_down, up

    reconnects, dropped, sent_while_down, up = asyncio.run(go())
    assert reconnects == 1 and up
    assert not sent_while_down and dropped == 1


def test_an_unplugged_serial_device_is_reopened(tmp_path: Path) -> None:
    """The radio is unplugged (the pty's master closes: the tty reads EIO) and plugged back as a
    new tty behind the same by-id style symlink; the link reopens it and data flows again."""
    import os

    link_path = tmp_path / "usb-radio"

    def plug() -> tuple[int, int]:
        master, slave = os.openpty()
        with contextlib.suppress(FileNotFoundError):
            link_path.unlink()
        link_path.symlink_to(os.ttyname(slave))
        return master, slave

    async def go() -> tuple[int, int, int]:
        master, slave = plug()
        async with open_transport(parse_link_url(f"serial://{link_path}:57600"), Codec(1, 100)) as link:
            os.write(master, _heartbeat_bytes())
            async with asyncio.timeout(2.0):
                await link.recv()
            os.close(master)  # unplugged
            os.close(slave)
            await _until(lambda: not link.link_up, 2.0)
            assert not link.send(heartbeat())
            master, slave = plug()
            try:
                await _until(lambda: link.link_up, 5.0)
                os.write(master, _heartbeat_bytes(1))
                async with asyncio.timeout(2.0):
                    await link.recv()
                return link.stats.reconnects, link.stats.serial_errors, link.stats.tx_dropped_link_down
            finally:
                os.close(master)
                os.close(slave)

    reconnects, errors, dropped = asyncio.run(go())
    assert (reconnects, errors, dropped) == (1, 1, 1)
