"""RPG / ETH event-camera data set text files (``events.txt``).

Layout (Mueggler et al., "The Event-Camera Dataset and Simulator", IJRR 2017,
rpg.ifi.uzh.ch/davis_data.html): optional first line ``width height``, then one event per line
``t x y p`` separated by whitespace, ``t`` in seconds (float), ``p`` 0/1 (±1 accepted). Times are
converted to µs with rounding (float64 parsing is exact to the µs for ``|t| < 4e9`` s). Blank
lines are skipped. The format does not promise order, so events are sorted stably by ``t``.

Errors are :class:`~flightsvc.errors.FileFormatError` with the 1-based line number
(``unit="line"``): a line without exactly four fields (this is what a file cut mid-line gives),
an unparsable number, a fractional or negative coordinate, a bad polarity, a coordinate outside
the declared sensor. A file cut exactly at a line end is a shorter valid file: its prefix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from flightsvc.errors import FileFormatError
from flightsvc.io.events._common import Columns, build_packet, polarity_to_bool
from perception.events import EventPacket

__all__ = ["read_rpg_txt", "write_rpg_txt"]


def _header(lines: list[bytes]) -> tuple[int | None, int | None]:
    """Sensor size when the first non-blank line is two positive integers."""
    for line in lines:
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) == 2 and all(t.isdigit() for t in tokens):
            w, h = int(tokens[0]), int(tokens[1])
            return (w, h) if w > 0 and h > 0 else (None, None)
        return None, None
    return None, None


def _data_line_numbers(lines: list[bytes], skip_header: bool) -> npt.NDArray[np.int64]:
    """1-based line number of every non-blank data line."""
    numbers = [i + 1 for i, line in enumerate(lines) if line.strip()]
    return np.asarray(numbers[1:] if skip_header else numbers, dtype=np.int64)


def _first_bad_line(path: Path, lines: list[bytes], skip_header: bool) -> FileFormatError:
    """Locate the first malformed data line (only called once fast parsing has failed)."""
    for n in _data_line_numbers(lines, skip_header):
        tokens = lines[n - 1].split()
        if len(tokens) != 4:
            return FileFormatError(path, f"expected 't x y p', got {len(tokens)} fields",
                                   int(n), "line")
        try:
            [float(t) for t in tokens]
        except ValueError:
            return FileFormatError(path, f"unparsable number in {lines[n - 1][:60]!r}",
                                   int(n), "line")
    return FileFormatError(path, "malformed event text")


def _parse(path: Path, lines: list[bytes], skip_header: bool) -> npt.NDArray[np.float64]:
    body = [line for line in (lines[1:] if skip_header else lines) if line.strip()]
    if not body:
        return np.empty((0, 4), dtype=np.float64)
    try:
        table = np.loadtxt(body, dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        raise _first_bad_line(path, lines, skip_header) from None
    if table.shape[1] != 4:
        raise _first_bad_line(path, lines, skip_header)
    return table


def _integral(path: Path, values: npt.NDArray[np.float64], name: str,
              where: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    bad = np.flatnonzero(~np.isfinite(values) | (values != np.round(values)) | (values < 0))
    if bad.size:
        raise FileFormatError(path, f"{name} {values[bad[0]]!r} is not a pixel index",
                              int(where[bad[0]]), "line")
    return values.astype(np.int64)


def read_rpg_txt(path: Path, data: bytes | None = None) -> EventPacket:
    """Read an RPG-style ``events.txt`` into a packet."""
    raw = path.read_bytes() if data is None else data
    lines = raw.splitlines()
    width, height = _header(lines)
    skip = width is not None
    table = _parse(path, lines, skip)
    where = _data_line_numbers(lines, skip)
    t_s = table[:, 0]
    if not np.all(np.isfinite(t_s)) or np.any(np.abs(t_s) > 9e9):
        bad = int(np.flatnonzero(~np.isfinite(t_s) | (np.abs(t_s) > 9e9))[0])
        raise FileFormatError(path, f"time {t_s[bad]!r} s out of range", int(where[bad]), "line")
    cols = Columns(
        t=np.round(t_s * 1e6).astype(np.int64),
        x=_integral(path, table[:, 1], "x", where), y=_integral(path, table[:, 2], "y", where),
        p=polarity_to_bool(path, _integral_p(path, table[:, 3], where), where, "line"),
        where=where, unit="line")
    return build_packet(path, cols, width=width, height=height, ordered=False)


def _integral_p(path: Path, p: npt.NDArray[np.float64],
                where: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    bad = np.flatnonzero(~np.isfinite(p) | (p != np.round(p)))
    if bad.size:
        raise FileFormatError(path, f"polarity {p[bad[0]]!r} is not 0/1 or -1/+1",
                              int(where[bad[0]]), "line")
    return p.astype(np.int64)


def _seconds(t_us: int) -> str:
    sign = "-" if t_us < 0 else ""
    whole, frac = divmod(abs(t_us), 1_000_000)
    return f"{sign}{whole}.{frac:06d}"


def write_rpg_txt(path: str | Path, packet: EventPacket) -> None:
    """Write a packet as ``events.txt``: header ``width height``, exact µs decimals, p 0/1."""
    ev = packet.events
    rows = (f"{_seconds(int(t))} {x} {y} {1 if p > 0 else 0}\n"
            for t, x, y, p in zip(ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(),
                                  ev["p"].tolist(), strict=True))
    with Path(path).open("w", encoding="ascii", newline="\n") as fh:
        fh.write(f"{packet.width} {packet.height}\n")
        fh.writelines(rows)
