"""Global re-detection candidates (seed C §3.3, Algorithm 1, with classical candidate sources).

Seed C generates the top K = 5 candidates over the whole frame with Global Track (a learned
query-guided detector), removes those whose area or aspect ratio is too far from the query box's
(thresholds ``t_u^A, t_l^A, t_u^R, t_l^R``), and keeps the verifier's best one above ``t^S``.
This module gives the classical candidate sources and the shape filter; the verifier's scoring
and the ``t^S`` decision live in :mod:`~perception.tracking.longterm.verifier` and the layer.

* :func:`template_candidates`: multi-scale normalised template matching
  (``cv2.matchTemplate`` with ``TM_CCOEFF_NORMED``) of the stored reliable crops on a downscaled
  copy of the frame, peaks with non-maximum suppression, the best K over all scales and
  templates after an IoU NMS.
* :func:`event_candidates`: connected blobs of event activity in a per-pixel count image.
* :func:`filter_shape`: Algorithm 1's area / aspect-ratio filter.

Thresholds: seed C names ``t_u^A, t_l^A, t_u^R, t_l^R, t^S`` but gives no values. The defaults
here (:class:`ShapeLimits`) allow the area to change by 4x either way (2x per side) and the aspect
ratio by 2x either way: a drone that approaches or recedes during a 0.5-3 s loss changes its size a
lot, its shape less. Note that Algorithm 1, line 19 reads ``argmin_i s_i``; the text says "the
candidate with the highest confidence score", which is what the layer does.

Conventions: boxes are :class:`~perception.types.BoxPx` in full-resolution pixels (top-left
origin); gray images are uint8 ``H x W``; template crops are uint8 ``h x w`` at the frame's
resolution (:class:`Template`). Pure functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from perception.boxes import iou
from perception.types import BoxPx

__all__ = [
    "MIN_TEMPLATE_STD",
    "Candidate",
    "CandidateSource",
    "RedetectConfig",
    "ShapeLimits",
    "Template",
    "event_candidates",
    "filter_shape",
    "nms",
    "shape_ok",
    "template_candidates",
    "working_scale",
]

CandidateSource = Literal["template", "events", "prior"]
_SUPPRESSED = -2.0
"""Below any TM_CCOEFF_NORMED value: marks suppressed response cells."""
MIN_TEMPLATE_STD = 2.0
"""Templates with a smaller gray-level standard deviation are skipped: ``TM_CCOEFF_NORMED`` of a
flat template is 1 everywhere."""


@dataclass(frozen=True, slots=True)
class Candidate:
    """A re-detection candidate: a box (pixels), its source's score and the source.

    ``score``: the NCC peak (-1..1) for ``template``, the share of the window's events (0..1) for
    ``events``, 0 for ``prior`` (the last reliable box moved by the camera motion).
    """

    box: BoxPx
    score: float
    source: CandidateSource


@dataclass(frozen=True, slots=True, eq=False)
class Template:
    """A crop to search for (uint8 ``h x w``, at the frame's resolution) and the target's size as
    a fraction ``(fw, fh)`` of it, centred (crops cut with context around a tiny target; 1, 1 when
    the crop is the target box)."""

    crop: npt.NDArray[np.uint8]
    target_frac: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        if self.crop.dtype != np.uint8 or self.crop.ndim != 2:
            raise ValueError(f"template crop must be uint8 HxW, got {self.crop.dtype} {self.crop.shape}")
        fw, fh = self.target_frac
        if not (0.0 < fw <= 1.0 and 0.0 < fh <= 1.0):
            raise ValueError(f"target_frac must be in (0, 1], got {self.target_frac}")


@dataclass(frozen=True, slots=True)
class ShapeLimits:
    """Algorithm 1's filter: keep a candidate when ``area_lo <= a_c / a_q <= area_hi`` (t_l^A,
    t_u^A) and ``aspect_lo <= r_c / r_q <= aspect_hi`` (t_l^R, t_u^R), ``r = w / h``."""

    area_lo: float = 0.25
    area_hi: float = 4.0
    aspect_lo: float = 0.5
    aspect_hi: float = 2.0

    def __post_init__(self) -> None:
        pairs = ((self.area_lo, self.area_hi, "area"), (self.aspect_lo, self.aspect_hi, "aspect"))
        for lo, hi, what in pairs:
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= 1.0 <= hi):
                raise ValueError(f"{what} limits need 0 < lo <= 1 <= hi (finite), got {lo}, {hi}")


@dataclass(frozen=True, slots=True)
class RedetectConfig:
    """Template-matching candidate settings."""

    max_side_px: int = 320
    """Longest side of the downscaled frame the templates are matched on."""
    min_template_px: int = 8
    """The working resolution is raised (up to full) so that the smallest template's shorter side
    is at least this many pixels there: a 6 px drone is not matched as a 3 px blob."""
    scales: tuple[float, ...] = (0.8, 1.0, 1.25)
    """Template size factors searched (relative to each template's own size)."""
    top_k: int = 5
    """Candidates returned (seed C's K = 5)."""
    peaks_per_map: int = 5
    """Peaks taken from each response map before the NMS across scales and templates."""
    nms_iou: float = 0.3
    """Candidates overlapping a better one by more than this IoU are dropped."""
    limits: ShapeLimits = field(default_factory=ShapeLimits)

    def __post_init__(self) -> None:
        if self.max_side_px < 16:
            raise ValueError(f"max_side_px must be >= 16, got {self.max_side_px}")
        if self.min_template_px < 3:
            raise ValueError(f"min_template_px must be >= 3, got {self.min_template_px}")
        if not self.scales or not all(math.isfinite(s) and s > 0.0 for s in self.scales):
            raise ValueError(f"scales must be positive and finite, got {self.scales}")
        if self.top_k < 1 or self.peaks_per_map < 1:
            raise ValueError(f"top_k and peaks_per_map must be >= 1, got {self.top_k}, {self.peaks_per_map}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in [0, 1], got {self.nms_iou}")


def shape_ok(box: BoxPx, ref: BoxPx, limits: ShapeLimits) -> bool:
    """Whether ``box`` passes Algorithm 1's area and aspect-ratio test against ``ref``."""
    if box.w <= 0.0 or box.h <= 0.0 or ref.w <= 0.0 or ref.h <= 0.0:
        return False
    area = box.area / ref.area
    aspect = (box.w / box.h) / (ref.w / ref.h)
    return limits.area_lo <= area <= limits.area_hi and limits.aspect_lo <= aspect <= limits.aspect_hi


def filter_shape(candidates: Sequence[Candidate], ref: BoxPx, limits: ShapeLimits) -> tuple[Candidate, ...]:
    """The candidates that pass :func:`shape_ok`, in their order."""
    return tuple(c for c in candidates if shape_ok(c.box, ref, limits))


def nms(candidates: Sequence[Candidate], iou_threshold: float, top_k: int) -> tuple[Candidate, ...]:
    """Greedy non-maximum suppression: best score first, drop those overlapping a kept one by more
    than ``iou_threshold``, at most ``top_k``. Ties keep the input order (stable sort)."""
    kept: list[Candidate] = []
    for cand in sorted(candidates, key=lambda c: -c.score):
        if all(iou(cand.box, k.box) <= iou_threshold for k in kept):
            kept.append(cand)
            if len(kept) == top_k:
                break
    return tuple(kept)


def working_scale(width: int, height: int, templates: Sequence[Template], config: RedetectConfig) -> float:
    """Downscale factor (≤ 1) of the frame for matching (see ``RedetectConfig.min_template_px``)."""
    f = min(1.0, config.max_side_px / max(width, height))
    sides = [min(t.crop.shape) for t in templates if t.crop.size]
    if sides and min(sides) * f < config.min_template_px:
        f = min(1.0, config.min_template_px / min(sides))
    return f


def _peaks(response: npt.NDArray[np.float32], count: int, half_w: int,
           half_h: int) -> list[tuple[float, int, int]]:
    """Up to ``count`` ``(value, x, y)`` maxima, each suppressing a ``(2·half+1)`` window around
    it (the response is modified in place)."""
    out: list[tuple[float, int, int]] = []
    rows, cols = response.shape
    for _ in range(count):
        _, value, _, (x, y) = cv2.minMaxLoc(response)
        if not value > _SUPPRESSED:
            break
        out.append((float(value), int(x), int(y)))
        rs = slice(max(0, y - half_h), min(rows, y + half_h + 1))
        cs = slice(max(0, x - half_w), min(cols, x + half_w + 1))
        response[rs, cs] = _SUPPRESSED
    return out


def _target(window: BoxPx, frac: tuple[float, float]) -> BoxPx:
    w, h = window.w * frac[0], window.h * frac[1]
    return BoxPx(window.cx - w / 2.0, window.cy - h / 2.0, w, h)


def template_candidates(gray: npt.NDArray[np.uint8], templates: Sequence[Template],
                        config: RedetectConfig) -> tuple[Candidate, ...]:
    """The best ``top_k`` template-matching candidates over the whole frame (module docstring).

    Each template is matched at each of ``config.scales`` times its own size on the frame
    downscaled by :func:`working_scale`; templates that do not fit or are flat
    (:data:`MIN_TEMPLATE_STD`) are skipped. A candidate's box
    is the target part (``Template.target_frac``) of the matched window, in full-resolution
    pixels. Scores are NCC values in [-1, 1] (non-finite response cells count as -1). The NMS
    runs on the target boxes. Empty when nothing fits.
    """
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"template_candidates needs a uint8 HxW image, got {gray.dtype} {gray.shape}")
    height, width = gray.shape
    templates = [t for t in templates if min(t.crop.shape) >= 2 and float(t.crop.std()) >= MIN_TEMPLATE_STD]
    if not templates:
        return ()
    f = working_scale(width, height, templates, config)
    sw, sh = max(1, round(width * f)), max(1, round(height * f))
    small = np.asarray(
        gray if (sw, sh) == (width, height) else cv2.resize(gray, (sw, sh), interpolation=cv2.INTER_AREA),
        dtype=np.uint8)
    fx, fy = sw / width, sh / height
    found: list[Candidate] = []
    for template in templates:
        tpl = template.crop
        th0, tw0 = tpl.shape
        for s in config.scales:
            tw, th = max(3, round(tw0 * fx * s)), max(3, round(th0 * fy * s))
            if tw > sw or th > sh:
                continue
            interp = cv2.INTER_AREA if s * fx < 1.0 else cv2.INTER_LINEAR
            resized = cv2.resize(tpl, (tw, th), interpolation=interp)
            raw = np.asarray(cv2.matchTemplate(small, resized, cv2.TM_CCOEFF_NORMED), dtype=np.float32)
            response = np.clip(np.nan_to_num(raw, nan=-1.0, posinf=-1.0, neginf=-1.0), -1.0, 1.0)
            for value, x, y in _peaks(response, config.peaks_per_map, tw // 2, th // 2):
                window = BoxPx(x / fx, y / fy, tw / fx, th / fy)
                found.append(Candidate(_target(window, template.target_frac), value, "template"))
    return nms(found, config.nms_iou, config.top_k)


def event_candidates(counts: npt.NDArray[np.integer] | npt.NDArray[np.floating], top_k: int = 5, *,
                     min_count: float = 1.0, grow_px: int = 2,
                     min_events: float = 5.0) -> tuple[Candidate, ...]:
    """Blobs of event activity in a per-pixel count image ``(H, W)`` (e.g. ON + OFF of
    :func:`perception.events.count_frame`), the ``top_k`` with the most events.

    Pixels with at least ``min_count`` events are grown by ``grow_px`` (a dilation, so a drone's
    scattered events join one blob) and labelled (8-connected); a blob's box is its bounding box in
    the count image's pixels (of its pixels with ``min_count`` events), its score its share of all
    events. Blobs with fewer than ``min_events`` events are dropped. Non-finite or negative counts
    count as 0. One threshold, one dilation, one labelling, then work on the blobs' windows only.
    """
    if counts.ndim != 2:
        raise ValueError(f"counts must be HxW, got shape {counts.shape}")
    if np.issubdtype(counts.dtype, np.integer):
        values = np.maximum(counts, 0).astype(np.float32)
    else:
        values = np.maximum(np.nan_to_num(counts.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0), 0.0)
    flat = values.ravel()
    nonzero = np.flatnonzero(flat)
    total = float(flat[nonzero].sum())
    if total <= 0.0:
        return ()
    active = values >= min_count
    mask = active.astype(np.uint8)
    if grow_px > 0:
        kernel = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
        mask = np.asarray(cv2.dilate(mask, kernel), dtype=np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return ()
    sums = np.bincount(labels.ravel()[nonzero], weights=flat[nonzero], minlength=n)
    out: list[Candidate] = []
    for i in np.argsort(-sums[1:], kind="stable") + 1:
        if sums[i] < min_events or len(out) == top_k:
            break
        x, y, w, h = (int(v) for v in stats[i, :4])
        win = (slice(y, y + h), slice(x, x + w))
        ys, xs = np.nonzero((labels[win] == i) & active[win])
        x0, y0 = x + int(xs.min()), y + int(ys.min())
        x1, y1 = x + int(xs.max()) + 1, y + int(ys.max()) + 1
        out.append(Candidate(BoxPx(float(x0), float(y0), float(x1 - x0), float(y1 - y0)),
                             float(sums[i]) / total, "events"))
    return tuple(out)
