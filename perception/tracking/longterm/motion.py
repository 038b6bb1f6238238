"""Camera-motion estimation (CME, seed C §3.1): GFTT corners + pyramidal Lucas-Kanade + RANSAC.

Seed C maps the search region of a *reference* frame (the latest reliable frame among the last 10,
never one whose result came from re-detection) into the current frame with an affine transform
estimated from matched key points (``R_t = T(R_tr; O)``, eq. 1). Seed C uses SIFT; here GFTT +
pyramidal LK + :func:`cv2.estimateAffinePartial2D` (rotation, uniform scale, translation), which
``../shared/reference/TRACKING.md`` §4 measured as the most accurate and cheapest option on
640x480 (~10 ms at full resolution; this module works on a copy downscaled to
:attr:`MotionConfig.max_side_px`, which cuts that roughly by the pixel ratio).

Conventions:

* Images are uint8 gray ``H x W`` (the caller converts colour once per frame).
* A :class:`MotionFrame` is a prepared frame: its downscaled copy and its corners, computed once,
  so a frame that later serves as the reference does not detect its corners again.
* :class:`CameraMotion` holds the 2x3 affine ``A`` in **full-resolution pixels** that maps a point
  of the reference frame to the current frame: ``[x', y'] = A @ [x, y, 1]`` (top-left origin,
  x right, y down, as :class:`~perception.types.BoxPx`). When ``ok`` is false, ``A`` is the
  identity and should not be trusted.
* Pure: no state besides the explicit :class:`ReferenceBuffer`; deterministic (OpenCV's RANSAC
  starts from a fixed RNG state on every call).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.types import BoxPx

__all__ = [
    "CameraMotion",
    "MotionConfig",
    "MotionFrame",
    "Reference",
    "ReferenceBuffer",
    "estimate_motion",
    "prepare_frame",
    "relative_motion",
    "warp_box",
]

Affine = tuple[float, float, float, float, float, float]
"""Row-major 2x3 affine ``(a00, a01, a02, a10, a11, a12)``."""
IDENTITY: Affine = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


@dataclass(frozen=True, slots=True)
class MotionConfig:
    """CME settings. Pixel sizes marked *small* are in the downscaled copy."""

    max_side_px: int = 320
    """Longest side of the downscaled copy (the full frame is used when it is already smaller)."""
    max_corners: int = 100
    """GFTT corners per frame."""
    quality: float = 0.01
    """GFTT quality level (fraction of the best corner's response)."""
    min_distance_px: float = 8.0
    """Least distance between corners (small px)."""
    lk_window_px: int = 11
    """LK window side (small px, odd). LK's cost grows with corners x window area: 100 corners at
    11 px cost ~0.7 ms on 320x240, 150 at 21 px ~4 ms (one core, this machine)."""
    lk_levels: int = 3
    """LK pyramid levels above the base: motions up to ~``window/2 * 2^levels`` small px (~40 small
    px = ~80 px at 640x480) are followed."""
    ransac_px: float = 1.5
    """RANSAC reprojection threshold (small px)."""
    min_inliers: int = 10
    """Fewest RANSAC inliers for a trusted estimate."""
    min_inlier_ratio: float = 0.3
    """Fewest inliers per tracked corner for a trusted estimate."""
    max_scale_change: float = 0.25
    """An estimate whose scale differs from 1 by more is rejected (a degenerate fit)."""

    def __post_init__(self) -> None:
        if self.max_side_px < 32:
            raise ValueError(f"max_side_px must be >= 32, got {self.max_side_px}")
        if self.max_corners < 3:
            raise ValueError(f"max_corners must be >= 3, got {self.max_corners}")
        if not 0.0 < self.quality < 1.0:
            raise ValueError(f"quality must be in (0, 1), got {self.quality}")
        if not (math.isfinite(self.min_distance_px) and self.min_distance_px >= 0.0):
            raise ValueError(f"min_distance_px must be finite and >= 0, got {self.min_distance_px}")
        if self.lk_window_px < 3 or self.lk_window_px % 2 == 0:
            raise ValueError(f"lk_window_px must be odd and >= 3, got {self.lk_window_px}")
        if not 0 <= self.lk_levels <= 6:
            raise ValueError(f"lk_levels must be in [0, 6], got {self.lk_levels}")
        if not (math.isfinite(self.ransac_px) and self.ransac_px > 0.0):
            raise ValueError(f"ransac_px must be finite and > 0, got {self.ransac_px}")
        if self.min_inliers < 3:
            raise ValueError(f"min_inliers must be >= 3, got {self.min_inliers}")
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise ValueError(f"min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio}")
        if not 0.0 < self.max_scale_change < 1.0:
            raise ValueError(f"max_scale_change must be in (0, 1), got {self.max_scale_change}")


@dataclass(frozen=True, slots=True, eq=False)
class MotionFrame:
    """A frame prepared for CME: the downscaled gray copy, its scale and its GFTT corners.

    ``scale_xy`` = (small width / full width, small height / full height). ``corners`` is
    ``(N, 1, 2)`` float32 in small pixels (``N`` may be 0, e.g. on a flat image).
    """

    small: npt.NDArray[np.uint8]
    scale_xy: tuple[float, float]
    corners: npt.NDArray[np.float32]
    full_size: tuple[int, int]
    """``(width, height)`` of the full-resolution frame."""


@dataclass(frozen=True, slots=True)
class CameraMotion:
    """Reference → current camera motion (module docstring for the convention).

    ``tracked``: corners LK followed; ``inliers``: RANSAC inliers among them;
    ``inlier_ratio`` = inliers / tracked (0 when nothing was tracked).
    """

    affine: Affine
    inliers: int
    tracked: int
    inlier_ratio: float
    ok: bool

    @staticmethod
    def failed(tracked: int = 0, inliers: int = 0) -> CameraMotion:
        """The identity, marked not ok."""
        ratio = inliers / tracked if tracked > 0 else 0.0
        return CameraMotion(IDENTITY, inliers, tracked, ratio, ok=False)

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The affine as a fresh ``(2, 3)`` float64 array."""
        return np.array(self.affine, dtype=np.float64).reshape(2, 3)

    @property
    def scale(self) -> float:
        """Uniform scale of the (partial) affine: ``sqrt(|det A[:, :2]|)``."""
        a00, a01, _, a10, a11, _ = self.affine
        return math.sqrt(abs(a00 * a11 - a01 * a10))

    def apply(self, x: float, y: float) -> tuple[float, float]:
        """Map a full-resolution point of the reference frame into the current frame."""
        a00, a01, a02, a10, a11, a12 = self.affine
        return (a00 * x + a01 * y + a02, a10 * x + a11 * y + a12)


def _small_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    f = min(1.0, max_side / max(width, height))
    return max(1, round(width * f)), max(1, round(height * f))


def prepare_frame(gray: npt.NDArray[np.uint8], config: MotionConfig) -> MotionFrame:
    """Downscale ``gray`` (``INTER_AREA``) and detect its GFTT corners."""
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"prepare_frame needs a uint8 HxW image, got {gray.dtype} {gray.shape}")
    height, width = gray.shape
    sw, sh = _small_size(width, height, config.max_side_px)
    small = np.ascontiguousarray(
        gray if (sw, sh) == (width, height) else cv2.resize(gray, (sw, sh), interpolation=cv2.INTER_AREA),
        dtype=np.uint8)
    found = cv2.goodFeaturesToTrack(small, config.max_corners, config.quality, config.min_distance_px)
    corners = (np.zeros((0, 1, 2), np.float32) if found is None
               else np.ascontiguousarray(found, dtype=np.float32).reshape(-1, 1, 2))
    return MotionFrame(small, (sw / width, sh / height), corners, (width, height))


def _to_full(small_affine: npt.NDArray[np.float64], scale_xy: tuple[float, float]) -> Affine:
    """``D^-1 A D`` with ``D = diag(sx, sy)``: the small-pixel affine in full-resolution pixels."""
    sx, sy = scale_xy
    a = small_affine
    return (float(a[0, 0]), float(a[0, 1] * sy / sx), float(a[0, 2] / sx),
            float(a[1, 0] * sx / sy), float(a[1, 1]), float(a[1, 2] / sy))


def _follow(ref: MotionFrame, cur: MotionFrame,
            config: MotionConfig) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The reference corners LK followed into ``cur`` and where they went, ``(N, 2)`` each
    (small pixels, finite; ``N`` may be 0)."""
    empty = np.zeros((0, 2), np.float32)
    if len(ref.corners) == 0:
        return empty, empty
    win = (config.lk_window_px, config.lk_window_px)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(ref.small, cur.small, ref.corners, None,
                                             winSize=win, maxLevel=config.lk_levels, criteria=criteria)
    src = ref.corners.reshape(-1, 2)
    dst = np.asarray(nxt, dtype=np.float32).reshape(-1, 2)
    keep = np.asarray(status).reshape(-1).astype(bool) & np.isfinite(dst).all(axis=1)
    return src[keep], dst[keep]


def _plausible(motion: CameraMotion, config: MotionConfig) -> bool:
    return (motion.inliers >= config.min_inliers and motion.inlier_ratio >= config.min_inlier_ratio
            and abs(motion.scale - 1.0) <= config.max_scale_change)


def estimate_motion(ref: MotionFrame, cur: MotionFrame, config: MotionConfig) -> CameraMotion:
    """Camera motion from ``ref`` to ``cur`` (both prepared with the same ``config``).

    LK follows the reference's corners into the current frame; RANSAC fits a partial affine
    (4 DoF). Not ok (identity) when the frames differ in size, too few corners are followed, the
    fit fails, has too few inliers, a non-finite value or an implausible scale. Never raises for
    image content; the same inputs give the same result.
    """
    if ref.full_size != cur.full_size or ref.small.shape != cur.small.shape:
        return CameraMotion.failed()
    src, dst = _follow(ref, cur, config)
    tracked = len(src)
    if tracked < config.min_inliers:
        return CameraMotion.failed(tracked)
    fit, mask = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                            ransacReprojThreshold=config.ransac_px)
    inliers = 0 if mask is None else int(np.count_nonzero(mask))
    fit64 = None if fit is None else np.asarray(fit, dtype=np.float64)
    if fit64 is None or fit64.shape != (2, 3) or not np.isfinite(fit64).all():
        return CameraMotion.failed(tracked, inliers)
    motion = CameraMotion(_to_full(fit64, ref.scale_xy), inliers, tracked, inliers / tracked, ok=True)
    return motion if _plausible(motion, config) else CameraMotion.failed(tracked, inliers)


