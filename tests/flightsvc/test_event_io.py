"""Event-file readers and writers: round trips, real files, and bad input."""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightsvc.errors import FileFormatError
from flightsvc.io.events import (
    EVENT_FORMATS,
    DsecH5Slicer,
    DsecH5Writer,
    detect_format,
    read_events,
    write_dsec_h5,
    write_npz,
    write_rpg_txt,
)
from flightsvc.io.events._aedat4 import _field, _root
from flightsvc.io.events._evt3 import read_evt3
from perception.events import EVENT_DTYPE, EventPacket, make_events

DATA = Path(os.environ.get("FLIGHTSVC_DATA",
                           Path(__file__).resolve().parents[2].parent / "shared" / "data"))
REAL = DATA / "real" / "events"
WRITERS = {"h5": write_dsec_h5, "npz": write_npz, "txt": write_rpg_txt}


def real_file(name: str) -> Path:
    path = REAL / name
    if not path.is_file():
        pytest.skip(f"real data file {path} not found (set FLIGHTSVC_DATA)")
    return path


def random_packet(seed: int, n: int, width: int = 346, height: int = 260) -> EventPacket:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(-5_000, 3_000_000, n))
    ev = make_events(t, rng.integers(0, width, n), rng.integers(0, height, n),
                     rng.integers(0, 2, n))
    t0 = int(t[0]) - 7 if n else 0
    return EventPacket.from_events(ev, width, height, t0, (int(t[-1]) if n else 0) + 11)


def assert_same(a: EventPacket, b: EventPacket, *, window: bool = True) -> None:
    assert (a.width, a.height) == (b.width, b.height)
    assert a.events.dtype == b.events.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(a.events, b.events)
    if window:
        assert (a.t0_us, a.t1_us) == (b.t0_us, b.t1_us)


# --- round trips ------------------------------------------------------------------------------

events_strategy = st.integers(0, 60).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 10**12), min_size=n, max_size=n),
    st.lists(st.integers(0, 639), min_size=n, max_size=n),
    st.lists(st.integers(0, 479), min_size=n, max_size=n),
    st.lists(st.sampled_from([0, 1]), min_size=n, max_size=n)))


@pytest.mark.parametrize("ext", sorted(WRITERS))
@settings(max_examples=15, deadline=None)
@given(cols=events_strategy)
def test_round_trip_property(ext: str, cols: tuple[list[int], ...]) -> None:
    t, x, y, p = cols
    order = np.argsort(np.asarray(t, dtype=np.int64), kind="stable")
    ev = make_events(*(np.asarray(c, dtype=np.int64)[order] for c in (t, x, y, p)))
    packet = EventPacket.from_events(ev, 640, 480)
    before = packet.events.copy()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"ev.{ext}"
        WRITERS[ext](path, packet)
        back = read_events(path)
    np.testing.assert_array_equal(packet.events, before)  # writers leave their input alone
    assert_same(packet, back, window=ext != "txt")


@pytest.mark.parametrize("ext", sorted(WRITERS))
def test_round_trip_seeded(tmp_path: Path, ext: str) -> None:
    packet = random_packet(3, 50_000)
    path = tmp_path / f"ev.{ext}"
    WRITERS[ext](path, packet)
    assert_same(packet, read_events(path), window=ext != "txt")


@pytest.mark.parametrize("ext", sorted(WRITERS))
def test_zero_event_file(tmp_path: Path, ext: str) -> None:
    packet = EventPacket(np.empty(0, EVENT_DTYPE), 32, 24, 100, 200)
    path = tmp_path / f"empty.{ext}"
    WRITERS[ext](path, packet)
    back = read_events(path)
    assert len(back) == 0
    assert (back.width, back.height) == (32, 24)


