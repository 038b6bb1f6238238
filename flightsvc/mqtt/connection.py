"""The reconnecting broker connection behind :class:`~flightsvc.mqtt.MqttPublisher`.

:class:`Connection` owns the connect → subscribe → serve → back off → reconnect loop (full-jitter
exponential backoff, a slow retry for refused credentials or an untrusted certificate); the
helpers below work around aiomqtt 2.x on Python 3.11 and describe network errors.
"""

from __future__ import annotations

import asyncio
import logging
import random
import ssl
import time
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from typing import Any

import aiomqtt

from flightsvc.mqtt.config import MqttConfig
from flightsvc.mqtt.counters import _Counters

__all__ = ["Connection", "until_lost"]

log = logging.getLogger("flightsvc.mqtt")  # the package's logger, as before the split into modules


class Connection:
    """One reconnecting broker connection: :meth:`run` connects (TLS and credentials from ``cfg``),
    subscribes to the command topic, hands the client to ``serve`` until the connection breaks
    (``serve`` returns why it did), then backs off and tries again.

    It counts failed attempts, lost connections, refusals and the last error in ``counters``,
    reports each established and lost connection through ``on_connected(True)`` /
    ``on_connected(False)`` and stops once ``closed()`` is true. ``rng`` drives the backoff jitter.
    """

    def __init__(self, cfg: MqttConfig, counters: _Counters, rng: random.Random, *,
                 serve: Callable[[aiomqtt.Client], Awaitable[str]],
                 on_connected: Callable[[bool], None], closed: Callable[[], bool]) -> None:
        self._cfg = cfg
        self._n = counters
        self._rng = rng
        self._serve = serve
        self._on_connected = on_connected
        self._closed = closed
        self.client: aiomqtt.Client | None = None
        """The client of the session in progress (``None`` between sessions)."""
        self._refused: str | None = None
        """Why the last connection attempt cannot succeed by retrying soon (see _refusal)."""

    def _backoff_s(self, attempt: int) -> float:
        cfg = self._cfg
        cap = min(cfg.backoff_max_s, cfg.backoff_min_s * 2.0 ** min(attempt, 30))
        return self._rng.uniform(0.0, cap)

    async def run(self) -> None:
        """Connect, serve, back off and reconnect, forever (it ends by cancellation)."""
        cfg = self._cfg
        attempt = 0
        while True:
            started = time.monotonic()
            was_connected, reason = await self._session()
            # aiomqtt may turn our cancellation into an MqttError (its DISCONNECT wait on exit
            # times out) or drop it (3.11 wait_for): honour it here.
            if self._closed():
                raise asyncio.CancelledError
            _honour_cancellation()
            self._n.last_error = reason
            if was_connected:
                self._n.disconnects += 1
                log.warning("mqtt: connection to %s:%d lost: %s", cfg.host, cfg.port, reason)
                if time.monotonic() - started >= cfg.backoff_max_s:
                    attempt = 0  # a connection that held for a while resets the backoff
            else:
                self._n.connect_failures += 1
                if self._refused is not None:
                    # wrong credentials or an untrusted certificate do not get better by retrying
                    # fast: say so once, clearly, and retry at the slowest backoff
                    self._n.auth_failures += 1
                    if self._n.auth_failures == 1 and self._refused == "login":
                        log.error("mqtt: broker %s:%d refused the login%s (%s): check mqtt.username "
                                  "and mqtt.password; retrying every %.0f s", cfg.host, cfg.port,
                                  f" of user {cfg.username!r}" if cfg.username else " (no user name)",
                                  reason, cfg.backoff_max_s)
                    elif self._n.auth_failures == 1:
                        log.error("mqtt: the TLS certificate of broker %s:%d is not trusted (%s): check "
                                  "mqtt.ca_file; retrying every %.0f s", cfg.host, cfg.port, reason,
                                  cfg.backoff_max_s)
                    attempt = 0
                    await asyncio.sleep(cfg.backoff_max_s)
                    continue
                level = logging.WARNING if attempt == 0 else logging.DEBUG
                log.log(level, "mqtt: cannot connect to %s:%d (attempt %d): %s",
                        cfg.host, cfg.port, attempt + 1, reason)
            delay = self._backoff_s(attempt)
            attempt += 1
            await asyncio.sleep(delay)

    async def _session(self) -> tuple[bool, str]:
        """One connection: connect, subscribe, serve until it breaks → (was connected, why not)."""
        cfg = self._cfg
        tls = None
        if cfg.tls:
            tls = aiomqtt.TLSParameters(
                ca_certs=None if cfg.ca_file is None else str(cfg.ca_file),
                certfile=None if cfg.cert_file is None else str(cfg.cert_file),
                keyfile=None if cfg.key_file is None else str(cfg.key_file),
            )
        client = aiomqtt.Client(
            cfg.host, cfg.port, username=cfg.username, password=cfg.password,
            identifier=cfg.client_id, keepalive=cfg.keepalive_s, timeout=cfg.timeout_s,
            tls_params=tls, max_queued_incoming_messages=4 * cfg.command_queue_size,
            logger=log.getChild("paho"),
        )
        connected = False
        reason = "session ended"
        self._refused = None
        self.client = client
        try:
            async with client:
                granted = await client.subscribe(cfg.cmd_topic, qos=cfg.qos_cmd, timeout=cfg.timeout_s)
                _honour_cancellation()
                if _subscribe_failed(granted):
                    log.error("mqtt: broker refused the subscription to %s (%s); commands will not "
                              "arrive", cfg.cmd_topic, granted)
                connected = True
                self._on_connected(True)
                log.info("mqtt: connected to %s:%d as vehicle %r", cfg.host, cfg.port, cfg.vehicle)
                reason = await self._serve(client)
        except (aiomqtt.MqttError, OSError) as exc:
            reason = _describe(exc)
            self._refused = None if connected else _refusal(exc)
        finally:
            self.client = None
            if connected:
                self._on_connected(False)
        return connected, reason


