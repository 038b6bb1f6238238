"""Recording a flight incrementally in the canonical ``flightsvc-seq/1`` format.

:class:`Recorder` writes, as data comes in::

    meta.json          written at open (atomically) with info.recording.complete = false,
                       rewritten at close with the counts and complete = true
    frames/000000.png  one lossless PNG per frame, written to a hidden temp file and renamed
    timestamps.txt     one line per frame, appended with one write() right after the rename
    events.h5          DSEC layout through DsecH5Writer: buffered, appended and flushed every
                       ``events_flush_interval_ms`` (monotonic clock) and at close
    tracks.txt         tracker box per frame "x,y,w,h" (repr floats, exact) or "nan,nan,nan,nan"
                       (no box, or LOST; the predictions format, readable with read_boxes)
    track_state.txt    "t_us,state,score" per tracker output (state: idle, tracking, coasting,
                       lost, redetected)
    track_commands.txt "t_us,rectangle|point,x,y,w,h" or "t_us,stop": each operator command at the
                       frame it took effect on (the tracker started on that frame's observation;
                       a stop is applied before that frame), so a replay re-issues it exactly
    geolocation.txt    "t_us,state_us,lat_deg,lon_deg,alt_m" per frame: the target's geolocation
                       (nan: none) from the vehicle/gimbal telemetry up to ``state_us`` (frames'
                       clock; what the service had received when it took the frame)
    telemetry.tlog     every MAVLink frame: 8-byte big-endian µs + the frame, one write() each
    groundtruth.txt    one row per frame from the first frame with a truth box (synthetic
                       flights; the frames before it as NaN rows), none for a camera flight

Text and tlog files are opened unbuffered in append mode, so what ``write_*`` returned is in the
kernel and survives ``kill -9`` of the process; the event file survives up to its last flush.
A recording cut off that way opens with :func:`~flightsvc.io.sequence.open_sequence` as it is,
except when the kill lands in the few microseconds between a frame's rename and its timestamp
line (frames one ahead of timestamps): :func:`repair_recording` trims that.

Timestamps (frames, events, tracks, MAVLink) are µs on one clock, the frames' clock
(``info.recording.telemetry_clock = "frames"``), so a replay lines telemetry up with frames.
A recorder is not thread-safe: drive it from one thread (the service's recorder worker).
"""

from __future__ import annotations

import enum
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.drivers.tlog import encode_tlog_record
from flightsvc.io.events import DsecH5Writer
from flightsvc.io.sequence import CANONICAL_FORMAT, PNG_PARAMS
from perception.events import EventPacket
from perception.types import BoxPx, Frame, Modality, TrackResult, TrackState
from pinhole import Intrinsics

__all__ = [
    "RECORDER_FORMAT",
    "CommandKind",
    "RecordedCommand",
    "RecordedGeo",
    "RecordedTracks",
    "Recorder",
    "read_commands",
    "read_geolocation",
    "read_tracks",
    "repair_recording",
]

RECORDER_FORMAT = "flightsvc-recorder/1"

