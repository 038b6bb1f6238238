"""DSEC-layout HDF5 event files (``events.h5``): reader, one-shot writer and appending writer.

Layout (DSEC data set, github.com/uzh-rpg/DSEC ``scripts/utils/eventslicer.py`` and the
dsec_det/DSEC download docs): datasets ``events/t`` (µs, int64 or uint32 relative to
``t_offset``), ``events/x``, ``events/y`` (uint16), ``events/p`` (uint8 0/1), an optional scalar
``t_offset`` (µs, root or ``events`` group) added to ``t``, and optional ``ms_to_idx`` where
``ms_to_idx[m]`` is the first index with ``t >= 1000 m`` (``t`` relative to ``t_offset``).
The sensor size comes from attrs ``width``/``height`` on the root or the ``events`` group when
present, else max+1 of the coordinates. DSEC files are sorted: a step back in time is an error at
that event index (``unit="event"``). Written files also carry attrs ``t0_us``/``t1_us`` (the
packet window) so that a round trip keeps the window.

:class:`DsecH5Writer` appends to chunked, resizable datasets; after :meth:`DsecH5Writer.flush`
the file on disk is a complete, readable HDF5 file even if the process dies before ``close``.
:class:`DsecH5Slicer` reads time windows forward in blocks instead of loading the file (a replay
of a long recording: a 640x480 flight has millions of events a second).
A truncated HDF5 file is detected by HDF5 itself (its superblock records the end-of-file
address): :class:`~flightsvc.errors.FileFormatError` at the byte where the file ends.
"""

from __future__ import annotations

import contextlib
import errno
import re
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from flightsvc.errors import FileFormatError
from flightsvc.io.events._common import Columns, build_packet, first_true, polarity_to_bool
from perception.events import EVENT_DTYPE, EventPacket, make_events

__all__ = ["DsecH5Slicer", "DsecH5Writer", "read_dsec_h5", "write_dsec_h5"]

_COLUMNS = {"t": np.int64, "x": np.uint16, "y": np.uint16, "p": np.uint8}
_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_EOF = re.compile(r"\beof = (\d+)")


def _open_error(path: Path, exc: OSError) -> FileFormatError:
    """HDF5's open failure as a format error: where the file ends when it is truncated, byte 0
    when it is not HDF5 at all."""
    match = _EOF.search(str(exc))
    if match:
        return FileFormatError(path, "truncated HDF5 file", int(match.group(1)))
    with path.open("rb") as fh:
        head = fh.read(len(_SIGNATURE))
    if len(head) < len(_SIGNATURE) and _SIGNATURE.startswith(head):
        return FileFormatError(path, "truncated inside the HDF5 signature", len(head))
    if head != _SIGNATURE:
        return FileFormatError(path, "not an HDF5 file (bad signature)", 0)
    return FileFormatError(path, f"unreadable HDF5 superblock ({exc}); truncated?",
                           path.stat().st_size)


def _attr_int(groups: tuple[Any, ...], key: str) -> int | None:
    for g in groups:
        if key in g.attrs:
            return int(np.asarray(g.attrs[key]).item())
    return None


def _t_offset(f: Any) -> int:
    for g in (f, f["events"]):
        if "t_offset" in g:
            return int(np.asarray(g["t_offset"][()]).item())
    return 0


def _load_columns(path: Path, f: Any) -> dict[str, npt.NDArray[Any]]:
    if "events" not in f or not isinstance(f["events"], h5py.Group):
        raise FileFormatError(path, "no 'events' group")
    grp = f["events"]
    missing = [k for k in _COLUMNS if k not in grp]
    if missing:
        raise FileFormatError(path, f"'events' lacks datasets {missing}")
    cols = {k: np.asarray(grp[k][()]) for k in _COLUMNS}
    lengths = {k: v.shape for k, v in cols.items()}
    if any(v.ndim != 1 for v in cols.values()) or len(set(lengths.values())) != 1:
        raise FileFormatError(path, f"events datasets differ in shape: {lengths}")
    for k, v in cols.items():
        if not np.issubdtype(v.dtype, np.integer):
            raise FileFormatError(path, f"events/{k} has non-integer dtype {v.dtype}")
    return cols


