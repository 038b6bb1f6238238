"""Single-target tracking metrics: OTB success/precision, normalised precision, Anti-UAV accuracy,
and the long-term absence metrics (reporting "no target", re-acquisition, false re-acquisition).

Pure numpy, no I/O, inputs are never written to.

Input conventions (every public function)
-----------------------------------------
* Boxes are ``(N, 4)`` float arrays of ``x, y, w, h`` in pixels, top-left origin, one row per
  frame. A row that is entirely NaN means "no box": for predictions, the tracker reported no
  target; for ground truth (GT), the target is absent. A row with only *some* NaNs, an infinite
  value or a negative size is rejected with :class:`ValueError`.
* A GT row with zero width or height also counts as "target absent" (the Anti-UAV410 evaluator
  skips empty / all-zero GT boxes; GOT-10k scores only frames with ``cover > 0``).
* ``visible`` is an optional ``(N,)`` flag array (bool, or 0/1). Where given, a frame with
  ``visible[t] == False`` counts as "target absent" even if its GT row holds a box.
* Per-frame arrays (:func:`ious`, :func:`center_errors`, :func:`normalized_center_errors`) are
  frame-aligned, length ``N``, with frame 0 included and NaN on GT-absent frames.
* **Frame 0 (the initialisation frame) is excluded from every score.** The curve/score functions
  take the frame-aligned per-frame arrays and drop index 0 themselves (``skip_first=True``); pass
  ``skip_first=False`` only for an array that has already been trimmed.
* **GT-absent frames are excluded from the OTB-style metrics** (success, precision, normalised
  precision): they carry NaN in the per-frame arrays and the curves ignore NaN entries. This is the
  GOT-10k / LaSOT treatment of absent frames (OTB itself has none). A sequence with no scorable
  frame yields NaN scores rather than a made-up number.

Definitions and sources
-----------------------
* IoU of ``x, y, w, h`` boxes in the continuous pixel convention of :mod:`perception.boxes`
  (a box spans ``[x, x + w)``); a NaN prediction on a frame with the target present scores IoU 0
  (got10k toolkit ``experiments/otb.py``; Anti-UAV ``Eval/test.py``).
* Success curve ``S(t)`` = fraction of frames with IoU **strictly greater** than ``t``, for
  ``t = linspace(0, 1, 21)``; success AUC = mean of the 21 values; success rate = ``S(0.5)``
  (got10k ``experiments/otb.py``; DCFNet ``track/eval_otb.py``; ``TRACKING.md`` §6).
* Centre location error (CLE) uses centres at ``x + (w - 1) / 2``, ``y + (h - 1) / 2``: the MATLAB
  OTB toolkit convention, which got10k, pysot-toolkit and pytracking copy. (It differs from
  :attr:`perception.types.BoxPx.cx` = ``x + w / 2`` by a constant ``-0.5`` px that is the same for
  every box, so it cancels out of every centre *difference*: the errors and scores here do not
  depend on the choice; it is stated so that exported centres match the toolkits.) A NaN
  prediction on a frame with the target present has error ``+inf``: it fails every threshold.
* Precision curve ``P(d)`` = fraction of frames with CLE **less than or equal to** ``d``, for
  ``d = 0, 1, ..., 50`` px; precision score = ``P(20 px)`` (OTB; got10k).
* Normalised precision (LaSOT / TrackingNet): the centre offset is divided component-wise by the
  *GT* width and height, ``e = ||((cx_p - cx_g) / w_g, (cy_p - cy_g) / h_g)||`` (pytracking
  ``analysis/extract_results.py`` ``calc_precision(normalized=True)``; pysot-toolkit
  ``convert_bb_to_norm_center``). The curve uses ``<=`` over 51 thresholds ``0, 0.01, ..., 0.5``,
  and :func:`normalized_precision` reports the **mean of the 51 values** (the AUC of the
  normalised-precision plot over ``[0, 0.5]``, as TrackingNet ranks it). pytracking/pysot print
  the single point ``P_norm(0.2)`` instead; get it with ``normalized_precision_at(e, 0.2)``.
* Seed A (paper 000, Drones 2024, Table 1) reports "PP" (precision plot) and "SP" (success plot)
  as single numbers and defines them only as "frame percentage where the centre deviation is less
  than the determined threshold" / "IoU higher than the determined threshold", without naming the
  threshold. We map them to the standard OTB summary numbers: PP = precision at 20 px
  (:data:`precision_plot_score`), SP = success AUC (:data:`success_plot_score`). We keep the OTB
  ``<=`` for precision although the paper's prose says "less than".
* Anti-UAV accuracy: see :func:`antiuav_accuracy`.
* Absence (long-term tracking; :func:`score_absence`, definitions in :class:`AbsenceScores`):
  the fraction of GT-absent frames on which the tracker reports no target, the fraction of the
  target's returns re-acquired (IoU >= 0.3 within 10 frames), and the false re-acquisitions (the
  tracker reports a box again after reporting none, and it is not on the target: IoU < 0.1).
  The thresholds follow the long-term issue (seed C's closing criteria); they are arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    "ANTIUAV_PENALTY_EXPONENT",
    "ANTIUAV_PENALTY_WEIGHT",
    "FALSE_REACQUIRE_IOU",
    "NORM_PRECISION_THRESHOLDS",
    "PRECISION_THRESHOLDS_PX",
    "REACQUIRE_IOU",
    "REACQUIRE_WITHIN_FRAMES",
    "SUCCESS_THRESHOLDS",
    "AbsenceScores",
    "SequenceScores",
    "absence_rate",
    "antiuav_accuracy",
    "center_errors",
    "false_reacquisition_frames",
    "iou_matrix",
    "ious",
    "mean_scores",
    "normalized_center_errors",
    "normalized_precision",
    "normalized_precision_at",
    "normalized_precision_curve",
    "precision_at",
    "precision_curve",
    "precision_plot_score",
    "reacquisition_delays",
    "reacquisition_events",
    "reacquisition_rate",
    "return_frames",
    "score_absence",
    "score_sequence",
    "success_auc",
    "success_curve",
    "success_plot_score",
    "success_rate",
    "sum_absence_scores",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

SUCCESS_THRESHOLDS: Final[FloatArray] = np.linspace(0.0, 1.0, 21)
"""IoU thresholds of the OTB success curve: 0, 0.05, ..., 1.0."""
PRECISION_THRESHOLDS_PX: Final[FloatArray] = np.arange(0.0, 51.0)
"""Centre-error thresholds of the OTB precision curve: 0, 1, ..., 50 px."""
NORM_PRECISION_THRESHOLDS: Final[FloatArray] = np.linspace(0.0, 0.5, 51)
"""Normalised centre-error thresholds (LaSOT / TrackingNet): 0, 0.01, ..., 0.5."""
ANTIUAV_PENALTY_WEIGHT: Final[float] = 0.2
ANTIUAV_PENALTY_EXPONENT: Final[float] = 0.3
REACQUIRE_IOU: Final[float] = 0.3
"""IoU at or above which a returned target counts as re-acquired."""
REACQUIRE_WITHIN_FRAMES: Final[int] = 10
"""How many frames, from the return frame on, the tracker has to re-acquire the target."""
FALSE_REACQUIRE_IOU: Final[float] = 0.1
"""IoU below which a box reported after a gap counts as a false re-acquisition."""

for _arr in (SUCCESS_THRESHOLDS, PRECISION_THRESHOLDS_PX, NORM_PRECISION_THRESHOLDS):
    _arr.flags.writeable = False
del _arr


# --------------------------------------------------------------------------- validation helpers
def _boxes(name: str, boxes: npt.ArrayLike) -> FloatArray:
    """Validated float64 copy of an ``(N, 4)`` box array (NaN rows allowed)."""
    arr = np.array(boxes, dtype=np.float64)  # always a copy: callers' arrays are never touched
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name} must have shape (N, 4) as x, y, w, h; got shape {arr.shape}")
    nan = np.isnan(arr)
    partial = nan.any(axis=1) & ~nan.all(axis=1)
    if partial.any():
        raise ValueError(
            f"{name} rows must be all-finite or all-NaN; "
            f"rows {np.flatnonzero(partial)[:5]} mix both"
        )
    if np.isinf(arr).any():
        raise ValueError(f"{name} must not contain infinite values")
    with np.errstate(invalid="ignore"):
        negative = (arr[:, 2] < 0) | (arr[:, 3] < 0)
    if negative.any():
        raise ValueError(f"{name} must have w, h >= 0; rows {np.flatnonzero(negative)[:5]} do not")
    return arr


def _pair(pred: npt.ArrayLike, gt: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    p, g = _boxes("pred", pred), _boxes("gt", gt)
    if p.shape != g.shape:
        raise ValueError(f"pred and gt must have the same shape, got {p.shape} and {g.shape}")
    return p, g


def _visible(visible: npt.ArrayLike, n: int) -> BoolArray:
    arr = np.asarray(visible)
    if arr.shape != (n,):
        raise ValueError(f"visible must have shape ({n},) to match the boxes, got {arr.shape}")
    if arr.dtype != np.bool_:
        if not np.isin(arr, (0, 1)).all():
            raise ValueError("visible must be boolean or contain only 0 and 1")
        arr = arr.astype(np.bool_)
    return np.array(arr, dtype=np.bool_)


def _present(gt: FloatArray, visible: npt.ArrayLike | None) -> BoolArray:
    """Frames where the target is present: a finite GT box of positive size (and visible)."""
    with np.errstate(invalid="ignore"):
        present = np.isfinite(gt).all(axis=1) & (gt[:, 2] > 0) & (gt[:, 3] > 0)
    if visible is not None:
        present &= _visible(visible, gt.shape[0])
    return np.asarray(present, dtype=np.bool_)


def _has_box(pred: FloatArray) -> BoolArray:
    return np.asarray(np.isfinite(pred).all(axis=1), dtype=np.bool_)


def _per_frame(name: str, values: npt.ArrayLike, skip_first: bool) -> FloatArray:
    """The scorable entries of a frame-aligned per-frame array: frame 0 and NaNs dropped."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D per-frame array, got shape {arr.shape}")
    if skip_first:
        arr = arr[1:]
    return arr[~np.isnan(arr)]