_NAN_ROW = "nan,nan,nan,nan"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class _AppendFile:
    """Unbuffered append-only file: each :meth:`write` is one ``write(2)``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def write(self, data: bytes) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path} is closed")
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _box_text(box: BoxPx | None) -> str:
    return _NAN_ROW if box is None else ",".join(repr(float(v)) for v in box.as_tuple())


class CommandKind(enum.Enum):
    RECTANGLE = "rectangle"
    POINT = "point"
    STOP = "stop"


@dataclass(frozen=True, slots=True)
class RecordedCommand:
    """An operator's track command at the frame ``t_us`` it took effect on; ``box`` (px) is the
    tracker's initial box for RECTANGLE / POINT and ``None`` for STOP."""

    t_us: int
    kind: CommandKind
    box: BoxPx | None = None

    def __post_init__(self) -> None:
        if (self.box is None) != (self.kind is CommandKind.STOP):
            raise ValueError(f"{self.kind.value} command {'needs' if self.box is None else 'takes no'} box")

    def line(self) -> str:
        if self.box is None:
            return f"{int(self.t_us)},{self.kind.value}"
        return f"{int(self.t_us)},{self.kind.value},{_box_text(self.box)}"

    @classmethod
    def parse(cls, line: str) -> RecordedCommand:
        """Inverse of :meth:`line`; ``ValueError`` on anything else."""
        parts = line.strip().split(",")
        kind = CommandKind(parts[1]) if len(parts) >= 2 else None
        if kind is CommandKind.STOP and len(parts) == 2:
            return cls(int(parts[0]), kind)
        if kind is not None and kind is not CommandKind.STOP and len(parts) == 6:
            return cls(int(parts[0]), kind, BoxPx(*(float(v) for v in parts[2:])))
        raise ValueError(f"not a track command line: {line!r}")


