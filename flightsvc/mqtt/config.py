"""MQTT client configuration: :class:`MqttConfig` and the ``mqtt://`` / ``mqtts://`` URL parser."""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final
from urllib.parse import urlsplit

__all__ = ["MqttConfig", "parse_mqtt_url"]

_TOPIC_LEVEL_FORBIDDEN: Final = frozenset("/+#\0")
_HOST_RE: Final = re.compile(r"(?=.{1,253}\Z)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                             r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_DEFAULT_PORTS: Final = {"mqtt": 1883, "mqtts": 8883}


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
