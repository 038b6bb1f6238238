"""Event-camera file formats: one reader entry point, writers for the formats we produce.

:func:`read_events` picks the format from ``fmt``, else the file extension, else the magic bytes,
and returns a canonical, sorted :class:`~perception.events.EventPacket`. Formats
(:data:`EVENT_FORMATS`):

* ``dsec_h5`` ``.h5``/``.hdf5``: DSEC layout (read, :func:`write_dsec_h5`, :class:`DsecH5Writer`;
  :class:`DsecH5Slicer` reads time windows forward without loading the file);
* ``npz`` ``.npz``: arrays ``t,x,y,p`` (read, :func:`write_npz`);
* ``rpg_txt`` ``.txt``: RPG ``events.txt`` (read, :func:`write_rpg_txt`);
* ``aedat4`` ``.aedat4``: iniVation AEDAT 4.0 (read);
* ``evt2``/``evt3`` ``.raw``: Prophesee RAW EVT 2.0/3.0 (read), chosen by the ``%`` header.

Any corrupt, truncated or unsupported file raises :class:`~flightsvc.errors.FileFormatError`
naming the file and where the problem is; each private module's docstring states its format
facts, sources and truncation behaviour.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from flightsvc.errors import FileFormatError
from flightsvc.io.events._aedat4 import AEDAT4_MAGIC, read_aedat4
from flightsvc.io.events._dsec import DsecH5Slicer, DsecH5Writer, read_dsec_h5, write_dsec_h5
from flightsvc.io.events._evt2 import read_evt2
from flightsvc.io.events._evt3 import read_evt3
from flightsvc.io.events._npz import read_npz, write_npz
from flightsvc.io.events._prophesee import parse_raw_header
from flightsvc.io.events._rpg import read_rpg_txt, write_rpg_txt
from perception.events import EventPacket

__all__ = [
    "EVENT_FORMATS",
    "DsecH5Slicer",
    "DsecH5Writer",
    "detect_format",
    "read_events",
    "write_dsec_h5",
    "write_npz",
    "write_rpg_txt",
]

EVENT_FORMATS: tuple[str, ...] = ("dsec_h5", "npz", "rpg_txt", "aedat4", "evt2", "evt3")
"""Names accepted by ``read_events(..., fmt=...)``."""

_EXTENSIONS = {".h5": "dsec_h5", ".hdf5": "dsec_h5", ".npz": "npz", ".txt": "rpg_txt",
               ".aedat4": "aedat4"}
_MAGIC = ((b"\x89HDF\r\n\x1a\n", "dsec_h5"), (b"PK\x03\x04", "npz"), (b"PK\x05\x06", "npz"),
          (AEDAT4_MAGIC, "aedat4"))
_SNIFF = 1 << 16


def _raw_format(path: Path, head: bytes) -> str:
    """``evt2``/``evt3`` from a Prophesee header, else an error."""
    version = parse_raw_header(path, head).evt if head.startswith(b"%") else None
    if version == "2.0":
        return "evt2"
    if version == "3.0":
        return "evt3"
    what = f"EVT {version}" if version else "no 'evt'/'format' header"
    raise FileFormatError(path, f"unsupported Prophesee RAW encoding ({what}); "
                          "pass fmt='evt2' or fmt='evt3' for a headerless file", 0)


def _read_head(path: Path) -> bytes:
    """The first bytes of the file: enough for magic numbers and a Prophesee header."""
    with path.open("rb") as fh:
        return fh.read(_SNIFF)


def detect_format(path: str | Path) -> str:
    """Name of the format of ``path``: by extension, by magic bytes for unknown extensions."""
    p = Path(path)
    head = _read_head(p)
    if not head:
        raise FileFormatError(p, "empty file", 0)
    suffix = p.suffix.lower()
    if suffix in _EXTENSIONS:
        return _EXTENSIONS[suffix]
    if suffix == ".raw" or head.startswith(b"% "):
        return _raw_format(p, head)
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    raise FileFormatError(p, f"unknown event file format (extension {suffix!r}, "
                          f"first bytes {head[:8]!r})", 0)


_READERS: dict[str, Callable[[Path], EventPacket]] = {
    "dsec_h5": read_dsec_h5, "npz": read_npz, "rpg_txt": read_rpg_txt,
    "aedat4": read_aedat4, "evt2": read_evt2, "evt3": read_evt3,
}


def read_events(path: str | Path, *, fmt: str | None = None) -> EventPacket:
    """Read an event file into a sorted canonical packet.

    ``fmt`` (one of :data:`EVENT_FORMATS`) overrides detection. Raises
    :class:`~flightsvc.errors.FileFormatError` for a corrupt, truncated, empty or unsupported
    file, :class:`ValueError` for an unknown ``fmt`` and :class:`OSError` when the file cannot
    be opened.
    """
    p = Path(path)
    if fmt is not None and fmt not in _READERS:
        raise ValueError(f"unknown event format {fmt!r}; expected one of {EVENT_FORMATS}")
    name = fmt if fmt is not None else detect_format(p)
    if p.stat().st_size == 0:
        raise FileFormatError(p, "empty file", 0)
    return _READERS[name](p)
