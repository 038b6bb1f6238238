"""Key points mapped from the reference frame to the objective frame (seed A, section 2.1).

``event_harris``: the events between the two frames (inside the region) are split into groups of
equal duration, each group is projected into an event frame (a blurred event count), Harris corners
are found per event frame, and each corner is matched to the nearest corner within ``radius`` pixels
in the next event frame; the chains that survive from the first group to the last are the
trajectories, whose ends map a point of the reference frame to the objective frame. Events keep
seeing edges when the frames are black or clipped, so this works where the frames cannot.

The two ablation guides of seed A (Figure 10): ``random_events`` takes random event positions as
key points and assumes no motion; ``rgb_harris`` detects Harris corners in the two frames
themselves and matches them by the same radius rule (little to find in a black or white frame).

All coordinates are region pixels (``x`` right, ``y`` down) of the :class:`Region` given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.enhance.visibility import Region

__all__ = ["Events", "KeyPoints", "event_harris", "events_in", "random_events", "rgb_harris"]

F32 = npt.NDArray[np.float32]
_QUALITY = 0.01
"""Harris quality level, relative to the strongest corner: one strong corner (a shadow edge
sweeping the region) must not hide the rest."""


@dataclass(frozen=True, slots=True, eq=False)
class KeyPoints:
    """``ref[i]`` in the reference frame is ``obj[i]`` in the objective frame (``(n, 2)`` x, y)."""

    ref: F32
    obj: F32

    def __post_init__(self) -> None:
        if self.ref.shape != self.obj.shape or self.ref.ndim != 2 or self.ref.shape[1] != 2:
            raise ValueError(f"key points need two (n, 2) arrays, got {self.ref.shape} and {self.obj.shape}")

    def __len__(self) -> int:
        return int(self.ref.shape[0])

    @classmethod
    def empty(cls) -> KeyPoints:
        return cls(np.empty((0, 2), np.float32), np.empty((0, 2), np.float32))


def _corners(image: F32, max_corners: int, quality: float, min_distance: float) -> F32:
    """Harris corners (``cv2.goodFeaturesToTrack`` with the Harris measure) as ``(n, 2)`` x, y."""
    if float(image.max(initial=0.0)) <= 0.0:
        return np.empty((0, 2), np.float32)
    pts = cv2.goodFeaturesToTrack(image, maxCorners=max_corners, qualityLevel=quality,
                                  minDistance=min_distance, blockSize=3, useHarrisDetector=True, k=0.04)
    return np.empty((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)


def _nearest(points: F32, candidates: F32, radius: float,
             ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
    """For each point, the index of the nearest candidate and whether it is within ``radius``."""
    if candidates.shape[0] == 0 or points.shape[0] == 0:
        return np.zeros(points.shape[0], np.intp), np.zeros(points.shape[0], bool)
    d2 = ((points[:, None, :] - candidates[None, :, :]) ** 2).sum(axis=2)
    idx = np.argmin(d2, axis=1)
    return idx, d2[np.arange(points.shape[0]), idx] <= radius * radius


def _event_frame(x: npt.NDArray[np.int32], y: npt.NDArray[np.int32], shape: tuple[int, int],
                 blur: float) -> F32:
    h, w = shape
    counts = np.bincount(y * w + x, minlength=h * w)  # np.add.at, 10x faster
    frame = counts.reshape(h, w).astype(np.float32)
    if blur > 0:
        frame = np.asarray(cv2.GaussianBlur(frame, (0, 0), blur), np.float32)
    return frame


Events = npt.NDArray[np.void] | Sequence[npt.NDArray[np.void]]
"""Events in the canonical structured array (sorted by ``t``), or several such arrays in time
order (e.g. one per frame of a window: they are filtered before they are joined, which is
cheaper than joining the whole packets)."""


def events_in(events: Events, region: Region, lo: int, hi: int,
              ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int64]]:
    """``(x, y, t)`` of the events with ``lo <= t < hi`` inside ``region`` (region pixels), in
    time order."""
    chunks = [events] if isinstance(events, np.ndarray) else list(events)
    xs, ys, ts = [], [], []
    for chunk in chunks:
        t = chunk["t"]
        ev = chunk[np.searchsorted(t, lo, "left"):np.searchsorted(t, hi, "left")]
        if ev.size == 0:
            continue
        ex, ey = ev["x"], ev["y"]  # uint16 views: compared in place, only the hits are copied
        hit = np.flatnonzero((ex >= region.x0) & (ex < region.x0 + region.w)
                             & (ey >= region.y0) & (ey < region.y0 + region.h))
        xs.append(ex[hit].astype(np.int32) - region.x0)
        ys.append(ey[hit].astype(np.int32) - region.y0)
        ts.append(ev["t"][hit].astype(np.int64))
    if not xs:
        return np.empty(0, np.int32), np.empty(0, np.int32), np.empty(0, np.int64)
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)


def event_harris(events: Events, region: Region, t_ref_us: int, t_obj_us: int, *,
                 groups: int = 6, radius: float = 4.0, max_corners: int = 48,
                 min_events: int = 40, blur: float = 1.0, scale: int = 1) -> KeyPoints:
    """Key points of the reference frame at ``t_ref_us`` mapped to the objective at ``t_obj_us``
    through Harris corners of ``groups`` event frames between them (either order of times).

    ``events`` (:data:`Events`) in sensor pixels; only those inside ``region`` count. A group with
    fewer than ``min_events`` events is skipped (its corners would be noise). Fewer than two
    usable groups: no key points. ``scale`` > 1 bins the events into ``scale``² px cells (the
    event frames, blur, corner spacing and match radius all shrink by it; the key points come back
    at the cells' centres in region pixels): the corner search costs ``scale²`` times less."""
    if groups < 2 or scale < 1:
        raise ValueError("event_harris needs at least two groups and a scale >= 1")
    lo, hi = sorted((int(t_ref_us), int(t_obj_us)))
    x, y, te = events_in(events, region, lo, hi)
    if scale > 1:
        x, y = x // scale, y // scale
    shape = (-(-region.h // scale), -(-region.w // scale))
    blur, radius, spacing = blur / scale, radius / scale, max(1.0, 3.0 / scale)
    edges = np.linspace(lo, hi, groups + 1)
    # te is sorted: group g, edges[g] <= t < edges[g + 1], is one slice
    bounds = np.searchsorted(te, edges, "left")
    bounds[0], bounds[-1] = 0, te.size
    frames = []
    for g in range(groups):
        s, e = int(bounds[g]), int(bounds[g + 1])
        if e - s >= min_events:
            frames.append(_event_frame(x[s:e], y[s:e], shape, blur))
    if len(frames) < 2:
        return KeyPoints.empty()
    if t_obj_us < t_ref_us:
        frames.reverse()  # walk from the reference's time to the objective's
    start = _corners(frames[0], max_corners, _QUALITY, spacing)
    current = start.copy()
    alive = np.ones(start.shape[0], bool)
    for frame in frames[1:]:
        nxt = _corners(frame, max_corners * 2, _QUALITY, spacing)
        idx, ok = _nearest(current, nxt, radius)
        alive &= ok
        if nxt.shape[0]:
            current = np.where(ok[:, None], nxt[idx], current)
    if scale == 1:
        return KeyPoints(start[alive], current[alive])
    half = (scale - 1) / 2.0
    return KeyPoints(start[alive] * scale + half, current[alive] * scale + half)


def random_events(events: Events, region: Region, t_ref_us: int, t_obj_us: int, *,
                  count: int = 48, seed: int = 0) -> KeyPoints:
    """Seed A's "random event signals" guide: ``count`` random events between the two frames,
    inside ``region``, taken as key points that did not move."""
    lo, hi = sorted((int(t_ref_us), int(t_obj_us)))
    x, y, _ = events_in(events, region, lo, hi)
    pts = np.stack([x, y], axis=1).astype(np.float32)
    if pts.shape[0] > count:
        pts = pts[np.random.default_rng(seed).choice(pts.shape[0], count, replace=False)]
    return KeyPoints(pts.copy(), pts.copy())


def rgb_harris(reference: F32, objective: F32, *, radius: float = 4.0, max_corners: int = 48) -> KeyPoints:
    """Seed A's "Harris corners of the RGB frames" guide: corners of the two gray crops (same region,
    [0, 1]), each reference corner matched to the nearest objective corner within ``radius``."""
    if reference.shape != objective.shape:
        raise ValueError("rgb_harris needs two crops of one region")
    ref = _corners(np.ascontiguousarray(reference, np.float32), max_corners, _QUALITY, 3.0)
    obj = _corners(np.ascontiguousarray(objective, np.float32), max_corners * 2, _QUALITY, 3.0)
    idx, ok = _nearest(ref, obj, radius)
    if not ok.any():
        return KeyPoints.empty()
    return KeyPoints(ref[ok], obj[idx[ok]])
