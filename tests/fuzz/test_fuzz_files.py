"""File readers against truncated, bit-flipped and wrong-typed inputs: a small seeded sweep of every
reader (each input a clean error naming the file, or a read; never a leak or a hang), and the leaks
the sweep found, pinned one by one. The large sweep: ``flightsvc fuzz files --variants 256``."""

from __future__ import annotations

import json
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

from flightsvc.errors import FileFormatError, SequenceFormatError
from flightsvc.io.events import read_events
from flightsvc.io.sequence import open_sequence
from flightsvc.lab.fuzz import _file_readers, _file_samples, files
from flightsvc.lab.fuzz.files import OUTCOMES, READERS, outcome_table, sweep
from flightsvc.recording import read_commands, read_geolocation, read_tracks

pytest.importorskip("dv_processing")  # the AEDAT4 input is written with it (test extra)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> files.SweepReport:
    return sweep(tmp_path_factory.mktemp("sweep"), seed=0, variants=8, foreign=2, timeout_s=10.0)


def test_every_reader_reads_its_valid_input(report: files.SweepReport) -> None:
    valid = {c.reader: c for c in report.cases if c.kind == "valid"}
    assert set(valid) == set(READERS)
    assert all(c.outcome == "read" for c in valid.values()), list(valid.values())


def test_no_leak_no_hang_and_errors_name_the_file(report: files.SweepReport) -> None:
    print("\n" + outcome_table(report))  # the figures, with `pytest -s`
    assert report.problems() == []
    counts = report.counts()
    for name in READERS:
        assert counts[name]["tried"] >= 15, name
        assert counts[name]["clean"] >= 5, name
        assert sum(counts[name][o] for o in OUTCOMES) == counts[name]["tried"]


def test_the_sweep_is_deterministic(tmp_path: Path) -> None:
    a = sweep(tmp_path, readers=("EVT3 raw", "tlog"), seed=3, variants=8, foreign=1)
    b = sweep(tmp_path, readers=("EVT3 raw", "tlog"), seed=3, variants=8, foreign=1)
    assert [(c.member, c.kind, c.detail, c.outcome) for c in a.cases] == \
        [(c.member, c.kind, c.detail, c.outcome) for c in b.cases]


def test_a_leak_and_a_hang_are_reported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    def leaky(path: Path) -> object:
        raise KeyError(str(path))

    def slow(_path: Path) -> object:
        time.sleep(5)
        return None

    for read, outcome in ((leaky, "leak"), (slow, "timeout")):
        reader = files.Reader("fake", READERS["tlog"].make, read, (FileFormatError,))
        monkeypatch.setitem(files.READERS, "fake", reader)
        done = sweep(tmp_path, readers=("fake",), variants=1, foreign=0, timeout_s=0.05)
        assert done.cases[0].outcome == outcome
        assert done.problems()


# --- the leaks the sweep found, pinned -----------------------------------------------------------

def test_npz_with_a_corrupt_deflate_stream(tmp_path: Path) -> None:
    path = tmp_path / "ev.npz"
    np.savez_compressed(path, t=np.arange(400), x=np.zeros(400, int), y=np.zeros(400, int),
                        p=np.ones(400, int))
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("t.npy")
    data = bytearray(path.read_bytes())
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + 5:start + 25] = bytes(20)  # zlib.error inside np.load before the fix
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="npz") as err:
        read_events(path)
    assert err.value.path == path


def test_rpg_infinite_polarity(tmp_path: Path) -> None:
    path = tmp_path / "events.txt"
    path.write_text("4 3\n0.1 1 2 inf\n")
    with pytest.raises(FileFormatError, match="polarity") as err:  # a RuntimeWarning before
        read_events(path)
    assert (err.value.offset, err.value.unit) == (2, "line")


@pytest.fixture
def canonical(tmp_path: Path) -> Path:
    return _file_samples.make_sequence(tmp_path)


@pytest.mark.parametrize(("member", "content"), [
    ("timestamps.txt", b"\xff\xfe1\n"),              # UnicodeDecodeError before
    ("visible.txt", b"\x891\n1\n0\n"),
    ("timestamps.txt", b"1\n2\n99999999999999999999999\n"),  # OverflowError before
    ("target_ned.txt", b"1,2,x\n"),                  # numpy's ValueError before
    ("target_ned.txt", b"1,2\n3,4\n5,6\n"),           # two columns: read silently before
])
def test_sequence_text_members(canonical: Path, member: str, content: bytes) -> None:
    (canonical / member).write_bytes(content)
    with pytest.raises(SequenceFormatError) as err:
        open_sequence(canonical)
    assert err.value.path == canonical / member


@pytest.mark.parametrize("member", ["timestamps.txt", "target_ned.txt", "events.h5"])
def test_sequence_member_that_is_a_directory(canonical: Path, member: str) -> None:
    (canonical / member).unlink()
    (canonical / member).mkdir()
    with pytest.raises(SequenceFormatError) as err:  # IsADirectoryError before
        open_sequence(canonical).events()
    assert err.value.path == canonical / member