def relative_motion(to_cur: CameraMotion, to_prev: CameraMotion) -> CameraMotion:
    """The motion from the previous frame to the current one, given both frames' motion from the
    same reference: ``to_cur ∘ to_prev⁻¹`` (full-resolution pixels). Not ok when either is not,
    or ``to_prev`` is singular; its inlier counts are the smaller of the two."""
    if not (to_cur.ok and to_prev.ok):
        return CameraMotion.failed()
    a00, a01, a02, a10, a11, a12 = to_prev.affine
    det = a00 * a11 - a01 * a10
    if not (math.isfinite(det) and abs(det) > 1e-9):
        return CameraMotion.failed()
    inv = np.array([[a11 / det, -a01 / det, (a01 * a12 - a11 * a02) / det],
                    [-a10 / det, a00 / det, (a10 * a02 - a00 * a12) / det], [0.0, 0.0, 1.0]])
    cur = np.vstack([to_cur.matrix, [0.0, 0.0, 1.0]])
    m = (cur @ inv)[:2]
    affine: Affine = (float(m[0, 0]), float(m[0, 1]), float(m[0, 2]),
                      float(m[1, 0]), float(m[1, 1]), float(m[1, 2]))
    inliers, tracked = min(to_cur.inliers, to_prev.inliers), min(to_cur.tracked, to_prev.tracked)
    return CameraMotion(affine, inliers, tracked, inliers / tracked if tracked else 0.0, ok=True)


