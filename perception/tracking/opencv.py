"""OpenCV's classical single-target trackers (CSRT, KCF, legacy MOSSE) behind :class:`Tracker`.

Needs ``opencv-contrib-python-headless`` (CSRT, KCF and ``cv2.legacy`` live only in contrib; see
``TRACKING.md`` §4). Created as ``cv2.TrackerCSRT.create()``, ``cv2.TrackerKCF.create()`` and
``cv2.legacy.TrackerMOSSE_create()`` with OpenCV's default parameters; ``kcf-paper`` is KCF as
published (Henriques et al., TPAMI 2015): a box on every frame. OpenCV's KCF adds a failure test
(``detect_thresh`` 0.5: a response peak below it returns not-found and neither moves the box nor
learns), which on OTB Crossing fires on frame 11 and then on 109 of 119 frames, the box left
where the pedestrian was (mean IoU 0.09; with the test off 0.63, session 13). ``kcf`` keeps
the test, so the service and the long-term layer hear of a loss; ``kcf-paper`` is the baseline
to compare trackers against.

Conventions:

* Frames: ``obs.frame.image``, uint8. Gray/IR frames (``H x W``) are converted to 3-channel BGR
  before they reach OpenCV; RGB frames are already in OpenCV's BGR order (see
  :class:`perception.types.Frame`). Event-only observations are rejected with ``ValueError``.
* Boxes: the init box is clipped to the image, then its corners are rounded to the nearest
  integer pixel (``x0 = round(x)``, ``x1 = round(x + w)``, same for y) and passed as an int
  ``(x, y, w, h)`` tuple, which is what the OpenCV 4.5+/5 tracker API requires. A box that is
  outside the image or thinner than :data:`MIN_INIT_SIZE_PX` after that raises ``ValueError``.
  The boxes OpenCV returns are clipped to the image (:func:`perception.boxes.clip_px`).
* Results: OpenCV's ``ok=False`` → ``TrackResult(box=None, score=0.0, state=LOST)``; likewise a
  reported box that lies wholly outside the image. Otherwise ``state=TRACKING`` and
  ``score=1.0``: these OpenCV wrappers expose no confidence, so the score is only a found /
  not-found flag, not a calibrated confidence.
* Thread count: this module never calls ``cv2.setNumThreads``; the harness decides.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final, Literal, Protocol, get_args

import cv2
import numpy as np
import numpy.typing as npt

from perception.boxes import clip_px
from perception.types import BoxPx, Observation, TrackResult, TrackState

__all__ = ["MIN_INIT_SIZE_PX", "OpenCVKind", "OpenCVTracker", "available_kinds"]

OpenCVKind = Literal["csrt", "kcf", "kcf-paper", "mosse"]
MIN_INIT_SIZE_PX: Final[int] = 2
"""Smallest init box side in pixels (after clipping and rounding) that is accepted."""


class _CvTracker(Protocol):
    """What the ``cv2`` tracker objects (new and legacy API) have in common."""

    def init(
        self, image: npt.NDArray[np.uint8], bounding_box: tuple[int, int, int, int], /
    ) -> object:
        ...

    def update(self, image: npt.NDArray[np.uint8], /) -> tuple[bool, Sequence[float]]:
        ...


def available_kinds() -> tuple[OpenCVKind, ...]:
    """The tracker kinds this ``cv2`` build can create (MOSSE needs ``cv2.legacy``)."""
    kinds: list[OpenCVKind] = []
    if hasattr(cv2, "TrackerCSRT"):
        kinds.append("csrt")
    if hasattr(cv2, "TrackerKCF"):
        kinds += ["kcf", "kcf-paper"]
    if hasattr(getattr(cv2, "legacy", None), "TrackerMOSSE_create"):
        kinds.append("mosse")
    return tuple(kinds)


def _create(kind: OpenCVKind) -> _CvTracker:
    if kind not in available_kinds():
        raise RuntimeError(
            f"OpenCV tracker {kind!r} is not in this cv2 build ({cv2.__version__}); "
            "it needs opencv-contrib-python-headless"
        )
    if kind == "csrt":
        tracker: _CvTracker = cv2.TrackerCSRT.create()
    elif kind == "kcf":
        tracker = cv2.TrackerKCF.create()
    elif kind == "kcf-paper":
        params = cv2.TrackerKCF.Params()
        params.detect_thresh = 0.0  # no failure test: the peak is always the target
        tracker = cv2.TrackerKCF.create(params)
    else:
        # cv2's bundled stubs omit the legacy factory functions.
        tracker = cv2.legacy.TrackerMOSSE_create()  # type: ignore[attr-defined]
    return tracker


def _bgr(obs: Observation) -> npt.NDArray[np.uint8]:
    """The observation's frame as a contiguous uint8 BGR image (OpenCV only reads it)."""
    if obs.frame is None:
        raise ValueError(
            "OpenCV trackers need a frame: got an Observation with events only "
            f"(t_us={obs.t_us})"
        )
    image = obs.frame.image
    if image.ndim == 2:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    return np.ascontiguousarray(image)


