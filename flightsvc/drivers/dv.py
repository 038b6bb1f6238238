"""``dv``: an iniVation event camera (DVXplorer, DAVIS) live through ``dv-processing``.

The library is imported when the source is entered, never at import time; without it, or
without a camera, entering raises :class:`~flightsvc.drivers.DriverUnavailableError` with the
reason (``pip install 'flightsvc[dv]'``; no camera found / serial not found). A daemon thread
polls ``getNextEventBatch()`` (and ``getNextFrame()`` on a DAVIS with ``frames=True``); event
batches become canonical packets (``t`` µs on the camera clock, polarity ±1), frames gray.
"""

from __future__ import annotations

import importlib
import time
from types import ModuleType
from typing import Any

import numpy as np

from flightsvc.drivers._common import ThreadedSource
from flightsvc.drivers.base import Driver, DriverUnavailableError, Role
from perception.events import EVENT_DTYPE, EventPacket
from perception.types import Frame, Modality

__all__ = ["DRIVER", "DvSource", "events_from_dv"]

_IDLE_SLEEP_S = 0.001


def _import_dv() -> ModuleType:
    try:
        return importlib.import_module("dv_processing")
    except ImportError as exc:
        raise DriverUnavailableError(
            "dv", f"dv-processing is not installed ({exc}); pip install 'flightsvc[dv]'") from None


def events_from_dv(array: Any, width: int, height: int, t_next_us: int | None = None,
                   ) -> EventPacket:
    """A dv ``EventStore.numpy()`` array (``timestamp``, ``x``, ``y``, ``polarity`` 0/1) as a
    canonical packet; its window ends at ``t_next_us`` or just after the last event."""
    src = np.asarray(array)
    ev = np.empty(src.shape[0], dtype=EVENT_DTYPE)
    ev["t"] = src["timestamp"]
    ev["x"] = src["x"]
    ev["y"] = src["y"]
    ev["p"] = np.where(src["polarity"] > 0, 1, -1)
    if ev.size > 1 and np.any(np.diff(ev["t"]) < 0):
        ev = ev[np.argsort(ev["t"], kind="stable")]
    return EventPacket.from_events(ev, width, height, t1_us=t_next_us)


class DvSource(ThreadedSource):
    """Live iniVation camera. ``serial`` picks one camera (default: the first found)."""

    driver_name = "dv"

    def __init__(self, *, serial: str | None = None, frames: bool = True,
                 timeout_s: float = 5.0, event_capacity: int = 2_000_000) -> None:
        super().__init__(with_events=True, timeout_s=timeout_s, event_capacity=event_capacity,
                         sensor_size=None)
        self.serial = serial
        self._want_frames = frames
        self._camera: Any = None

    @property
    def restartable(self) -> bool:
        """A live camera: reopened after it fails or stalls (unplugged and plugged back)."""
        return True

    async def _open(self) -> None:
        dv = _import_dv()
        found = list(dv.io.camera.discover())
        if not found:
            raise DriverUnavailableError(self.driver_name, "no iniVation camera found")
        try:
            camera = dv.io.camera.open(self.serial) if self.serial else dv.io.camera.open()
        except (RuntimeError, IndexError, ValueError) as exc:
            which = f"serial {self.serial!r}" if self.serial else "the first camera"
            raise DriverUnavailableError(self.driver_name, f"cannot open {which}: {exc}") from None
        if not camera.isEventStreamAvailable():
            raise DriverUnavailableError(self.driver_name, "the camera has no event stream")
        res = camera.getEventResolution()
        self._sensor_size = (int(res[0]), int(res[1]))
        self._camera = camera

    async def _close(self) -> None:
        self._camera = None

    def _thread_main(self) -> None:
        camera, (w, h) = self._camera, self.sensor_size
        queue, slot = self._queue(), self._slot()
        frames = self._want_frames and bool(camera.isFrameStreamAvailable())
        while not self._stop_flag.is_set() and camera.isRunning():
            got = False
            batch = camera.getNextEventBatch()
            if batch is not None and batch.size() > 0:
                got = True
                if not queue.put_threadsafe(events_from_dv(batch.numpy(), w, h)):
                    return
            if frames:
                frame = camera.getNextFrame()
                if frame is not None:
                    got = True
                    image = np.asarray(frame.image, dtype=np.uint8)
                    if image.ndim == 3 and image.shape[2] == 1:
                        image = image[..., 0]
                    modality = Modality.GRAY if image.ndim == 2 else Modality.RGB
                    if not slot.put_threadsafe(Frame(int(frame.timestamp), image, modality)):
                        return
            if not got:
                time.sleep(_IDLE_SLEEP_S)
        if not self._stop_flag.is_set():
            raise DriverUnavailableError(self.driver_name, "the camera disconnected")


DRIVER = Driver(
    name="dv", factory=DvSource, roles=frozenset({Role.EVENTS, Role.FRAMES}),
    summary="iniVation event camera live through dv-processing (optional dependency)",
    options={"serial": "camera serial number (default: first found)",
             "frames": "also read APS frames on a DAVIS", "timeout_s": "longest wait for data",
             "event_capacity": "event queue bound, in events"},
)
