"""``opencv``: frames through ``cv2.VideoCapture`` (V4L2/USB device index, video file, RTSP/HTTP
URL, GStreamer pipeline string), read by a daemon thread.

``input`` is parsed strictly, not guessed at open time: an int or a string of digits is a device
index; a string containing ``!`` is a GStreamer pipeline (``CAP_GSTREAMER``; it must end in an
``appsink``); ``rtsp://``, ``rtsps://``, ``http://``, ``https://``, ``udp://``, ``tcp://`` URLs go
to FFmpeg (``CAP_FFMPEG``); anything else is a file path that must exist. A device, stream or
file that cannot be opened within ``open_timeout_s`` raises
:class:`~flightsvc.drivers.DriverUnavailableError`.

Timestamps: files use the container's position (``CAP_PROP_POS_MSEC``, µs, strictly increasing
by construction); live inputs use the monotonic clock at the moment ``read()`` returned. Files
are read as fast as the consumer takes them (lossless) unless ``realtime=True``; live inputs are
always latest-wins.

The camera (:meth:`OpenCVSource.camera_model`) is a pinhole of ``hfov_deg`` (default 60°) at the
size of the first frame; its rate is the requested ``fps``, else what the capture reports, else 30.
"""

from __future__ import annotations

import asyncio
import enum
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightsvc.drivers._common import ThreadedSource
from flightsvc.drivers.base import (
    DEFAULT_HFOV_DEG,
    CameraModel,
    Driver,
    DriverOptionError,
    DriverUnavailableError,
    Role,
)
from perception.types import Frame, Modality

__all__ = ["DRIVER", "CaptureInput", "InputKind", "OpenCVSource", "parse_capture_input"]

_URL_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://")


class InputKind(enum.Enum):
    DEVICE = "device"
    FILE = "file"
    URL = "url"
    GSTREAMER = "gstreamer"


@dataclass(frozen=True, slots=True)
class CaptureInput:
    kind: InputKind
    target: str | int

    @property
    def live(self) -> bool:
        return self.kind is not InputKind.FILE


def parse_capture_input(value: str | int | Path) -> CaptureInput:
    """Classify ``value`` (see the module docstring); raises ``ValueError`` on an empty one."""
    if isinstance(value, bool):
        raise TypeError("input must be a device index, path, URL or pipeline, not a bool")
    if isinstance(value, int):
        if value < 0:
            raise ValueError(f"device index must be >= 0, got {value}")
        return CaptureInput(InputKind.DEVICE, value)
    text = str(value).strip()
    if not text:
        raise ValueError("input is empty")
    if text.isdigit():
        return CaptureInput(InputKind.DEVICE, int(text))
    if "!" in text:
        return CaptureInput(InputKind.GSTREAMER, text)
    if text.lower().startswith(_URL_SCHEMES):
        return CaptureInput(InputKind.URL, text)
    return CaptureInput(InputKind.FILE, text)


