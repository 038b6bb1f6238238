"""The :class:`Sequence` type and the constants of the sequence formats.

Private to :mod:`flightsvc.io`: import these from :mod:`flightsvc.io.sequence`, which describes the
formats; the layout readers (:mod:`flightsvc.io.datasets`) build a :class:`Sequence`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.errors import SequenceFormatError
from perception.events import EventPacket, slice_by_time
from perception.types import Frame, Modality, Observation
from pinhole import Intrinsics

__all__ = [
    "CANONICAL_FORMAT",
    "EVENT_SUFFIXES",
    "IMAGE_SUFFIXES",
    "PNG_PARAMS",
    "VIDEO_SUFFIXES",
    "FloatArray",
    "Sequence",
]

PNG_PARAMS: tuple[int, ...] = (
    cv2.IMWRITE_PNG_COMPRESSION, 1,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
)
"""How frames are written (lossless PNG). The SUB filter with Huffman-only deflate: 640x480 RGB
synthetic frames in 12 ms and 401 kB, against 28 ms and 434 kB for libpng's adaptive filters at
level 1 (median of 15 writes of 3 frames of a ``flightsvc sim record`` flight, this 2-core
machine): the recorder keeps up with 30 fps on a fraction of a core."""

CANONICAL_FORMAT = "flightsvc-seq/1"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
EVENT_SUFFIXES = (".h5", ".hdf5", ".aedat4", ".raw", ".npz")

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Sequence:
    """A sequence on disk: metadata and ground truth in memory, frames and events read lazily."""

    name: str
    path: Path
    layout: str
    width: int
    height: int
    modality: Modality
    fps: float
    timestamps_us: npt.NDArray[np.int64]
    groundtruth: FloatArray
    visible: npt.NDArray[np.bool_]
    frame_files: tuple[Path, ...] = ()
    video_file: Path | None = None
    events_file: Path | None = None
    event_sensor: tuple[int, int] | None = None
    camera: Intrinsics | None = None
    info: dict[str, Any] = field(default_factory=dict)
    target_ned: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.timestamps_us.shape[0])

    @property
    def has_events(self) -> bool:
        return self.events_file is not None

    def frames(self) -> Iterator[Frame]:
        """Frames in order, converted to the sequence's modality (gray/IR → HxW)."""
        ts = self.timestamps_us
        if self.video_file is not None:
            yield from self._video_frames(ts)
            return
        for i, path in enumerate(self.frame_files):
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise SequenceFormatError(path, "cannot decode image")
            yield Frame(int(ts[i]), self._convert(np.asarray(image, dtype=np.uint8)), self.modality)

    def _video_frames(self, ts: npt.NDArray[np.int64]) -> Iterator[Frame]:
        assert self.video_file is not None
        cap = cv2.VideoCapture(str(self.video_file))
        try:
            if not cap.isOpened():
                raise SequenceFormatError(self.video_file, "cannot open video")
            for i in range(len(self)):
                ok, image = cap.read()
                if not ok:
                    raise SequenceFormatError(
                        self.video_file, f"video ended after {i} of {len(self)} frames",
                        offset=i, unit="frame",
                    )
                yield Frame(int(ts[i]), self._convert(np.asarray(image, dtype=np.uint8)), self.modality)
        finally:
            cap.release()

    def _convert(self, bgr: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        if self.modality is Modality.RGB:
            return bgr
        return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), dtype=np.uint8)

    def events(self) -> EventPacket | None:
        """All events of the sequence (``None`` for frames-only sequences)."""
        if self.events_file is None:
            return None
        from flightsvc.io.events import read_events

        try:
            return read_events(self.events_file)
        except OSError as exc:  # a sequence's event file that cannot be opened is a format error
            raise SequenceFormatError(self.events_file, f"cannot read events: {exc}") from None

    def observations(self) -> Iterator[Observation]:
        """Per frame ``k``: the frame and the events in ``[t_{k-1}, t_k)`` (``[start, t_0)`` for k=0)."""
        packet = self.events()
        prev = packet.t0_us if packet is not None else 0
        for frame in self.frames():
            ev = None
            if packet is not None:
                ev = slice_by_time(packet, prev, frame.t_us)
                prev = max(prev, frame.t_us)
            yield Observation(frame.t_us, frame, ev)