async def until_lost(loop: Coroutine[Any, Any, None], lost: asyncio.Future[str]) -> None:
    """Run one of a session's loops; its network error (or its end) resolves ``lost`` with why."""
    try:
        await loop
    except (aiomqtt.MqttError, OSError) as exc:
        if not lost.done():
            lost.set_result(_describe(exc))
    else:
        if not lost.done():
            lost.set_result("connection closed")


_AUTH_REFUSED = frozenset({4, 5, 0x86, 0x87})
"""CONNACK codes for refused credentials: MQTT 3.1.1 4 (bad user name or password), 5 (not
authorised); MQTT 5 0x86, 0x87 (the same)."""


def _refusal(exc: BaseException) -> str | None:
    """Why retrying soon cannot help (``"login"``: the broker refused the credentials; ``"tls"``:
    its certificate is not trusted), else ``None``."""
    rc = getattr(exc, "rc", None)
    value = getattr(rc, "value", rc)
    if isinstance(value, int) and value in _AUTH_REFUSED:
        return "login"
    chain = (exc, exc.__cause__, exc.__context__)
    if any(isinstance(e, ssl.SSLCertVerificationError) for e in chain) \
            or "CERTIFICATE_VERIFY_FAILED" in str(exc):
        return "tls"
    return None


def _honour_cancellation() -> None:
    """Re-raise a cancellation that Python 3.11's ``asyncio.wait_for`` swallowed.

    aiomqtt 2.x waits for PUBACK/SUBACK/DISCONNECT with ``wait_for``; on 3.11 a cancel that lands
    as the awaited event completes is dropped (fixed in 3.12), which would leave our task running
    after ``cancel()``. The task's ``cancelling()`` count still records the request.
    """
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


def _describe(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    cause = exc.__cause__
    return text if cause is None else f"{text} ({type(cause).__name__}: {cause})"


def _subscribe_failed(granted: Sequence[object]) -> bool:
    for code in granted:
        if isinstance(code, int) and not isinstance(code, bool):
            if code >= 0x80:
                return True
        elif getattr(code, "is_failure", False):
            return True
    return False
