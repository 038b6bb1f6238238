"""Robustness sweep of every file reader: truncated, bit-flipped and wrong-typed inputs.

For each reader (:data:`READERS`) the sweep writes a small valid input (a file, or a directory
whose member files are mutated one at a time), reads it back, then reads every variant of it:

* ``cut``: the file cut to 0, 1, half, all but one byte and at seeded random points;
* ``flip``: 1, 2, 4 or 8 seeded random bits flipped;
* ``token`` (text formats): one value replaced by ``nan``, ``inf``, ``-1``, ``1e400``, a word, an
  empty string, ...; ``json`` / ``toml``: one value replaced by a value of another type;
* ``type``: the file replaced by a directory, by another format's bytes (PNG, HDF5, zip, JSON,
  UTF-16 text, random bytes), or missing.

Each read runs under a timeout (``SIGALRM``, main thread) and ends in one of these outcomes:

``read``       the read succeeded: what was read passed the reader's own checks (formats without a
               checksum, EVT2/EVT3/RPG text/tlog records, read a flipped bit as other data; a tlog's
               frames are checked by the codec later, not by the file reader);
``clean``      the reader's own error type (:class:`~flightsvc.errors.FlightsvcError`) naming the file;
``oserror``    the path handed to a single-file reader cannot be opened (missing, a directory): the
               ``OSError`` naming it, as ``read_events`` documents;
``unnamed``    the right type, but the message does not name the file;
``leak``       any other exception (``KeyError``, ``struct.error``, ``OSError`` from h5py, ...);
``timeout``    the read took longer than the timeout.

``flightsvc fuzz files --variants 256`` is the large sweep; the test suite runs a small one.
Randomness comes from ``numpy.random.default_rng((seed, reader index))``: every run tries the
same inputs.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import re
import shutil
import signal
import tempfile
import threading
import tomllib
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from flightsvc.errors import ConfigError, FileFormatError, FlightsvcError, SequenceFormatError

__all__ = ["OUTCOMES", "READERS", "Case", "Reader", "SweepReport", "outcome_table", "sweep"]

OUTCOMES: Final = ("read", "clean", "oserror", "unnamed", "leak", "timeout")

_W, _H = 32, 24  # event sensor and frame size of the generated inputs


class _Timeout(BaseException):
    """A read ran past its time."""


@contextlib.contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`_Timeout` in the reader after ``seconds`` (main thread only; else no limit)."""
    if threading.current_thread() is not threading.main_thread() or seconds <= 0:
        yield
        return

    def fire(_signum: int, _frame: FrameType | None) -> None:
        raise _Timeout

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ------------------------------------------------------------------------------------------------
# valid inputs


def _packet() -> Any:
    from perception.events import EventPacket, make_events

    n = 60
    t = 1_000_000 + np.arange(n, dtype=np.int64) * 997
    x = (np.arange(n) * 7) % _W
    y = (np.arange(n) * 5) % _H
    p = np.where(np.arange(n) % 3 == 0, 1, -1)
    return EventPacket.from_events(make_events(t, x, y, p), _W, _H, 1_000_000, int(t[-1]) + 1)


def _frames(n: int = 3) -> list[npt.NDArray[np.uint8]]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, (_H, _W, 3), dtype=np.uint8) for _ in range(n)]


def _make_h5(d: Path) -> Path:
    from flightsvc.io.events import write_dsec_h5

    write_dsec_h5(d / "events.h5", _packet())
    return d / "events.h5"


def _make_npz(d: Path) -> Path:
    from flightsvc.io.events import write_npz

    write_npz(d / "events.npz", _packet())
    return d / "events.npz"


def _make_rpg(d: Path) -> Path:
    from flightsvc.io.events import write_rpg_txt

    write_rpg_txt(d / "events.txt", _packet())
    return d / "events.txt"


def _make_aedat4(d: Path) -> Path:
    import dv_processing as dv

    path = d / "events.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), dv.io.MonoCameraWriter.EventOnlyConfig("cam", (_W, _H)))
    ev = _packet().events
    for lo in (0, 30):  # two packets
        store = dv.EventStore()
        for t, x, y, p in ev[lo:lo + 30].tolist():
            store.push_back(int(t), int(x), int(y), bool(p > 0))
        writer.writeEvents(store)
    del writer  # dv-processing closes the file (and writes its data table) on destruction
    return path


