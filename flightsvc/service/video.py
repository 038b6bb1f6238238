"""publish (video): the served stream's encoder in its own thread behind a latest-wins slot.

The frames task hands each processed frame over with :meth:`VideoThread.offer` (O(1): a reference
into a one-item slot, never a copy or a wait); the thread composes the stream's picture (the
frame fitted to the stream, the tracking overlay), encodes it and sends it. When the encoder falls
behind, the slot's older frame is replaced and counted as dropped: video never delays tracking.
A stream slower than the camera (``fps`` < ``camera_fps``) is decimated on the frames' capture
times. The thread
runs at a lower priority than the service (like the recorder), and its CPU time is its own
(libx264 runs on one thread, this one).

One failure per frame (a bad frame, a send that failed) is logged with its traceback once per
kind and counted (``errors``); the thread goes on with the next frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from flightsvc.service.recorder import lower_thread_priority
from flightsvc.video import VideoConfig, render
from mav_bridge import Placement
from perception.types import Frame, TrackResult, TrackState

__all__ = ["VIDEO_NICENESS", "FrameSender", "VideoThread"]

log = logging.getLogger("flightsvc.service")

VIDEO_NICENESS = 5
"""How much lower than the service the encoder thread runs: it must not preempt the tracker (the
recorder, less urgent still, runs at +10)."""


class FrameSender(Protocol):
    """What the thread needs of an encoder + transport (:class:`flightsvc.video.RtpH264Sender`)."""

    def open(self) -> None: ...
    def send(self, bgr: npt.NDArray[np.uint8], t_us: int) -> int: ...
    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class _Item:
    frame: Frame
    result: TrackResult | None
    frame_no: int


class VideoThread:
    """The served stream: :meth:`start` (opens the sender), :meth:`offer` per frame, :meth:`close`."""

    def __init__(self, config: VideoConfig, placement: Placement, fps: float, sender: FrameSender, *,
                 camera_fps: float | None = None,
                 on_picture: Callable[[npt.NDArray[np.uint8], int], None] | None = None,
                 niceness: int = VIDEO_NICENESS) -> None:
        """``fps``: the stream's rate; frames are decimated to it when the camera's
        (``camera_fps``) is higher. ``on_picture(bgr, t_us)`` sees every picture sent (in this
        thread; the preview's tap)."""
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.config, self.placement, self.fps = config, placement, fps
        self._decimate = camera_fps is not None and fps < 0.99 * camera_fps
        self._sender = sender
        self._on_picture = on_picture
        self._niceness = niceness
        self._cond = threading.Condition()
        self._slot: _Item | None = None
        self._closing = False
        self._thread: threading.Thread | None = None
        self._next_due_us: int | None = None
        self._interval_us = round(1e6 / fps)
        self._frames_in = 0
        self._error_kinds: set[str] = set()
        self.encoded = 0
        """Pictures encoded and sent."""
        self.dropped = 0
        """Frames replaced in the slot before the thread took them (the encoder was behind)."""
        self.errors = 0
        self.cpu_s = 0.0
        """CPU time of the thread so far (composing, overlay, encoding, sending)."""

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Open the sender (here, so a bad address fails the start) and start the thread."""
        self._sender.open()
        self._thread = threading.Thread(target=self._run, name="video", daemon=True)
        self._thread.start()

    def offer(self, frame: Frame, result: TrackResult | None) -> None:
        """The next frame to serve, with the tracker's result on it (latest wins; never blocks).
        When decimating, a frame more than a quarter interval before the stream's next slot is
        skipped."""
        if self._decimate:
            due, interval = self._next_due_us, self._interval_us
            if due is not None and frame.t_us < due - interval // 4:
                return
            late = due is None or frame.t_us - due > interval
            self._next_due_us = frame.t_us + interval if late or due is None else due + interval
        self._frames_in += 1
        item = _Item(frame, result, self._frames_in)
        with self._cond:
            if self._slot is not None:
                self.dropped += 1
            self._slot = item
            self._cond.notify()

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the thread (the frame in hand is finished, one waiting is not) and close the sender."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                log.warning("the video thread did not stop within %.0f s", timeout_s)

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        lower_thread_priority(self._niceness)
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._slot is not None or self._closing)
                    if self._closing:
                        return
                    item, self._slot = self._slot, None
                assert item is not None
                self._serve(item)
                self.cpu_s = time.thread_time()
        finally:
            try:
                self._sender.close()
            except Exception:  # the boundary of the thread's last act: log, do not mask
                log.exception("closing the video sender failed")

    def _serve(self, item: _Item) -> None:
        result = item.result
        state = result.state if result is not None else TrackState.IDLE
        try:
            picture = render(item.frame.image, self.placement, box=result.box if result is not None else None,
                             state=state, score=result.score if result is not None else None,
                             frame_no=item.frame_no, overlay=self.config.overlay)
            self._sender.send(picture, item.frame.t_us)
            self.encoded += 1
            if self._on_picture is not None:
                self._on_picture(picture, item.frame.t_us)
        except Exception as exc:  # the per-frame boundary: one bad frame must not end the stream
            self.errors += 1
            kind = f"{type(exc).__name__}: {exc}"[:200]
            if kind not in self._error_kinds:
                self._error_kinds.add(kind)
                log.exception("serving the video frame at %d us failed", item.frame.t_us)
