"""The ``--metrics HOST:PORT`` option: :class:`MetricsEndpoint` and :func:`parse_metrics_endpoint`."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from typing import Final

__all__ = ["MetricsEndpoint", "parse_metrics_endpoint"]


_HOST_RE: Final = re.compile(r"(?=.{1,253}\Z)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                             r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")
_PORT_RE: Final = re.compile(r"[0-9]{1,5}")


@dataclass(frozen=True, slots=True)
class MetricsEndpoint:
    """Where :func:`serve_prometheus` listens."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_metrics_endpoint(value: str) -> MetricsEndpoint:
    """``HOST:PORT`` of ``--metrics``: HOST an IPv4 address, a DNS name or a bracketed IPv6 address
    (``[::1]:9108``); PORT 1..65535. ``0.0.0.0:9108`` listens on every interface. Anything else
    is a ``ValueError`` that says what is wrong."""
    usage = "expected HOST:PORT, e.g. 127.0.0.1:9108 or [::1]:9108"
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        raise ValueError(f"bad metrics address {value!r}: {usage} (no spaces)")
    host, sep, port_text = value.rpartition(":")
    if not sep or not host:
        raise ValueError(f"bad metrics address {value!r}: {usage}")
    if not _PORT_RE.fullmatch(port_text) or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"bad metrics address {value!r}: port must be a number 1..65535")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ValueError(f"bad metrics address {value!r}: bad IPv6 address {host!r}") from None
    elif ":" in host or "[" in host or "]" in host:
        raise ValueError(f"bad metrics address {value!r}: write an IPv6 address in brackets, [::1]:9108")
    elif not _HOST_RE.fullmatch(host):
        raise ValueError(f"bad metrics address {value!r}: bad host name {host!r}")
    elif all(part.isdigit() for part in host.split(".")):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"bad metrics address {value!r}: bad IPv4 address {host!r}") from None
    return MetricsEndpoint(host, int(port_text))