class Recorder:
    """Writes one recording directory (see the module docstring). Use as a context manager or
    call :meth:`open` / :meth:`close`. ``event_sensor`` ``(width, height)`` enables events."""

    def __init__(self, directory: str | Path, *, width: int, height: int,
                 modality: Modality | str, fps: float, event_sensor: tuple[int, int] | None = None,
                 name: str | None = None, camera: Intrinsics | None = None,
                 events_flush_interval_ms: float = 200.0, info: Mapping[str, Any] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"frame size must be positive, got {width}x{height}")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        if not events_flush_interval_ms >= 0:
            raise ValueError(f"events_flush_interval_ms must be >= 0, got {events_flush_interval_ms}")
        self.path = Path(directory)
        self.width, self.height = int(width), int(height)
        self.modality = Modality(modality)
        self.fps = float(fps)
        self.event_sensor = event_sensor
        self.name = name if name is not None else self.path.name
        self.camera = camera
        self.events_flush_interval_ms = float(events_flush_interval_ms)
        self._info = dict(info or {})
        self._clock = clock
        self._open = False
        self._closed = False
        self.n_frames = 0
        self.n_events = 0
        self.n_tracks = 0
        self.n_mavlink = 0
        self._last_t: int | None = None
        self._frames_without_truth = 0
        """Frames before the first one with a ground-truth box (``groundtruth.txt`` is created
        with that box, these as NaN rows before it: a camera flight writes none)."""
        self._pending: list[EventPacket] = []
        self._events: DsecH5Writer | None = None
        self._window: tuple[int, int] | None = None
        self._last_event_t: int | None = None
        self._last_flush_s = 0.0
        self._files: dict[str, _AppendFile] = {}

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Create the directory and files; refuses a directory that already holds a recording."""
        if self._open or self._closed:
            raise ValueError("a Recorder opens once")
        (self.path / "frames").mkdir(parents=True, exist_ok=True)
        if (self.path / "meta.json").exists():
            raise FileExistsError(f"{self.path} already holds a recording")
        self._write_meta(complete=False)
        for key, fname in (("ts", "timestamps.txt"), ("tracks", "tracks.txt"),
                           ("state", "track_state.txt"), ("commands", "track_commands.txt"),
                           ("geo", "geolocation.txt"), ("tlog", "telemetry.tlog")):
            self._files[key] = _AppendFile(self.path / fname)
        self._last_flush_s = self._clock()
        self._open = True

    def close(self) -> None:
        """Flush everything, write ground truth if any was given, finalise ``meta.json``."""
        if not self._open:
            return
        try:
            self.flush()
            if self._events is not None:
                self._events.close()
            self._write_meta(complete=True)
        finally:
            for f in self._files.values():
                f.close()
            self._open, self._closed = False, True

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _write_meta(self, *, complete: bool) -> None:
        recording = {"recorder": RECORDER_FORMAT, "complete": complete,
                     "telemetry_clock": "frames"}
        if complete:
            recording.update(frames=self.n_frames, events=self.n_events, tracks=self.n_tracks,
                             mavlink_frames=self.n_mavlink)
        cam = self.camera
        meta = {
            "format": CANONICAL_FORMAT, "name": self.name, "width": self.width,
            "height": self.height, "modality": self.modality.value, "fps": self.fps,
            "event_sensor": ({"width": self.event_sensor[0], "height": self.event_sensor[1]}
                             if self.event_sensor else None),
            "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy} if cam else None,
            "info": {**self._info, "recording": recording},
        }
        _atomic_write(self.path / "meta.json", json.dumps(meta, indent=2) + "\n")

    def _require_open(self) -> None:
        if not self._open:
            raise ValueError("the Recorder is not open")

    # ------------------------------------------------------------------ writers

    def write_frame(self, frame: Frame, *, truth: BoxPx | None = None) -> int:
        """Write ``frame`` (PNG, then its timestamp); returns its index. ``truth``: the scene's
        box for this frame (synthetic flights), written to ``groundtruth.txt`` at close."""
        self._require_open()
        if (frame.width, frame.height) != (self.width, self.height):
            raise ValueError(f"frame is {frame.width}x{frame.height}, recording is "
                             f"{self.width}x{self.height}")
        if (frame.image.ndim == 3) != (self.modality is Modality.RGB):
            raise ValueError(f"a {self.modality.value} recording takes "
                             f"{'HxWx3' if self.modality is Modality.RGB else 'HxW'} frames")
        if self._last_t is not None and frame.t_us <= self._last_t:
            raise ValueError(f"frame time {frame.t_us} not after the previous {self._last_t}")
        ok, png = cv2.imencode(".png", frame.image, list(PNG_PARAMS))
        if not ok:
            raise OSError(f"cannot encode frame {self.n_frames} as PNG")
        index = self.n_frames
        final = self.path / "frames" / f"{index:06d}.png"
        tmp = final.with_name(f".{final.name}.part")
        tmp.write_bytes(np.asarray(png).tobytes())
        os.replace(tmp, final)
        self._files["ts"].write(f"{int(frame.t_us)}\n".encode())
        self.n_frames += 1
        self._last_t = frame.t_us
        self._write_truth(truth)
        self._maybe_flush()
        return index

    def _write_truth(self, truth: BoxPx | None) -> None:
        """Append the frame's ground-truth row (nothing kept in memory, nothing lost on a crash)."""
        out = self._files.get("truth")
        if out is None:
            if truth is None:
                self._frames_without_truth += 1
                return
            out = self._files["truth"] = _AppendFile(self.path / "groundtruth.txt")
            out.write(((_NAN_ROW + "\n") * self._frames_without_truth).encode())
        out.write((_box_text(truth) + "\n").encode())

    def write_events(self, packet: EventPacket) -> None:
        """Queue a packet (sorted, not earlier than the previous one); flushed on the interval."""
        self._require_open()
        if self.event_sensor is None:
            raise ValueError("this recording has no event sensor")
        if (packet.width, packet.height) != self.event_sensor:
            raise ValueError(f"packet sensor {packet.width}x{packet.height} != recording's "
                             f"{self.event_sensor[0]}x{self.event_sensor[1]}")
        if len(packet):
            first, last = int(packet.events["t"][0]), int(packet.events["t"][-1])
            if self._last_event_t is not None and first < self._last_event_t:
                raise ValueError(f"event time {first} before the previous {self._last_event_t}")
            self._last_event_t = last
        t0 = packet.t0_us if self._window is None else self._window[0]
        t1 = packet.t1_us if self._window is None else max(self._window[1], packet.t1_us)
        self._window = (t0, t1)
        self._pending.append(packet)
        self._maybe_flush()

    def write_track(self, result: TrackResult | None, *, t_us: int | None = None) -> None:
        """One tracker output per frame (``None``: no tracker running → IDLE, no box). A LOST
        output's box line is ``nan,nan,nan,nan`` (the predictions format's absent target)."""
        self._require_open()
        if result is None:
            t = t_us if t_us is not None else (self._last_t or 0)
            box, state, score = None, TrackState.IDLE, float("nan")
        else:
            t, box, state, score = result.t_us, result.box, result.state, result.score
            if state is TrackState.LOST:
                box = None
        self._files["tracks"].write((_box_text(box) + "\n").encode())
        self._files["state"].write(f"{int(t)},{state.value},{float(score)!r}\n".encode())
        self.n_tracks += 1

    def write_command(self, command: RecordedCommand) -> None:
        """One operator command at the frame it took effect on (see the module docstring)."""
        self._require_open()
        self._files["commands"].write((command.line() + "\n").encode())

    def write_geo(self, t_us: int, state_us: int,
                  lat_lon_alt: tuple[float, float, float] | None) -> None:
        """The target's geolocation for the frame at ``t_us`` from the telemetry up to
        ``state_us`` (``None``: no fix)."""
        self._require_open()
        values = ",".join(repr(float(v)) for v in lat_lon_alt) if lat_lon_alt else "nan,nan,nan"
        self._files["geo"].write(f"{int(t_us)},{int(state_us)},{values}\n".encode())

    def write_mavlink(self, t_us: int, frame: bytes) -> None:
        """Append one MAVLink frame (sent or received) at ``t_us`` to ``telemetry.tlog``."""
        self._require_open()
        self._files["tlog"].write(encode_tlog_record(int(t_us), bytes(frame)))
        self.n_mavlink += 1

    def _maybe_flush(self) -> None:
        if (self._clock() - self._last_flush_s) * 1e3 >= self.events_flush_interval_ms:
            self.flush()

    def flush(self) -> None:
        """Append the queued events to ``events.h5`` and flush it (text files need nothing)."""
        self._require_open()
        self._last_flush_s = self._clock()
        if not self._pending or self.event_sensor is None:
            return
        if self._events is None:
            self._events = DsecH5Writer(self.path / "events.h5", *self.event_sensor)
        for packet in self._pending:
            self._events.append(packet.events)
            self.n_events += len(packet)
        self._pending.clear()
        if self._window is not None:
            self._events.set_window(*self._window)
        self._events.flush()


