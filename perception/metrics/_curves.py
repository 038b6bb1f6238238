"""The OTB-style per-frame quantities and their curves: IoU (per frame and pairwise), centre
location error and its GT-size-normalised form, the success curve with its AUC and success rate,
the precision curve with the 20 px score, the LaSOT / TrackingNet normalised-precision curve and
score, seed A's PP/SP aliases, and the threshold grids they are taken on. Frame 0 and GT-absent
frames are dropped here, as :mod:`perception.metrics` states.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

from perception.metrics._common import FloatArray, _boxes, _has_box, _iou_rows, _pair, _present

SUCCESS_THRESHOLDS: Final[FloatArray] = np.linspace(0.0, 1.0, 21)
"""IoU thresholds of the OTB success curve: 0, 0.05, ..., 1.0."""
PRECISION_THRESHOLDS_PX: Final[FloatArray] = np.arange(0.0, 51.0)
"""Centre-error thresholds of the OTB precision curve: 0, 1, ..., 50 px."""
NORM_PRECISION_THRESHOLDS: Final[FloatArray] = np.linspace(0.0, 0.5, 51)
"""Normalised centre-error thresholds (LaSOT / TrackingNet): 0, 0.01, ..., 0.5."""

for _arr in (SUCCESS_THRESHOLDS, PRECISION_THRESHOLDS_PX, NORM_PRECISION_THRESHOLDS):
    _arr.flags.writeable = False
del _arr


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

