"""A recording that runs out of disk stops cleanly: what was written opens as a sequence, the
error is reported, the service-facing calls keep working (issue 18, "disk full")."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from service_fakes import FakeSource

from flightsvc.drivers import CameraModel
from flightsvc.io.sequence import open_sequence
from flightsvc.recording import DAMAGED_EVENTS, read_tracks
from flightsvc.service.publish import Vitals, health
from flightsvc.service.recorder import FrameItem, RecorderThread
from flightsvc.stats import ServiceStats
from mav_bridge import Codec
from perception.events import EVENT_DTYPE, EventPacket
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState

W, H = 160, 120
HEARTBEAT = bytes(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
                  .pack(mav.MAVLink(None, srcSystem=1, srcComponent=100)))


def _items(n: int, seed: int = 0) -> Iterator[FrameItem]:
    """Frames whose noisy part grows from nothing to all of it (PNG: ~0 to ~57 kB each; ~1.7 MB
    for 60), each with 500 events and a track."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        t = 1_000_000 + k * 33_333
        image = np.full((H, W, 3), 90, dtype=np.uint8)
        rows = H * (k + 1) // n
        image[:rows] = rng.integers(0, 256, (rows, W, 3), dtype=np.uint8)
        ev = np.zeros(500, dtype=EVENT_DTYPE)
        ev["t"] = np.linspace(t - 33_333, t - 1, 500).astype(np.int64)
        ev["x"], ev["y"], ev["p"] = rng.integers(0, W, 500), rng.integers(0, H, 500), 1
        obs = Observation(t, Frame(t, image, Modality.RGB), EventPacket(ev, W, H, t - 33_333, t))
        result = TrackResult(t, BoxPx(10, 10, 20, 20), 0.9, TrackState.TRACKING)
        yield FrameItem(obs, None, result, None, t, None)


def _record_until_full(directory: Path, n: int, min_free_bytes: int = 0, *,
                       events: bool = True) -> RecorderThread:
    rec = RecorderThread(directory, CameraModel.from_hfov(W, H, 60.0, 30.0, Modality.RGB),
                         (W, H) if events else None, {}, min_free_bytes=min_free_bytes)
    for item in _items(n):
        rec.frame(item)
        rec.mavlink_bytes(item.obs.t_us, HEARTBEAT)
    rec.close()
    return rec


def _check_stopped_cleanly(directory: Path, rec_error: str | None, not_recorded: int, sent: int,
                           reason: str) -> list[Observation]:
    assert rec_error is not None and reason in rec_error
    assert not_recorded > 0
    seq = open_sequence(directory)  # what was written is a sequence, as it is
    assert 0 < len(seq) < sent
    observations = list(seq.observations())
    assert all(o.frame is not None and o.frame.image.shape[:2] == (H, W) for o in observations)
    assert not list((directory / "frames").glob(".*.part"))
    assert read_tracks(directory).boxes.shape[0] >= len(seq) - 1  # the last frame's track may be cut
    return observations


def _can_mount_tmpfs() -> bool:
    return sys.platform.startswith("linux") and os.geteuid() == 0 and shutil.which("mount") is not None


@contextlib.contextmanager
def _tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


NEEDS_TMPFS = pytest.mark.skipif(not _can_mount_tmpfs(), reason="mounting a small tmpfs needs root on Linux")


def _health_error(rec: RecorderThread) -> object:
    """What the service's health message says about the recorder."""
    vitals = Vitals(source=FakeSource([], arrival_ns=None), codec=Codec(1, 100),  # type: ignore[arg-type]
                    frame_errors=0, last=None, perception_cpu_s=0.0, recorder=rec)
    return health(ServiceStats(), vitals, [], 0)["recorder_error"]


@NEEDS_TMPFS
def test_the_recorder_stops_cleanly_before_the_disk_is_full(tmp_path: Path) -> None:
    """With space kept in reserve everything is flushed: frames and events open; health says why
    the recording stopped; a frame after the stop is counted, not written."""
    with _tmpfs(tmp_path / f"disk-{uuid.uuid4().hex[:6]}", "3m") as disk:
        directory = disk / "flight"
        result, _ = _record_in_a_child(directory, tmp_path / "result.json", events=True,
                                       min_free_bytes=1_800_000)
        observations = _check_stopped_cleanly(directory, str(result["error"]), int(result["not_recorded"]),
                                              60, "disk almost full")
        assert result["health_error"] == result["error"]
        assert (directory / "events.h5").exists() and not (directory / DAMAGED_EVENTS).exists()
        assert all(o.events is not None for o in observations)
        assert sum(len(o.events.events) for o in observations if o.events is not None) > 0


@NEEDS_TMPFS
def test_a_full_disk_stops_the_recording_with_what_was_written_readable(tmp_path: Path) -> None:
    """No reserve: the writes hit ENOSPC. The event file's last flush is cut off, so it is moved
    aside; frames, tracks and telemetry open. In a child process: HDF5 cut off by a full disk
    leaves the library's state broken for the rest of the process (later HDF5 calls crashed)."""
    with _tmpfs(tmp_path / f"disk-{uuid.uuid4().hex[:6]}", "1m") as disk:
        directory = disk / "flight"
        result, stderr = _record_in_a_child(directory, tmp_path / "result.json", events=True)
        _check_stopped_cleanly(directory, str(result["error"]), int(result["not_recorded"]), 60,
                               "No space left on device")
        assert (directory / DAMAGED_EVENTS).exists()
        assert stderr.count("recording stopped") == 1  # logged, once


def _record_in_a_child(directory: Path, out: Path, *, events: bool, fsize_limit: int | None = None,
                       min_free_bytes: int = 0) -> tuple[dict[str, object], str]:
    """Run :func:`_record_until_full` in a child process (optionally under ``RLIMIT_FSIZE``);
    its result and its stderr."""
    script = textwrap.dedent(f"""
        import json, resource, sys
        sys.path[:0] = {[str(Path(__file__).parent), str(Path.cwd())]!r}
        from pathlib import Path
        from test_recorder_faults import _health_error, _items, _record_until_full
        limit = {fsize_limit!r}
        hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
        rec = _record_until_full(Path({str(directory)!r}), 60, {min_free_bytes!r}, events={events!r})
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (hard, hard))
        rec.frame(next(_items(1)))  # after the stop: neither raises nor records
        Path({str(out)!r}).write_text(json.dumps({{"error": rec.error, "not_recorded": rec.not_recorded,
                                                  "health_error": _health_error(rec)}}))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          check=False)
    assert out.exists(), done.stderr[-2000:]
    return json.loads(out.read_text()), done.stderr


def test_a_file_size_limit_stops_the_recording_the_same_way(tmp_path: Path) -> None:
    """Without root: the process's file-size limit (RLIMIT_FSIZE) makes writes fail with EFBIG the
    way a full disk makes them fail with ENOSPC (Python ignores SIGXFSZ). In a child process, so
    the limit does not reach the test run; frames only (HDF5 cut off by EFBIG crashed the child at
    exit: the event file's case is the tmpfs tests')."""
    directory = tmp_path / "flight"
    result, stderr = _record_in_a_child(directory, tmp_path / "result.json", events=False,
                                        fsize_limit=30_000)  # frames past ~half noise
    assert stderr.count("recording stopped") == 1  # logged, once
    _check_stopped_cleanly(directory, str(result["error"]), int(result["not_recorded"]), 60, "File too large")
    assert (directory / "telemetry.tlog").stat().st_size > 0