# ------------------------------------------------------------------------------ reading back


@dataclass(frozen=True, slots=True, eq=False)
class RecordedTracks:
    """Tracker output of a recording: boxes (N, 4) px (NaN rows: no box), times, states, scores."""

    boxes: npt.NDArray[np.float64]
    t_us: npt.NDArray[np.int64]
    states: tuple[TrackState, ...]
    scores: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


def _lines(path: Path) -> list[str]:
    """The complete lines of a recording's text file (text after the last newline is torn)."""
    from flightsvc.errors import FileFormatError

    try:
        return path.read_text(encoding="utf-8").split("\n")[:-1]
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"cannot read: {exc}") from None


def read_tracks(directory: str | Path) -> RecordedTracks:
    """``tracks.txt`` + ``track_state.txt`` of a recording (a torn last line is ignored; any
    other bad line raises ``FileFormatError``)."""
    from flightsvc.errors import FileFormatError

    d = Path(directory)
    box_lines, state_lines = _lines(d / "tracks.txt"), _lines(d / "track_state.txt")
    n = min(len(box_lines), len(state_lines))
    boxes = np.full((n, 4), np.nan)
    times = np.zeros(n, dtype=np.int64)
    scores = np.full(n, np.nan)
    states: list[TrackState] = []
    for i in range(n):
        where = d / "tracks.txt"
        try:
            boxes[i] = [float(v) for v in box_lines[i].split(",")]
            where = d / "track_state.txt"
            t, state, score = state_lines[i].split(",")
            times[i], scores[i] = int(t), float(score)
            states.append(TrackState(state))
        except (ValueError, OverflowError) as exc:
            raise FileFormatError(where, str(exc), i + 1, "line") from None
    return RecordedTracks(boxes, times, tuple(states), scores)


