"""Input checking and the per-frame primitives that every metric family shares: validating box
arrays (shape, all-or-nothing NaN rows, finite, non-negative size) and ``visible`` flags, telling
which frames have the target present and which have a predicted box, and the row-wise IoU of two
box arrays. Package-internal: the conventions are documented in :mod:`perception.metrics`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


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
