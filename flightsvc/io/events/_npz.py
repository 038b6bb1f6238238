"""NumPy ``.npz`` event files: arrays ``t`` (µs), ``x``, ``y``, ``p`` and optional scalars.

Layout (this project's convention, shared by tonic-style tooling): a zip of ``.npy`` members
``t`` (integer µs), ``x``, ``y`` (non-negative integers), ``p`` (0/1 or ±1), optional ``width``,
``height`` and, when written here, ``t0_us``/``t1_us`` (the packet window). Loaded with
``allow_pickle=False``. The format does not promise time order, so events are sorted stably by
``t``. A damaged or truncated zip (its central directory sits at the end, so any cut loses it)
or a bad member is a :class:`~flightsvc.errors.FileFormatError` for the whole file
(``offset=None``); a bad value is reported at its event index (``unit="event"``).
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flightsvc.errors import FileFormatError
from flightsvc.io.events._common import Columns, build_packet, polarity_to_bool
from perception.events import EventPacket

__all__ = ["read_npz", "write_npz"]

_REQUIRED = ("t", "x", "y", "p")
_OPTIONAL = ("width", "height", "t0_us", "t1_us")


def _scalar(path: Path, arrays: dict[str, npt.NDArray[Any]], key: str) -> int | None:
    if key not in arrays:
        return None
    value = arrays[key]
    if value.size != 1 or not np.issubdtype(value.dtype, np.integer):
        raise FileFormatError(path, f"'{key}' must be one integer, got {value.dtype}{value.shape}")
    return int(value.reshape(()).item())


def _load(path: Path) -> dict[str, npt.NDArray[Any]]:
    try:
        with path.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise FileFormatError(path, "a single .npy array, not an .npz archive")
            missing = [k for k in _REQUIRED if k not in z.files]
            if missing:
                raise FileFormatError(path, f"npz lacks arrays {missing}")
            return {k: np.asarray(z[k]) for k in (*_REQUIRED, *_OPTIONAL) if k in z.files}
    except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, OSError, ValueError,
            EOFError) as exc:  # zipfile's RuntimeError: an "encrypted" member
        raise FileFormatError(path, f"not a readable npz archive ({exc})") from None


def read_npz(path: Path) -> EventPacket:
    """Read an ``.npz`` event file into a packet."""
    arrays = _load(path)
    cols = {k: arrays[k] for k in _REQUIRED}
    shapes = {k: v.shape for k, v in cols.items()}
    if any(v.ndim != 1 for v in cols.values()) or len(set(shapes.values())) != 1:
        raise FileFormatError(path, f"t, x, y, p must be 1-D of one length, got {shapes}")
    for k, v in cols.items():
        if not (np.issubdtype(v.dtype, np.integer) or v.dtype == np.bool_):
            raise FileFormatError(path, f"'{k}' has non-integer dtype {v.dtype}")
    where = np.arange(cols["t"].size, dtype=np.int64)
    decoded = Columns(t=cols["t"].astype(np.int64), x=cols["x"].astype(np.int64),
                      y=cols["y"].astype(np.int64),
                      p=polarity_to_bool(path, cols["p"].astype(np.int64), where, "event"),
                      where=where, unit="event")
    return build_packet(
        path, decoded, width=_scalar(path, arrays, "width"),
        height=_scalar(path, arrays, "height"), ordered=False,
        t0_us=_scalar(path, arrays, "t0_us"), t1_us=_scalar(path, arrays, "t1_us"))


def write_npz(path: str | Path, packet: EventPacket, *, compressed: bool = True) -> None:
    """Write a packet as ``.npz`` (``p`` as int8 ±1, plus sensor size and window)."""
    ev = packet.events
    save = np.savez_compressed if compressed else np.savez
    with Path(path).open("wb") as fh:
        save(fh, t=ev["t"], x=ev["x"], y=ev["y"], p=ev["p"],
             width=np.int64(packet.width), height=np.int64(packet.height),
             t0_us=np.int64(packet.t0_us), t1_us=np.int64(packet.t1_us))
