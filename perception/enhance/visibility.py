"""Seed A's visibility score and its objective/reference selection (section 2.2).

Visibility ``V = Var(I - lowpass(I))`` (eq. 1): the energy of the detail a frame still carries.
Badly exposed regions are flat (black or clipped white) and score low. ``I`` is the gray image in
[0, 1] (8-bit / 255), so scores of different frames, regions and exposures are on one scale; the
low-pass is a Gaussian of ``sigma`` pixels (TRACKING.md §timings: ~1.6 ms at 640x480 whole frame,
a search region is a few hundredths of that).

*Normalised* visibility divides by the best score in the window, so the stopping rule's ``eta``
(seed A: 0.1) reads as a fraction of the best frame's detail.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["Region", "SelectedPair", "crop_gray", "select_pairs", "visibility"]

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class Region:
    """An integer pixel rectangle ``[x0, x0 + w) x [y0, y0 + h)`` inside an image."""

    x0: int
    y0: int
    w: int
    h: int

    def __post_init__(self) -> None:
        if self.w <= 0 or self.h <= 0 or self.x0 < 0 or self.y0 < 0:
            raise ValueError(f"region needs a non-negative origin and a positive size, got {self}")

    @classmethod
    def around(cls, cx: float, cy: float, w: float, h: float, width: int, height: int,
               min_side: int = 16) -> Region:
        """The rectangle of size ``w x h`` (at least ``min_side``) centred on ``(cx, cy)``, clipped
        to a ``width x height`` image (never empty: at least one pixel stays inside)."""
        if not all(np.isfinite(v) for v in (cx, cy, w, h)):
            raise ValueError(f"region around non-finite values {(cx, cy, w, h)}")
        w = min(max(w, min_side), width)
        h = min(max(h, min_side), height)
        x0 = round(min(max(cx - w / 2.0, 0.0), width - w))
        y0 = round(min(max(cy - h / 2.0, 0.0), height - h))
        return cls(x0, y0, max(1, min(round(w), width - x0)), max(1, min(round(h), height - y0)))

    @property
    def slices(self) -> tuple[slice, slice]:
        return slice(self.y0, self.y0 + self.h), slice(self.x0, self.x0 + self.w)


def crop_gray(image: U8, region: Region | None = None) -> F32:
    """The gray crop of ``image`` (HxW or BGR HxWx3) in [0, 1] as float32 (a new array)."""
    patch = image if region is None else image[region.slices]
    if patch.ndim == 3:
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(patch), cv2.COLOR_BGR2GRAY), np.float32) / 255.0
    gray = patch
    return gray.astype(np.float32) * np.float32(1.0 / 255.0)


def visibility(gray: F32, sigma: float = 2.0) -> float:
    """``Var(I - GaussianBlur(I, sigma))`` of a gray image in [0, 1] (seed A, eq. 1)."""
    if gray.ndim != 2 or gray.size == 0:
        raise ValueError(f"visibility needs a non-empty 2-D gray image, got shape {gray.shape}")
    low = cv2.GaussianBlur(gray, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    return float(np.var(gray - low))


@dataclass(frozen=True, slots=True)
class SelectedPair:
    """One enhancement step: frame ``objective`` is repaired from frame ``reference``."""

    objective: int
    reference: int


def select_pairs(scores: npt.ArrayLike, *, max_iterations: int = 10, eta: float = 0.1) -> list[SelectedPair]:
    """Seed A's selection inside one window of visibility ``scores``: repeatedly take the lowest
    (objective) and the highest (reference); stop after ``max_iterations`` (P = 10) or when their
    normalised difference ``(V_ref - V_obj) / V_ref`` is below ``eta`` (0.1). An enhanced objective
    is assumed to reach its reference's visibility and stays in the window (it may serve as a
    reference later only if it is the best, which it cannot exceed). Frames never picked as
    objective are left alone; each frame is an objective at most once."""
    v = np.asarray(scores, dtype=np.float64).copy()
    if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError("visibility scores must be a 1-D array of finite non-negative values")
    pairs: list[SelectedPair] = []
    done = np.zeros(v.size, dtype=bool)
    for _ in range(max_iterations):
        if v.size < 2 or done.all():
            break
        ref = int(np.argmax(v))
        candidates = np.where(done, np.inf, v)
        candidates[ref] = np.inf
        obj = int(np.argmin(candidates))
        if not np.isfinite(candidates[obj]) or v[ref] <= 0 or (v[ref] - v[obj]) / v[ref] < eta:
            break
        pairs.append(SelectedPair(obj, ref))
        done[obj] = True
        v[obj] = v[ref]
    return pairs
