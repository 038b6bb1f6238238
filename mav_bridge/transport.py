"""asyncio transport: moves bytes between a socket and a :class:`~mav_bridge.codec.Codec`. No protocol logic.

``async with open_transport(parse_link_url("udpin://0.0.0.0:14550"), codec) as link:`` then
``link.send(msg, source=cam.source)`` and ``msg = await link.recv()`` (or ``msg, rx_ns = await
link.recv_timed()``: with the ``time.monotonic_ns()`` at which it was decoded). Received messages go to a
bounded queue; when it is full the oldest message is dropped and counted (a slow consumer never grows
memory). Loop-bound objects are created in ``__aenter__``; leaving the block cancels and awaits the
reader tasks and closes the socket.

* ``udpin``: bind; replies go to the last peer we heard from (nothing is sent before that; counted).
* ``udpout``: send to the configured address from an ephemeral port.
* ``tcpout``: connect; ``tcpin``: listen, the most recent client is the peer.
* ``serial``: a POSIX tty opened raw (8N1, no flow control) at the configured baud with
  :mod:`termios`, read through ``loop.add_reader``; writes that would block are dropped and
  counted (a telemetry radio that cannot keep up must not stall the loop).

Link loss: the link must open at the start (a wrong URL or an absent device is an error then).
Once up, a ``tcpout`` connection that the peer closes or resets is reconnected, and a serial
device that fails (unplugged: ``EIO``) is reopened by its path (a udev ``/dev/serial/by-id``
name survives re-plugging), with exponential back-off (0.1 s doubling to 0.25 s; counted in
``stats.reconnects``). While a link is down, :meth:`MavlinkTransport.send` drops and counts
(``tx_dropped_link_down``). ``tcpin`` keeps listening and takes the next client; UDP has no
connection to lose (``udpin`` answers whoever spoke last).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import termios
import time
import tty
from collections.abc import Coroutine
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

from mav_bridge.codec import Codec
from mav_bridge.link import LinkConfig, LinkKind, SerialConfig
from mav_bridge.messages import MavMessage

__all__ = ["MavlinkTransport", "TransportStats", "open_transport"]

logger = logging.getLogger(__name__)

_READ_CHUNK = 4096


@dataclass(slots=True)
class TransportStats:
    datagrams_in: int = 0
    frames_out: int = 0
    rx_dropped_queue_full: int = 0
    tx_dropped_no_peer: int = 0
    tx_dropped_serial_busy: int = 0
    serial_errors: int = 0
    connections: int = 0
    reconnects: int = 0
    tx_dropped_link_down: int = 0


RECONNECT_FIRST_S = 0.1
RECONNECT_MAX_S = 0.25
"""Back-off between reconnection attempts: the first wait, doubled up to this. Short: the autopilot
link is local (a serial port, mavlink-router on the same computer), a refused connect or a missing
device costs microseconds, and tracking status must reach the ground station again within a
second of the link's return (with 5 s, a link back after 4 s waited 2.3 s more)."""


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, owner: MavlinkTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | int, int]) -> None:
        self._owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        logger.warning("UDP error on %s: %s", self._owner.config.url, exc)