def _evt2_body(ev: Any) -> bytes:
    words, high = [], -1
    for t, x, y, p in ev.tolist():
        if t >> 6 != high:
            high = t >> 6
            words.append((0x8 << 28) | (high & 0x0FFFFFFF))
        words.append(((1 if p > 0 else 0) << 28) | ((t & 0x3F) << 22) | (x << 11) | y)
    return np.asarray(words, dtype="<u4").tobytes()


def _make_evt2(d: Path) -> Path:
    path = d / "events_evt2.raw"
    path.write_bytes(f"% evt 2.0\n% geometry {_W}x{_H}\n% end\n".encode() + _evt2_body(_packet().events))
    return path


def _evt3_body(ev: Any) -> bytes:
    words, high, y_now = [], -1, -1
    for t, x, y, p in ev.tolist():
        if t >> 12 != high:
            high = t >> 12
            words.append(0x8000 | (high & 0xFFF))
        words.append(0x6000 | (t & 0xFFF))
        if y != y_now:
            y_now = y
            words.append(0x0000 | y)
        words.append(0x2000 | ((1 if p > 0 else 0) << 11) | x)
    return np.asarray(words, dtype="<u2").tobytes()


def _make_evt3(d: Path) -> Path:
    path = d / "events_evt3.raw"
    path.write_bytes(f"% format EVT3;height={_H};width={_W}\n% end\n".encode()
                     + _evt3_body(_packet().events))
    return path


def _tlog_frames() -> list[bytes]:
    from pymavlink.dialects.v20 import common as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
            mav.MAVLink_attitude_message(1000, 0.01, -0.02, 1.5, 0, 0, 0),
            mav.MAVLink_command_long_message(1, 100, 2005, 0, 0.4, 0.4, 0.6, 0.6, 0, 0, 0),
            mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)]
    out = []
    for i, m in enumerate(msgs):
        out.append(bytes(m.pack(link, force_mavlink1=i == 3)))
        link.seq = (link.seq + 1) % 256
    return out


def _make_tlog(d: Path) -> Path:
    from flightsvc.drivers.tlog import encode_tlog_record

    path = d / "telemetry.tlog"
    path.write_bytes(b"".join(encode_tlog_record(1_000_000 + 20_000 * i, f)
                              for i, f in enumerate(_tlog_frames())))
    return path


_CONFIG = """\
[mavlink]
url = "udpout://127.0.0.1:14550"
compid = 100
allow_sysids = [255]

[source]
driver = "synthetic"

[tracker]
name = "fusion"

[gimbal]
rate_hz = 25.0
kp = 4.0
ki = 1.5
max_rate_deg_s = 50.0

[mqtt]
vehicle = "drone1"

[record]
dir = "recordings"

[log]
json = false
level = "INFO"

[health]
interval_s = 1.0

[metrics]
listen = "127.0.0.1:9108"
"""


def _make_config(d: Path) -> Path:
    path = d / "flightsvc.toml"
    path.write_text(_CONFIG, encoding="utf-8")
    return path


def _make_sequence(d: Path) -> Path:
    from flightsvc.io.sequence import write_sequence
    from perception.types import Modality
    from pinhole import Intrinsics

    gt = np.array([[4.0, 5.0, 8.0, 6.0], [5.0, 5.0, 8.0, 6.0], [np.nan] * 4])
    return write_sequence(
        d / "seq", name="fuzz", frames=_frames(), timestamps_us=[1_020_000, 1_040_000, 1_060_000],
        modality=Modality.RGB, fps=50.0, groundtruth=gt, visible=np.array([True, True, False]),
        events=_packet(), camera=Intrinsics(30.0, 30.0, 16.0, 12.0, _W, _H),
        target_ned=np.array([[10.0, 2.0, 30.0]] * 3), info={"suite": "fuzz"})