def read_commands(directory: str | Path) -> tuple[RecordedCommand, ...] | None:
    """``track_commands.txt`` of a recording; ``None`` when it has none (an older recording or a
    dataset). A torn last line is ignored; any other bad line raises ``FileFormatError``."""
    from flightsvc.errors import FileFormatError

    path = Path(directory) / "track_commands.txt"
    if not path.is_file():
        return None
    lines = _lines(path)
    out = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            out.append(RecordedCommand.parse(line))
        except ValueError as exc:
            raise FileFormatError(path, str(exc), lineno, "line") from None
    return tuple(out)


@dataclass(frozen=True, slots=True, eq=False)
class RecordedGeo:
    """``geolocation.txt``: per frame its time, the telemetry time the fix used and
    (lat_deg, lon_deg, alt_m), NaN rows: no fix."""

    t_us: npt.NDArray[np.int64]
    state_us: npt.NDArray[np.int64]
    lat_lon_alt: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])


def read_geolocation(directory: str | Path) -> RecordedGeo | None:
    """``geolocation.txt`` of a recording; ``None`` when it has none. A torn last line is
    ignored; any other bad line raises ``FileFormatError``."""
    from flightsvc.errors import FileFormatError

    path = Path(directory) / "geolocation.txt"
    if not path.is_file():
        return None
    lines = _lines(path)
    t, state, values = [], [], []
    for lineno, line in enumerate(lines, start=1):
        parts = line.split(",")
        if len(parts) != 5:
            raise FileFormatError(path, f"expected 5 values, got {len(parts)}", lineno, "line")
        try:
            t.append(int(parts[0]))
            state.append(int(parts[1]))
            values.append([float(v) for v in parts[2:]])
        except ValueError as exc:
            raise FileFormatError(path, str(exc), lineno, "line") from None
    return RecordedGeo(np.array(t, dtype=np.int64), np.array(state, dtype=np.int64),
                       np.array(values, dtype=np.float64).reshape(-1, 3))


def repair_recording(directory: str | Path) -> int:
    """Make a recording cut off by a crash (or a full disk) consistent: drop temp files, a torn
    last line, and frames without a timestamp (or timestamps without a frame); move an event file
    that no longer opens to :data:`DAMAGED_EVENTS`. Needs no free space when the timestamps only
    lose lines at the end. Returns the frame count."""
    d = Path(directory)
    frames_dir = d / "frames"
    for tmp in frames_dir.glob(".*.part"):
        tmp.unlink()
    ts_path = d / "timestamps.txt"
    text = ts_path.read_text(encoding="utf-8") if ts_path.exists() else ""
    lines = text.split("\n")
    complete = [ln for ln in lines[:-1] if ln.strip()]  # text after the last newline is torn
    frames = sorted(frames_dir.glob("*.png"))
    n = min(len(frames), len(complete))
    for extra in frames[n:]:
        extra.unlink()
    kept = "".join(f"{ln}\n" for ln in complete[:n])
    if text.startswith(kept) and ts_path.exists():
        os.truncate(ts_path, len(kept.encode("utf-8")))  # in place: works on a full disk
    else:
        _atomic_write(ts_path, kept)
    events = d / "events.h5"
    if events.exists() and not _events_readable(events):
        events.rename(d / DAMAGED_EVENTS)  # kept for forensics; the rest opens without it
    return n


DAMAGED_EVENTS = "events.h5.damaged"
"""Where :func:`repair_recording` moves an event file that no longer opens (a flush cut off by a
full disk or a crash), so that the frames, tracks and telemetry still open as a sequence."""


def _events_readable(path: Path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return all(f"events/{c}" in f for c in ("t", "x", "y", "p"))
    except (OSError, RuntimeError, ValueError):
        return False
