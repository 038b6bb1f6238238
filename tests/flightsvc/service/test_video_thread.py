"""The video stage's thread: latest wins (a slow encoder drops frames, never the caller), the
stream's rate is kept on the frames' own times, one bad frame is counted and the stream goes on,
and its CPU time is its own. A fake sender stands in for the encoder; a gate makes it slow."""

from __future__ import annotations

import threading

import numpy as np
import numpy.typing as npt
import pytest

from flightsvc.service.video import VideoThread
from flightsvc.video import VideoConfig, VideoMode
from mav_bridge import Placement
from perception.types import BoxPx, Frame, Modality, TrackResult, TrackState

W, H = 320, 240


class FakeSender:
    def __init__(self, *, gate: threading.Event | None = None, fail_at: int | None = None) -> None:
        self.gate, self.fail_at = gate, fail_at
        self.sent: list[tuple[int, npt.NDArray[np.uint8]]] = []
        self.opened = self.closed = False
        self.entered = threading.Event()
        self.done = threading.Semaphore(0)

    def open(self) -> None:
        self.opened = True

    def send(self, bgr: npt.NDArray[np.uint8], t_us: int) -> int:
        self.entered.set()
        try:
            if self.gate is not None:
                assert self.gate.wait(10.0)
            if self.fail_at is not None and len(self.sent) == self.fail_at:
                self.fail_at = None
                raise OSError("network is unreachable")
            self.sent.append((t_us, bgr))
            return bgr.nbytes
        finally:
            self.done.release()

    def close(self) -> None:
        self.closed = True


def _frame(t_us: int) -> Frame:
    return Frame(t_us, np.full((H, W, 3), 90, np.uint8), Modality.RGB)


def _thread(sender: FakeSender, fps: float = 30.0) -> VideoThread:
    return VideoThread(VideoConfig(mode=VideoMode.SERVE), Placement.identity(W, H), fps, sender,
                       camera_fps=30.0, niceness=0)


def _wait_sends(sender: FakeSender, n: int) -> None:
    for _ in range(n):
        assert sender.done.acquire(timeout=10.0)


def test_frames_are_composed_with_the_overlay_and_sent_in_order() -> None:
    sender = FakeSender()
    video = _thread(sender)
    video.start()
    assert sender.opened
    box = BoxPx(100.0, 100.0, 40.0, 30.0)
    for k in range(3):
        video.offer(_frame(k * 33_333), TrackResult(k * 33_333, box, 0.9, TrackState.TRACKING))
        _wait_sends(sender, 1)
    video.close()
    assert sender.closed and not video.alive
    assert [t for t, _ in sender.sent] == [0, 33_333, 66_666]
    _, picture = sender.sent[-1]
    assert picture.shape == (H, W, 3)
    assert tuple(picture[100, 120]) == (0, 255, 0)   # the box's top edge
    assert (video.encoded, video.dropped, video.errors) == (3, 0, 0)
    assert video.cpu_s > 0.0


def test_a_slow_encoder_drops_older_frames_and_never_blocks_the_caller() -> None:
    gate = threading.Event()
    sender = FakeSender(gate=gate)
    video = _thread(sender)
    video.start()
    video.offer(_frame(0), None)
    assert sender.entered.wait(10.0)               # the thread is inside send(), held by the gate
    for k in range(1, 6):                          # the caller goes on: each replaces the last
        video.offer(_frame(k * 33_333), None)
    assert video.dropped == 4
    gate.set()
    _wait_sends(sender, 2)
    video.close()
    assert [t for t, _ in sender.sent] == [0, 5 * 33_333]   # the first, then the latest
    assert (video.encoded, video.dropped) == (2, 4)


def test_frames_faster_than_the_stream_rate_are_decimated_on_their_own_times() -> None:
    sender = FakeSender()
    video = _thread(sender, fps=10.0)              # a 30 fps camera, a 10 fps stream
    video.start()
    for k in range(30):
        video.offer(_frame(k * 33_333), None)
        if k % 3 == 0:
            _wait_sends(sender, 1)
    video.close()
    assert [t for t, _ in sender.sent] == [k * 33_333 for k in range(0, 30, 3)]
    assert video.dropped == 0


def test_one_failed_frame_is_counted_and_the_stream_goes_on(caplog: pytest.LogCaptureFixture) -> None:
    sender = FakeSender(fail_at=1)
    video = _thread(sender)
    video.start()
    for k in range(4):
        video.offer(_frame(k * 33_333), None)
        _wait_sends(sender, 1)
    video.close()
    assert (video.encoded, video.errors) == (3, 1)
    assert [t for t, _ in sender.sent] == [0, 66_666, 99_999]
    assert "serving the video frame at 33333 us failed" in caplog.text
