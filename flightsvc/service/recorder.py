"""publish (to disk): the flight recorder in its own thread behind a bounded queue."""

from __future__ import annotations

import errno
import logging
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from flightsvc.drivers import CameraModel
from flightsvc.errors import ConfigError
from flightsvc.recording import RecordedCommand, repair_recording
from mav_bridge.messages import MavMessage
from perception.types import BoxPx, Observation, TrackResult

__all__ = ["FrameItem", "MavItem", "RecorderThread", "open_recorder"]

log = logging.getLogger("flightsvc.service")

DEFAULT_MIN_FREE_BYTES = 64 * 2**20
"""Free space the recorder leaves on its file system: below it the recording stops cleanly (an
HDF5 event file whose flush hits a full disk does not open afterwards)."""

RECORDER_NICENESS = 10
"""How much lower than the service the recorder thread runs (Linux thread niceness). Recording is
not latency-bound (a queue of 2000 items absorbs bursts), but its PNG encoding takes ~40 % of a
core at 640x480 @ 30 fps; on a 2-core companion computer it preempted the tracker and set the
frame->status tail."""


def lower_thread_priority(niceness: int) -> bool:
    """Raise this thread's niceness by ``niceness`` (Linux: a thread is a task of its own; needs no
    privileges). ``False`` where the platform cannot do it; the thread then runs as it is."""
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
    except (AttributeError, OSError):
        return False
    return True


@dataclass(frozen=True, slots=True, eq=False)
class FrameItem:
    """One processed frame for the recorder: observation, the source's annotation of it (a
    dataset's or a simulated scene's target box), tracker output, the command that took effect on
    it, and the target's geolocation (lat, lon, alt) from the state at ``state_us``."""

    obs: Observation
    annotation: BoxPx | None
    result: TrackResult | None
    command: RecordedCommand | None
    state_us: int
    geo: tuple[float, float, float] | None


@dataclass(frozen=True, slots=True)
class MavItem:
    t_us: int
    data: bytes


class RecorderThread:
    """Runs the :class:`~flightsvc.recording.Recorder` in its own thread behind a bounded queue,
    so PNG encoding and file flushes never delay heartbeats or ACKs. A full queue (disk too slow)
    drops the newest item and counts it (:attr:`dropped`); :meth:`close` drains what is queued.

    Below ``min_free_bytes`` free on the recording's file system (checked before each frame)
    the recording stops cleanly, everything flushed, before the disk is full; a write that fails
    with an ``OSError`` all the same (disk full, permission taken away, the medium gone) stops it
    too: :attr:`error` says why (logged once), the files are closed as far as the
    disk allows and the recording is made consistent (:func:`~flightsvc.recording.repair_recording`),
    so what was written opens as a sequence; later items are counted in :attr:`not_recorded` and
    the service flies on. An item the recorder cannot take (``ValueError``) is dropped alone."""

    def __init__(self, directory: Path, model: CameraModel, event_sensor: tuple[int, int] | None,
                 info: Mapping[str, object], *, queue_size: int = 2000,
                 min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
                 on_frame_written: Callable[[float], None] | None = None) -> None:
        """``on_frame_written(ms)``: called in the recorder thread with each frame's write time."""
        from flightsvc.recording import Recorder

        k = model.intrinsics
        self._rec = Recorder(directory, width=k.width, height=k.height, modality=model.modality,
                             fps=model.fps, event_sensor=event_sensor,
                             camera=k, info=info)
        self._rec.open()
        self._q: queue.Queue[FrameItem | MavItem | None] = queue.Queue(queue_size)
        self.dropped = 0
        self.not_recorded = 0
        """Items that arrived after the recording stopped."""
        self.error: str | None = None
        """Why the recording stopped early (``None`` while it records)."""
        self._directory = directory
        self._min_free = min_free_bytes
        self._on_frame_written = on_frame_written
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _put(self, item: FrameItem | MavItem) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    @property
    def depth(self) -> int:
        """Items waiting to be written."""
        return self._q.qsize()

    def frame(self, item: FrameItem) -> None:
        self._put(item)

    def mavlink(self, t_us: int, msg: MavMessage) -> None:
        buf = msg.get_msgbuf()
        if buf:
            self._put(MavItem(t_us, bytes(buf)))

    def mavlink_bytes(self, t_us: int, data: bytes) -> None:
        self._put(MavItem(t_us, data))

    def _write(self, item: FrameItem | MavItem) -> None:
        rec = self._rec
        if isinstance(item, MavItem):
            rec.write_mavlink(item.t_us, item.data)
            return
        obs = item.obs
        assert obs.frame is not None
        t0 = time.perf_counter()
        if obs.events is not None and rec.event_sensor is not None:
            rec.write_events(obs.events)
        if item.command is not None:
            rec.write_command(item.command)
        rec.write_frame(obs.frame, truth=item.annotation)
        rec.write_track(item.result, t_us=obs.t_us)
        rec.write_geo(obs.t_us, item.state_us, item.geo)
        if self._on_frame_written is not None:
            self._on_frame_written((time.perf_counter() - t0) * 1e3)

    def _run(self) -> None:
        lower_thread_priority(RECORDER_NICENESS)
        while (item := self._q.get()) is not None:
            if self.error is not None:
                self.not_recorded += 1
                continue
            try:
                self._check_space(item)
                self._write(item)
            except OSError as exc:
                self.not_recorded += 1
                self._stop(exc)
            except ValueError:
                self.dropped += 1
                log.exception("recording failed for one %s", type(item).__name__.strip("_"))

    def _check_space(self, item: FrameItem | MavItem) -> None:
        """Before each frame (a ``statvfs``, microseconds): stop (``OSError``) when the disk is
        nearly full."""
        if self._min_free <= 0 or not isinstance(item, FrameItem):
            return
        free = shutil.disk_usage(self._directory).free
        if free < self._min_free:
            raise OSError(errno.ENOSPC, f"disk almost full: {free / 2**20:.1f} MiB free, "
                                        f"below the {self._min_free / 2**20:.1f} MiB kept in reserve")

    def _stop(self, exc: OSError) -> None:
        """Stop recording after ``exc``: close what the disk allows, make the files consistent."""
        where = f" ({exc.filename})" if exc.filename else ""
        self.error = f"{exc.strerror or exc}{where}"
        frames = -1
        try:
            self._rec.close()
        except OSError as close_exc:
            log.debug("closing the recording after the error: %s", close_exc)
        try:
            frames = repair_recording(self._directory)
        except OSError as repair_exc:
            log.error("the recording in %s could not be made consistent: %s",  # noqa: TRY400 - no traceback
                      self._directory, repair_exc)
        kept = f"the {frames} frames written so far stay" if frames >= 0 else "what was written stays"
        log.error("recording stopped: %s; %s readable in %s; the service goes on without recording",
                  self.error, kept, self._directory)

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=30.0)
        if self.error is not None:
            return
        try:
            self._rec.close()
        except OSError as exc:
            self._stop(exc)


def open_recorder(directory: Path, model: CameraModel, event_sensor: tuple[int, int] | None,
                  info: Mapping[str, object],
                  on_frame_written: Callable[[float], None] | None = None) -> RecorderThread:
    """A recorder on ``directory``; one that holds a recording, or is not writable, is a
    ``ConfigError`` on ``record.dir``."""
    try:
        return RecorderThread(directory, model, event_sensor, info, on_frame_written=on_frame_written)
    except OSError as exc:
        raise ConfigError("record.dir", f"cannot record to {directory}: {exc}") from None
