"""The readers the file-reader sweep covers (private to :mod:`flightsvc.lab.fuzz`).

Owns :class:`Reader` (how to make a valid input, how to read it whole, which error types count as
clean, which members of a directory to mutate) and the table :data:`READERS`: the event readers
(``read_events`` per format, the DSEC slicer), the tlog reader, ``load_config``, the sequence
reader and what ``flightsvc replay`` reads of a recording, each read driven the way the service
drives it. :mod:`flightsvc.lab.fuzz.files` re-exports both.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from flightsvc.errors import ConfigError, FileFormatError, FlightsvcError, SequenceFormatError
from flightsvc.lab.fuzz._file_samples import (
    make_aedat4,
    make_config,
    make_evt2,
    make_evt3,
    make_h5,
    make_npz,
    make_recording,
    make_rpg,
    make_sequence,
    make_tlog,
)


def _read_events(path: Path) -> object:
    from flightsvc.io.events import read_events

    return read_events(path)


def _read_slices(path: Path) -> object:
    """Windows of an ``events.h5`` as the replay driver reads them (a file that declares no sensor
    size: ``ValueError``, then read whole)."""
    from flightsvc.io.events import DsecH5Slicer, read_events

    try:
        slicer = DsecH5Slicer(path, block=16)
    except ValueError:
        return read_events(path)
    with slicer:
        t, out = slicer.t0_us, 0
        for _ in range(8):
            out += len(slicer.slice(t, t + 10_000))
            t += 10_000
    return out


def _read_tlog(path: Path) -> object:
    from flightsvc.drivers.tlog import read_tlog

    return list(read_tlog(path))


def _read_config(path: Path) -> object:
    from flightsvc.config import load_config

    return load_config(path)


def _read_sequence(path: Path) -> object:
    from flightsvc.io.sequence import open_sequence

    seq = open_sequence(path)
    frames = list(seq.frames())
    return seq, frames, seq.events()


def _read_recording(path: Path) -> object:
    """What ``flightsvc replay`` reads of a recording: the replay source (sequence, events in
    windows, telemetry, track commands, geolocation) and the recorded tracks."""
    from flightsvc.drivers.replay import ReplaySource
    from flightsvc.io.events import DsecH5Slicer, detect_format
    from flightsvc.recording import read_tracks
    from flightsvc.replay import replay_inputs

    source = ReplaySource(path=path)
    seq = source.sequence
    inputs = replay_inputs(source)
    telemetry = asyncio.run(_collect(source.telemetry()))
    frames = list(seq.frames())
    events: object = None
    if seq.events_file is not None:
        if detect_format(seq.events_file) == "dsec_h5":
            with DsecH5Slicer(seq.events_file) as slicer:
                prev = slicer.t0_us
                events = [len(slicer.slice(prev, (prev := int(t)))) for t in seq.timestamps_us]
        else:
            events = seq.events()
    return inputs, telemetry, frames, events, read_tracks(path), source.camera_model()


async def _collect(items: AsyncIterator[object]) -> list[object]:
    return [item async for item in items]


@dataclass(frozen=True, slots=True)
class Reader:
    """One reader under test: how to make a valid input and how to read it whole.

    ``members`` (directory readers): the files mutated, one at a time. ``syntax``: ``"text"``,
    ``"json"`` or ``"toml"`` for token/type mutations (per member for directories: by suffix).
    ``names_file``: its errors must name the file (``False``: an error that names only what is
    wrong, like the config's key, is counted ``unnamed`` but not a problem).
    """

    name: str
    make: Callable[[Path], Path]
    read: Callable[[Path], object]
    errors: tuple[type[Exception], ...]
    members: tuple[str, ...] = ()
    syntax: str | None = None
    names_file: bool = True


_SEQ_MEMBERS = ("meta.json", "timestamps.txt", "groundtruth.txt", "visible.txt", "target_ned.txt",
                "frames/000001.png", "events.h5")
_REC_MEMBERS = ("meta.json", "timestamps.txt", "frames/000002.png", "events.h5", "tracks.txt",
                "track_state.txt", "track_commands.txt", "geolocation.txt", "telemetry.tlog",
                "groundtruth.txt")

READERS: Final[dict[str, Reader]] = {r.name: r for r in (
    Reader("sequence dir", make_sequence, _read_sequence, (SequenceFormatError, FileFormatError),
           members=_SEQ_MEMBERS),
    Reader("events.h5", make_h5, _read_events, (FileFormatError,)),
    Reader("events.h5 slicer", make_h5, _read_slices, (FileFormatError,)),
    Reader("AEDAT4", make_aedat4, _read_events, (FileFormatError,)),
    Reader("EVT2 raw", make_evt2, _read_events, (FileFormatError,)),
    Reader("EVT3 raw", make_evt3, _read_events, (FileFormatError,)),
    Reader("RPG txt", make_rpg, _read_events, (FileFormatError,), syntax="text"),
    Reader("npz", make_npz, _read_events, (FileFormatError,)),
    Reader("tlog", make_tlog, _read_tlog, (FileFormatError,)),
    Reader("config TOML", make_config, _read_config, (ConfigError,), syntax="toml"),
    Reader("recording dir", make_recording, _read_recording, (FlightsvcError,), members=_REC_MEMBERS),
)}
"""Every reader the sweep covers, by name."""