def read_dsec_h5(path: Path) -> EventPacket:
    """Read a DSEC-layout ``events.h5`` into a packet."""
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise _open_error(path, exc) from None
    try:
        with f:
            cols = _load_columns(path, f)
            groups = (f["events"], f)
            width, height = _attr_int(groups, "width"), _attr_int(groups, "height")
            t0, t1 = _attr_int(groups, "t0_us"), _attr_int(groups, "t1_us")
            t_off = _t_offset(f)
    except (OSError, KeyError, ValueError, RuntimeError) as exc:  # h5py raises each on corrupt data
        raise FileFormatError(path, f"unreadable HDF5 content ({exc})") from None
    where = np.arange(cols["t"].size, dtype=np.int64)
    decoded = Columns(
        t=cols["t"].astype(np.int64) + t_off, x=cols["x"].astype(np.int64),
        y=cols["y"].astype(np.int64), p=polarity_to_bool(path, cols["p"], where, "event"),
        where=where, unit="event")
    return build_packet(path, decoded, width=width, height=height, ordered=True,
                        t0_us=t0, t1_us=t1)


class DsecH5Slicer:
    """Time windows of a DSEC-layout file, read forward ``block`` events at a time.

    :meth:`slice` gives what ``slice_by_time(read_dsec_h5(path), t0_us, t1_us)`` gives (same
    events, same window: clipped to the file's, :attr:`t0_us` / :attr:`t1_us`) for windows whose
    starts and ends do not go back in time, holding only the events of one block and one window
    in memory. Each block gets the reader's checks (time order, also across blocks; polarity;
    coordinates inside the declared sensor) and a violation raises
    :class:`~flightsvc.errors.FileFormatError` at its event index. The file must declare its
    sensor size (attrs ``width``/``height``, as :class:`DsecH5Writer` writes): without it
    :class:`ValueError` (read it whole with :func:`read_dsec_h5`). Not thread-safe; close it
    (or use it as a context manager) to close the file.
    """

    def __init__(self, path: str | Path, *, block: int = 1 << 16) -> None:
        if block < 1:
            raise ValueError(f"block must be >= 1, got {block}")
        self.path = Path(path)
        self._block = block
        try:
            self._file: Any = h5py.File(self.path, "r")
        except OSError as exc:
            raise _open_error(self.path, exc) from None
        try:
            self._open()
        except (OSError, KeyError, RuntimeError) as exc:  # h5py's, on corrupt data
            self._file.close()
            raise FileFormatError(self.path, f"unreadable HDF5 content ({exc})") from None
        except BaseException:
            self._file.close()
            raise

    def _open(self) -> None:
        path, f = self.path, self._file
        if "events" not in f or not isinstance(f["events"], h5py.Group):
            raise FileFormatError(path, "no 'events' group")
        grp = f["events"]
        missing = [k for k in _COLUMNS if k not in grp]
        if missing:
            raise FileFormatError(path, f"'events' lacks datasets {missing}")
        self._cols = {k: grp[k] for k in _COLUMNS}
        shapes = {k: v.shape for k, v in self._cols.items()}
        if any(len(v) != 1 for v in shapes.values()) or len(set(shapes.values())) != 1:
            raise FileFormatError(path, f"events datasets differ in shape: {shapes}")
        for k, v in self._cols.items():
            if not np.issubdtype(v.dtype, np.integer):
                raise FileFormatError(path, f"events/{k} has non-integer dtype {v.dtype}")
        try:
            groups = (grp, f)
            width, height = _attr_int(groups, "width"), _attr_int(groups, "height")
            t0, t1 = _attr_int(groups, "t0_us"), _attr_int(groups, "t1_us")
            self._t_off = _t_offset(f)
            self.n_events = int(self._cols["t"].shape[0])
            first = int(self._cols["t"][0]) + self._t_off if self.n_events else None
            last = int(self._cols["t"][-1]) + self._t_off if self.n_events else None
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise FileFormatError(path, f"unreadable HDF5 content ({exc})") from None
        if width is None or height is None:
            raise ValueError(f"{path} declares no sensor size; read it with read_dsec_h5")
        if width <= 0 or height <= 0:
            raise FileFormatError(path, f"sensor size {width}x{height} is not positive")
        self.width, self.height = width, height
        if t0 is not None and t1 is not None:
            if t1 < t0:
                raise FileFormatError(path, f"declared window [{t0}, {t1}) is reversed")
            if first is not None and last is not None and (first < t0 or last >= t1):
                raise FileFormatError(path, f"events lie outside the declared window [{t0}, {t1})")
        else:
            t0 = first if first is not None else 0
            t1 = last + 1 if last is not None else t0
        self.t0_us: int = t0
        self.t1_us: int = t1
        self._pos = 0  # next file index to read into the buffer
        self._buf = np.empty(0, dtype=EVENT_DTYPE)
        self._last_t: int | None = None
        self._window = (t0, t0)

    def _read_block(self) -> bool:
        """Append the next block to the buffer (checked); ``False`` at the end of the file."""
        n0 = self._pos
        n1 = min(self.n_events, n0 + self._block)
        if n1 <= n0:
            return False
        path = self.path
        try:
            raw = {k: np.asarray(ds[n0:n1]) for k, ds in self._cols.items()}
        except (OSError, ValueError, RuntimeError) as exc:
            raise FileFormatError(path, f"unreadable events ({exc})", n0, "event") from None
        where = np.arange(n0, n1, dtype=np.int64)
        t = raw["t"].astype(np.int64) + self._t_off
        back = np.diff(t) < 0
        if self._last_t is not None and int(t[0]) < self._last_t:
            back = np.concatenate(([True], back))
            prev = np.concatenate(([self._last_t], t))
        else:
            back = np.concatenate(([False], back))
            prev = np.concatenate((t[:1], t))
        k = first_true(back)
        if k is not None:
            raise FileFormatError(
                path, f"time goes backwards ({int(prev[k])} -> {int(t[k])} µs)", int(where[k]),
                "event")
        x, y = raw["x"].astype(np.int64), raw["y"].astype(np.int64)
        bad = first_true((x < 0) | (y < 0) | (x >= self.width) | (y >= self.height))
        if bad is not None:
            raise FileFormatError(
                path, f"event ({int(x[bad])}, {int(y[bad])}) outside the {self.width}x"
                f"{self.height} sensor", int(where[bad]), "event")
        p = polarity_to_bool(path, raw["p"], where, "event")
        block = make_events(t, x, y, p)
        self._buf = np.concatenate((self._buf, block)) if self._buf.size else block
        self._pos, self._last_t = n1, int(t[-1])
        return True

    def slice(self, t0_us: int, t1_us: int) -> EventPacket:
        """Events with ``t0_us <= t < t1_us`` (the window clipped to the file's); windows must not
        start or end before the previous one did (:class:`ValueError`)."""
        lo = max(t0_us, self.t0_us)
        hi = max(lo, min(t1_us, self.t1_us))
        if lo < self._window[0] or hi < self._window[1]:
            raise ValueError(f"window [{t0_us}, {t1_us}) goes back before the previous "
                             f"[{self._window[0]}, {self._window[1]})")
        self._window = (lo, hi)
        # drop what lies before the window (reading on while all of the buffer does), then read
        # until the buffer reaches past its end or the file ends
        while True:
            self._buf = self._buf[int(np.searchsorted(self._buf["t"], lo, side="left")):]
            if self._buf.size or not self._read_block():
                break
        while (not self._buf.size or int(self._buf["t"][-1]) < hi) and self._read_block():
            pass
        i1 = int(np.searchsorted(self._buf["t"], hi, side="left"))
        events = self._buf[:i1].copy()
        self._buf = self._buf[i1:]
        return EventPacket(events, self.width, self.height, lo, hi)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> DsecH5Slicer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _ms_to_idx(t_rel: npt.NDArray[np.int64], base_index: int, first_ms: int) -> npt.NDArray[np.int64]:
    """``ms_to_idx`` entries ``first_ms..floor(t_rel[-1] / 1000)`` for a batch starting at
    ``base_index``, valid when every earlier event has ``t < 1000 * first_ms``."""
    if not t_rel.size:
        return np.empty(0, dtype=np.int64)
    ms = np.arange(first_ms, int(t_rel[-1]) // 1000 + 1, dtype=np.int64)
    return base_index + np.searchsorted(t_rel, ms * 1000, side="left").astype(np.int64)


class DsecH5Writer:
    """Append events to a DSEC-layout HDF5 file; usable as a context manager.

    ``t_offset_us`` is stored as ``t_offset`` and subtracted from every ``t`` (default: the
    first appended event's time). Appended batches must be sorted and must not go back in time;
    coordinates must lie inside ``width`` x ``height``. ``ms_to_idx`` is kept up to date while
    the recording spans at most ``max_ms_to_idx`` ms (default 2^24, ~4.7 h). Call
    :meth:`flush` to make what was appended durable; :meth:`close` flushes and closes.
    """

    def __init__(self, path: str | Path, width: int, height: int, *,
                 t_offset_us: int | None = None, chunk_size: int = 1 << 16,
                 compression: str | None = None, max_ms_to_idx: int = 1 << 24) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"sensor size must be positive, got {width}x{height}")
        self.path = Path(path)
        self.width, self.height = width, height
        self._t_offset = t_offset_us
        self._max_ms = max_ms_to_idx
        self._n = 0
        self._last_t: int | None = None
        self._file: Any = h5py.File(self.path, "w")
        f = self._file
        grp = f.create_group("events")
        for g in (f, grp):
            g.attrs["width"], g.attrs["height"] = width, height
        for name, dtype in _COLUMNS.items():
            grp.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype,
                               chunks=(chunk_size,), compression=compression)
        f.create_dataset("ms_to_idx", shape=(0,), maxshape=(None,), dtype=np.uint64,
                         chunks=(max(1, chunk_size // 8),))
        f.create_dataset("t_offset", data=np.int64(t_offset_us or 0))

    @property
    def closed(self) -> bool:
        return not bool(self._file)

    def __len__(self) -> int:
        return self._n

    def _check(self, events: npt.NDArray[np.void]) -> None:
        if events.dtype != EVENT_DTYPE:
            raise ValueError(f"events must have EVENT_DTYPE, got {events.dtype}")
        t = events["t"]
        if np.any(np.diff(t) < 0) or (self._last_t is not None and int(t[0]) < self._last_t):
            raise ValueError("appended events must be sorted and not go back in time")
        if int(events["x"].max()) >= self.width or int(events["y"].max()) >= self.height:
            raise ValueError(f"event coordinates outside the {self.width}x{self.height} sensor")
        if self._t_offset is not None and int(t[0]) < self._t_offset:
            raise ValueError(f"event time {int(t[0])} before t_offset {self._t_offset}")

    def append(self, events: npt.NDArray[np.void]) -> None:
        """Append a sorted batch of canonical events (not modified)."""
        if self.closed:
            raise ValueError("append to a closed DsecH5Writer")
        if not events.size:
            return
        self._check(events)
        if self._t_offset is None:
            self._t_offset = int(events["t"][0])
            self._file["t_offset"][()] = np.int64(self._t_offset)
        t_rel = events["t"].astype(np.int64) - self._t_offset
        cols = {"t": t_rel, "x": events["x"], "y": events["y"],
                "p": (events["p"] > 0).astype(np.uint8)}
        grp, n0, n1 = self._file["events"], self._n, self._n + events.size
        for name, values in cols.items():
            grp[name].resize((n1,))
            grp[name][n0:n1] = values
        self._extend_ms_to_idx(t_rel, n0)
        self._n, self._last_t = n1, int(events["t"][-1])

    def _extend_ms_to_idx(self, t_rel: npt.NDArray[np.int64], n0: int) -> None:
        """Grow ``ms_to_idx`` for a new batch; drop it (attr ``ms_to_idx_dropped``) once the
        recording spans more than ``max_ms_to_idx`` ms, so a clock jump cannot blow up."""
        if "ms_to_idx" not in self._file:
            return
        ms_ds = self._file["ms_to_idx"]
        have = int(ms_ds.shape[0])
        if int(t_rel[-1]) // 1000 + 1 > self._max_ms:
            del self._file["ms_to_idx"]
            self._file.attrs["ms_to_idx_dropped"] = True
            return
        new_ms = _ms_to_idx(t_rel, n0, have)
        ms_ds.resize((have + new_ms.size,))
        ms_ds[have:] = new_ms

    def set_window(self, t0_us: int, t1_us: int) -> None:
        """Record the packet window ``[t0_us, t1_us)`` as attrs (read back by the reader)."""
        for g in (self._file, self._file["events"]):
            g.attrs["t0_us"], g.attrs["t1_us"] = t0_us, t1_us

    def flush(self) -> None:
        """Write everything appended so far to disk; the file is then readable as it is. A write
        that fails (disk full: HDF5 reports it as a ``RuntimeError``) is an ``OSError``."""
        if not self.closed:
            try:
                self._file.flush()
            except (OSError, RuntimeError) as exc:
                raise self._write_error(exc) from None

    def close(self) -> None:
        """Flush and close (idempotent; closed even when the flush fails, which is an ``OSError``)."""
        if self.closed:
            return
        try:
            self._file.flush()
        except (OSError, RuntimeError) as exc:
            error = self._write_error(exc)
            with contextlib.suppress(OSError, RuntimeError):
                self._file.close()
            raise error from None
        self._file.close()

    def _write_error(self, exc: BaseException) -> OSError:
        """HDF5's failed write as an ``OSError`` with the system's reason (its message holds
        ``errno = N, error message = '...'``)."""
        text = str(exc)
        code = re.search(r"errno = (\d+)", text)
        reason = re.search(r"error message = '([^']*)'", text)
        return OSError(int(code.group(1)) if code else errno.EIO,
                       f"cannot write the events: {reason.group(1) if reason else text.splitlines()[0]}",
                       str(self.path))

    def __enter__(self) -> DsecH5Writer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def write_dsec_h5(path: str | Path, packet: EventPacket, *, compression: str | None = None) -> None:
    """Write a packet as a DSEC-layout file (``t`` int64, ``p`` uint8 0/1, window attrs)."""
    with DsecH5Writer(path, packet.width, packet.height, t_offset_us=packet.t0_us,
                      compression=compression) as writer:
        writer.append(packet.events)
        writer.set_window(packet.t0_us, packet.t1_us)