class OpenCVSource(ThreadedSource):
    """A ``cv2.VideoCapture`` camera. ``modality`` ``gray``/``ir`` converts frames to HxW."""

    driver_name = "opencv"

    def __init__(self, *, input: str | int = 0, modality: str = "rgb",
                 realtime: bool = False, width: int | None = None, height: int | None = None,
                 fps: float | None = None, timeout_s: float = 5.0,
                 open_timeout_s: float = 10.0, hfov_deg: float = DEFAULT_HFOV_DEG) -> None:
        super().__init__(with_events=False, timeout_s=timeout_s, event_capacity=1)
        if not 0 < hfov_deg < 180:
            raise DriverOptionError(self.driver_name, "hfov_deg", f"must be in (0, 180), got {hfov_deg}")
        self.hfov_deg = float(hfov_deg)
        self._reported_fps: float | None = None
        try:
            self.input = parse_capture_input(input)
        except (TypeError, ValueError) as exc:
            raise DriverOptionError(self.driver_name, "input", str(exc)) from None
        try:
            self.modality = Modality(modality)
        except ValueError:
            raise DriverOptionError(self.driver_name, "modality",
                                    f"{modality!r} is not one of rgb, gray, ir") from None
        self.realtime = realtime
        self._request = (width, height, fps)
        self._open_timeout_s = float(open_timeout_s)
        self._cap: Any = None

    def camera_model(self, first: Frame) -> CameraModel:
        """A pinhole of ``hfov_deg`` at ``first``'s size (see the module docstring)."""
        requested = self._request[2]
        fps = requested or self._reported_fps or 30.0
        return CameraModel.from_hfov(first.width, first.height, self.hfov_deg, fps, first.modality)

    @property
    def restartable(self) -> bool:
        """A device, stream or pipeline can be reopened after it fails; a file cannot be helped."""
        return self.input.live

    def _describe(self) -> str:
        inp = self.input
        if inp.kind is InputKind.DEVICE:
            return f"camera device {inp.target} (/dev/video{inp.target})"
        return f"{inp.kind.value} {inp.target!r}"

    def _open_blocking(self) -> Any:
        import cv2

        inp = self.input
        if inp.kind is InputKind.FILE and not Path(str(inp.target)).is_file():
            raise DriverUnavailableError(self.driver_name, f"no such video file: {inp.target}")
        api = {InputKind.GSTREAMER: cv2.CAP_GSTREAMER, InputKind.URL: cv2.CAP_FFMPEG}.get(
            inp.kind, cv2.CAP_ANY)
        cap = cv2.VideoCapture(inp.target, api)
        if not cap.isOpened():
            cap.release()
            raise DriverUnavailableError(self.driver_name, f"cannot open {self._describe()}")
        width, height, fps = self._request
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        reported = float(cap.get(cv2.CAP_PROP_FPS))
        self._reported_fps = reported if 0 < reported < 1000 else None
        return cap

    async def _open(self) -> None:
        try:
            async with asyncio.timeout(self._open_timeout_s):
                self._cap = await asyncio.to_thread(self._open_blocking)
        except TimeoutError:
            raise DriverUnavailableError(
                self.driver_name,
                f"{self._describe()} did not open within {self._open_timeout_s:g} s") from None

    async def _close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None and (self._thread is None or not self._thread.is_alive()):
            cap.release()

    def _thread_main(self) -> None:
        import cv2

        cap, slot = self._cap, self._slot()
        live = self.input.live
        wait = not live and not self.realtime
        first_pos_ms: float | None = None
        start = time.monotonic()
        last_t = -1
        while not self._stop_flag.is_set():
            ok, image = cap.read()
            if not ok:
                if live:
                    raise DriverUnavailableError(self.driver_name,
                                                 f"{self._describe()} stopped delivering frames")
                break
            if live:
                t_us = time.monotonic_ns() // 1000
            else:
                pos_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                if first_pos_ms is None:
                    first_pos_ms = pos_ms
                t_us = round((pos_ms - first_pos_ms) * 1000.0)
                if self.realtime:
                    delay = start + t_us * 1e-6 - time.monotonic()
                    if delay > 0 and self._stop_flag.wait(delay):
                        break
            t_us = max(t_us, last_t + 1)
            last_t = t_us
            img = np.asarray(image, dtype=np.uint8)
            if self.modality is not Modality.RGB and img.ndim == 3:
                img = np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
            if not slot.put_threadsafe(Frame(int(t_us), img, self.modality), wait=wait,
                                       stop=self._stop_flag):
                break
        cap.release()
        self._cap = None


DRIVER = Driver(
    name="opencv", factory=OpenCVSource, roles=frozenset({Role.FRAMES}),
    summary="cv2.VideoCapture: device index, video file, RTSP/HTTP URL, GStreamer pipeline",
    options={
        "input": "device index, file path, URL or GStreamer pipeline",
        "modality": "rgb | gray | ir", "realtime": "files: pace at the file's rate",
        "width": "requested width (px)", "height": "requested height (px)",
        "fps": "requested rate", "timeout_s": "longest wait for a frame",
        "open_timeout_s": "longest wait for the device/stream to open",
        "hfov_deg": "horizontal field of view of the lens (default 60)",
    },
)