def test_dsec_writer_file_is_readable_after_flush(tmp_path: Path) -> None:
    packet = random_packet(5, 30_000, 640, 480)
    path, copy = tmp_path / "rec.h5", tmp_path / "copy.h5"
    with DsecH5Writer(path, 640, 480, chunk_size=4096) as writer:
        writer.append(packet.events[:10_000])
        writer.append(packet.events[10_000:12_345])
        writer.flush()
        shutil.copyfile(path, copy)  # as if the recorder died right here
        writer.append(packet.events[12_345:])
        assert len(writer) == 30_000
    cut = read_events(copy)
    np.testing.assert_array_equal(cut.events, packet.events[:12_345])
    assert (cut.width, cut.height) == (640, 480)
    np.testing.assert_array_equal(read_events(path).events, packet.events)
    import h5py
    with h5py.File(path) as f:
        t_rel, ms = f["events/t"][()], f["ms_to_idx"][()]
        assert int(f["t_offset"][()]) == int(packet.events["t"][0])
        assert f["events/p"].dtype == np.uint8 and f["events/t"].dtype == np.int64
    expected = np.searchsorted(t_rel, np.arange(ms.size) * 1000, side="left")
    np.testing.assert_array_equal(ms, expected)
    assert ms.size == int(t_rel[-1]) // 1000 + 1


def test_dsec_writer_rejects_bad_batches(tmp_path: Path) -> None:
    packet = random_packet(6, 100, 64, 48)
    with DsecH5Writer(tmp_path / "w.h5", 64, 48) as writer:
        writer.append(packet.events[50:])
        with pytest.raises(ValueError, match="back in time"):
            writer.append(packet.events[:50])
        with pytest.raises(ValueError, match="outside"):
            DsecH5Writer(tmp_path / "v.h5", 8, 8).append(packet.events)


def test_dsec_reads_uint32_t_with_offset_and_unsorted_is_error(tmp_path: Path) -> None:
    import h5py
    path = tmp_path / "dsec.h5"
    with h5py.File(path, "w") as f:
        f["events/t"] = np.array([0, 5, 9], dtype=np.uint32)
        f["events/x"] = np.array([1, 2, 3], dtype=np.uint16)
        f["events/y"] = np.array([4, 5, 6], dtype=np.uint16)
        f["events/p"] = np.array([0, 1, 1], dtype=np.uint8)
        f["t_offset"] = np.int64(1_000_000)
    back = read_events(path)
    assert back.events["t"].tolist() == [1_000_000, 1_000_005, 1_000_009]
    assert back.events["p"].tolist() == [-1, 1, 1]
    assert (back.width, back.height) == (4, 7)  # no attrs: max + 1
    with h5py.File(path, "a") as f:
        f["events/t"][2] = 1
    with pytest.raises(FileFormatError, match="backwards") as err:
        read_events(path)
    assert (err.value.offset, err.value.unit) == (2, "event")


@pytest.mark.parametrize("block", [1, 7, 4096, 1 << 16])
def test_dsec_slicer_matches_slices_of_the_whole_file(tmp_path: Path, block: int) -> None:
    from perception.events import slice_by_time

    packet = random_packet(8, 20_000, 64, 48)
    path = tmp_path / "ev.h5"
    write_dsec_h5(path, packet)
    whole = read_events(path)
    rng = np.random.default_rng(block)
    edges = np.sort(rng.integers(packet.t0_us - 50_000, packet.t1_us + 50_000, 60))
    edges = np.concatenate((edges[:30], [edges[30]] * 3, edges[30:]))  # empty windows too
    with DsecH5Slicer(path, block=block) as slicer:
        assert (slicer.t0_us, slicer.t1_us, slicer.width, slicer.height) == (
            whole.t0_us, whole.t1_us, 64, 48)
        prev = slicer.t0_us
        for t in edges.tolist():
            a, b = slice_by_time(whole, prev, t), slicer.slice(prev, t)
            assert (a.t0_us, a.t1_us) == (b.t0_us, b.t1_us)
            np.testing.assert_array_equal(a.events, b.events)
            prev = max(prev, t)
        with pytest.raises(ValueError, match="goes back"):
            slicer.slice(packet.t0_us, packet.t0_us + 1)


