"""A thin asyncio UDP runner (loopback only) around the sans-IO :class:`MockAutopilot`.

``udpin://127.0.0.1:P``: bind P and reply to the last peer heard from (nothing is sent before the
first datagram arrives — counted, as with any ``udpin`` endpoint). ``udpout://127.0.0.1:P``: send to
P from an ephemeral port (and receive the replies there). Datagrams are decoded with a fresh
pymavlink parser each (a frame never spans datagrams); garbage and truncated frames are counted and
skipped. All protocol work happens in one task that drains a bounded queue, so a bug in the mock
surfaces as an exception from the runner instead of a silently closed socket.
"""

from __future__ import annotations

import asyncio
import enum
import ipaddress
import logging
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Self

from sim.mock_autopilot._config import MockAutopilotConfig
from sim.mock_autopilot._core import MockAutopilot
from sim.mock_autopilot._gcs import CommandHandle
from sim.mock_autopilot._mav import Encoder, Outgoing, decode_datagram

__all__ = ["LinkMode", "MockAutopilotRunner", "MockLink", "RunnerStats", "parse_mock_link",
           "run_mock_autopilot"]

logger = logging.getLogger(__name__)

_URL = re.compile(r"(?P<scheme>udpin|udpout)://(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[A-Za-z0-9.\-]+)):(?P<port>\d{1,5})")


class LinkMode(enum.Enum):
    UDP_IN = "udpin"
    UDP_OUT = "udpout"


@dataclass(frozen=True, slots=True)
class MockLink:
    mode: LinkMode
    host: str
    port: int

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.mode.value}://{host}:{self.port}"


def parse_mock_link(url: str) -> MockLink:
    """Parse ``udpin://HOST:PORT`` / ``udpout://HOST:PORT`` strictly; HOST must be loopback
    (``127.x.y.z``, ``::1`` in brackets, or ``localhost``). Port 0 (any free port) only for udpin."""
    m = _URL.fullmatch(url.strip()) if isinstance(url, str) else None
    if m is None:
        raise ValueError(f"bad mock link URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    mode = LinkMode(m["scheme"])
    host = m["v6"] or m["host"]
    if host == "localhost":
        host = "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"mock link host must be a loopback IP address, got {host!r} in {url!r}") from None
    if not addr.is_loopback:
        raise ValueError(f"the mock autopilot talks over loopback only, got {host!r} in {url!r}")
    port = int(m["port"])
    if not (0 if mode is LinkMode.UDP_IN else 1) <= port <= 65535:
        raise ValueError(f"port out of range in {url!r}")
    return MockLink(mode, host, port)


def monotonic_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass(slots=True)
class RunnerStats:
    datagrams_in: int = 0
    frames_out: int = 0
    bad_frames: int = 0
    rx_dropped_queue_full: int = 0
    tx_dropped_no_peer: int = 0


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, owner: MockAutopilotRunner) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | int, int]) -> None:
        self._owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on loopback while the peer is not up yet: expected, keep going
        logger.debug("mock autopilot UDP error: %s", exc)


