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

The pieces live in private siblings: the valid inputs in ``_file_samples``, :class:`Reader` and
:data:`READERS` in ``_file_readers`` (re-exported here), the variants in ``_file_variants``; this
module runs the sweep, classifies each read and reports the outcomes.
"""

from __future__ import annotations

import collections
import contextlib
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Final

import numpy as np

from flightsvc.errors import FileFormatError
from flightsvc.lab.fuzz._file_readers import READERS, Reader
from flightsvc.lab.fuzz._file_variants import variants_of

__all__ = ["OUTCOMES", "READERS", "Case", "Reader", "SweepReport", "outcome_table", "sweep"]

OUTCOMES: Final = ("read", "clean", "oserror", "unnamed", "leak", "timeout")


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
            for kind, detail, buf in variants_of(reader, member, data, rng, per_member, foreign):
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
