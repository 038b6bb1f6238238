"""The publisher's counters: :class:`MqttStats` (the public snapshot) and the mutable tally behind it."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MqttStats"]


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