class MockAutopilotRunner:
    """``async with MockAutopilotRunner(mock, "udpin://127.0.0.1:14550") as runner: ...``"""

    def __init__(self, mock: MockAutopilot, link: MockLink | str, *, tick_s: float = 0.002,
                 clock: Callable[[], int] = monotonic_us, queue_size: int = 1024) -> None:
        if not tick_s > 0 or queue_size <= 0:
            raise ValueError("tick_s and queue_size must be positive")
        self.mock = mock
        self.link = parse_mock_link(link) if isinstance(link, str) else link
        self.stats = RunnerStats()
        self._tick_s = tick_s
        self._clock = clock
        self._queue_size = queue_size
        self._encoder = Encoder()
        self._udp: asyncio.DatagramTransport | None = None
        self._peer: tuple[str | int, int] | None = None
        self._rx: asyncio.Queue[tuple[bytes, int]] | None = None
        self._changed: asyncio.Event | None = None
        self._task: asyncio.Task[None] | None = None

    # --------------------------------------------------------------------------- lifecycle
    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        self._rx = asyncio.Queue(self._queue_size)
        self._changed = asyncio.Event()
        addr = (self.link.host, self.link.port)
        if self.link.mode is LinkMode.UDP_IN:
            transport, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), local_addr=addr)
        else:
            transport, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), remote_addr=addr)
        self._udp = transport
        self._task = asyncio.create_task(self._run(), name=f"mock-autopilot {self.link.url}")
        logger.info("mock autopilot (%s) on %s", self.mock.flavour.value, self.link.url)
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        task, self._task = self._task, None
        try:
            if task is not None:
                task.cancel()
                await asyncio.wait([task])
                if exc_type is None and not task.cancelled() and task.exception() is not None:
                    raise RuntimeError("the mock autopilot runner failed") from task.exception()
        finally:
            if self._udp is not None:
                self._udp.close()
                self._udp = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._udp is None:
            return None
        addr = self._udp.get_extra_info("sockname")
        return (str(addr[0]), int(addr[1]))

    @property
    def peer(self) -> tuple[str | int, int] | None:
        return self._peer

    @property
    def fileno(self) -> int | None:
        """The UDP socket's descriptor (``None`` when closed). Another process may send from the
        mock's address through it (``pass_fds``: the live fuzz's flooder, which a peer's connected
        ``udpout`` socket hears only from there); only the runner reads from it."""
        sock = self._udp.get_extra_info("socket") if self._udp is not None else None
        return None if sock is None else int(sock.fileno())

    # --------------------------------------------------------------------------- waiting
    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> None:
        """Return once ``predicate()`` is true (checked after every message and tick);
        :class:`TimeoutError` after ``timeout_s``; the runner's own failure is raised instead."""
        changed, task = self._changed, self._task
        if changed is None or task is None:
            raise RuntimeError("runner is not running; use 'async with'")
        try:
            async with asyncio.timeout(timeout_s):
                while not predicate():
                    changed.clear()
                    waiter = asyncio.ensure_future(changed.wait())
                    try:
                        await asyncio.wait([waiter, task], return_when=asyncio.FIRST_COMPLETED)
                    finally:
                        waiter.cancel()
                    if task.done():
                        self._raise_if_failed(task)
                        raise RuntimeError("the mock autopilot runner stopped")
        except TimeoutError:
            raise TimeoutError(f"condition not met within {timeout_s} s") from None

    async def wait_command(self, handle: CommandHandle, timeout_s: float) -> CommandHandle:
        """Wait for a GCS command's final ACK (or its retry timeout); returns the handle."""
        await self.wait_until(lambda: handle.done, timeout_s)
        return handle

    async def run_for(self, duration_s: float) -> None:
        task = self._task
        if task is None:
            raise RuntimeError("runner is not running; use 'async with'")
        await asyncio.wait([task], timeout=duration_s)
        if task.done():
            self._raise_if_failed(task)

    async def serve_forever(self) -> None:
        task = self._task
        if task is None:
            raise RuntimeError("runner is not running; use 'async with'")
        await asyncio.wait([task])
        self._raise_if_failed(task)

    @staticmethod
    def _raise_if_failed(task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            raise RuntimeError("the mock autopilot runner failed") from task.exception()

    # --------------------------------------------------------------------------- I/O
    def send(self, out: list[Outgoing]) -> None:
        udp = self._udp
        if udp is None:
            return
        for o in out:
            data = self._encoder.encode(o)
            if self.link.mode is LinkMode.UDP_OUT:
                udp.sendto(data)
            elif self._peer is not None:
                udp.sendto(data, self._peer)
            else:
                self.stats.tx_dropped_no_peer += 1
                continue
            self.stats.frames_out += 1

    def _on_datagram(self, data: bytes, addr: tuple[str | int, int]) -> None:
        self.stats.datagrams_in += 1
        if self.link.mode is LinkMode.UDP_IN and addr != self._peer:
            logger.info("mock autopilot: UDP peer is now %s:%s", addr[0], addr[1])
            self._peer = addr
        rx = self._rx
        if rx is None:
            return
        if rx.full():
            rx.get_nowait()
            self.stats.rx_dropped_queue_full += 1
        rx.put_nowait((data, self._clock()))

    async def _run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._rx_loop(), name="mock-autopilot rx")
            tg.create_task(self._tick_loop(), name="mock-autopilot tick")

    async def _rx_loop(self) -> None:
        rx, changed = self._rx, self._changed
        if rx is None or changed is None:
            raise RuntimeError("runner is not open")
        while True:
            data, t_us = await rx.get()
            msgs, bad = decode_datagram(data)
            self.stats.bad_frames += bad
            self.mock.stats.bad_frames += bad
            for msg in msgs:
                self.send(self.mock.handle(msg, max(t_us, self.mock.now_us)))
            changed.set()

    async def _tick_loop(self) -> None:
        changed = self._changed
        if changed is None:
            raise RuntimeError("runner is not open")
        while True:
            self.send(self.mock.poll(max(self._clock(), self.mock.now_us)))
            changed.set()
            await asyncio.sleep(self._tick_s)


async def run_mock_autopilot(config: MockAutopilotConfig, link_url: str, *,
                             duration_s: float | None = None, tick_s: float = 0.002) -> MockAutopilot:
    """Run the mock on ``link_url`` (``udpin://HOST:PORT`` / ``udpout://HOST:PORT``, loopback) for
    ``duration_s`` seconds, or until cancelled when ``None``; returns the mock (its recorder holds
    everything that was sent and received). Raises ValueError for a bad URL."""
    link = parse_mock_link(link_url)
    if duration_s is not None and not duration_s >= 0:
        raise ValueError(f"duration_s must be >= 0 or None, got {duration_s}")
    mock = MockAutopilot(config)
    async with MockAutopilotRunner(mock, link, tick_s=tick_s) as runner:
        if duration_s is None:
            await runner.serve_forever()
        else:
            await runner.run_for(duration_s)
    return mock