def test_dsec_slicer_checks_blocks_and_needs_a_sensor_size(tmp_path: Path) -> None:
    import h5py

    path = tmp_path / "ev.h5"
    write_dsec_h5(path, random_packet(9, 100, 16, 16))
    with h5py.File(path, "a") as f:
        f["events/t"][70] = int(f["events/t"][69]) - 1
    with DsecH5Slicer(path, block=32) as slicer:
        slicer.slice(slicer.t0_us, int(slicer.t0_us) + 1)
        with pytest.raises(FileFormatError, match="backwards") as err:
            slicer.slice(slicer.t0_us, slicer.t1_us)
    assert (err.value.offset, err.value.unit) == (70, "event")
    with h5py.File(path, "a") as f:
        for g in (f, f["events"]):
            del g.attrs["width"], g.attrs["height"]
    with pytest.raises(ValueError, match="no sensor size"):
        DsecH5Slicer(path)


def test_npz_unsorted_is_sorted_stably_and_bad_values_raise(tmp_path: Path) -> None:
    path = tmp_path / "ev.npz"
    np.savez(path, t=np.array([5, 1, 5, 0]), x=np.array([1, 2, 3, 4]), y=np.zeros(4, int),
             p=np.array([1, 0, 0, 1]))
    back = read_events(path)
    assert back.events["t"].tolist() == [0, 1, 5, 5]
    assert back.events["x"].tolist() == [4, 2, 1, 3]
    np.savez(path, t=np.arange(3), x=np.array([1, -2, 3]), y=np.zeros(3, int), p=np.ones(3, int))
    with pytest.raises(FileFormatError, match="outside") as err:
        read_events(path)
    assert (err.value.offset, err.value.unit) == (1, "event")
    np.savez(path, t=np.arange(3), x=np.ones(3, int), y=np.ones(3, int), p=np.array([0, 2, 1]))
    with pytest.raises(FileFormatError, match="polarity"):
        read_events(path)


# --- Prophesee synthetic streams ---------------------------------------------------------------

def evt2_words(events: list[tuple[int, int, int, int]]) -> bytes:
    words, high = [], -1
    for t, x, y, p in events:
        if t >> 6 != high:
            high = t >> 6
            words.append((0x8 << 28) | (high & 0x0FFFFFFF))
        words.append((p << 28) | ((t & 0x3F) << 22) | (x << 11) | y)
    return struct.pack(f"<{len(words)}I", *words)


def test_evt2_synthetic_and_sensor_check(tmp_path: Path) -> None:
    events = [(100, 3, 4, 1), (130, 5, 6, 0), (64 * 1000 + 1, 9, 2, 1)]
    path = tmp_path / "a.raw"
    header = b"% evt 2.0\n% geometry 10x8\n% end\n"
    path.write_bytes(header + evt2_words(events))
    back = read_events(path)
    assert back.events[["t", "x", "y"]].tolist() == [(t, x, y) for t, x, y, _ in events]
    assert back.events["p"].tolist() == [1, -1, 1]
    assert (back.width, back.height) == (10, 8)
    path.write_bytes(header + evt2_words([*events, (70_000, 12, 1, 1)]))
    with pytest.raises(FileFormatError, match="outside") as err:
        read_events(path)
    assert err.value.offset == len(header) + 4 * 7  # TH, e, TH, e, TH, e, TH, e


def test_evt2_time_high_backwards_is_error(tmp_path: Path) -> None:
    path = tmp_path / "b.raw"
    body = evt2_words([(10_000, 1, 1, 1)]) + evt2_words([(640, 1, 1, 1)])
    path.write_bytes(b"% evt 2.0\n" + body)
    with pytest.raises(FileFormatError, match="backwards") as err:
        read_events(path)
    assert err.value.offset == len(b"% evt 2.0\n") + 8


def evt3_words(*groups: list[int]) -> bytes:
    words = [w for g in groups for w in g]
    return struct.pack(f"<{len(words)}H", *words)


