"""``replay``: a recorded sequence or flight as a live source.

Any layout :func:`~flightsvc.io.sequence.open_sequence` reads (canonical, OTB, UAV123, Anti-UAV,
VisEvent; events from every supported event file). Frames carry their recorded timestamps; the
events of ``[t_{k-1}, t_k)`` are queued before frame ``k`` (frame 0: everything before ``t_0``),
the same windows as ``Sequence.observations()``. ``realtime=True`` paces on the loop's monotonic
clock (``speed`` times the recorded rate, latest-wins); ``realtime=False`` (default) goes as fast as the
consumer takes frames and loses none, so a replay is deterministic. ``start_monotonic_s`` puts the
first frame at that ``time.monotonic()`` instant instead of at the start (another process, e.g.
``flightsvc bench service``, then knows which recorded frame is due when).

Events are read a window at a time (:class:`~flightsvc.io.events.DsecH5Slicer`) from a DSEC
``events.h5`` that declares its sensor size, as recordings do, so memory does not grow with the
recording's length (a 640x480 flight has over a million events a second); other event files are
read whole. Frames are decoded and events read in a worker thread whose CPU time is counted
(:meth:`ReplaySource.cpu_seconds`: ``frames``, ``events``).

``telemetry.tlog`` beside the frames is replayed by :meth:`ReplaySource.telemetry` as
:class:`~flightsvc.drivers.tlog.TlogRecord` (t_us, raw MAVLink bytes): in real time paced on the
same clock as the frames when the recording says its tlog shares the frames' clock
(``meta.json`` ``info.recording.telemetry_clock == "frames"``, as :mod:`flightsvc.recording`
writes), else relative to its own first record; otherwise as fast as it is read.

The camera (:meth:`ReplaySource.camera_model`) is the sequence's ``meta.json`` ``camera`` when it
has one, else a pinhole of ``hfov_deg`` (default 60°); :meth:`ReplaySource.annotation` is the
sequence's ground-truth box of a frame.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Iterator, Mapping
from pathlib import Path
from typing import Protocol

import numpy as np

from flightsvc.drivers._common import QueuedSource
from flightsvc.drivers.base import (
    DEFAULT_HFOV_DEG,
    CameraModel,
    Driver,
    DriverOptionError,
    DriverUnavailableError,
    Role,
)
from flightsvc.drivers.tlog import TlogRecord, read_tlog
from flightsvc.errors import SequenceFormatError
from flightsvc.io.sequence import Sequence, open_sequence
from perception.events import EventPacket, slice_by_time
from perception.types import BoxPx, Frame

__all__ = ["DRIVER", "ReplaySource"]


class _EventWindows(Protocol):
    """Forward time windows of a sequence's events (:class:`~flightsvc.io.events.DsecH5Slicer`)."""

    @property
    def t0_us(self) -> int: ...

    def slice(self, t0_us: int, t1_us: int) -> EventPacket: ...

    def close(self) -> None: ...


class _WholeEvents:
    """An event file read whole, sliced like a :class:`DsecH5Slicer` (formats it does not read)."""

    def __init__(self, packet: EventPacket) -> None:
        self._packet = packet
        self.t0_us = packet.t0_us

    def slice(self, t0_us: int, t1_us: int) -> EventPacket:
        return slice_by_time(self._packet, t0_us, t1_us)

    def close(self) -> None:
        pass


