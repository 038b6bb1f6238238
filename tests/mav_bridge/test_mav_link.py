"""Connection URL parsing: strict, typed, with clear errors."""

from __future__ import annotations

import pytest

from mav_bridge import LinkKind, SerialConfig, SocketConfig, parse_link_url


@pytest.mark.parametrize(("url", "expected"), [
    ("udpin://0.0.0.0:14550", SocketConfig(LinkKind.UDP_IN, "0.0.0.0", 14550)),
    ("udpout://127.0.0.1:14540", SocketConfig(LinkKind.UDP_OUT, "127.0.0.1", 14540)),
    ("tcpin://0.0.0.0:5760", SocketConfig(LinkKind.TCP_IN, "0.0.0.0", 5760)),
    ("tcpout://fc.local:5760", SocketConfig(LinkKind.TCP_OUT, "fc.local", 5760)),
    ("UDPIN://[::1]:14550", SocketConfig(LinkKind.UDP_IN, "::1", 14550)),
    ("serial:///dev/ttyACM0:57600", SerialConfig("/dev/ttyACM0", 57600)),
    ("serial:///dev/serial/by-id/usb-Cube:921600", SerialConfig("/dev/serial/by-id/usb-Cube", 921600)),
])
def test_valid_urls(url: str, expected: object) -> None:
    cfg = parse_link_url(url)
    assert cfg == expected
    assert parse_link_url(cfg.url) == cfg


@pytest.mark.parametrize(("url", "message"), [
    ("udp://0.0.0.0:14550", "unknown connection scheme"),
    ("udpin:0.0.0.0:14550", "no scheme"),           # mavutil's spelling is not accepted
    ("0.0.0.0:14550", "no scheme"),
    ("udpin://0.0.0.0", "missing a port"),
    ("udpin://0.0.0.0:", "missing a port"),
    ("udpin://:14550", "missing a host"),
    ("udpin://0.0.0.0:0", "out of range"),
    ("udpin://0.0.0.0:70000", "out of range"),
    ("udpin://0.0.0.0:abc", "not a number"),
    ("udpin://::1:14550", "brackets"),
    ("udpin://[zz]:14550", "not an IPv6"),
    ("tcpout://bad_host!:5760", "valid host name"),
    ("tcpout://999.1.1.1:5760", "valid host name"),
    ("udpin://0.0.0.0:14550?x=1", "must be exactly"),
    ("tcpout://user@host:5760", "must be exactly"),
    ("serial:///dev/ttyACM0", "serial:///dev/DEVICE:BAUD"),
    ("serial://dev/ttyACM0:57600", "serial:///dev/DEVICE:BAUD"),
    ("serial:///dev/ttyACM0:fast", "numeric baud"),
    ("serial:///dev/ttyACM0:12345", "unsupported baud"),
    ("serial:///dev/ttyACM0:", "numeric baud"),
    ("", "no scheme"),
])
def test_invalid_urls(url: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_link_url(url)