def test_evt3_vectors_and_time_high_wrap(tmp_path: Path) -> None:
    body = evt3_words(
        [0x8000 | 0xFFF, 0x6000 | 5, 0x0000 | 7],          # time high 4095, low 5, y 7
        [0x3000 | (1 << 11) | 100, 0x4000 | 0b1000_0000_0101, 0x5000 | 0b1],  # base 100, ON
        [0x2000 | 50],                                     # single OFF event x 50
        [0x8000 | 0, 0x6000 | 9, 0x0000 | 3, 0x2000 | (1 << 11) | 60],  # wrap to 2^24 + 9
        [0xA000, 0xE000, 0x7000, 0xF000],                  # skipped words
    )
    path = tmp_path / "c.raw"
    path.write_bytes(b"% format EVT3;height=240;width=320\n% end\n" + body)
    back = read_events(path)
    t0 = (4095 << 12) | 5
    assert back.events.tolist() == [
        (t0, 100, 7, 1), (t0, 102, 7, 1), (t0, 111, 7, 1), (t0, 112, 7, 1),
        (t0, 50, 7, -1), ((1 << 24) | 9, 60, 3, 1)]
    assert (back.width, back.height) == (320, 240)


# --- real files ---------------------------------------------------------------------------------

@pytest.mark.realdata
def test_real_evt3_equals_reference() -> None:
    ref = np.load(real_file("evt3_sample.npy"))
    packet = read_events(real_file("evt3_sample.raw"))
    assert len(packet) == ref.size == 219_596
    for key in "txy":
        np.testing.assert_array_equal(packet.events[key].astype(np.int64), ref[key])
    np.testing.assert_array_equal(packet.events["p"], np.where(ref["p"] > 0, 1, -1))
    assert (packet.width, packet.height) == (1280, 720)


@pytest.mark.realdata
def test_real_evt3_openeb_time_rule_is_sorted() -> None:
    packet = read_evt3(real_file("evt3_sample.raw"), low_rollover=False)
    assert len(packet) == 219_596
    assert packet.duration_us < 12_300  # three TIME_HIGH periods


@pytest.mark.realdata
def test_real_evt2_is_plausible() -> None:
    packet = read_events(real_file("evt2_sample.raw"))
    assert len(packet) == 539_481
    assert 49_000 <= packet.duration_us <= 51_000
    assert (packet.width, packet.height) == (640, 480)
    assert 0.2 < float(np.mean(packet.events["p"] > 0)) < 0.9
    assert packet.events["x"].max() > 500 and packet.events["y"].max() > 400


@pytest.mark.realdata
def test_real_aedat4_count_and_dv_processing() -> None:
    path = real_file("dvxplorer_sample.aedat4")
    packet = read_events(path)
    assert len(packet) == 111_954
    assert (packet.width, packet.height) == (320, 240)
    assert 580_000 < packet.duration_us < 600_000
    dv = pytest.importorskip("dv_processing")
    recording = dv.io.MonoCameraRecording(str(path))
    batches = []
    while (batch := recording.getNextEventBatch()) is not None:
        batches.append(batch.numpy())
    ref = np.concatenate(batches)
    np.testing.assert_array_equal(packet.events["t"], ref["timestamp"])
    np.testing.assert_array_equal(packet.events["x"], ref["x"])
    np.testing.assert_array_equal(packet.events["y"], ref["y"])
    np.testing.assert_array_equal(packet.events["p"], np.where(ref["polarity"] > 0, 1, -1))


# --- truncation ---------------------------------------------------------------------------------

def cut_copy(src: Path | bytes, dst: Path, n: int) -> Path:
    data = src if isinstance(src, bytes) else src.read_bytes()
    dst.write_bytes(data[:n])
    return dst


