"""publish (to disk): the flight recorder in its own thread behind a bounded queue."""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from flightsvc.drivers import CameraModel
from flightsvc.errors import ConfigError
from flightsvc.recording import RecordedCommand
from mav_bridge.messages import MavMessage
from perception.types import BoxPx, Observation, TrackResult

__all__ = ["FrameItem", "MavItem", "RecorderThread", "open_recorder"]

log = logging.getLogger("flightsvc.service")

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
    drops the newest item and counts it; :meth:`close` drains what is queued."""

    def __init__(self, directory: Path, model: CameraModel, event_sensor: tuple[int, int] | None,
                 info: Mapping[str, object], *, queue_size: int = 2000,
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
            try:
                self._write(item)
            except (OSError, ValueError):
                self.dropped += 1
                log.exception("recording failed for one %s", type(item).__name__.strip("_"))

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=30.0)
        self._rec.close()


def open_recorder(directory: Path, model: CameraModel, event_sensor: tuple[int, int] | None,
                  info: Mapping[str, object],
                  on_frame_written: Callable[[float], None] | None = None) -> RecorderThread:
    """A recorder on ``directory``; one that holds a recording, or is not writable, is a
    ``ConfigError`` on ``record.dir``."""
    try:
        return RecorderThread(directory, model, event_sensor, info, on_frame_written=on_frame_written)
    except OSError as exc:
        raise ConfigError("record.dir", f"cannot record to {directory}: {exc}") from None
