"""Seeded synthetic images for the long-term layer tests (helpers, not tests)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.types import BoxPx, Frame, Modality, Observation

FRAME_US = 33_333


def background(width: int, height: int, seed: int, sigma: float = 2.0) -> npt.NDArray[np.uint8]:
    """Smooth random clutter (Gaussian-blurred noise stretched to 30..220)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(128.0, 60.0, (height, width)).astype(np.float32)
    blurred = cv2.GaussianBlur(noise, (0, 0), sigma)
    return np.asarray(cv2.normalize(blurred, None, 30, 220, cv2.NORM_MINMAX), dtype=np.uint8)


def blocky(size: int, seed: int, block: int = 4) -> npt.NDArray[np.uint8]:
    """A ``size x size`` texture of random ``block``-pixel squares (a distinctive target)."""
    rng = np.random.default_rng(seed)
    cells = rng.integers(0, 256, (max(1, size // block), max(1, size // block))).astype(np.uint8)
    return np.asarray(cv2.resize(cells, (size, size), interpolation=cv2.INTER_NEAREST), dtype=np.uint8)


def paste(image: npt.NDArray[np.uint8], patch: npt.NDArray[np.uint8], x: int,
          y: int) -> npt.NDArray[np.uint8]:
    """A copy of ``image`` with ``patch`` at top-left ``(x, y)`` (clipped to the image)."""
    out = image.copy()
    h, w = patch.shape
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, image.shape[1]), min(y + h, image.shape[0])
    if x1 > x0 and y1 > y0:
        out[y0:y1, x0:x1] = patch[y0 - y:y1 - y, x0 - x:x1 - x]
    return out


def noisy(image: npt.NDArray[np.uint8], rng: np.random.Generator,
          sigma: float = 3.0) -> npt.NDArray[np.uint8]:
    """Add Gaussian sensor noise."""
    return np.clip(image + rng.normal(0.0, sigma, image.shape), 0, 255).astype(np.uint8)


def observation(i: int, gray: npt.NDArray[np.uint8]) -> Observation:
    t = i * FRAME_US
    return Observation(t, Frame(t, gray, Modality.GRAY))


@dataclass(frozen=True)
class Sequence:
    """Frames, the target's true box per frame (``None`` while absent)."""

    frames: list[npt.NDArray[np.uint8]]
    truth: list[BoxPx | None]


def disappearing_target(*, width: int = 320, height: int = 240, size: int = 24, seed: int = 0,
                        before: int = 30, absent: int = 30, after: int = 25) -> Sequence:
    """A blocky target drifting 1 px/frame right on clutter, gone for ``absent`` frames (only the
    background), then back 120 px away, drifting left."""
    rng = np.random.default_rng(seed)
    bg = background(width, height, seed)
    tex = blocky(size, seed + 100)
    frames: list[npt.NDArray[np.uint8]] = []
    truth: list[BoxPx | None] = []
    for i in range(before + absent + after):
        if i < before:
            x, y = 60 + i, 80
        elif i < before + absent:
            frames.append(noisy(bg, rng))
            truth.append(None)
            continue
        else:
            x, y = 200 - (i - before - absent), 150
        frames.append(noisy(paste(bg, tex, x, y), rng))
        truth.append(BoxPx(float(x), float(y), float(size), float(size)))
    return Sequence(frames, truth)