def _thresholds(name: str, thresholds: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(thresholds, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0 or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be a non-empty 1-D array of finite values")
    return arr


# --------------------------------------------------------------------------- per-frame quantities
def iou_matrix(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Pairwise IoU of two box sets: ``(M, 4)`` and ``(K, 4)`` → ``(M, K)``.

    Continuous pixel convention (a box spans ``[x, x + w)``, as :func:`perception.boxes.iou`).
    Any pair involving a NaN ("no box") row, or with an empty union, has IoU 0.
    """
    A, B = _boxes("a", a), _boxes("b", b)
    ax0, ay0 = A[:, 0:1], A[:, 1:2]
    ax1, ay1 = ax0 + A[:, 2:3], ay0 + A[:, 3:4]
    bx0, by0 = B[:, 0][None, :], B[:, 1][None, :]
    bx1, by1 = bx0 + B[:, 2][None, :], by0 + B[:, 3][None, :]
    iw = np.clip(np.minimum(ax1, bx1) - np.maximum(ax0, bx0), 0.0, None)
    ih = np.clip(np.minimum(ay1, by1) - np.maximum(ay0, by0), 0.0, None)
    inter = iw * ih
    union = A[:, 2:3] * A[:, 3:4] + (B[:, 2] * B[:, 3])[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return np.asarray(np.nan_to_num(out, nan=0.0), dtype=np.float64)


def _iou_rows(p: FloatArray, g: FloatArray) -> FloatArray:
    """Row-wise IoU of two validated ``(N, 4)`` arrays; NaN rows give 0."""
    iw = np.clip(
        np.minimum(p[:, 0] + p[:, 2], g[:, 0] + g[:, 2]) - np.maximum(p[:, 0], g[:, 0]), 0.0, None
    )
    ih = np.clip(
        np.minimum(p[:, 1] + p[:, 3], g[:, 1] + g[:, 3]) - np.maximum(p[:, 1], g[:, 1]), 0.0, None
    )
    inter = iw * ih
    union = p[:, 2] * p[:, 3] + g[:, 2] * g[:, 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return np.asarray(np.nan_to_num(out, nan=0.0), dtype=np.float64)


def ious(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> FloatArray:
    """Per-frame IoU, frame-aligned ``(N,)``.

    0 where the tracker gave no box but the target is present; NaN where the target is absent
    (GT NaN / zero-size, or ``visible`` False), so the curve functions skip those frames.
    """
    p, g = _pair(pred, gt)
    out = _iou_rows(p, g)
    out[~_present(g, visible)] = np.nan
    return out


def _centers(boxes: FloatArray) -> FloatArray:
    """OTB-toolkit centres ``x + (w - 1) / 2, y + (h - 1) / 2`` (``(N, 2)``)."""
    return boxes[:, :2] + (boxes[:, 2:] - 1.0) / 2.0


def center_errors(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> FloatArray:
    """Per-frame centre location error in pixels, frame-aligned ``(N,)``.

    Centres at ``x + (w - 1) / 2`` (MATLAB OTB toolkit convention). ``+inf`` where the tracker gave
    no box but the target is present; NaN where the target is absent.
    """
    p, g = _pair(pred, gt)
    err = np.linalg.norm(_centers(p) - _centers(g), axis=1)
    err[~_has_box(p)] = np.inf
    err[~_present(g, visible)] = np.nan
    return np.asarray(err, dtype=np.float64)


def normalized_center_errors(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> FloatArray:
    """Per-frame centre error normalised by the GT size (LaSOT / TrackingNet), ``(N,)``.

    ``||((cx_p - cx_g) / w_g, (cy_p - cy_g) / h_g)||`` with OTB-toolkit centres; ``+inf`` for a
    missing prediction, NaN where the target is absent (absent includes zero-size GT, so there is
    never a division by zero).
    """
    p, g = _pair(pred, gt)
    present = _present(g, visible)
    size = np.where(present[:, None], g[:, 2:], 1.0)
    err = np.linalg.norm((_centers(p) - _centers(g)) / size, axis=1)
    err[~_has_box(p)] = np.inf
    err[~present] = np.nan
    return np.asarray(err, dtype=np.float64)


# --------------------------------------------------------------------------- curves and scores
def success_curve(
    ious: npt.ArrayLike,
    thresholds: npt.ArrayLike = SUCCESS_THRESHOLDS,
    *,
    skip_first: bool = True,
) -> FloatArray:
    """Success curve ``S(t)`` = fraction of scored frames with IoU **>** ``t``.

    ``ious`` is the frame-aligned output of :func:`ious`; frame 0 (unless ``skip_first=False``) and
    NaN (GT-absent) entries are dropped. All-NaN curve when no frame is left.
    """
    v = _per_frame("ious", ious, skip_first)
    t = _thresholds("thresholds", thresholds)
    if v.size == 0:
        return np.full(t.shape, np.nan)
    return np.asarray((v[None, :] > t[:, None]).mean(axis=1), dtype=np.float64)


def success_auc(ious: npt.ArrayLike, *, skip_first: bool = True) -> float:
    """Success score (OTB "AUC"): mean of the 21-point success curve (IoU > 0, 0.05, ..., 1)."""
    return float(np.mean(success_curve(ious, SUCCESS_THRESHOLDS, skip_first=skip_first)))


def success_rate(
    ious: npt.ArrayLike, threshold: float = 0.5, *, skip_first: bool = True
) -> float:
    """Fraction of scored frames with IoU **>** ``threshold`` (default: ``S(0.5)``, SR_0.5)."""
    return float(success_curve(ious, [threshold], skip_first=skip_first)[0])


def precision_curve(
    errors: npt.ArrayLike,
    thresholds: npt.ArrayLike = PRECISION_THRESHOLDS_PX,
    *,
    skip_first: bool = True,
) -> FloatArray:
    """Precision curve ``P(d)`` = fraction of scored frames with centre error **<=** ``d``.

    ``errors`` is the frame-aligned output of :func:`center_errors` (pixels, default thresholds
    0..50 px) or :func:`normalized_center_errors` (pass normalised thresholds). Frame 0 and NaN
    entries are dropped; ``+inf`` (missing prediction) fails every threshold.
    """
    v = _per_frame("errors", errors, skip_first)
    t = _thresholds("thresholds", thresholds)
    if v.size == 0:
        return np.full(t.shape, np.nan)
    return np.asarray((v[None, :] <= t[:, None]).mean(axis=1), dtype=np.float64)


def precision_at(
    errors: npt.ArrayLike, threshold: float = 20.0, *, skip_first: bool = True
) -> float:
    """``P(threshold)``; the default is the OTB precision score, ``P(20 px)``."""
    return float(precision_curve(errors, [threshold], skip_first=skip_first)[0])


def normalized_precision_curve(
    norm_errors: npt.ArrayLike,
    thresholds: npt.ArrayLike = NORM_PRECISION_THRESHOLDS,
    *,
    skip_first: bool = True,
) -> FloatArray:
    """Normalised precision curve over ``0, 0.01, ..., 0.5`` (``<=``, LaSOT / TrackingNet)."""
    return precision_curve(norm_errors, thresholds, skip_first=skip_first)


def normalized_precision(norm_errors: npt.ArrayLike, *, skip_first: bool = True) -> float:
    """Normalised precision score: **mean of the 51-point curve** over ``[0, 0.5]`` (its AUC).

    This is the TrackingNet ranking convention. For the single point that pytracking and
    pysot-toolkit print as "Norm Precision", use ``normalized_precision_at(errors, 0.2)``.
    """
    return float(np.mean(normalized_precision_curve(norm_errors, skip_first=skip_first)))


def normalized_precision_at(
    norm_errors: npt.ArrayLike, threshold: float = 0.2, *, skip_first: bool = True
) -> float:
    """``P_norm(threshold)``; the default 0.2 is the pytracking / pysot-toolkit point."""
    return precision_at(norm_errors, threshold, skip_first=skip_first)


precision_plot_score = precision_at
"""Seed A's "PP": precision at 20 px (OTB precision score). Alias of :func:`precision_at`."""
success_plot_score = success_auc
"""Seed A's "SP": success AUC (mean of the 21-point success curve). Alias of :func:`success_auc`."""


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


# --------------------------------------------------------------------------- absence (long-term)
def _present_from_frame1(gt: FloatArray, visible: npt.ArrayLike | None) -> BoolArray:
    present = _present(gt, visible)
    if present.size:
        present[0] = True  # the init frame is never scored; treating it as present starts no run
    return present


def absence_rate(
    pred: npt.ArrayLike, gt: npt.ArrayLike, visible: npt.ArrayLike | None = None
) -> float:
    """Fraction of GT-absent frames (frame 0 excluded) on which the tracker reported no target.

    A frame is GT-absent as in the OTB metrics (NaN or zero-size GT row, or ``visible`` False);
    "no target" is an all-NaN prediction row. NaN when the sequence has no absent frame.
    """
    p, g = _pair(pred, gt)
    absent = ~_present_from_frame1(g, visible)
    n = int(absent.sum())
    return float((absent & ~_has_box(p)).sum()) / n if n else math.nan


def return_frames(gt: npt.ArrayLike, visible: npt.ArrayLike | None = None) -> IntArray:
    """The target's returns: frames ``t >= 2`` where it is present after an absent frame ``t - 1``.

    Frame 0 (the init frame) neither counts as absent nor as a return, so a return needs at least
    one absent frame among frames ``1 .. t - 1``.
    """
    g = _boxes("gt", gt)
    present = _present_from_frame1(g, visible)
    t = np.flatnonzero(present[1:] & ~present[:-1]) + 1
    return np.asarray(t, dtype=np.int64)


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
    has = _has_box(p)
    t = np.flatnonzero(has[2:] & ~has[1:-1]) + 2
    return np.asarray(t, dtype=np.int64)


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
    absent = ~_present_from_frame1(g, visible)
    delays = reacquisition_delays(p, g, visible, iou_threshold=reacquire_iou, within=within)
    return AbsenceScores(
        absent_frames=int(absent.sum()),
        absent_no_box=int((absent & ~_has_box(p)).sum()),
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
