"""The MQTT client: :class:`MqttPublisher` queues track and health messages and receives commands
over its own reconnecting connection (:mod:`flightsvc.mqtt.connection`)."""

from __future__ import annotations

import asyncio
import collections
import logging
import random
import time
from collections.abc import AsyncGenerator, Callable, Mapping
from types import TracebackType
from typing import Self

import aiomqtt

from flightsvc.mqtt.commands import Command, decode_command
from flightsvc.mqtt.config import MqttConfig
from flightsvc.mqtt.connection import Connection, _honour_cancellation, until_lost
from flightsvc.mqtt.counters import MqttStats, _Counters
from flightsvc.mqtt.messages import encode_health, encode_track
from mav_bridge.camera import GeoStatusInput
from perception.types import TrackResult

__all__ = ["MqttPublisher"]

log = logging.getLogger("flightsvc.mqtt")  # the package's logger, as before the split into modules


def _wall_clock_us() -> int:
    return time.time_ns() // 1000


_Outgoing = tuple[str, bytes, int]


class MqttPublisher:
    """Track/health publisher and command receiver with its own reconnecting connection.

    ::

        async with MqttPublisher(cfg, health_source=service.health) as pub:
            pub.publish_track(result, width, height, geo)      # never blocks, never raises on I/O
            cmd = await pub.next_command()                     # TrackCommand | StopCommand

    :meth:`publish_track` and :meth:`publish_health` must be called on the event loop's thread
    (from a worker thread use ``loop.call_soon_threadsafe(pub.publish_track, ...)``). Outgoing
    track messages wait in a queue of ``cfg.queue_size``; when it is full the oldest is dropped
    and counted. Health has a one-message slot (latest wins). With ``health_source`` the
    publisher itself calls it every ``cfg.health_period_s`` and publishes the result.

    ``rng`` drives the backoff jitter (inject a seeded one in tests); ``clock_us`` stamps health
    messages (default: UNIX time in microseconds).
    """

    def __init__(self, cfg: MqttConfig, *,
                 health_source: Callable[[], Mapping[str, object]] | None = None,
                 rng: random.Random | None = None,
                 clock_us: Callable[[], int] = _wall_clock_us) -> None:
        self._cfg = cfg
        self._health_source = health_source
        self._clock_us = clock_us
        self._n = _Counters()
        self._tracks: collections.deque[bytes] = collections.deque(maxlen=cfg.queue_size)
        self._health: bytes | None = None
        self._connected = False
        self._closed = False
        # the reconnecting connection (flightsvc.mqtt.connection); rng drives its backoff jitter
        self._link = Connection(cfg, self._n, rng if rng is not None else random.Random(),
                                serve=self._pump, on_connected=self._set_connected,
                                closed=lambda: self._closed)
        # loop-bound state, made in __aenter__
        self._runner: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._connected_evt: asyncio.Event | None = None
        self._commands: asyncio.Queue[Command] | None = None

    # -- public API ------------------------------------------------------------------------------

    @property
    def config(self) -> MqttConfig:
        return self._cfg

    @property
    def stats(self) -> MqttStats:
        n = self._n
        return MqttStats(
            connected=self._connected, connects=n.connects, disconnects=n.disconnects,
            connect_failures=n.connect_failures, published=n.published, dropped=n.dropped,
            commands=n.commands, bad_commands=n.bad_commands, commands_dropped=n.commands_dropped,
            health_errors=n.health_errors, last_error=n.last_error, auth_failures=n.auth_failures,
        )

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def queued(self) -> int:
        """Outgoing messages waiting (tracks plus a pending health message)."""
        return len(self._tracks) + (self._health is not None)

    def publish_track(self, result: TrackResult, width: int, height: int,
                      geo: GeoStatusInput | None = None) -> None:
        """Queue one track message; returns at once. ``ValueError`` only for a bad image size."""
        payload = encode_track(result, width, height, geo)
        if self._closed:
            self._n.dropped += 1
            return
        if len(self._tracks) == self._tracks.maxlen:
            self._n.dropped += 1  # the deque drops its oldest entry on append
        self._tracks.append(payload)
        self._kick()

    def publish_health(self, health: Mapping[str, object], t_us: int | None = None) -> None:
        """Queue a health message (latest wins); ``t_us`` defaults to ``clock_us()``."""
        payload = encode_health(health, self._clock_us() if t_us is None else t_us)
        if self._closed or self._health is not None:
            self._n.dropped += 1
        if self._closed:
            return
        self._health = payload
        self._kick()

    async def wait_connected(self) -> None:
        """Return once connected (and subscribed); wrap it in ``asyncio.timeout``."""
        evt = self._require_started()[1]
        await evt.wait()

    async def next_command(self) -> Command:
        """The next received command (oldest first); wrap it in ``asyncio.timeout``."""
        return await self._require_started()[2].get()

    def get_command_nowait(self) -> Command | None:
        queue = self._require_started()[2]
        return None if queue.empty() else queue.get_nowait()

    async def commands(self) -> AsyncGenerator[Command, None]:
        """Received commands, forever (ends by cancellation)."""
        while True:
            yield await self.next_command()

    # -- lifecycle -------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        if self._runner is not None or self._closed:
            raise RuntimeError("MqttPublisher can be entered only once")
        self._wake = asyncio.Event()
        self._connected_evt = asyncio.Event()
        self._commands = asyncio.Queue(maxsize=self._cfg.command_queue_size)
        self._runner = asyncio.create_task(self._run(), name=f"mqtt[{self._cfg.vehicle}]")
        self._runner.add_done_callback(self._runner_done)
        if self._tracks or self._health is not None:
            self._wake.set()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        self._closed = True
        runner = self._runner
        if runner is None:
            return
        client = self._link.client
        if client is not None:
            # bound aiomqtt's graceful DISCONNECT wait so the whole exit fits close_timeout_s
            client.timeout = min(client.timeout, self._cfg.close_timeout_s / 2)
        runner.cancel()
        done, _ = await asyncio.wait({runner}, timeout=self._cfg.close_timeout_s)
        if not done:
            log.error("mqtt: background task did not stop within %.1f s", self._cfg.close_timeout_s)
            return
        error = None if runner.cancelled() else runner.exception()
        if error is not None and exc is None:
            raise error  # a bug in here (network errors never end the runner); already logged

    # -- internals -------------------------------------------------------------------------------

    def _require_started(self) -> tuple[asyncio.Event, asyncio.Event, asyncio.Queue[Command]]:
        if self._wake is None or self._connected_evt is None or self._commands is None:
            raise RuntimeError("use MqttPublisher inside 'async with'")
        return self._wake, self._connected_evt, self._commands

    def _kick(self) -> None:
        if self._wake is not None:
            self._wake.set()

    @staticmethod
    def _runner_done(task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            log.error("mqtt: background task failed", exc_info=task.exception())

    async def _run(self) -> None:
        name = f"mqtt[{self._cfg.vehicle}]"
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._link.run(), name=f"{name}.connection")
            if self._health_source is not None:
                tg.create_task(self._health_loop(self._health_source), name=f"{name}.health")

    async def _pump(self, client: aiomqtt.Client) -> str:
        """Publish and receive until the connection breaks; returns why it did.

        The two loops report a network error through ``lost`` and return normally instead of
        failing the TaskGroup: on Python 3.11 a child failing while the parent waits in the
        TaskGroup's exit leaves a stray cancellation request on the parent (fixed in 3.12),
        which would make a later real cancellation indistinguishable.
        """
        name = f"mqtt[{self._cfg.vehicle}]"
        lost: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(until_lost(self._publish_loop(client), lost), name=f"{name}.publish"),
                tg.create_task(until_lost(self._command_loop(client), lost), name=f"{name}.commands"),
            ]
            try:
                return await lost
            finally:
                for task in tasks:
                    task.cancel()

    def _set_connected(self, value: bool) -> None:
        self._connected = value
        if value:
            self._n.connects += 1
        if self._connected_evt is not None:
            if value:
                self._connected_evt.set()
            else:
                self._connected_evt.clear()

    def _next_outgoing(self) -> _Outgoing | None:
        cfg = self._cfg
        if self._health is not None:
            payload, self._health = self._health, None
            return cfg.health_topic, payload, cfg.qos_health
        if self._tracks:
            return cfg.track_topic, self._tracks.popleft(), cfg.qos_track
        return None

    async def _publish_loop(self, client: aiomqtt.Client) -> None:
        wake = self._require_started()[0]
        while True:
            item = self._next_outgoing()
            if item is None:
                wake.clear()
                await wake.wait()
                continue
            topic, payload, qos = item
            try:
                await client.publish(topic, payload, qos=qos, timeout=self._cfg.timeout_s)
            except aiomqtt.MqttError:
                self._n.dropped += 1  # lost with the connection
                _honour_cancellation()
                raise
            self._n.published += 1
            _honour_cancellation()

    async def _command_loop(self, client: aiomqtt.Client) -> None:
        cmd_topic = self._cfg.cmd_topic
        async for message in client.messages:
            if not message.topic.matches(cmd_topic):
                log.debug("mqtt: ignoring message on %s", message.topic)
                continue
            if message.retain:
                self._n.bad_commands += 1
                log.warning("mqtt: ignoring a retained command on %s (stale commands are unsafe)",
                            cmd_topic)
                continue
            payload = message.payload
            cmd = decode_command(payload) if isinstance(payload, bytes | bytearray | str) else None
            if cmd is None:
                self._n.bad_commands += 1
                continue
            self._deliver(cmd)

    def _deliver(self, cmd: Command) -> None:
        queue = self._require_started()[2]
        if queue.full():
            queue.get_nowait()
            self._n.commands_dropped += 1
            log.warning("mqtt: command queue full, dropped the oldest command")
        queue.put_nowait(cmd)
        self._n.commands += 1

    async def _health_loop(self, source: Callable[[], Mapping[str, object]]) -> None:
        period = self._cfg.health_period_s
        next_t = time.monotonic()
        while True:
            try:
                health = source()
                self.publish_health(health)
            except Exception:  # the named boundary for the service's health callback
                self._n.health_errors += 1
                log.exception("mqtt: health_source failed")
            next_t += period
            now = time.monotonic()
            if next_t < now:  # fell behind (suspended loop): skip the missed ticks
                next_t = now + period
            await asyncio.sleep(next_t - now)
