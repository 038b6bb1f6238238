"""The procedural building blocks that the world generators share: seeded multi-octave value
noise (square, resampled to any size, and 1-D), the Rec. 601 luminance of a linear BGR image, and
freezing a generated array read-only. Everything random draws from the ``np.random.Generator``
passed in, so the same generator state gives the same bytes.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

_GRAY_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float32)


def to_gray(bgr: F32) -> F32:
    """Luminance of a linear BGR image (Rec. 601 weights)."""
    return (bgr @ _GRAY_BGR).astype(np.float32)


def _ro(a: npt.NDArray[np.generic]) -> None:
    a.setflags(write=False)


def _value_noise(
    rng: np.random.Generator, size: int, base_cells: int, octaves: int, persistence: float = 0.5,
) -> F32:
    """Multi-octave value noise in [0, 1] (``size x size``), cubic-interpolated seeded grids."""
    acc = np.zeros((size, size), dtype=np.float32)
    amp, total = 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        grid = rng.random((cells + 1, cells + 1), dtype=np.float32)
        up = cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        acc += np.float32(amp) * up
        total += amp
        amp *= persistence
        cells = min(cells * 2, size)
    acc /= np.float32(total)
    lo, hi = float(acc.min()), float(acc.max())
    return ((acc - lo) / max(hi - lo, 1e-6)).astype(np.float32)


def _noise_image(rng: np.random.Generator, cols: int, rows: int, base_cells: int,
                 octaves: int) -> F32:
    """Value noise in [0, 1] resampled to ``rows x cols``."""
    n = max(cols, rows)
    sq = _value_noise(rng, n, base_cells, octaves)
    return np.asarray(cv2.resize(sq, (cols, rows), interpolation=cv2.INTER_LINEAR), np.float32)


def _noise_1d(rng: np.random.Generator, n: int, cells: int) -> F32:
    """Smooth seeded 1-D noise in [-1, 1] of length ``n`` (cubic through ``cells + 1`` knots)."""
    knots = rng.uniform(-1.0, 1.0, size=(1, cells + 1)).astype(np.float32)
    out = cv2.resize(knots, (n, 1), interpolation=cv2.INTER_CUBIC)[0]
    return np.asarray(np.clip(out, -1.0, 1.0), np.float32)

