"""MQTT side channel: track and health messages out, track/stop commands in (aiomqtt 2.x).

The tracker and the MAVLink link never wait on MQTT: :meth:`MqttPublisher.publish_track` is a
plain, non-blocking call that puts an encoded message in a bounded queue (drop-oldest, counted);
a background task owns the connection, publishes from that queue and reconnects with full-jitter
exponential backoff whenever the broker is down or goes away.

Wire schema, version 1 (:data:`SCHEMA_VERSION`)
===============================================

All payloads are UTF-8 JSON objects, compact, never containing ``NaN``/``Infinity``: a
non-finite number is sent as ``null``. Every outgoing message carries ``"v": 1``; a consumer
should ignore keys it does not know (new keys may be added within a version, a change of meaning
bumps ``v``).

``flightsvc/<vehicle>/track`` (qos 0 by default), one per tracker output::

    {"v": 1,
     "t_us": 1234567,                  # int, tracker timestamp (sensor clock, microseconds)
     "state": "tracking",              # idle | tracking | coasting | lost | redetected
     "score": 0.87,                    # float or null (tracker confidence, non-finite -> null)
     "box_px": [x, y, w, h] | null,    # pixels, top-left origin, x/y = top-left corner
     "box_norm": [x, y, w, h] | null,  # box_px divided by the image width/height (0..1)
     "geo": {"lat_deg": 47.39, "lon_deg": 8.54,  # WGS84 degrees
             "alt_m": 512.3,                    # metres above mean sea level (AMSL)
             "h_acc_m": 3.5 | null} | null}     # horizontal accuracy, metres; null = unknown

``box_px``/``box_norm`` are ``null`` together when the tracker reports no target; ``geo`` is
``null`` when no target position estimate exists.

``flightsvc/<vehicle>/health`` (qos 0, 1 Hz from the service): ``{"v": 1, "t_us": ..., ...}``
where ``t_us`` is the service's wall clock (UNIX microseconds) and the other keys are whatever
the service reports (nested objects and lists allowed); enums are sent as their values,
non-finite floats as ``null``.

``flightsvc/<vehicle>/cmd`` (subscribed with qos 1), from a ground station::

    {"cmd": "track", "box_norm": [x, y, w, h]}   # start tracking this normalised box
    {"cmd": "stop"}                              # stop tracking

``"v": 1`` is optional in commands. Parsing is strict: unknown keys, unknown commands, duplicate
keys, non-finite numbers, a box that is empty or not inside ``[0, 1]``, retained messages and
payloads over :data:`MAX_COMMAND_BYTES` are rejected, logged and counted
(:attr:`MqttStats.bad_commands`); a bad command never raises out of the publisher.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import enum
import ipaddress
import json
import logging
import math
import random
import re
import ssl
import time
from collections.abc import AsyncGenerator, Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self
from urllib.parse import urlsplit

import aiomqtt

from mav_bridge.camera import GeoStatusInput
from perception.boxes import clip_px, px_to_norm
from perception.types import BoxNorm, TrackResult

__all__ = [
    "MAX_COMMAND_BYTES",
    "SCHEMA_VERSION",
    "Command",
    "CommandError",
    "MqttConfig",
    "MqttPublisher",
    "MqttStats",
    "StopCommand",
    "TrackCommand",
    "decode_command",
    "encode_health",
    "encode_track",
    "parse_command",
    "parse_mqtt_url",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION: Final = 1
"""Version of the JSON schema described in the module docstring (the ``"v"`` key)."""

MAX_COMMAND_BYTES: Final = 4096
"""Command payloads longer than this are rejected unread."""

_BOX_TOLERANCE: Final = 1e-6
_TOPIC_LEVEL_FORBIDDEN: Final = frozenset("/+#\0")
_HOST_RE: Final = re.compile(r"(?=.{1,253}\Z)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                             r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_DEFAULT_PORTS: Final = {"mqtt": 1883, "mqtts": 8883}


# ------------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True, slots=True)
class MqttConfig:
    """Everything the MQTT client needs; validated on construction (``ValueError``).

    Times are seconds. ``client_id=None`` lets the broker assign one (clean session), so two
    services never kick each other off; set it when broker ACLs key on the client id.
    """

    host: str = "127.0.0.1"
    port: int = 1883
    vehicle: str = "drone1"
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    ca_file: Path | None = None      # None with tls=True: the system's trusted CAs
    cert_file: Path | None = None    # client certificate (mutual TLS), with key_file
    key_file: Path | None = None
    client_id: str | None = None
    keepalive_s: int = 30
    qos_track: int = 0
    qos_health: int = 0
    qos_cmd: int = 1
    queue_size: int = 64             # outgoing track messages kept while slow/disconnected
    command_queue_size: int = 16     # received commands not yet taken by the service
    backoff_min_s: float = 0.5
    backoff_max_s: float = 30.0
    timeout_s: float = 5.0           # CONNACK, SUBACK, publish and disconnect waits
    close_timeout_s: float = 1.5     # leaving the context waits at most this long
    health_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.host or any(c.isspace() for c in self.host):
            raise ValueError(f"mqtt host must be a non-empty name without spaces, got {self.host!r}")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"mqtt port must be 1..65535, got {self.port}")
        if (not self.vehicle or self.vehicle.strip() != self.vehicle
                or _TOPIC_LEVEL_FORBIDDEN & set(self.vehicle) or len(self.vehicle.encode()) > 1024):
            raise ValueError(f"mqtt vehicle must be one topic level (no '/', '+', '#', NUL or surrounding "
                             f"spaces, at most 1024 bytes), got {self.vehicle!r}")
        if self.password is not None and self.username is None:
            raise ValueError("mqtt password given without a username")
        if not self.tls and (self.ca_file or self.cert_file or self.key_file):
            raise ValueError("mqtt ca_file/cert_file/key_file need tls=True")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("mqtt cert_file and key_file go together")
        if self.client_id is not None and not 1 <= len(self.client_id) <= 128:
            raise ValueError("mqtt client_id must be 1..128 characters")
        if not 1 <= self.keepalive_s <= 65535:
            raise ValueError(f"mqtt keepalive_s must be 1..65535, got {self.keepalive_s}")
        for name in ("qos_track", "qos_health", "qos_cmd"):
            if getattr(self, name) not in (0, 1, 2):
                raise ValueError(f"mqtt {name} must be 0, 1 or 2, got {getattr(self, name)}")
        if self.queue_size < 1 or self.command_queue_size < 1:
            raise ValueError("mqtt queue_size and command_queue_size must be >= 1")
        if not 0 < self.backoff_min_s <= self.backoff_max_s:
            raise ValueError(f"mqtt needs 0 < backoff_min_s <= backoff_max_s, got "
                             f"{self.backoff_min_s}, {self.backoff_max_s}")
        for name in ("timeout_s", "close_timeout_s", "health_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"mqtt {name} must be finite and > 0, got {value}")

    @property
    def track_topic(self) -> str:
        return f"flightsvc/{self.vehicle}/track"

    @property
    def health_topic(self) -> str:
        return f"flightsvc/{self.vehicle}/health"

    @property
    def cmd_topic(self) -> str:
        return f"flightsvc/{self.vehicle}/cmd"


def parse_mqtt_url(url: str, base: MqttConfig | None = None) -> MqttConfig:
    """``mqtt://HOST[:PORT]`` (plain, default port 1883) or ``mqtts://HOST[:PORT]`` (TLS, 8883).

    HOST is a DNS name, an IPv4 address or a bracketed IPv6 address. Anything else — another
    scheme, credentials, a path, a query or a fragment — is a ``ValueError``: credentials belong
    in the config file, not on a command line. The other fields come from ``base``.
    """
    if not isinstance(url, str) or url != url.strip() or any(c.isspace() for c in url):
        raise ValueError(f"bad MQTT URL {url!r}: must not contain spaces")
    try:
        parts = urlsplit(url)
    except ValueError as exc:
        raise ValueError(f"bad MQTT URL {url!r}: {exc}") from None
    scheme = parts.scheme.lower()
    if scheme not in _DEFAULT_PORTS or not url.lower().startswith(f"{scheme}://"):
        raise ValueError(f"bad MQTT URL {url!r}: expected mqtt://HOST:PORT or mqtts://HOST:PORT")
    if "@" in parts.netloc:
        raise ValueError(f"bad MQTT URL {url!r}: put username/password in the config, not the URL")
    if parts.path not in ("", "/") or parts.query or parts.fragment or url.endswith(("?", "#")):
        raise ValueError(f"bad MQTT URL {url!r}: no path, query or fragment allowed")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"bad MQTT URL {url!r}: port must be a number 1..65535") from None
    if parts.netloc.endswith(":") or port == 0:
        raise ValueError(f"bad MQTT URL {url!r}: port must be a number 1..65535")
    host = parts.hostname
    if not host:
        raise ValueError(f"bad MQTT URL {url!r}: missing host")
    if parts.netloc.startswith("["):
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ValueError(f"bad MQTT URL {url!r}: bad IPv6 address {host!r}") from None
    elif not _HOST_RE.fullmatch(host):
        raise ValueError(f"bad MQTT URL {url!r}: bad host name {host!r}")
    cfg = base if base is not None else MqttConfig()
    port = port if port is not None else _DEFAULT_PORTS[scheme]
    if scheme == "mqtts":
        return dataclasses.replace(cfg, host=host, port=port, tls=True)
    return dataclasses.replace(cfg, host=host, port=port, tls=False,
                               ca_file=None, cert_file=None, key_file=None)


# ------------------------------------------------------------------------------------------------
# schema: pure encode / decode


def _num(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _dumps(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()


def encode_track(result: TrackResult, width: int, height: int,
                 geo: GeoStatusInput | None = None) -> bytes:
    """One tracker output → the version-1 track payload (see the module docstring).

    ``width``/``height`` are the image size the box is in (for ``box_norm``); ``ValueError``
    when they are not positive.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    # Clipped to the image, as the MAVLink tracking status reports it: a tracker's box may reach
    # past the edge while the target leaves the view, and box_norm is documented as 0..1.
    box = clip_px(result.box, width, height) if result.box is not None else None
    msg: dict[str, object] = {
        "v": SCHEMA_VERSION,
        "t_us": int(result.t_us),
        "state": result.state.value,
        "score": _num(result.score),
        "box_px": None if box is None else [float(v) for v in box.as_tuple()],
        "box_norm": None if box is None else [float(v) for v in px_to_norm(box, width, height).as_tuple()],
        "geo": None if geo is None else {
            "lat_deg": _num(geo.lat_deg),
            "lon_deg": _num(geo.lon_deg),
            "alt_m": _num(geo.alt_amsl_m),
            "h_acc_m": _num(geo.h_acc_m),
        },
    }
    return _dumps(msg)


