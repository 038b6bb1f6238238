"""The long-term absence metrics: whether the tracker reports "no target" while the target is
absent (:func:`absence_rate`), whether it finds the target again when it returns (the returns,
their re-acquisition delays and rate), and whether it "finds" something that is not the target
after a gap (false re-acquisitions), with :class:`AbsenceScores` holding one sequence's counts,
:func:`score_absence` computing them and :func:`sum_absence_scores` pooling them over a set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from perception.metrics._common import (
    BoolArray,
    FloatArray,
    IntArray,
    _boxes,
    _has_box,
    _iou_rows,
    _pair,
    _present,
    _visible,
)

REACQUIRE_IOU: Final[float] = 0.3
"""IoU at or above which a returned target counts as re-acquired."""
REACQUIRE_WITHIN_FRAMES: Final[int] = 10
"""How many frames, from the return frame on, the tracker has to re-acquire the target."""
FALSE_REACQUIRE_IOU: Final[float] = 0.1
"""IoU below which a box reported after a gap counts as a false re-acquisition."""


def _present_from_frame1(gt: FloatArray, visible: npt.ArrayLike | None) -> BoolArray:
    present = _present(gt, visible)
    if present.size:
        present[0] = True  # the init frame is never scored; treating it as present starts no run
    return present


def _absent_counts(p: FloatArray, g: FloatArray, visible: npt.ArrayLike | None) -> tuple[int, int]:
    """GT-absent frames (frame 0 excluded), and how many of them have no predicted box."""
    absent = ~_present_from_frame1(g, visible)
    return int(absent.sum()), int((absent & ~_has_box(p)).sum())


def _rises(flags: BoolArray, first: int) -> IntArray:
    """Frames ``t >= first`` (``first >= 1``) where ``flags`` turns on: ``flags[t]`` holds and
    ``flags[t - 1]`` does not, i.e. the frame that ends a run of off frames."""
    t = np.flatnonzero(flags[first:] & ~flags[first - 1:-1]) + first
    return np.asarray(t, dtype=np.int64)


def absence_rate(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> float:
    """Fraction of GT-absent frames (frame 0 excluded) on which the tracker reported no target.

    A frame is GT-absent as in the OTB metrics (NaN or zero-size GT row, or ``visible`` False);
    "no target" is an all-NaN prediction row. NaN when the sequence has no absent frame.
    """
    p, g = _pair(pred, gt)
    n, no_box = _absent_counts(p, g, visible)
    return float(no_box) / n if n else math.nan


def return_frames(gt: npt.ArrayLike, visible: npt.ArrayLike | None = None) -> IntArray:
    """The target's returns: frames ``t >= 2`` where it is present after an absent frame ``t - 1``.

    Frame 0 (the init frame) neither counts as absent nor as a return, so a return needs at least
    one absent frame among frames ``1 .. t - 1``.
    """
    g = _boxes("gt", gt)
    return _rises(_present_from_frame1(g, visible), 1)


def reacquisition_delays(
    pred: npt.ArrayLike,
    gt: npt.ArrayLike,
    visible: npt.ArrayLike | None = None,
    *,
    iou_threshold: float = REACQUIRE_IOU,
    within: int = REACQUIRE_WITHIN_FRAMES,
) -> IntArray:
    """For each return (:func:`return_frames`), frames from the return to the first frame with
    IoU >= ``iou_threshold`` (0: on the return frame itself), or -1 if not re-acquired in time.

    The tracker has the frames ``t .. t + within - 1`` of the return at ``t``, cut short where
    the target is absent again (that starts the next return) or the sequence ends.
    """
    if within < 1:
        raise ValueError("within must be at least 1 frame")
    p, g = _pair(pred, gt)
    present = _present_from_frame1(g, visible)
    iou_t = _iou_rows(p, g)
    out: list[int] = []
    n = p.shape[0]
    for t in return_frames(g, visible):
        delay = -1
        for k in range(int(t), min(int(t) + within, n)):
            if not present[k]:
                break
            if iou_t[k] >= iou_threshold:
                delay = k - int(t)
                break
        out.append(delay)
    return np.asarray(out, dtype=np.int64)


def reacquisition_rate(
    pred: npt.ArrayLike,
    gt: npt.ArrayLike,
    visible: npt.ArrayLike | None = None,
    *,
    iou_threshold: float = REACQUIRE_IOU,
    within: int = REACQUIRE_WITHIN_FRAMES,
) -> float:
    """Fraction of the returns re-acquired (:func:`reacquisition_delays` >= 0); NaN if none."""
    d = reacquisition_delays(pred, gt, visible, iou_threshold=iou_threshold, within=within)
    return float((d >= 0).mean()) if d.size else math.nan


def reacquisition_events(pred: npt.ArrayLike) -> IntArray:
    """Frames ``t >= 2`` where the tracker reports a box after reporting none at ``t - 1``: its
    own "lost -> found" moments (frame 0 holds the init box and is no tracker output)."""
    p = _boxes("pred", pred)
    return _rises(_has_box(p), 2)


def false_reacquisition_frames(
    pred: npt.ArrayLike,
    gt: npt.ArrayLike,
    visible: npt.ArrayLike | None = None,
    *,
    iou_threshold: float = FALSE_REACQUIRE_IOU,
) -> IntArray:
    """The :func:`reacquisition_events` whose box misses the target: IoU < ``iou_threshold``
    with the GT, or any box while the target is absent (a jump to a distractor or to clutter)."""
    p, g = _pair(pred, gt)
    events = reacquisition_events(p)
    present = _present(g, visible)
    iou_t = _iou_rows(p, g)
    false = ~present[events] | (iou_t[events] < iou_threshold)
    return np.asarray(events[false], dtype=np.int64)


@dataclass(frozen=True, slots=True)
class AbsenceScores:
    """Long-term behaviour of one tracker on one sequence (or, from :func:`sum_absence_scores`,
    pooled over several): counts, and rates derived from them.

    * ``absent_frames``: GT-absent frames (frame 0 excluded); ``absent_no_box``: of those, the
      frames where the tracker reported no target. ``absence_rate`` = their ratio.
    * ``returns``: frames where the target is present again after >= 1 absent frame;
      ``reacquired``: returns with a prediction of IoU >= 0.3 within 10 frames (from the return
      frame on, cut at the next absence). ``reacquisition_rate`` = their ratio.
    * ``reacquisition_events``: frames where the tracker reports a box after reporting none on
      the frame before; ``false_reacquisitions``: those whose box has IoU < 0.1 with the GT
      (any box while the target is absent counts), i.e. a jump to a distractor. Counted as
      events, not frames. A tracker that never reports "no target" has no events: its failures
      show in ``absence_rate`` and ``reacquisition_rate`` instead.

    Rates are NaN where their denominator is 0.
    """

    absent_frames: int
    absent_no_box: int
    returns: int
    reacquired: int
    reacquisition_events: int
    false_reacquisitions: int

    @property
    def absence_rate(self) -> float:
        return self.absent_no_box / self.absent_frames if self.absent_frames else math.nan

    @property
    def reacquisition_rate(self) -> float:
        return self.reacquired / self.returns if self.returns else math.nan


def score_absence(
    pred: npt.ArrayLike,
    gt: npt.ArrayLike,
    visible: npt.ArrayLike | None = None,
    *,
    reacquire_iou: float = REACQUIRE_IOU,
    within: int = REACQUIRE_WITHIN_FRAMES,
    false_iou: float = FALSE_REACQUIRE_IOU,
) -> AbsenceScores:
    """All absence counts of one sequence (see :class:`AbsenceScores`)."""
    p, g = _pair(pred, gt)
    if visible is not None:
        _visible(visible, p.shape[0])
    absent_frames, absent_no_box = _absent_counts(p, g, visible)
    delays = reacquisition_delays(p, g, visible, iou_threshold=reacquire_iou, within=within)
    return AbsenceScores(
        absent_frames=absent_frames,
        absent_no_box=absent_no_box,
        returns=int(delays.size),
        reacquired=int((delays >= 0).sum()),
        reacquisition_events=int(reacquisition_events(p).size),
        false_reacquisitions=int(
            false_reacquisition_frames(p, g, visible, iou_threshold=false_iou).size),
    )


def sum_absence_scores(scores: Sequence[AbsenceScores]) -> AbsenceScores:
    """Counts pooled over sequences: the rates are then over all absent frames and all returns
    of the set (as the long-term criteria are stated), not means of per-sequence rates."""
    return AbsenceScores(
        absent_frames=sum(s.absent_frames for s in scores),
        absent_no_box=sum(s.absent_no_box for s in scores),
        returns=sum(s.returns for s in scores),
        reacquired=sum(s.reacquired for s in scores),
        reacquisition_events=sum(s.reacquisition_events for s in scores),
        false_reacquisitions=sum(s.false_reacquisitions for s in scores),
    )
