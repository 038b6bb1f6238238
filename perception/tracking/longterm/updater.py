"""Model updater (seed C §3.4, as an explicit rule): learn only from frames that all cues trust.

Seed C gates the local tracker's and the verifier's updates with a learned meta-updater (LTMU's
cascaded LSTM over geometric, discriminative and appearance cues). This is the classical rule it
replaces until a learned one measurably beats it: a frame is *reliable* when the local tracker's
confidence, its PSR (when it has one) and the appearance similarity of its box all clear
:class:`UpdateGate`'s thresholds (NaN never clears a threshold). Only reliable frames feed the
bounded :class:`SampleMemory` that the verifier and the re-detector read, and serve as CME
references.

Crops are uint8 gray, cut at whole pixels (corners rounded to the nearest pixel) from the box's
*context box* (:func:`context_box`: the box grown about its centre to a minimum side, so tiny
targets keep some surroundings); whoever compares boxes with the crops grows them the same way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from perception.tracking.longterm.switcher import Evidence
from perception.types import BoxPx

__all__ = [
    "DEFAULT_MIN_CROP_PX",
    "Sample",
    "SampleMemory",
    "UpdateGate",
    "context_box",
    "crop_box",
    "make_sample",
    "should_update",
]

DEFAULT_MIN_CROP_PX = 12.0
"""Smallest side of a sample crop (pixels): a 4 px thermal drone is cut with context around it, so
its template has enough pixels to correlate."""


@dataclass(frozen=True, slots=True)
class UpdateGate:
    """Thresholds of the update rule; all must hold. Stricter than the switcher's on purpose: a
    frame can be good enough to keep tracking without being good enough to learn from."""

    min_score: float = 0.2
    min_psr: float = 5.0
    """Checked only when the local tracker reports a PSR."""
    min_similarity: float = 0.6

    def __post_init__(self) -> None:
        for name in ("min_score", "min_psr", "min_similarity"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")


def should_update(evidence: Evidence, gate: UpdateGate) -> bool:
    """The update rule: a box, and confidence ≥, PSR ≥ (when present) and similarity ≥ threshold."""
    if not evidence.has_box:
        return False
    if not (evidence.score >= gate.min_score and evidence.similarity >= gate.min_similarity):
        return False
    return evidence.psr is None or evidence.psr >= gate.min_psr


@dataclass(frozen=True, slots=True, eq=False)
class Sample:
    """A reliable sample: the frame time, the target box (pixels), the context box the crop was
    cut from and the gray crop (read-only, ``h x w`` uint8 at the frame's resolution)."""

    t_us: int
    box: BoxPx
    crop: npt.NDArray[np.uint8]
    crop_box: BoxPx

    @property
    def target_frac(self) -> tuple[float, float]:
        """The target's width and height as fractions of the crop box's (1 without context)."""
        return (self.box.w / self.crop_box.w, self.box.h / self.crop_box.h)


def context_box(box: BoxPx, min_side_px: float = DEFAULT_MIN_CROP_PX) -> BoxPx:
    """``box`` grown about its centre so that each side is at least ``min_side_px``."""
    w, h = max(box.w, min_side_px), max(box.h, min_side_px)
    return BoxPx(box.cx - w / 2.0, box.cy - h / 2.0, w, h)


def crop_box(gray: npt.NDArray[np.uint8], box: BoxPx, *, min_inside: float = 0.9,
             min_side_px: int = 3) -> npt.NDArray[np.uint8] | None:
    """The whole-pixel crop of ``box`` in ``gray`` (a read-only copy), or ``None`` when less than
    ``min_inside`` of the box's area lies inside the image or a side is under ``min_side_px``."""
    height, width = gray.shape[:2]
    x0, y0 = round(box.x), round(box.y)
    x1, y1 = round(box.x + box.w), round(box.y + box.h)
    if x1 - x0 < min_side_px or y1 - y0 < min_side_px:
        return None
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if cx1 - cx0 < min_side_px or cy1 - cy0 < min_side_px:
        return None
    if (cx1 - cx0) * (cy1 - cy0) < min_inside * (x1 - x0) * (y1 - y0):
        return None
    crop = np.array(gray[cy0:cy1, cx0:cx1], dtype=np.uint8)
    crop.setflags(write=False)
    return crop


def make_sample(gray: npt.NDArray[np.uint8], box: BoxPx, t_us: int,
                min_side_px: float = DEFAULT_MIN_CROP_PX) -> Sample | None:
    """A :class:`Sample` of ``box`` in ``gray`` (crop of its :func:`context_box`), or ``None`` when
    the context box is mostly outside the image or the box is empty."""
    if box.w <= 0.0 or box.h <= 0.0:
        return None
    region = context_box(box, min_side_px)
    crop = crop_box(gray, region)
    return None if crop is None else Sample(t_us, box, crop, region)


class SampleMemory:
    """Bounded memory of reliable samples to verify against and re-initialise from.

    The first sample (the operator's box at initialisation) is pinned; the latest
    ``capacity - 1`` accepted samples follow it (a deque). :meth:`offer` accepts a sample only
    ``min_interval`` frames after the last accepted one, so the memory spans time instead of
    holding eight near-identical consecutive frames. Deterministic.
    """

    def __init__(self, capacity: int = 8, min_interval: int = 5) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if min_interval < 1:
            raise ValueError(f"min_interval must be >= 1, got {min_interval}")
        self.capacity = capacity
        self.min_interval = min_interval
        self._first: Sample | None = None
        self._recent: deque[Sample] = deque(maxlen=capacity - 1)
        self._last_index: int | None = None

    def __len__(self) -> int:
        return (self._first is not None) + len(self._recent)

    def reset(self, first: Sample, index: int = 0) -> None:
        """Forget everything; ``first`` becomes the pinned sample (taken at frame ``index``)."""
        self._first = first
        self._recent.clear()
        self._last_index = index

    def offer(self, sample: Sample, index: int) -> bool:
        """Add ``sample`` (from frame ``index``) unless one was accepted less than ``min_interval``
        frames ago; returns whether it was added. A memory never reset pins it as its first."""
        if self._first is None:
            self.reset(sample, index)
            return True
        if self._last_index is not None and index - self._last_index < self.min_interval:
            return False
        if self.capacity > 1:
            self._recent.append(sample)
        self._last_index = index
        return True

    @property
    def samples(self) -> tuple[Sample, ...]:
        """The pinned first sample, then the recent ones, oldest first."""
        return (() if self._first is None else (self._first,)) + tuple(self._recent)

    @property
    def first(self) -> Sample | None:
        return self._first

    @property
    def latest(self) -> Sample | None:
        """The newest sample (the first one while no other was accepted)."""
        return self._recent[-1] if self._recent else self._first