class ReplaySource(QueuedSource):
    """Replays ``path`` (a sequence directory or an Anti-UAV video)."""

    driver_name = "replay"

    def __init__(self, *, path: str | Path, realtime: bool = False, speed: float = 1.0,
                 events: bool = True, timeout_s: float = 5.0,
                 event_capacity: int = 2_000_000, tlog_strict: bool = True,
                 hfov_deg: float | None = None, start_monotonic_s: float | None = None) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        if start_monotonic_s is not None and not math.isfinite(start_monotonic_s):
            raise ValueError(f"start_monotonic_s must be finite, got {start_monotonic_s}")
        if hfov_deg is not None and not 0 < hfov_deg < 180:
            raise DriverOptionError(self.driver_name, "hfov_deg", f"must be in (0, 180), got {hfov_deg}")
        try:
            self.sequence: Sequence = open_sequence(path)
        except SequenceFormatError as exc:
            raise DriverUnavailableError(self.driver_name, str(exc)) from None
        self._hfov_deg = hfov_deg
        self._index: dict[int, int] | None = None
        seq = self.sequence
        with_events = events and seq.has_events
        sensor = seq.event_sensor or (seq.width, seq.height)
        super().__init__(with_events=with_events, timeout_s=timeout_s,
                         event_capacity=event_capacity, sensor_size=sensor if with_events else None)
        self.realtime = realtime
        self.speed = float(speed)
        self._tlog_strict = tlog_strict
        self.start_monotonic_s = start_monotonic_s
        self._start_s: float | None = None
        self._cpu = {"frames": 0.0, "events": 0.0}

    def cpu_seconds(self) -> Mapping[str, float]:
        """Worker-thread CPU seconds spent decoding frames and reading events since the start."""
        return dict(self._cpu)

    def camera_model(self, first: Frame | None = None) -> CameraModel:  # noqa: ARG002 - protocol
        """The recorded camera (``meta.json``), or a pinhole of ``hfov_deg`` (``first`` unused)."""
        seq = self.sequence
        cam = seq.camera
        fps = seq.fps if math.isfinite(seq.fps) and seq.fps > 0 else 30.0
        if cam is not None and self._hfov_deg is None:
            return CameraModel(cam, fps, seq.modality)
        hfov = self._hfov_deg if self._hfov_deg is not None else DEFAULT_HFOV_DEG
        return CameraModel.from_hfov(seq.width, seq.height, hfov, fps, seq.modality)

    def annotation(self, t_us: int) -> BoxPx | None:
        """The ground-truth box of the frame at ``t_us`` (``None``: an unknown time, or none)."""
        if self._index is None:
            self._index = {int(t): k for k, t in enumerate(self.sequence.timestamps_us)}
        k = self._index.get(t_us)
        gt = self.sequence.groundtruth
        if k is None or k >= len(gt):
            return None
        row = gt[k]
        if not np.isfinite(row).all():
            return None
        return BoxPx(*(float(v) for v in row))

    @property
    def tlog_path(self) -> Path | None:
        root = self.sequence.path if self.sequence.path.is_dir() else self.sequence.path.parent
        p = root / "telemetry.tlog"
        return p if p.is_file() else None

    def _due_s(self, t_us: int, origin_us: int) -> float:
        assert self._start_s is not None
        return self._start_s + (t_us - origin_us) * 1e-6 / self.speed

    async def _sleep_until(self, due_s: float) -> None:
        delay = due_s - asyncio.get_running_loop().time()
        if delay > 0:
            await asyncio.sleep(delay)

    def _start_time(self) -> float:
        """The loop time the first frame is due at (``start_monotonic_s``: the loop's clock is
        ``time.monotonic()``)."""
        start = asyncio.get_running_loop().time()
        if self.start_monotonic_s is not None:
            start += self.start_monotonic_s - time.monotonic()
        return start

    def _open_events(self) -> _EventWindows:
        """Worker thread: the sequence's events as forward windows."""
        from flightsvc.io.events import DsecH5Slicer, detect_format

        path = self.sequence.events_file
        assert path is not None
        cpu0 = time.thread_time()
        try:
            if detect_format(path) == "dsec_h5":
                try:
                    return DsecH5Slicer(path)
                except ValueError:  # no declared sensor size: read whole
                    pass
            packet = self.sequence.events()
            assert packet is not None
            return _WholeEvents(packet)
        finally:
            self._cpu["events"] += time.thread_time() - cpu0

    def _read(self, frames: Iterator[Frame], events: _EventWindows | None,
              prev: int) -> tuple[Frame | None, EventPacket | None]:
        """Worker thread: the next frame and the events of ``[prev, its time)``, timed."""
        cpu0 = time.thread_time()
        frame = next(frames, None)
        cpu1 = time.thread_time()
        self._cpu["frames"] += cpu1 - cpu0
        if frame is None or events is None:
            return frame, None
        packet = events.slice(prev, frame.t_us)
        self._cpu["events"] += time.thread_time() - cpu1
        return frame, packet

    async def _produce(self) -> None:
        seq = self.sequence
        ts = seq.timestamps_us
        self._start_s = self._start_time()
        events: _EventWindows | None = None
        if self._event_queue is not None:
            events = await asyncio.to_thread(self._open_events)
        try:
            frames: Iterator[Frame] = seq.frames()
            slot = self._slot()
            prev = events.t0_us if events is not None else 0
            for k in range(len(seq)):
                frame, packet = await asyncio.to_thread(self._read, frames, events, prev)
                if frame is None:
                    break
                if self.realtime:
                    await self._sleep_until(self._due_s(int(ts[k]), int(ts[0])))
                if packet is not None and self._event_queue is not None:
                    self._event_queue.put_nowait(packet)
                    prev = max(prev, frame.t_us)
                await slot.put(frame, wait=not self.realtime)
        finally:
            if events is not None:
                events.close()

    async def telemetry(self) -> AsyncIterator[TlogRecord]:
        """The recording's tlog records (empty when there is none); see the module docstring."""
        path = self.tlog_path
        if path is None:
            return
        records = await asyncio.to_thread(lambda: list(read_tlog(path, strict=self._tlog_strict)))
        if not records:
            return
        recording = self.sequence.info.get("recording")
        shared = isinstance(recording, dict) and recording.get("telemetry_clock") == "frames"
        origin = int(self.sequence.timestamps_us[0]) if shared else records[0].t_us
        if self._start_s is None:
            self._start_s = self._start_time()
        for rec in records:
            if self.realtime:
                await self._sleep_until(self._due_s(rec.t_us, origin))
            yield rec


DRIVER = Driver(
    name="replay", factory=ReplaySource, roles=frozenset({Role.FRAMES, Role.EVENTS}),
    summary="replay a recorded sequence/flight (canonical and public layouts, events, tlog)",
    options={
        "path": "sequence directory or video file",
        "realtime": "pace at the recorded rate (true) or as fast as the consumer (false)",
        "speed": "real-time speed factor", "events": "replay the event file if there is one",
        "timeout_s": "longest wait for a frame", "event_capacity": "event queue bound, in events",
        "tlog_strict": "a truncated telemetry.tlog is an error (true) or ends the stream (false)",
        "hfov_deg": "horizontal field of view when meta.json has no camera (default 60)",
        "start_monotonic_s": "realtime: time.monotonic() at which the first frame is due (align "
                             "the replay's clock with another process); default: the start",
    },
)
