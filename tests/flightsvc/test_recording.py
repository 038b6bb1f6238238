"""Recorder: round trip, readability after kill -9, replay determinism with CSRT."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from flightsvc.drivers import encode_tlog_record, load_driver, observations, read_tlog
from flightsvc.drivers.replay import ReplaySource
from flightsvc.io.sequence import open_sequence
from flightsvc.lab.evaluation import run_tracker
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.recording import Recorder, read_tracks, repair_recording
from flightsvc.trackers import make_tracker
from perception.events import EventPacket, make_events
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState

HB = bytes([0xFE, 3, 0, 1, 1, 0]) + b"abc" + b"cc"  # a MAVLink 1 frame (bytes are not decoded)


def _frame(i: int) -> Frame:
    rng = np.random.default_rng(i)
    return Frame(1_000 + 50_000 * i, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), Modality.RGB)


def test_round_trip(tmp_path: Path) -> None:
    d = tmp_path / "rec"
    packets = []
    with Recorder(d, width=32, height=24, modality="rgb", fps=20.0, event_sensor=(32, 24),
                  events_flush_interval_ms=0.0) as rec:
        assert open_sequence(d).name == "rec"  # readable from the first moment
        for i in range(4):
            t0, t1 = 1_000 + 50_000 * (i - 1) if i else 0, 1_000 + 50_000 * i
            ev = make_events(np.linspace(t0, t1 - 1, 5).astype(np.int64), np.arange(5),
                             np.arange(5), np.array([1, -1, 1, -1, 1]))
            packet = EventPacket(ev, 32, 24, t0, t1)
            packets.append(packet)
            rec.write_events(packet)
            rec.write_frame(_frame(i), truth=BoxPx(1.5, 2.25, 10.0, 8.0))
            box = None if i == 2 else BoxPx(1.0 + i / 3, 2.0, 10.0, 8.0)
            rec.write_track(TrackResult(_frame(i).t_us, box, 0.1 * i, TrackState.TRACKING))
            rec.write_mavlink(_frame(i).t_us, HB)
    seq = open_sequence(d)
    assert len(seq) == 4 and seq.width == 32 and seq.modality is Modality.RGB
    for i, f in enumerate(seq.frames()):
        assert f.t_us == _frame(i).t_us and np.array_equal(f.image, _frame(i).image)
    events = seq.events()
    assert events is not None and len(events) == 20
    assert (events.t0_us, events.t1_us) == (0, packets[-1].t1_us)
    assert np.array_equal(events.events, np.concatenate([p.events for p in packets]))
    assert seq.groundtruth[3].tolist() == [1.5, 2.25, 10.0, 8.0]
    tracks = read_tracks(d)
    assert tracks.boxes[1].tolist() == [1.0 + 1 / 3, 2.0, 10.0, 8.0]  # exact
    assert np.isnan(tracks.boxes[2]).all() and tracks.states[0] is TrackState.TRACKING
    assert [r.t_us for r in read_tlog(d / "telemetry.tlog")] == [f.t_us for f in seq.frames()]
    assert seq.info["recording"]["complete"] is True
    assert seq.info["recording"]["mavlink_frames"] == 4
    with pytest.raises(FileExistsError):
        Recorder(d, width=32, height=24, modality="rgb", fps=20.0).open()


def test_ground_truth_is_written_as_it_comes_and_only_when_there_is_some(tmp_path: Path) -> None:
    truths = [None, None, BoxPx(1.0, 2.0, 3.0, 4.0), None, BoxPx(2.0, 2.0, 3.0, 4.0)]
    d = tmp_path / "sim"
    with Recorder(d, width=32, height=24, modality="rgb", fps=20.0) as rec:
        for i, truth in enumerate(truths):
            rec.write_frame(_frame(i), truth=truth)
            if i == 1:
                assert not (d / "groundtruth.txt").exists()  # nothing but NaN yet: no file
        # readable before the close (a crash now keeps every row): one row per frame so far
        lines = (d / "groundtruth.txt").read_text().splitlines()
        assert len(lines) == 5 and lines[0] == lines[1] == lines[3] == "nan,nan,nan,nan"
    gt = open_sequence(d).groundtruth
    assert np.isnan(gt[[0, 1, 3]]).all() and gt[4].tolist() == [2.0, 2.0, 3.0, 4.0]
    cam = tmp_path / "camera"
    with Recorder(cam, width=32, height=24, modality="rgb", fps=20.0) as rec:
        for i in range(3):
            rec.write_frame(_frame(i))
    assert not (cam / "groundtruth.txt").exists()


def test_bad_input_is_rejected(tmp_path: Path) -> None:
    with Recorder(tmp_path / "r", width=32, height=24, modality="gray", fps=20.0) as rec:
        with pytest.raises(ValueError, match="takes HxW frames"):
            rec.write_frame(_frame(0))
        rec.write_frame(Frame(5, np.zeros((24, 32), np.uint8), Modality.GRAY))
        with pytest.raises(ValueError, match="not after"):
            rec.write_frame(Frame(5, np.zeros((24, 32), np.uint8), Modality.GRAY))
        with pytest.raises(ValueError, match="no event sensor"):
            rec.write_events(EventPacket(make_events([1], [0], [0], [1]), 32, 24, 0, 2))


_WRITER = textwrap.dedent("""
    import sys, numpy as np
    from flightsvc.recording import Recorder
    from flightsvc.drivers import encode_tlog_record
    from perception.events import EventPacket, make_events
    from perception.types import Frame, Modality
    written = 0

    class Reporting(Recorder):
        def flush(self):
            super().flush()
            print("flushed", written, flush=True)  # events durable so far

    rec = Reporting(sys.argv[1], width=64, height=48, modality="gray", fps=100.0,
                    event_sensor=(64, 48), events_flush_interval_ms=5.0)
    rec.open()
    rng = np.random.default_rng(0)
    hb = bytes([0xFE, 3, 0, 1, 1, 0]) + b"abc" + b"cc"
    i = 0
    while True:  # until killed
        t0, t1 = 10_000 * i, 10_000 * (i + 1)
        n = 2000
        ev = make_events(np.sort(rng.integers(t0, t1, n)), rng.integers(0, 64, n),
                         rng.integers(0, 48, n), rng.choice([-1, 1], n))
        written += n
        rec.write_events(EventPacket(ev, 64, 48, t0, t1))
        rec.write_frame(Frame(t1, rng.integers(0, 255, (48, 64), dtype=np.uint8), Modality.GRAY))
        rec.write_mavlink(t1, hb)
        rec.write_track(None, t_us=t1)
        if i == 20:
            print("ready", flush=True)
        i += 1