def _make_recording(d: Path) -> Path:
    from flightsvc.recording import CommandKind, RecordedCommand, Recorder
    from perception.events import slice_by_time
    from perception.types import BoxPx, Frame, Modality, TrackResult, TrackState
    from pinhole import Intrinsics

    path = d / "rec"
    packet, frames = _packet(), _tlog_frames()
    with Recorder(path, width=_W, height=_H, modality=Modality.RGB, fps=50.0, event_sensor=(_W, _H),
                  camera=Intrinsics(30.0, 30.0, 16.0, 12.0, _W, _H), events_flush_interval_ms=0,
                  info={"tracker": "fusion"}, clock=lambda: 0.0) as rec:
        prev = packet.t0_us
        for k, image in enumerate(_frames()):
            t = 1_020_000 + 20_000 * k
            rec.write_events(slice_by_time(packet, prev, t))
            prev = t
            rec.write_frame(Frame(t, image, Modality.RGB), truth=BoxPx(4.0 + k, 5.0, 8.0, 6.0))
            if k == 0:
                rec.write_command(RecordedCommand(t, CommandKind.RECTANGLE, BoxPx(4.0, 5.0, 8.0, 6.0)))
            rec.write_track(TrackResult(t, BoxPx(4.0 + k, 5.0, 8.0, 6.0), 0.9, TrackState.TRACKING))
            rec.write_geo(t, t - 5_000, (47.1, 8.5, 400.0) if k else None)
            rec.write_mavlink(t - 1_000, frames[k])
    return path


# ------------------------------------------------------------------------------------------------
# readers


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
    Reader("sequence dir", _make_sequence, _read_sequence, (SequenceFormatError, FileFormatError),
           members=_SEQ_MEMBERS),
    Reader("events.h5", _make_h5, _read_events, (FileFormatError,)),
    Reader("events.h5 slicer", _make_h5, _read_slices, (FileFormatError,)),
    Reader("AEDAT4", _make_aedat4, _read_events, (FileFormatError,)),
    Reader("EVT2 raw", _make_evt2, _read_events, (FileFormatError,)),
    Reader("EVT3 raw", _make_evt3, _read_events, (FileFormatError,)),
    Reader("RPG txt", _make_rpg, _read_events, (FileFormatError,), syntax="text"),
    Reader("npz", _make_npz, _read_events, (FileFormatError,)),
    Reader("tlog", _make_tlog, _read_tlog, (FileFormatError,)),
    Reader("config TOML", _make_config, _read_config, (ConfigError,), syntax="toml",
           names_file=False),
    Reader("recording dir", _make_recording, _read_recording, (FlightsvcError,), members=_REC_MEMBERS),
)}
"""Every reader the sweep covers, by name."""


# ------------------------------------------------------------------------------------------------
# variants


_TOKENS: Final = ("nan", "inf", "-inf", "-1", "1e400", "abc", "", "0x10", "1.5", "-0",
                  "99999999999999999999999", "\x00", "\u00e9", "1,2", "true", "[]", "{}", "\"")
_JSON_VALUES: Final[tuple[object, ...]] = ("text", -1, 0, 1.5, 10**30, None, True, [], [1, "a"], {},
                                           {"a": 1}, "nan", math.nan, -1e308)
_TOML_VALUES: Final[tuple[object, ...]] = ("text", -1, 0, 1.5, 10**18, True, [], ["a", 1], {"a": 1},
                                           math.nan, math.inf, "", "  ")


def _foreign() -> dict[str, bytes]:
    """Bytes of other formats, for wrong-typed inputs."""
    import cv2

    ok, png = cv2.imencode(".png", np.zeros((4, 4, 3), dtype=np.uint8))
    assert ok
    return {
        "png": np.asarray(png).tobytes(),
        "hdf5 signature": b"\x89HDF\r\n\x1a\n" + bytes(56),
        "zip": b"PK\x05\x06" + bytes(18),
        "json": b'{"format": "flightsvc-seq/1", "width": "wide"}\n',
        "utf-16": "1 2 3 4\n".encode("utf-16"),
        "random": np.random.default_rng(3).integers(0, 256, 512, dtype=np.uint8).tobytes(),
        "nul": b"\x00",
    }