def warp_box(box: BoxPx, motion: CameraMotion) -> BoxPx:
    """Move ``box`` by the camera motion: the centre is mapped by the affine, the width and height
    are multiplied by its scale (the box stays axis-aligned; the rotation only moves the centre)."""
    cx, cy = motion.apply(box.cx, box.cy)
    s = motion.scale
    w, h = box.w * s, box.h * s
    return BoxPx(cx - w / 2.0, cy - h / 2.0, w, h)


@dataclass(frozen=True, slots=True)
class Reference:
    """A frame that may serve as the CME reference: its index, prepared frame and reported box."""

    index: int
    frame: MotionFrame
    box: BoxPx


class ReferenceBuffer:
    """The latest reliable frames (seed C: the reference is the latest reliable frame among the
    last ``max_age`` frames; frames whose result came from re-detection never serve).

    Frame indices are the caller's frame counter (strictly increasing). Deterministic, bounded
    (at most ``max_age`` entries).
    """

    def __init__(self, max_age: int = 10) -> None:
        if max_age < 1:
            raise ValueError(f"max_age must be >= 1, got {max_age}")
        self.max_age = max_age
        self._items: deque[Reference] = deque(maxlen=max_age)

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def push(self, index: int, frame: MotionFrame, box: BoxPx, *, reliable: bool,
             redetected: bool = False) -> None:
        """Offer frame ``index``; it is kept only when reliable and not from re-detection."""
        if self._items and index <= self._items[-1].index:
            raise ValueError(f"frame index {index} is not after {self._items[-1].index}")
        if reliable and not redetected:
            self._items.append(Reference(index, frame, box))

    def reference(self, index: int) -> Reference | None:
        """The latest kept frame among the ``max_age`` frames before ``index``, or ``None``."""
        while self._items and index - self._items[0].index > self.max_age:
            self._items.popleft()
        if not self._items or self._items[-1].index >= index:
            return None
        return self._items[-1]