def _json_safe(value: object, path: str) -> object:
    """Plain JSON types out of health values; ``TypeError`` naming the key for anything else."""
    if isinstance(value, enum.Enum):
        value = value.value
    elif not isinstance(value, bool | int | float | str | Mapping | list | tuple) and value is not None:
        # numpy arrays (tolist) and numpy scalars (item) become plain Python values
        convert = getattr(value, "tolist", None) or getattr(value, "item", None)
        if not callable(convert):
            raise TypeError(f"health value {path} has type {type(value).__name__}, which is not JSON")
        value = convert()
    if isinstance(value, float):
        result: object = _num(value)
    elif isinstance(value, Mapping):
        result = _json_safe_mapping(value, path)
    elif isinstance(value, list | tuple):
        result = [_json_safe(item, f"{path}[{i}]") for i, item in enumerate(value)]
    elif value is None or isinstance(value, bool | int | str):
        result = value
    else:
        raise TypeError(f"health value {path} has type {type(value).__name__}, which is not JSON")
    return result


def _json_safe_mapping(value: Mapping[Any, object], path: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, item in value.items():
        if not isinstance(key, str):
            raise TypeError(f"health key {path}.{key!r} is not a string")
        out[key] = _json_safe(item, f"{path}.{key}")
    return out


def encode_health(health: Mapping[str, object], t_us: int) -> bytes:
    """The service's health dict → the version-1 health payload (``v`` and ``t_us`` first).

    ``TypeError`` for a value that has no JSON form, ``ValueError`` if ``health`` uses the
    reserved keys ``v`` or ``t_us``.
    """
    reserved = {"v", "t_us"} & set(health)
    if reserved:
        raise ValueError(f"health must not use the reserved keys {sorted(reserved)}")
    return _dumps({"v": SCHEMA_VERSION, "t_us": int(t_us), **_json_safe_mapping(health, "health")})


@dataclass(frozen=True, slots=True)
class TrackCommand:
    """Operator asked to track ``box_norm`` (normalised to the image, top-left origin)."""

    box_norm: BoxNorm


@dataclass(frozen=True, slots=True)
class StopCommand:
    """Operator asked to stop tracking."""


Command = TrackCommand | StopCommand


class CommandError(ValueError):
    """A command payload that is not a valid version-1 command; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in pairs:
        if key in out:
            raise CommandError(f"duplicate key {key!r}")
        out[key] = value
    return out


def _reject_constant(name: str) -> object:
    raise CommandError(f"non-finite number {name} is not allowed")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _parse_box_norm(value: object) -> BoxNorm:
    if not isinstance(value, list) or len(value) != 4 or not all(_is_number(v) for v in value):
        raise CommandError("box_norm must be a list of 4 numbers [x, y, w, h]")
    x, y, w, h = (float(v) for v in value)
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise CommandError("box_norm must be finite")
    tol = _BOX_TOLERANCE
    if w <= 0 or h <= 0 or x < -tol or y < -tol or x + w > 1 + tol or y + h > 1 + tol:
        raise CommandError(f"box_norm {[x, y, w, h]} must be non-empty and inside [0, 1]")
    return BoxNorm(x, y, w, h)


_COMMAND_KEYS: Final = {"track": {"v", "cmd", "box_norm"}, "stop": {"v", "cmd"}}


def parse_command(payload: bytes | bytearray | str) -> Command:
    """Strictly parse one ``.../cmd`` payload; :class:`CommandError` says what is wrong."""
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > MAX_COMMAND_BYTES:
        raise CommandError(f"payload is {len(raw)} bytes, more than {MAX_COMMAND_BYTES}")
    try:
        text = raw.decode("utf-8")
        obj = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)
    except UnicodeDecodeError:
        raise CommandError("payload is not UTF-8") from None
    except RecursionError:
        raise CommandError("payload is nested too deeply") from None
    except json.JSONDecodeError as exc:
        raise CommandError(f"payload is not JSON: {exc.msg} at {exc.pos}") from None
    if not isinstance(obj, dict):
        raise CommandError(f"payload must be a JSON object, got {type(obj).__name__}")
    version = obj.get("v", SCHEMA_VERSION)
    if not (isinstance(version, int) and not isinstance(version, bool) and version == SCHEMA_VERSION):
        raise CommandError(f"unsupported schema version {version!r} (this is v{SCHEMA_VERSION})")
    cmd = obj.get("cmd")
    if not isinstance(cmd, str) or cmd not in _COMMAND_KEYS:
        raise CommandError(f"unknown cmd {cmd!r} (expected one of {sorted(_COMMAND_KEYS)})")
    unknown = set(obj) - _COMMAND_KEYS[cmd]
    if unknown:
        raise CommandError(f"unknown keys {sorted(unknown)} for cmd {cmd!r}")
    if cmd == "stop":
        return StopCommand()
    if "box_norm" not in obj:
        raise CommandError("cmd 'track' needs box_norm")
    return TrackCommand(_parse_box_norm(obj["box_norm"]))


def decode_command(payload: bytes | bytearray | str) -> Command | None:
    """:func:`parse_command` that logs a bad payload (warning) and returns ``None`` instead."""
    try:
        return parse_command(payload)
    except CommandError as exc:
        log.warning("mqtt: rejected command: %s", exc.reason)
        return None


# ------------------------------------------------------------------------------------------------
# the client


@dataclass(frozen=True, slots=True)
class MqttStats:
    """A snapshot of the publisher's counters (:attr:`MqttPublisher.stats`)."""

    connected: bool = False
    connects: int = 0              # successful connections (CONNACK + SUBACK)
    disconnects: int = 0           # established connections lost (or closed on exit)
    connect_failures: int = 0      # attempts that did not get connected
    published: int = 0             # messages handed to the broker connection
    dropped: int = 0               # outgoing messages discarded (queue full / lost in flight)
    commands: int = 0              # valid commands received
    bad_commands: int = 0          # rejected command payloads
    commands_dropped: int = 0      # valid commands discarded because nobody took them
    health_errors: int = 0         # health_source calls that raised
    last_error: str | None = None  # why the last connection attempt or connection ended
    auth_failures: int = 0         # attempts refused for the credentials or an untrusted certificate


@dataclass(slots=True)
class _Counters:
    connects: int = 0
    disconnects: int = 0
    connect_failures: int = 0
    published: int = 0
    dropped: int = 0
    commands: int = 0
    bad_commands: int = 0
    commands_dropped: int = 0
    health_errors: int = 0
    last_error: str | None = None
    auth_failures: int = 0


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
        self._rng = rng if rng is not None else random.Random()
        self._clock_us = clock_us
        self._n = _Counters()
        self._tracks: collections.deque[bytes] = collections.deque(maxlen=cfg.queue_size)
        self._health: bytes | None = None
        self._connected = False
        self._closed = False
        # loop-bound state, made in __aenter__
        self._runner: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._connected_evt: asyncio.Event | None = None
        self._commands: asyncio.Queue[Command] | None = None
        self._client: aiomqtt.Client | None = None
        self._refused: str | None = None
        """Why the last connection attempt cannot succeed by retrying soon (see _refusal)."""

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
        client = self._client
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
            tg.create_task(self._connection_loop(), name=f"{name}.connection")
            if self._health_source is not None:
                tg.create_task(self._health_loop(self._health_source), name=f"{name}.health")

    def _backoff_s(self, attempt: int) -> float:
        cfg = self._cfg
        cap = min(cfg.backoff_max_s, cfg.backoff_min_s * 2.0 ** min(attempt, 30))
        return self._rng.uniform(0.0, cap)

    async def _connection_loop(self) -> None:
        cfg = self._cfg
        attempt = 0
        while True:
            started = time.monotonic()
            was_connected, reason = await self._session()
            # aiomqtt may turn our cancellation into an MqttError (its DISCONNECT wait on exit
            # times out) or drop it (3.11 wait_for): honour it here.
            if self._closed:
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
        """One connection: connect, subscribe, pump until it breaks → (was connected, why not)."""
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
        self._client = client
        try:
            async with client:
                granted = await client.subscribe(cfg.cmd_topic, qos=cfg.qos_cmd, timeout=cfg.timeout_s)
                _honour_cancellation()
                if _subscribe_failed(granted):
                    log.error("mqtt: broker refused the subscription to %s (%s); commands will not "
                              "arrive", cfg.cmd_topic, granted)
                connected = True
                self._set_connected(True)
                log.info("mqtt: connected to %s:%d as vehicle %r", cfg.host, cfg.port, cfg.vehicle)
                reason = await self._pump(client)
        except (aiomqtt.MqttError, OSError) as exc:
            reason = _describe(exc)
            self._refused = None if connected else _refusal(exc)
        finally:
            self._client = None
            if connected:
                self._set_connected(False)
        return connected, reason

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
                tg.create_task(self._until_lost(self._publish_loop(client), lost), name=f"{name}.publish"),
                tg.create_task(self._until_lost(self._command_loop(client), lost), name=f"{name}.commands"),
            ]
            try:
                return await lost
            finally:
                for task in tasks:
                    task.cancel()

    @staticmethod
    async def _until_lost(loop: Coroutine[Any, Any, None], lost: asyncio.Future[str]) -> None:
        try:
            await loop
        except (aiomqtt.MqttError, OSError) as exc:
            if not lost.done():
                lost.set_result(_describe(exc))
        else:
            if not lost.done():
                lost.set_result("connection closed")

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