def _cuts(n: int, rng: np.random.Generator, count: int) -> list[int]:
    fixed = {0, 1, n // 2, max(0, n - 1)}
    extra = {int(v) for v in rng.integers(0, max(1, n), count)} if n > 1 else set()
    return sorted(c for c in fixed | extra if c < n)


def _flips(data: bytes, rng: np.random.Generator, count: int) -> Iterator[tuple[str, bytes]]:
    if not data:
        return
    for i in range(count):
        k = (1, 2, 4, 8)[i % 4]
        buf = bytearray(data)
        bits = rng.integers(0, 8 * len(data), k)
        for bit in bits.tolist():
            buf[bit // 8] ^= 1 << (bit % 8)
        yield f"{k} bit(s) at {sorted(bits.tolist())[:3]}", bytes(buf)


def _token_variants(data: bytes, rng: np.random.Generator, count: int) -> Iterator[tuple[str, bytes]]:
    text = data.decode("utf-8", errors="replace")
    spans = [m.span() for m in re.finditer(r"[^\s,=\[\]{}\"]+", text)]
    if not spans:
        return
    for _ in range(count):
        a, b = spans[int(rng.integers(len(spans)))]
        token = _TOKENS[int(rng.integers(len(_TOKENS)))]
        yield f"{text[a:b][:12]!r} -> {token!r}", (text[:a] + token + text[b:]).encode("utf-8")


def _leaves(obj: object, path: tuple[object, ...] = ()) -> Iterator[tuple[object, ...]]:
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list) and obj:
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))
    if path:
        yield path


def _replace(obj: Any, path: tuple[object, ...], value: object) -> Any:
    if not path:
        return value
    out = dict(obj) if isinstance(obj, dict) else list(obj)
    key: Any = path[0]
    out[key] = _replace(out[key], path[1:], value)
    return out


def _typed_variants(data: bytes, syntax: str, rng: np.random.Generator,
                    count: int) -> Iterator[tuple[str, bytes]]:
    """One value of a JSON / TOML document replaced by a value of another type."""
    import tomli_w

    try:
        doc: Any = json.loads(data) if syntax == "json" else tomllib.loads(data.decode("utf-8"))
    except ValueError:
        return
    leaves = list(_leaves(doc))
    values = _JSON_VALUES if syntax == "json" else _TOML_VALUES
    for _ in range(count if leaves else 0):
        path = leaves[int(rng.integers(len(leaves)))]
        value = values[int(rng.integers(len(values)))]
        changed = _replace(doc, path, value)
        try:
            text = json.dumps(changed) if syntax == "json" else tomli_w.dumps(changed)
        except (TypeError, ValueError):  # TOML cannot say it (a table inside an array, ...)
            continue
        yield f"{'.'.join(map(str, path))} = {value!r}", text.encode("utf-8")


def _syntax_of(reader: Reader, member: str) -> str | None:
    if not reader.members:
        return reader.syntax
    return {".json": "json", ".toml": "toml", ".txt": "text"}.get(Path(member).suffix)