def is_prefix(part: EventPacket, full: EventPacket) -> bool:
    return len(part) < len(full) and bool(np.all(part.events == full.events[:len(part)]))


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["evt2_sample.raw", "evt3_sample.raw"])
def test_truncated_prophesee(tmp_path: Path, name: str) -> None:
    src = real_file(name)
    full = read_events(src)
    size = src.stat().st_size
    word = 4 if name.startswith("evt2") else 2
    header = 164 if word == 4 else 166
    for near in (header + 1, size // 3, size // 2 + 1, size - 1):
        cut = near + 1 if (near - header) % word == 0 else near
        with pytest.raises(FileFormatError, match="truncated final") as err:
            read_events(cut_copy(src, tmp_path / name, cut))
        assert err.value.offset == header + (cut - header) // word * word
    for cut in (header + word * 1000, size - 2 * word):  # cuts on a word boundary: a prefix
        assert is_prefix(read_events(cut_copy(src, tmp_path / name, cut)), full)


def aedat4_unclosed(data: bytes) -> bytes:
    """The same recording as if the recorder had died: no data table, its position -1."""
    size = struct.unpack_from("<i", data, 14)[0]
    buf = data[18:18 + size]
    pos = 18 + _field(buf, _root(buf, b"IOHE"), 1)
    table = struct.unpack_from("<q", data, pos)[0]
    return data[:pos] + struct.pack("<q", -1) + data[pos + 8:table]


def aedat4_packet_ends(data: bytes) -> list[int]:
    pos, ends = 18 + struct.unpack_from("<i", data, 14)[0], []
    while pos + 8 <= len(data):
        size = struct.unpack_from("<i", data, pos + 4)[0]
        if pos + 8 + size > len(data):
            break
        pos += 8 + size
        ends.append(pos)
    return ends


@pytest.mark.realdata
def test_truncated_aedat4(tmp_path: Path) -> None:
    src = real_file("dvxplorer_sample.aedat4")
    data = src.read_bytes()
    dst = tmp_path / "cut.aedat4"
    for cut in (20, 3000, len(data) // 2, len(data) - 100, len(data) - 4010):
        with pytest.raises(FileFormatError) as err:
            read_events(cut_copy(data, dst, cut))
        assert err.value.offset is not None and err.value.offset <= cut
    unclosed = aedat4_unclosed(data)
    full = read_events(cut_copy(unclosed, dst, len(unclosed)))
    assert len(full) == 111_954
    ends = aedat4_packet_ends(unclosed)
    assert is_prefix(read_events(cut_copy(unclosed, dst, ends[40])), full)
    with pytest.raises(FileFormatError, match="runs past") as err:
        read_events(cut_copy(unclosed, dst, ends[40] + 50))
    assert err.value.offset == ends[40]


def test_truncated_dsec_and_npz(tmp_path: Path) -> None:
    packet = random_packet(9, 5_000)
    for ext in ("h5", "npz"):
        path = tmp_path / f"full.{ext}"
        WRITERS[ext](path, packet)
        data = path.read_bytes()
        for cut in (5, 200, len(data) // 2, len(data) - 1):
            with pytest.raises(FileFormatError) as err:
                read_events(cut_copy(data, tmp_path / f"cut.{ext}", cut))
            if ext == "h5":
                assert err.value.offset == cut


def test_truncated_rpg(tmp_path: Path) -> None:
    packet = random_packet(10, 200)
    path = tmp_path / "events.txt"
    write_rpg_txt(path, packet)
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    at_line_end = sum(len(line) for line in lines[:101])
    part = read_events(cut_copy(data, tmp_path / "a.txt", at_line_end))
    assert is_prefix(part, read_events(path)) and len(part) == 100
    no_newline = read_events(cut_copy(data, tmp_path / "b.txt", at_line_end - 1))
    assert len(no_newline) == 100
    for back in (3, 6, 12):  # cut inside line 102 (the header is line 1)
        with pytest.raises(FileFormatError, match="fields") as err:
            read_events(cut_copy(data, tmp_path / "c.txt", at_line_end + len(lines[101]) - back))
        assert (err.value.offset, err.value.unit) == (102, "line")


def test_rpg_bad_values_report_line(tmp_path: Path) -> None:
    path = tmp_path / "events.txt"
    path.write_text("4 3\n0.000001 1 2 1\n\n0.5 3 2 0\n0.6 1.5 2 0\n")
    with pytest.raises(FileFormatError, match="pixel") as err:
        read_events(path)
    assert (err.value.offset, err.value.unit) == (5, "line")
    path.write_text("4 3\n0.1 1 2 1\n0.2 4 2 1\n")
    with pytest.raises(FileFormatError, match="outside") as err:
        read_events(path)
    assert err.value.offset == 3
    path.write_text("0.1 1 2 1\n0.2 x 2 1\n")
    with pytest.raises(FileFormatError, match="unparsable") as err:
        read_events(path)
    assert err.value.offset == 2


# --- garbage, wrong magic, empty -----------------------------------------------------------------

@pytest.mark.parametrize("ext", ["h5", "npz", "txt", "aedat4", "raw", "bin"])
def test_empty_file(tmp_path: Path, ext: str) -> None:
    path = tmp_path / f"empty.{ext}"
    path.write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty") as err:
        read_events(path)
    assert err.value.offset == 0 and err.value.path == path


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("prefix", [b"", b"% evt 2.0\n", b"% evt 3.0\n", b"#!AER-DAT4.0\r\n"])
def test_random_garbage(tmp_path: Path, seed: int, prefix: bytes) -> None:
    garbage = np.random.default_rng(seed).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    ext = {b"": "h5", b"#": "aedat4"}.get(prefix[:1], "raw")
    for suffix in {ext, "npz", "txt"} if not prefix else {ext}:
        path = tmp_path / f"junk.{suffix}"
        path.write_bytes(prefix + garbage)
        with pytest.raises(FileFormatError):
            read_events(path)


def test_wrong_magic_and_unsupported(tmp_path: Path) -> None:
    cases = {
        "a.aedat4": (b"#!AER-DAT3.1\r\n" + b"\0" * 64, "magic"),
        "b.h5": (b"\x89HDX\r\n\x1a\n" + b"\0" * 64, "signature"),
        "c.raw": (b"% evt 4.0\n\0\0\0\0", "unsupported"),
        "d.raw": (b"\0\0\0\0", "unsupported"),
        "e.dat": (b"hello", "unknown event file format"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(FileFormatError, match=message) as err:
            read_events(path)
        assert err.value.offset == 0, name
    path = tmp_path / "evt2-as-3.raw"
    path.write_bytes(b"% evt 2.0\n" + evt2_words([(1, 1, 1, 1)]))
    with pytest.raises(FileFormatError, match=r"not EVT 3\.0"):
        read_events(path, fmt="evt3")


@pytest.mark.realdata
def test_aedat4_zstd_without_zstandard_is_clear_error(tmp_path: Path) -> None:
    data = real_file("dvxplorer_sample.aedat4").read_bytes()
    size = struct.unpack_from("<i", data, 14)[0]
    buf = data[18:18 + size]
    pos = 18 + _field(buf, _root(buf, b"IOHE"), 0)
    path = tmp_path / "zstd.aedat4"
    path.write_bytes(data[:pos] + struct.pack("<i", 3) + data[pos + 4:])
    with pytest.raises(FileFormatError, match="zstd") as err:
        read_events(path)
    assert err.value.offset is not None


def test_dispatch(tmp_path: Path) -> None:
    assert set(EVENT_FORMATS) == {"dsec_h5", "npz", "rpg_txt", "aedat4", "evt2", "evt3"}
    packet = random_packet(11, 100)
    write_npz(tmp_path / "x.npz", packet)
    shutil.copyfile(tmp_path / "x.npz", tmp_path / "x.bin")
    assert detect_format(tmp_path / "x.bin") == "npz"
    assert_same(read_events(tmp_path / "x.bin"), packet)
    assert_same(read_events(tmp_path / "x.bin", fmt="npz"), packet)
    with pytest.raises(ValueError, match="unknown event format"):
        read_events(tmp_path / "x.npz", fmt="mp4")