class MavlinkTransport:
    """One link. Create with :func:`open_transport` (or construct and use ``async with``)."""

    def __init__(self, config: LinkConfig, codec: Codec, *, queue_size: int = 256) -> None:
        if queue_size <= 0:
            raise ValueError(f"queue_size must be positive, got {queue_size}")
        self.config = config
        self.codec = codec
        self.stats = TransportStats()
        self._queue_size = queue_size
        self._queue: asyncio.Queue[tuple[MavMessage, int]] | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._peer: tuple[str | int, int] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._serial_fd: int | None = None
        self._closing = False

    # ------------------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue(self._queue_size)
        cfg = self.config
        if isinstance(cfg, SerialConfig):
            self._serial_fd = _open_serial(cfg)
            loop.add_reader(self._serial_fd, self._on_serial_readable)
        elif cfg.kind is LinkKind.UDP_IN:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Udp(self), local_addr=(cfg.host, cfg.port))
            self._udp = transport
        elif cfg.kind is LinkKind.UDP_OUT:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Udp(self), remote_addr=(cfg.host, cfg.port))
            self._udp = transport
        elif cfg.kind is LinkKind.TCP_OUT:
            reader, writer = await asyncio.open_connection(cfg.host, cfg.port)
            self._attach_stream(reader, writer)
        elif cfg.kind is LinkKind.TCP_IN:
            self._server = await asyncio.start_server(self._on_client, cfg.host, cfg.port)
        logger.info("MAVLink link open: %s", cfg.url)
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.close()

    async def close(self) -> None:
        self._closing = True
        if self._server is not None:
            self._server.close()
        for task in self._tasks:
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(ConnectionError):
                await self._writer.wait_closed()
            self._writer = None
        if self._server is not None:
            await self._server.wait_closed()
            self._server = None
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        if self._serial_fd is not None:
            asyncio.get_running_loop().remove_reader(self._serial_fd)
            os.close(self._serial_fd)
            self._serial_fd = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Bound address (useful with port 0 in tests)."""
        if self._udp is not None:
            addr = self._udp.get_extra_info("sockname")
        elif self._server is not None and self._server.sockets:
            addr = self._server.sockets[0].getsockname()
        elif self._writer is not None:
            addr = self._writer.get_extra_info("sockname")
        else:
            return None
        return (str(addr[0]), int(addr[1]))

    # ------------------------------------------------------------------------------ I/O
    def send(self, msg: MavMessage, *, source: tuple[int, int] | None = None) -> bool:
        """Encode and write one message; ``False`` (and counted) when there is no peer yet."""
        data = self.codec.encode(msg, source=source)
        if self._udp is not None:
            if self.config.kind is LinkKind.UDP_OUT:
                self._udp.sendto(data)
            elif self._peer is not None:
                self._udp.sendto(data, self._peer)
            else:
                self.stats.tx_dropped_no_peer += 1
                return False
        elif self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)
        elif self._serial_fd is not None:
            try:
                written = os.write(self._serial_fd, data)
            except BlockingIOError:
                written = 0
            except OSError as exc:  # unplugged between two reads
                self._serial_failed(exc)
                self.stats.tx_dropped_link_down += 1
                return False
            if written != len(data):
                self.stats.tx_dropped_serial_busy += 1
                return False
        elif self._can_reconnect():
            self.stats.tx_dropped_link_down += 1
            return False
        else:
            self.stats.tx_dropped_no_peer += 1
            return False
        self.stats.frames_out += 1
        return True

    async def recv(self) -> MavMessage:
        """Next received message (wrap in ``asyncio.timeout`` — a link may go silent)."""
        return (await self.recv_timed())[0]

    async def recv_timed(self) -> tuple[MavMessage, int]:
        """Next received message and the ``time.monotonic_ns()`` at which it was decoded."""
        if self._queue is None:
            raise RuntimeError("transport is not open; use 'async with'")
        return await self._queue.get()

    # ------------------------------------------------------------------------------ internals
    def _deliver(self, data: bytes, *, datagram: bool) -> None:
        queue = self._queue
        if queue is None:
            return
        rx_ns = time.monotonic_ns()
        for msg in self.codec.feed(data, datagram=datagram):
            if queue.full():
                queue.get_nowait()
                self.stats.rx_dropped_queue_full += 1
            queue.put_nowait((msg, rx_ns))

    def _on_datagram(self, data: bytes, addr: tuple[str | int, int]) -> None:
        self.stats.datagrams_in += 1
        if self.config.kind is LinkKind.UDP_IN and addr != self._peer:
            logger.info("UDP peer is now %s:%s", addr[0], addr[1])
            self._peer = addr
        self._deliver(data, datagram=True)

    def _attach_stream(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer = writer
        self.stats.connections += 1
        task = asyncio.create_task(self._read_loop(reader), name=f"mavlink-read {self.config.url}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        logger.info("TCP client %s connected to %s", writer.get_extra_info("peername"), self.config.url)
        self._attach_stream(reader, writer)

    @property
    def link_up(self) -> bool:
        """Whether the link can carry data now (UDP and a listening ``tcpin``: always)."""
        if isinstance(self.config, SerialConfig):
            return self._serial_fd is not None
        if self.config.kind is LinkKind.TCP_OUT:
            return self._writer is not None and not self._writer.is_closing()
        return True

    def _can_reconnect(self) -> bool:
        """Whether this kind of link is reopened when lost (``tcpout``, serial)."""
        return isinstance(self.config, SerialConfig) or self.config.kind is LinkKind.TCP_OUT

    def _on_serial_readable(self) -> None:
        assert self._serial_fd is not None
        try:
            data = os.read(self._serial_fd, _READ_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:  # device unplugged (EIO): close it, keep the service alive, reopen
            self._serial_failed(exc)
            return
        if not data:  # readable with nothing to read: the line hung up (a pty's other end closed)
            self._serial_failed(OSError(errno.EIO, "the device hung up"))
            return
        self._deliver(data, datagram=False)

    def _serial_failed(self, exc: OSError) -> None:
        fd, self._serial_fd = self._serial_fd, None
        if fd is None:
            return
        logger.error("serial link %s failed: %s; reopening it", self.config.url, exc)
        self.stats.serial_errors += 1
        asyncio.get_running_loop().remove_reader(fd)
        with contextlib.suppress(OSError):
            os.close(fd)
        self._spawn(self._reconnect(), "mavlink-reconnect")

    def _spawn(self, coro: Coroutine[Any, Any, None], name: str) -> None:
        if self._closing:
            coro.close()
            return
        task = asyncio.create_task(coro, name=f"{name} {self.config.url}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _reconnect(self) -> None:
        """Reopen the serial device or the TCP connection, backing off between attempts."""
        cfg, delay = self.config, RECONNECT_FIRST_S
        while not self._closing:
            await asyncio.sleep(delay)
            try:
                if isinstance(cfg, SerialConfig):
                    self._serial_fd = _open_serial(cfg)
                    asyncio.get_running_loop().add_reader(self._serial_fd, self._on_serial_readable)
                else:
                    reader, writer = await asyncio.open_connection(cfg.host, cfg.port)
                    self._attach_stream(reader, writer)
            except (OSError, termios.error) as exc:
                logger.debug("reconnecting %s: %s (next try in %.1f s)", cfg.url, exc, delay)
                delay = min(delay * 2.0, RECONNECT_MAX_S)
                continue
            self.stats.reconnects += 1
            logger.info("MAVLink link %s is back", cfg.url)
            return

    async def _read_loop(self, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                data = await reader.read(_READ_CHUNK)
            except ConnectionError as exc:  # reset by the peer
                logger.warning("MAVLink TCP link %s lost: %s", self.config.url, exc)
                data = b""
            if not data:
                logger.info("MAVLink TCP peer closed %s", self.config.url)
                if self._writer is not None:
                    self._writer.close()
                if self.config.kind is LinkKind.TCP_OUT:
                    self._spawn(self._reconnect(), "mavlink-reconnect")
                return
            self._deliver(data, datagram=False)


def _open_serial(cfg: SerialConfig) -> int:
    """Open ``cfg.device`` raw, 8N1, no flow control, non-blocking, at ``cfg.baud``."""
    speed = getattr(termios, f"B{cfg.baud}", None)
    if speed is None:
        raise ValueError(f"baud {cfg.baud} is not supported by this system's termios")
    try:
        fd = os.open(cfg.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot open serial device {cfg.device}: {exc.strerror}") from None
    try:
        tty.setraw(fd)
        attrs = termios.tcgetattr(fd)
        attrs[2] = (attrs[2] & ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
                    ) | termios.CS8 | termios.CLOCAL | termios.CREAD
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error:
        os.close(fd)
        raise
    return fd


def open_transport(config: LinkConfig, codec: Codec, *, queue_size: int = 256) -> MavlinkTransport:
    """The transport for ``config``, to be used as ``async with open_transport(...) as link:``."""
    return MavlinkTransport(config, codec, queue_size=queue_size)
