"""Whole-sequence scores and their aggregation over a set: the Anti-UAV accuracy (with the
challenge's penalty for reporting "absent" while the target is visible), :class:`SequenceScores`
(one sequence's summary numbers, as the evaluation tables show them), :func:`score_sequence`
that computes them from boxes, and :func:`mean_scores`, the per-sequence mean over a set.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Final

import numpy as np
import numpy.typing as npt

from perception.metrics._common import _has_box, _iou_rows, _pair, _present, _visible
from perception.metrics._curves import (
    center_errors,
    ious,
    normalized_center_errors,
    normalized_precision,
    precision_at,
    success_auc,
    success_rate,
)

ANTIUAV_PENALTY_WEIGHT: Final[float] = 0.2
ANTIUAV_PENALTY_EXPONENT: Final[float] = 0.3


# --------------------------------------------------------------------------- Anti-UAV
def antiuav_accuracy(
    pred: npt.ArrayLike,
    gt: npt.ArrayLike,
    visible: npt.ArrayLike,
    penalty: bool = True,
) -> float:
    """Anti-UAV tracking accuracy of one sequence (frames 1..N-1; frame 0 is the init frame).

    ``acc = (1/T) * sum_t [IoU_t * d(v_t = 1) + p_t * d(v_t = 0)]``

    * ``v_t`` = ``visible[t]`` (the GT ``exist`` flag).
    * On a visible frame, ``IoU_t`` is the IoU with the GT box, 0 if the tracker gave no box.
    * On an absent frame, ``p_t = 1`` if the tracker gave no box (a NaN row, our "invisible
      mark"), else 0.
    * A frame flagged visible whose GT box is missing or empty is skipped (not counted in ``T``),
      as the Anti-UAV410 evaluator skips ``len(gt) < 4 or sum(gt) == 0``.

    With ``penalty=True`` (the 2nd/3rd Anti-UAV challenge), the score is additionally reduced by
    ``0.2 * (sum_t p_t * d(v_t = 1) / T*) ** 0.3`` where here ``p_t = 1`` means the tracker said
    "absent" (no box) while the target is visible, and ``T*`` is the number of visible frames
    (no penalty when ``T* = 0``). The score is not clipped, so it can be negative.

    Returns NaN when no frame is left to score (e.g. ``N = 1``).

    Verification (what was checked, and against what):

    * The base term was checked against the reference code in ZhaoJ9014/Anti-UAV:
      ``Eval/test.py`` (``not_exist(pred)`` on absent frames, else ``iou(pred, gt)``, then
      ``np.mean``) and ``anti_uav_jittor/anti_uav410_jit/Evaluation_for_SA.py`` (absent: 1 if the
      prediction is an empty or 1-element list; visible: IoU if the prediction is a 4-vector else
      0; empty/all-zero GT on a visible frame skipped). Those scripts include frame 0 (they store
      the init box there); we exclude it, per this project's convention.
    * The penalty term could **not** be checked against a primary source: the repository README
      shows the formula only as an image (``Fig/3.png``) and no stored copy of the
      anti-uav.github.io Evaluate page carries it. The weight 0.2, the exponent 0.3 and
      ``T*`` = number of visible frames follow ``TRACKING.md`` §6, which itself quotes them from
      memory. Treat the penalised number as provisional until checked against the challenge page.
    """
    p, g = _pair(pred, gt)
    vis = _visible(visible, p.shape[0])
    has_box = _has_box(p)
    with np.errstate(invalid="ignore"):
        gt_ok = np.isfinite(g).all(axis=1) & (g[:, 2] > 0) & (g[:, 3] > 0)
    iou_t = _iou_rows(p, g)

    frames = np.arange(p.shape[0]) >= 1  # frame 0 is the init frame
    seen = frames & vis & gt_ok  # visible frames that can be scored
    absent = frames & ~vis
    T = int(seen.sum() + absent.sum())
    if T == 0:
        return math.nan
    total = float(iou_t[seen].sum()) + float((absent & ~has_box).sum())
    acc = total / T
    if penalty:
        t_star = int(seen.sum())
        if t_star > 0:
            missed = int((seen & ~has_box).sum())
            acc -= ANTIUAV_PENALTY_WEIGHT * (missed / t_star) ** ANTIUAV_PENALTY_EXPONENT
    return acc


# --------------------------------------------------------------------------- per-sequence summary
@dataclass(frozen=True, slots=True)
class SequenceScores:
    """The summary scores of one sequence (or, from :func:`mean_scores`, of a set of them).

    * ``auc``: success AUC (mean of S(t), t = 0..1 step 0.05, IoU > t).
    * ``precision_20``: OTB precision at 20 px (CLE <= 20, centres at x + (w-1)/2).
    * ``norm_precision``: mean of the normalised-precision curve over 0..0.5 (51 points).
    * ``success_rate``: S(0.5), IoU > 0.5.
    * ``antiuav_acc``: Anti-UAV accuracy with the challenge penalty (see :func:`antiuav_accuracy`).
    * ``n_frames``: frames scored by the OTB metrics (frame 0 and GT-absent frames excluded);
      summed by :func:`mean_scores`.

    Scores are NaN where a sequence has nothing to score.
    """

    auc: float
    precision_20: float
    norm_precision: float
    success_rate: float
    antiuav_acc: float
    n_frames: int


def score_sequence(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> SequenceScores:
    """All summary scores of one sequence.

    Without ``visible``, the target counts as visible exactly where the GT row holds a box of
    positive size (so the Anti-UAV term rewards a NaN prediction on GT-NaN frames).
    """
    p, g = _pair(pred, gt)
    vis = _present(g, visible)
    iou_pf = ious(p, g, vis)
    return SequenceScores(
        auc=success_auc(iou_pf),
        precision_20=precision_at(center_errors(p, g, vis), 20.0),
        norm_precision=normalized_precision(normalized_center_errors(p, g, vis)),
        success_rate=success_rate(iou_pf, 0.5),
        antiuav_acc=antiuav_accuracy(p, g, vis if visible is None else visible, penalty=True),
        n_frames=int(np.count_nonzero(~np.isnan(iou_pf[1:]))),
    )


def mean_scores(scores: Sequence[SequenceScores]) -> SequenceScores:
    """Per-sequence scores averaged over sequences (the OTB / Anti-UAV convention).

    Each score is the unweighted mean over the sequences where it is defined (NaN ones are left
    out; NaN if none is defined); ``n_frames`` is the total.
    """
    if len(scores) == 0:
        raise ValueError("mean_scores needs at least one SequenceScores")
    means: dict[str, float] = {}
    for f in fields(SequenceScores):
        if f.name == "n_frames":
            continue
        vals = [float(getattr(s, f.name)) for s in scores]
        finite = [v for v in vals if not math.isnan(v)]
        means[f.name] = math.fsum(finite) / len(finite) if finite else math.nan
    return SequenceScores(
        auc=means["auc"],
        precision_20=means["precision_20"],
        norm_precision=means["norm_precision"],
        success_rate=means["success_rate"],
        antiuav_acc=means["antiuav_acc"],
        n_frames=sum(s.n_frames for s in scores),
    )
