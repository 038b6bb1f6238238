"""Single-target tracking metrics: OTB success/precision, normalised precision, Anti-UAV accuracy,
and the long-term absence metrics (reporting "no target", re-acquisition, false re-acquisition).

Pure numpy, no I/O, inputs are never written to. The public names are all importable from here;
the code lives in private modules: ``_curves`` (per-frame IoU and centre errors, the
success/precision curves and their scores), ``_summary`` (Anti-UAV accuracy, the per-sequence
summary and its mean over a set), ``_absence`` (the long-term absence metrics) and ``_common``
(input checking shared by all three).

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

from perception.metrics._absence import (
    FALSE_REACQUIRE_IOU,
    REACQUIRE_IOU,
    REACQUIRE_WITHIN_FRAMES,
    AbsenceScores,
    absence_rate,
    false_reacquisition_frames,
    reacquisition_delays,
    reacquisition_events,
    reacquisition_rate,
    return_frames,
    score_absence,
    sum_absence_scores,
)
from perception.metrics._curves import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS_PX,
    SUCCESS_THRESHOLDS,
    center_errors,
    iou_matrix,
    ious,
    normalized_center_errors,
    normalized_precision,
    normalized_precision_at,
    normalized_precision_curve,
    precision_at,
    precision_curve,
    precision_plot_score,
    success_auc,
    success_curve,
    success_plot_score,
    success_rate,
)
from perception.metrics._image import psnr, ssim
from perception.metrics._summary import (
    ANTIUAV_PENALTY_EXPONENT,
    ANTIUAV_PENALTY_WEIGHT,
    SequenceScores,
    antiuav_accuracy,
    mean_scores,
    score_sequence,
)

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
    "psnr",
    "reacquisition_delays",
    "reacquisition_events",
    "reacquisition_rate",
    "return_frames",
    "score_absence",
    "score_sequence",
    "ssim",
    "success_auc",
    "success_curve",
    "success_plot_score",
    "success_rate",
    "sum_absence_scores",
]