def _init_rect(box: BoxPx, width: int, height: int) -> tuple[int, int, int, int]:
    """Clip to the image, round the corners to whole pixels, reject degenerate boxes."""
    clipped = clip_px(box, width, height)
    if clipped is None:
        raise ValueError(f"init box {box} does not overlap the {width}x{height} image")
    x0, y0 = round(clipped.x), round(clipped.y)
    x1, y1 = round(clipped.x + clipped.w), round(clipped.y + clipped.h)
    w, h = x1 - x0, y1 - y0
    if w < MIN_INIT_SIZE_PX or h < MIN_INIT_SIZE_PX:
        raise ValueError(
            f"init box {box} is degenerate: {w}x{h} px inside the {width}x{height} image "
            f"after clipping and rounding (need at least {MIN_INIT_SIZE_PX}x{MIN_INIT_SIZE_PX})"
        )
    return (x0, y0, w, h)


class OpenCVTracker:
    """One of OpenCV's CSRT / KCF / MOSSE trackers behind the :class:`Tracker` protocol.

    ``name`` is ``"opencv-"`` and the kind (``"opencv-csrt"``, ``"opencv-kcf-paper"``, ...). Call
    :meth:`initialize` before :meth:`update`; calling :meth:`initialize` again restarts the
    tracker from scratch (a fresh OpenCV object).
    """

    def __init__(self, kind: OpenCVKind) -> None:
        if kind not in get_args(OpenCVKind):
            raise ValueError(f"kind must be one of {get_args(OpenCVKind)}, got {kind!r}")
        self.kind: OpenCVKind = kind
        self.name: str = f"opencv-{kind}"
        self._cv: _CvTracker | None = None

    def __repr__(self) -> str:
        return f"OpenCVTracker(kind={self.kind!r})"

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        """Start tracking ``box`` (pixels) in ``obs.frame``."""
        image = _bgr(obs)
        height, width = image.shape[:2]
        rect = _init_rect(box, width, height)
        tracker = _create(self.kind)
        ok = tracker.init(image, rect)
        # The 4.5+/5 API returns None; the legacy API (MOSSE) returns a bool.
        if ok is False:
            raise RuntimeError(f"OpenCV {self.kind} refused to initialise on {rect}")
        self._cv = tracker

    def update(self, obs: Observation) -> TrackResult:
        """Track into ``obs.frame``: a box with state TRACKING, or no box with state LOST."""
        if self._cv is None:
            raise RuntimeError(f"{self.name}: update() called before initialize()")
        image = _bgr(obs)
        height, width = image.shape[:2]
        ok, rect = self._cv.update(image)
        if ok:
            x, y, w, h = (float(v) for v in rect)
            if np.isfinite((x, y, w, h)).all() and w > 0 and h > 0:
                inside = clip_px(BoxPx(x, y, w, h), width, height)
                if inside is not None:
                    return TrackResult(
                        t_us=obs.t_us, box=inside, score=1.0, state=TrackState.TRACKING
                    )
        return TrackResult(t_us=obs.t_us, box=None, score=0.0, state=TrackState.LOST)
