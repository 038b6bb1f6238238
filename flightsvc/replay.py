"""What a replay feeds the service besides frames: the recorded telemetry and track commands.

:func:`replay_inputs` reads them once from a recording or dataset opened by the ``replay``
driver. The service (:class:`flightsvc.service.FlightService` with ``replay=``) then, before
each frame ``t_k``, takes from a :class:`Playback` every telemetry record and command due by
``t_k`` (the frames' clock, which :mod:`flightsvc.recording` writes the tlog on):

* telemetry records go to the geolocation state (vehicle and gimbal pose at their recorded times)
  up to the time the flight had telemetry for when it took that frame (``geolocation.txt``
  ``state_us``; else the frame's time), so a replay geolocates its target as the flight did;
* track commands are re-issued so that the tracker starts on the same frame with the same box,
  which, with the as-fast-as-possible replay losing no frame, reproduces the recorded tracker
  output exactly. Where the commands come from, in order of preference:

  1. ``track_commands.txt`` (a flightsvc recording: exact);
  2. the TRACK_* COMMAND_LONGs in ``telemetry.tlog`` (applied on the first frame at or after the
     command's time; close, not exact: the live service started on whichever frame came next);
  3. the first ground-truth box of a dataset, as the OPE protocol starts trackers;
  4. none: the tracker waits for a command on the live link (``--mavlink``).
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flightsvc.drivers.replay import ReplaySource
from flightsvc.drivers.tlog import TlogRecord, read_tlog
from flightsvc.errors import FileFormatError
from flightsvc.recording import CommandKind, RecordedCommand, read_commands, read_geolocation
from mav_bridge import Codec
from mav_bridge.messages import MavCmd, as_command
from perception.types import BoxPx

__all__ = ["CommandOrigin", "Playback", "ReplayInputs", "replay_inputs"]

log = logging.getLogger(__name__)

_TRACK_COMMANDS = frozenset({MavCmd.CAMERA_TRACK_POINT, MavCmd.CAMERA_TRACK_RECTANGLE,
                             MavCmd.CAMERA_STOP_TRACKING})


class CommandOrigin(enum.Enum):
    RECORDED = "recorded track commands"
    TLOG = "track commands in telemetry.tlog"
    GROUNDTRUTH = "the first ground-truth box"
    NONE = "none (waiting for a command on the link)"


@dataclass(frozen=True, slots=True)
class ReplayInputs:
    """Telemetry and commands of one replay, times on the frames' clock."""

    telemetry: tuple[TlogRecord, ...] = ()
    commands: tuple[RecordedCommand, ...] = ()
    origin: CommandOrigin = CommandOrigin.NONE
    """Where the commands come from; with ``TLOG`` they are decoded from ``telemetry``."""
    tracker: str | None = None
    """The tracker the recording was made with (``meta.json`` ``info.tracker``), if known."""
    state_times: Mapping[int, int] = field(default_factory=dict)
    """Frame time → the telemetry time its geolocation used (from ``geolocation.txt``)."""


class Playback:
    """Cursors over time-ordered telemetry and commands (each handed out once, oldest first)."""

    def __init__(self, inputs: ReplayInputs) -> None:
        self._telemetry = sorted(inputs.telemetry, key=lambda r: r.t_us)
        self._commands = sorted(inputs.commands, key=lambda c: c.t_us)
        self._state_times = inputs.state_times
        self._ti = 0
        self._ci = 0

    def state_time(self, t_us: int) -> int:
        """Up to when the telemetry is applied for the frame at ``t_us``."""
        return self._state_times.get(t_us, t_us)

    def telemetry_until(self, t_us: int) -> list[TlogRecord]:
        start = self._ti
        while self._ti < len(self._telemetry) and self._telemetry[self._ti].t_us <= t_us:
            self._ti += 1
        return self._telemetry[start:self._ti]

    def commands_until(self, t_us: int) -> list[RecordedCommand]:
        start = self._ci
        while self._ci < len(self._commands) and self._commands[self._ci].t_us <= t_us:
            self._ci += 1
        return self._commands[start:self._ci]


def _read_telemetry(source: ReplaySource) -> tuple[TlogRecord, ...]:
    path = source.tlog_path
    if path is None:
        return ()
    try:
        return tuple(read_tlog(path))
    except FileFormatError as exc:
        records = tuple(read_tlog(path, strict=False))
        log.warning("%s; replaying the %d complete records before it", exc, len(records))
        return records


def _has_track_commands(records: Sequence[TlogRecord]) -> bool:
    codec = Codec(255, 190)
    for rec in records:
        for msg in codec.feed(rec.data, datagram=True):
            cmd = as_command(msg)
            if cmd is not None and cmd.command in _TRACK_COMMANDS:
                return True
    return False


def _groundtruth_start(source: ReplaySource) -> tuple[RecordedCommand, ...]:
    seq = source.sequence
    present = np.flatnonzero(np.isfinite(seq.groundtruth).all(axis=1))
    if present.size == 0 or int(present[0]) >= len(seq.timestamps_us):
        return ()
    k = int(present[0])
    box = BoxPx(*(float(v) for v in seq.groundtruth[k]))
    return (RecordedCommand(int(seq.timestamps_us[k]), CommandKind.RECTANGLE, box),)


def replay_inputs(source: ReplaySource) -> ReplayInputs:
    """Telemetry and track commands for replaying ``source`` (see the module docstring)."""
    seq = source.sequence
    telemetry = _read_telemetry(source)
    tracker = seq.info.get("tracker")
    tracker = tracker if isinstance(tracker, str) else None
    root = seq.path if seq.path.is_dir() else seq.path.parent
    geo = read_geolocation(root)
    states = ({int(t): int(s) for t, s in zip(geo.t_us, geo.state_us, strict=True)}
              if geo is not None else {})
    recorded = read_commands(root)
    if recorded is not None:
        commands, origin = recorded, CommandOrigin.RECORDED
    elif telemetry and _has_track_commands(telemetry):
        commands, origin = (), CommandOrigin.TLOG
    else:
        commands = _groundtruth_start(source)
        origin = CommandOrigin.GROUNDTRUTH if commands else CommandOrigin.NONE
    return ReplayInputs(telemetry, commands, origin, tracker, states)
