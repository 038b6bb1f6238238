"""The incoming half of the wire schema (see :mod:`flightsvc.mqtt`): strict track/stop command parsing."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from typing import Final

from flightsvc.mqtt.messages import SCHEMA_VERSION
from perception.types import BoxNorm

__all__ = [
    "MAX_COMMAND_BYTES",
    "Command",
    "CommandError",
    "StopCommand",
    "TrackCommand",
    "decode_command",
    "parse_command",
]

log = logging.getLogger("flightsvc.mqtt")  # the package's logger, as before the split into modules

MAX_COMMAND_BYTES: Final = 4096
"""Command payloads longer than this are rejected unread."""

_BOX_TOLERANCE: Final = 1e-6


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

