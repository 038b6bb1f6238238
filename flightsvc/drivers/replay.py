"""``replay``: a recorded sequence or flight as a live source.

Any layout :func:`~flightsvc.io.sequence.open_sequence` reads (canonical, OTB, UAV123, Anti-UAV,
VisEvent; events from every supported event file). Frames carry their recorded timestamps; the
events of ``[t_{k-1}, t_k)`` are queued before frame ``k`` (frame 0: everything before ``t_0``),
the same windows as ``Sequence.observations()``. ``realtime=True`` paces on the loop's monotonic
clock (``speed`` times the recorded rate, latest-wins); ``realtime=False`` (default) goes as fast as the
consumer takes frames and loses none, so a replay is deterministic.

``telemetry.tlog`` beside the frames is replayed by :meth:`ReplaySource.telemetry` as
:class:`~flightsvc.drivers.tlog.TlogRecord` (t_us, raw MAVLink bytes): in real time paced on the
same clock as the frames when the recording says its tlog shares the frames' clock
(``meta.json`` ``info.recording.telemetry_clock == "frames"``, as :mod:`flightsvc.recording`
writes), else relative to its own first record; otherwise as fast as it is read.

The camera (:meth:`ReplaySource.camera_model`) is the sequence's ``meta.json`` ``camera`` when it
has one, else a pinhole of ``hfov_deg`` (default 60°); :meth:`ReplaySource.truth` is the
sequence's ground-truth box of a frame.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import numpy as np

from flightsvc.drivers._common import QueuedSource
from flightsvc.drivers.base import (
    DEFAULT_HFOV_DEG,
    CameraModel,
    Driver,
    DriverOptionError,
    DriverUnavailableError,
    FrameTruth,
    Role,
)
from flightsvc.drivers.tlog import TlogRecord, read_tlog
from flightsvc.errors import SequenceFormatError
from flightsvc.io.sequence import Sequence, open_sequence
from mav_bridge.geo import CameraIntrinsicsPx
from perception.events import EventPacket, slice_by_time
from perception.types import BoxPx, Frame

__all__ = ["DRIVER", "ReplaySource"]


class ReplaySource(QueuedSource):
    """Replays ``path`` (a sequence directory or an Anti-UAV video)."""

    driver_name = "replay"

    def __init__(self, *, path: str | Path, realtime: bool = False, speed: float = 1.0,
                 events: bool = True, timeout_s: float = 5.0,
                 event_capacity: int = 2_000_000, tlog_strict: bool = True,
                 hfov_deg: float | None = None) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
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
        self._start_s: float | None = None

    def camera_model(self, first: Frame | None = None) -> CameraModel:  # noqa: ARG002 - protocol
        """The recorded camera (``meta.json``), or a pinhole of ``hfov_deg`` (``first`` unused)."""
        seq = self.sequence
        cam = seq.camera
        fps = seq.fps if math.isfinite(seq.fps) and seq.fps > 0 else 30.0
        if cam is not None and self._hfov_deg is None:
            return CameraModel(CameraIntrinsicsPx(cam.fx, cam.fy, cam.cx, cam.cy, seq.width,
                                                  seq.height), fps, seq.modality)
        hfov = self._hfov_deg if self._hfov_deg is not None else DEFAULT_HFOV_DEG
        return CameraModel.from_hfov(seq.width, seq.height, hfov, fps, seq.modality)

    def truth(self, t_us: int) -> FrameTruth | None:
        """The ground-truth box of the frame at ``t_us`` (``None`` for an unknown time)."""
        if self._index is None:
            self._index = {int(t): k for k, t in enumerate(self.sequence.timestamps_us)}
        k = self._index.get(t_us)
        gt = self.sequence.groundtruth
        if k is None or k >= len(gt):
            return None
        row = gt[k]
        if not np.isfinite(row).all():
            return FrameTruth(None)
        box = BoxPx(*(float(v) for v in row))
        return FrameTruth(box, (box.x + (box.w - 1) / 2.0, box.y + (box.h - 1) / 2.0))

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

    async def _produce(self) -> None:
        seq = self.sequence
        ts = seq.timestamps_us
        self._start_s = asyncio.get_running_loop().time()
        packet: EventPacket | None = None
        if self._event_queue is not None:
            packet = await asyncio.to_thread(seq.events)
        frames: Iterator[Frame] = seq.frames()
        slot = self._slot()
        prev = packet.t0_us if packet is not None else 0
        sentinel = None
        for k in range(len(seq)):
            frame = await asyncio.to_thread(next, frames, sentinel)
            if frame is None:
                break
            if self.realtime:
                await self._sleep_until(self._due_s(int(ts[k]), int(ts[0])))
            if packet is not None and self._event_queue is not None:
                self._event_queue.put_nowait(slice_by_time(packet, prev, frame.t_us))
                prev = max(prev, frame.t_us)
            await slot.put(frame, wait=not self.realtime)

    async def telemetry(self) -> AsyncIterator[TlogRecord]:
        """The recording's tlog records (empty when there is none); see the module docstring."""
        path = self.tlog_path
        if path is None:
            return
        records = await asyncio.to_thread(lambda: list(read_tlog(path, strict=self._tlog_strict)))
        if not records:
            return
        shared = self.sequence.info.get("recording", {}).get("telemetry_clock") == "frames"
        origin = int(self.sequence.timestamps_us[0]) if shared else records[0].t_us
        if self._start_s is None:
            self._start_s = asyncio.get_running_loop().time()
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
    },
)