""")


@pytest.mark.parametrize("attempt", range(3))
def test_kill_9_leaves_a_readable_recording(tmp_path: Path, attempt: int) -> None:
    d = tmp_path / "killed"
    with subprocess.Popen([sys.executable, "-c", _WRITER, str(d)], stdout=subprocess.PIPE,
                          text=True) as proc:
        try:
            assert proc.stdout is not None
            lines = []
            while (line := proc.stdout.readline().strip()) != "ready":
                assert line, "the writer ended before it was ready"
                lines.append(line)
            os.kill(proc.pid, signal.SIGKILL)  # mid-stream: it is writing the next frames
            lines += proc.stdout.read().split("\n")
        finally:
            proc.kill()
            proc.wait(timeout=10)
    flushed = [int(line.split()[1]) for line in lines if line.startswith("flushed")]
    assert proc.returncode == -signal.SIGKILL
    seq = open_sequence(d)
    assert len(seq) >= 21
    assert seq.info["recording"]["complete"] is False
    n_read = sum(1 for _ in seq.frames())
    assert n_read == len(seq)
    events = seq.events()
    # everything up to the last flush the writer reported before it died, nothing half-written
    assert events is not None and flushed and len(events) >= flushed[-1]
    assert len(events) % 2000 == 0
    assert np.all(np.diff(events.events["t"]) >= 0)
    assert len(list(read_tlog(d / "telemetry.tlog"))) >= 21
    assert repair_recording(d) == len(seq)


def test_repair_trims_a_frame_without_timestamp(tmp_path: Path) -> None:
    d = tmp_path / "r"
    with Recorder(d, width=32, height=24, modality="rgb", fps=20.0) as rec:
        for i in range(3):
            rec.write_frame(_frame(i))
    (d / "frames" / "000003.png").write_bytes((d / "frames" / "000002.png").read_bytes())
    (d / "frames" / ".000004.png.part").write_bytes(b"torn")
    assert repair_recording(d) == 3
    assert len(open_sequence(d)) == 3


def test_replay_reproduces_recorded_csrt_output(tmp_path: Path) -> None:
    """Track live on a synthetic flight while recording; CSRT on the replay gives the same boxes."""
    d = tmp_path / "flight"

    async def fly() -> None:
        src = SyntheticSource(width=160, height=120, fps=20.0, duration_s=0.6, realtime=False)
        tracker = make_tracker("csrt")
        with Recorder(d, width=160, height=120, modality=src.spec.modality, fps=20.0) as rec:
            async with src:
                first = True
                async for obs in observations(src):
                    assert obs.frame is not None
                    shot = src.shot(obs.t_us)
                    assert shot is not None
                    truth = shot.truth.box
                    rec.write_frame(obs.frame, truth=truth if first else None)
                    if first:
                        assert truth is not None
                        tracker.initialize(Observation(obs.t_us, obs.frame), truth)
                        result = TrackResult(obs.t_us, truth, 1.0, TrackState.TRACKING)
                        first = False
                    else:
                        result = await asyncio.to_thread(
                            tracker.update, Observation(obs.t_us, obs.frame))
                    rec.write_track(result)
                    rec.write_mavlink(obs.t_us, encode_tlog_record(0, HB)[8:])

    asyncio.run(asyncio.wait_for(fly(), timeout=30))
    recorded = read_tracks(d)
    assert len(recorded) == 12
    replayed = run_tracker(open_sequence(d), make_tracker("csrt"))
    assert np.array_equal(replayed.boxes, recorded.boxes, equal_nan=True)
    assert not np.isnan(recorded.boxes).all(axis=1)[1:].all()

    async def through_driver() -> list[Frame]:
        async with load_driver("replay", path=d) as rsrc:
            assert isinstance(rsrc, ReplaySource)
            return [f async for f in rsrc.frames()]

    frames = asyncio.run(asyncio.wait_for(through_driver(), timeout=20))
    assert [f.t_us for f in frames] == [int(t) for t in recorded.t_us]
