"""The verifier slot (seed C §3.3: an MDNet scores the local tracker's box and each re-detection
candidate), with a classical normalised-cross-correlation implementation.

A learned verifier (seed A's dual-input net, RT-MDNet-style:
:class:`~perception.tracking.longterm.verifier_net.NetVerifier`) plugs in the same way; anything
with the three methods of :class:`Verifier` fits. Scores are "higher is more like the target"; the
layer's thresholds are in the verifier's own units (NCC: -1..1; the net: a probability, 0..1).

A verifier that scores short *clips* (the last few frames and their events at the same box) also
implements the optional :class:`ObservesFrames`: its :meth:`~ObservesFrames.observe` wants every
frame, with the observation's events, before any :meth:`Verifier.score` of that frame. The NCC
verifier does not need it (one frame, no events).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from perception.boxes import clip_px
from perception.events import EventPacket
from perception.tracking.longterm.redetect import MIN_TEMPLATE_STD
from perception.tracking.longterm.switcher import SwitcherConfig
from perception.tracking.longterm.updater import Sample, UpdateGate
from perception.types import BoxPx

__all__ = ["NCCVerifier", "ObservesFrames", "SimilarityThresholds", "Verifier"]


@dataclass(frozen=True, slots=True)
class SimilarityThresholds:
    """The long-term layer's three thresholds on a verifier's score, in that verifier's units
    (each verifier declares its own, :attr:`Verifier.thresholds`; ``LongTermConfig`` settings
    override them).

    ``low``: a local box scoring below it makes a low-confidence frame (the switcher's
    ``min_similarity``). ``learn``: the least score for a frame to be learnt from (the update
    gate's ``min_similarity``; at least ``low``). ``accept``: the least score for a re-detection
    candidate to re-initialise the tracker (seed C's ``t^S``). ``agree``: a score below ``low``
    makes a low frame only when the local tracker is unsure too (the switcher's ``agree``).
    """

    low: float
    learn: float
    accept: float
    agree: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.low, self.learn, self.accept)):
            raise ValueError(f"thresholds must be finite, got {self}")
        if self.learn < self.low:
            raise ValueError(f"learn ({self.learn}) must be >= low ({self.low})")


@runtime_checkable
class Verifier(Protocol):
    """Scores boxes for "is this the target?" against the reliable samples.

    ``gray`` is the uint8 ``H x W`` frame the boxes (pixels) are in. ``memory`` is the layer's
    :class:`~perception.tracking.longterm.updater.SampleMemory` content, first (operator) sample
    first. A stateful verifier learns in :meth:`initialize` (the init frame and box) and
    :meth:`learn` (called on the frames the update gate passes that also enter the memory, i.e.
    at most every ``LongTermConfig.sample_interval`` frames); the NCC one reads ``memory``.
    """

    name: str

    @property
    def thresholds(self) -> SimilarityThresholds:
        """The layer's default thresholds in this verifier's units."""

    def initialize(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Start over on the init frame's box."""

    def learn(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Learn from a reliable frame (the update gate passed)."""

    def score(self, gray: npt.NDArray[np.uint8], boxes: Sequence[BoxPx],
              memory: Sequence[Sample]) -> tuple[float, ...]:
        """One finite score per box, higher = more like the target."""


@runtime_checkable
class ObservesFrames(Protocol):
    """Optional for a :class:`Verifier` that scores clips: it is shown every frame.

    The caller (the long-term layer) calls :meth:`observe` once per frame that has an image,
    before any :meth:`Verifier.score` (or :meth:`Verifier.initialize`) on that frame, with the same
    ``gray`` array it then scores. ``events`` is the observation's packet (the events of
    ``[t_{k-1}, t_k)`` on a sensor pixel-aligned with the frame) or ``None`` without an event
    camera (thermal IR, frames mode); a verifier treats a packet on another sensor size as
    ``None``. A clip verifier that is not shown a frame takes it from :meth:`Verifier.score`'s
    ``gray`` (without events), so a caller that never calls :meth:`observe` still works.
    """

    def observe(self, gray: npt.NDArray[np.uint8], events: EventPacket | None) -> None:
        """Remember this frame (and its events) as the newest of the clip."""


class NCCVerifier:
    """Best normalised cross-correlation of a box's crop with any stored sample crop.

    Each sample crop and each box (enlarged by ``margin`` of its size on every side) are resampled
    to ``size_px`` / ``size_px + 2·round(margin·size_px)`` squares (``INTER_AREA``, which also
    low-passes the texture, so a box a pixel or two off still correlates), and
    ``cv2.matchTemplate(TM_CCOEFF_NORMED)`` slides the sample over the enlarged crop: the score is
    the maximum over shifts of up to ``margin`` of the box and over samples, in [-1, 1]. Flat
    samples (:data:`~perception.tracking.longterm.redetect.MIN_TEMPLATE_STD`) are skipped; a box
    with no part inside the image, no usable sample or a flat crop scores 0 (no evidence).
    :meth:`initialize` and :meth:`learn` do nothing; the resampled samples are cached while the
    memory holds the same sample objects.

    :attr:`thresholds`: the switcher's and update gate's own defaults (NCC 0.45 and 0.6) and 0.65
    to re-acquire: the layer's settings since it was built with this verifier.
    """

    thresholds: ClassVar[SimilarityThresholds] = SimilarityThresholds(
        low=SwitcherConfig().min_similarity, learn=UpdateGate().min_similarity, accept=0.65)

    def __init__(self, size_px: int = 24, margin: float = 0.125) -> None:
        if size_px < 4:
            raise ValueError(f"size_px must be >= 4, got {size_px}")
        if not 0.0 <= margin <= 0.5:
            raise ValueError(f"margin must be in [0, 0.5], got {margin}")
        self.name = "ncc"
        self.size_px = size_px
        self.margin = margin
        self._pad = round(margin * size_px)
        self._cache: tuple[tuple[Sample, ...], list[npt.NDArray[np.float32]]] = ((), [])

    def __repr__(self) -> str:
        return f"NCCVerifier(size_px={self.size_px}, margin={self.margin})"

    def initialize(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Nothing to learn: the memory holds the templates."""

    def learn(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Nothing to learn: the memory holds the templates."""

    def _template(self, crop: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        size = (self.size_px, self.size_px)
        return np.asarray(cv2.resize(crop, size, interpolation=cv2.INTER_AREA), dtype=np.float32)

    def _templates(self, memory: Sequence[Sample]) -> list[npt.NDArray[np.float32]]:
        """The usable samples resampled, cached while the memory holds the same sample objects."""
        samples = tuple(memory)
        cached, templates = self._cache
        if len(cached) != len(samples) or any(a is not b for a, b in zip(cached, samples, strict=True)):
            templates = [self._template(s.crop) for s in samples
                         if s.crop.size and float(s.crop.std()) >= MIN_TEMPLATE_STD]
            self._cache = (samples, templates)
        return templates

    def _window(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> npt.NDArray[np.float32]:
        """The box enlarged by ``margin`` per side, resampled (bilinear, replicated border)."""
        side = self.size_px + 2 * self._pad
        w = box.w * (1.0 + 2.0 * self.margin)
        h = box.h * (1.0 + 2.0 * self.margin)
        x0, y0 = box.cx - w / 2.0, box.cy - h / 2.0
        sx, sy = side / w, side / h
        affine = np.array([[sx, 0.0, -x0 * sx], [0.0, sy, -y0 * sy]], dtype=np.float64)
        # INTER_AREA is not available for warps: pre-shrink big boxes so bilinear does not alias.
        src, shrink = gray, max(box.w, box.h) / (2.0 * self.size_px)
        if shrink > 1.0:
            small = (max(1, round(gray.shape[1] / shrink)), max(1, round(gray.shape[0] / shrink)))
            src = np.asarray(cv2.resize(gray, small, interpolation=cv2.INTER_AREA), dtype=np.uint8)
            affine[:, :2] *= shrink
        patch = cv2.warpAffine(src, affine, (side, side), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
        return np.asarray(patch, dtype=np.float32)

    def score(self, gray: npt.NDArray[np.uint8], boxes: Sequence[BoxPx],
              memory: Sequence[Sample]) -> tuple[float, ...]:
        """Best NCC per box (class docstring)."""
        templates = self._templates(memory)
        height, width = gray.shape[:2]
        out: list[float] = []
        for box in boxes:
            if not templates or box.w <= 0.0 or box.h <= 0.0 or clip_px(box, width, height) is None:
                out.append(0.0)
                continue
            window = self._window(gray, box)
            best = -math.inf
            for tpl in templates:
                value = float(cv2.minMaxLoc(cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED))[1])
                if math.isfinite(value):
                    best = max(best, value)
            out.append(0.0 if best == -math.inf else min(max(best, -1.0), 1.0))
        return tuple(out)