@pytest.mark.parametrize("change", [
    {"event_sensor": {"width": "wide"}}, {"event_sensor": [32, 24]}, {"info": "text"}, {"info": 3},
    {"width": -32}, {"fps": 0}, {"camera": {"fx": 1e400, "fy": 1, "cx": 1, "cy": 1}},
])
def test_sequence_meta_fields_of_the_wrong_type(canonical: Path, change: dict[str, object]) -> None:
    meta = json.loads((canonical / "meta.json").read_text())
    (canonical / "meta.json").write_text(json.dumps({**meta, **change}))
    with pytest.raises(SequenceFormatError, match=r"meta\.json"):
        open_sequence(canonical)


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    return _file_samples.make_recording(tmp_path)


def test_recorded_tracks_torn_last_line_is_ignored(recording: Path) -> None:
    assert len(read_tracks(recording)) == 3
    with (recording / "tracks.txt").open("a") as fh:
        fh.write("4.0,5.")  # a recorder killed mid-write
    with (recording / "track_state.txt").open("a") as fh:
        fh.write("1080000,track")
    assert len(read_tracks(recording)) == 3


@pytest.mark.parametrize(("member", "content", "line"), [
    ("tracks.txt", b"1,2,3\n", 1),
    ("track_state.txt", b"1020000,tracking,0.9\n1040000,trackkng,0.9\n", 2),
    ("track_state.txt", b"1020000,0.9\n", 1),
    ("tracks.txt", b"\x89PNG\n", None),
])
def test_recorded_tracks_bad_lines(recording: Path, member: str, content: bytes, line: int | None) -> None:
    (recording / member).write_bytes(content)
    with pytest.raises(FileFormatError) as err:
        read_tracks(recording)
    assert (err.value.path, err.value.offset) == (recording / member, line)


def test_recorded_tracks_missing_file(recording: Path) -> None:
    (recording / "track_state.txt").unlink()
    with pytest.raises(FileFormatError, match=r"track_state\.txt"):
        read_tracks(recording)


@pytest.mark.parametrize(("reader", "member"), [(read_commands, "track_commands.txt"),
                                                (read_geolocation, "geolocation.txt")])
def test_recorded_text_that_is_not_utf8(recording: Path, reader: object, member: str) -> None:
    (recording / member).write_bytes(b"\xff\xfe\n")
    with pytest.raises(FileFormatError, match=member):
        reader(recording)  # type: ignore[operator]


def test_replay_telemetry_with_a_foreign_recording_info(recording: Path) -> None:
    meta = json.loads((recording / "meta.json").read_text())
    meta["info"]["recording"] = "frames"  # AttributeError in ReplaySource.telemetry before
    (recording / "meta.json").write_text(json.dumps(meta))
    inputs, telemetry, *_ = _file_readers._read_recording(recording)  # type: ignore[misc]
    assert len(telemetry) == 3 and inputs is not None


def test_dsec_slicer_reads_windows_of_the_generated_file(tmp_path: Path) -> None:
    path = _file_samples.make_h5(tmp_path)
    assert _file_readers._read_slices(path) == 60
    assert struct.unpack("<8s", path.read_bytes()[:8])[0] == b"\x89HDF\r\n\x1a\n"


def test_npz_of_an_unsupported_zip_version(tmp_path: Path) -> None:
    path = _file_samples.make_npz(tmp_path)
    data = bytearray(path.read_bytes())
    central = data.find(b"PK\x01\x02")
    data[central + 6:central + 8] = struct.pack("<H", 173)  # NotImplementedError in zipfile before
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match=r"17\.3"):
        read_events(path)


@pytest.mark.parametrize("slicer", [False, True])
def test_h5py_runtime_error_on_corrupt_content(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               slicer: bool) -> None:
    """h5py raises RuntimeError for some corrupt files ("Can't synchronously determine if attribute
    exists by name (ran off end of input buffer ...)": the large sweep's 8-bit flip of events.h5)."""
    from flightsvc.io.events import DsecH5Slicer, _dsec

    path = _file_samples.make_h5(tmp_path)

    def corrupt(*_args: object) -> None:
        raise RuntimeError("Can't synchronously determine if attribute exists by name")

    monkeypatch.setattr(_dsec, "_attr_int", corrupt)
    with pytest.raises(FileFormatError, match="unreadable HDF5") as err:
        DsecH5Slicer(path) if slicer else read_events(path)
    assert err.value.path == path


def test_npz_with_a_member_flagged_encrypted(tmp_path: Path) -> None:
    path = _file_samples.make_npz(tmp_path)
    data = bytearray(path.read_bytes())
    central = data.find(b"PK\x01\x02")
    data[central + 8] |= 0x01  # general purpose flag: encrypted (RuntimeError in zipfile before)
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="encrypted"):
        read_events(path)