def _variants(reader: Reader, member: str, data: bytes, rng: np.random.Generator,
              count: int, foreign: int | None) -> Iterator[tuple[str, str, bytes | None]]:
    """``(kind, detail, new bytes)``: ``None`` bytes remove the file, kind ``type`` with detail
    ``directory`` puts a directory in its place. ``foreign``: how many of the other formats'
    bytes to try (a seeded choice; ``None``: all)."""
    for cut in _cuts(len(data), rng, max(1, count // 4)):
        yield "cut", f"at byte {cut} of {len(data)}", data[:cut]
    for detail, buf in _flips(data, rng, max(1, count // 2)):
        yield "flip", detail, buf
    syntax = _syntax_of(reader, member)
    if syntax is not None:
        for detail, buf in _token_variants(data, rng, max(1, count // 4)):
            yield "token", detail, buf
    if syntax in ("json", "toml"):
        for detail, buf in _typed_variants(data, syntax, rng, max(1, count // 4)):
            yield "token", detail, buf
    others = sorted(_foreign().items())
    if foreign is not None:
        others = [others[int(i)] for i in sorted(rng.permutation(len(others))[:foreign])]
    for name, buf in others:
        yield "type", name, buf
    yield "type", "directory", b""
    yield "type", "missing", None


# ------------------------------------------------------------------------------------------------
# the sweep


@dataclass(frozen=True, slots=True)
class Case:
    """One input tried and what came of it."""

    reader: str
    member: str
    kind: str
    detail: str
    outcome: str
    error: str = ""


@dataclass(slots=True)
class SweepReport:
    cases: list[Case] = field(default_factory=list)
    names_file: dict[str, bool] = field(default_factory=dict)

    def counts(self) -> dict[str, collections.Counter[str]]:
        """Per reader: ``tried`` and each outcome."""
        out: dict[str, collections.Counter[str]] = {}
        for c in self.cases:
            counter = out.setdefault(c.reader, collections.Counter())
            counter["tried"] += 1
            counter[c.outcome] += 1
        return out

    def problems(self) -> list[str]:
        """Every leak and timeout, and an unnamed error where the reader must name its file."""
        return [f"{c.reader} / {c.member} / {c.kind} {c.detail}: {c.outcome} {c.error}"
                for c in self.cases
                if c.outcome in ("leak", "timeout")
                or (c.outcome == "unnamed" and self.names_file.get(c.reader, True))]


def outcome_table(report: SweepReport) -> str:
    """Per reader: inputs tried and each outcome, as a Markdown table."""
    rows = ["| reader | tried | " + " | ".join(OUTCOMES) + " |",
            "|---|---:|" + "---:|" * len(OUTCOMES)]
    for reader, counts in report.counts().items():
        rows.append(f"| {reader} | {counts['tried']} | "
                    + " | ".join(str(counts[o]) for o in OUTCOMES) + " |")
    return "\n".join(rows)


def _names(exc: BaseException, root: Path) -> bool:
    if isinstance(exc, FileFormatError):
        with contextlib.suppress(ValueError):
            exc.path.resolve().relative_to(root.resolve())
            return True
    return str(root) in str(exc)


def _classify(reader: Reader, root: Path, timeout_s: float) -> tuple[str, str]:
    try:
        with _time_limit(timeout_s):
            reader.read(root)
    except _Timeout:
        return "timeout", f"over {timeout_s} s"
    except reader.errors as exc:
        return ("clean" if _names(exc, root) else "unnamed"), f"{type(exc).__name__}: {exc}"
    except OSError as exc:
        if not reader.members and exc.filename is not None and Path(exc.filename) == root:
            return "oserror", f"{type(exc).__name__}: {exc}"
        return "leak", f"{type(exc).__name__}: {exc}"
    except Exception as exc:
        return "leak", f"{type(exc).__name__}: {exc}"
    return "read", ""


def _write_variant(target: Path, kind: str, detail: str, data: bytes | None) -> None:
    if data is None:
        target.unlink()
    elif kind == "type" and detail == "directory":
        target.unlink()
        target.mkdir()
        (target / "inner").write_bytes(b"x")
    else:
        target.write_bytes(data)


def sweep(work: Path, *, readers: tuple[str, ...] | None = None, seed: int = 0, variants: int = 16,
          foreign: int | None = None, timeout_s: float = 10.0) -> SweepReport:
    """Run the sweep in a temporary directory under ``work`` (removed at the end) and return
    every case. ``variants``: cut, flipped and token variants per file (shared by a directory's
    members, at least 4 each); ``foreign``: other formats' bytes tried per file (``None``: all)."""
    work.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="sweep-", dir=work) as tmp:
        return _sweep(Path(tmp), readers, seed, variants, foreign, timeout_s)


def _sweep(work: Path, readers: tuple[str, ...] | None, seed: int, variants: int,
           foreign: int | None, timeout_s: float) -> SweepReport:
    report = SweepReport()
    names = tuple(READERS) if readers is None else readers
    for name in names:
        index = list(READERS).index(name)  # the seed of a reader does not depend on the selection
        reader = READERS[name]
        report.names_file[name] = reader.names_file
        rng = np.random.default_rng((seed, index))
        base = work / f"r{index}"
        (base / "valid").mkdir(parents=True)
        valid = reader.make(base / "valid")
        outcome, error = _classify(reader, valid, timeout_s)
        report.cases.append(Case(name, "-", "valid", "", outcome, error))
        members = reader.members or ("",)
        per_member = max(4, variants // len(members)) if reader.members else variants
        for member in members:
            original = (valid / member) if member else valid
            data = original.read_bytes()
            for kind, detail, buf in _variants(reader, member, data, rng, per_member, foreign):
                case_dir = base / "case"
                shutil.rmtree(case_dir, ignore_errors=True)
                if valid.is_dir():
                    shutil.copytree(valid, case_dir / valid.name)
                else:
                    case_dir.mkdir()
                    shutil.copyfile(valid, case_dir / valid.name)
                root = case_dir / valid.name
                _write_variant(root / member if member else root, kind, detail, buf)
                outcome, error = _classify(reader, root, timeout_s)
                report.cases.append(Case(name, member or valid.name, kind, detail, outcome, error))
        shutil.rmtree(base, ignore_errors=True)
    return report
