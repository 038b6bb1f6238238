"""HOG-like cell features of gray patches (Dalal & Triggs, CVPR 2005; the fHOG used by KCF, DSST and
CSRT), shared by the scale filter (:mod:`perception.tracking.scale_filter`) and the fusion
tracker's hand-made frame features (``FusionConfig.frame_features``).

Per ``cell``² cell of each patch: 9 unsigned gradient-orientation bins (20° each; each pixel's
gradient magnitude soft-assigned to the two nearest bins), divided by the root of the gradient
energy of the 3x3 neighbouring cells (times 3, so a uniform texture gives values near 1/3) and
clipped at 0.2, then the cell's mean intensity standardised over the patch (times 0.5). Pure numpy +
OpenCV; no learned weights, so nothing in it depends on what the simulator's targets look like.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["HOG_CHANNELS", "cell_features"]

_BINS = 9
"""Unsigned gradient-orientation bins (HOG's 20° bins)."""
_CLIP = 0.2
"""HOG's clipping of normalised histogram values."""
_EPS = 1e-6
HOG_CHANNELS = _BINS + 1
"""Channels of :func:`cell_features`: the orientation bins, then the mean intensity."""


def cell_features(stack: npt.NDArray[np.float32], cell: int) -> npt.NDArray[np.float64]:
    """``(N, H, W)`` gray patches (any scale) → ``(N, 10, H // cell, W // cell)`` (module docstring)."""
    if stack.ndim != 3 or cell < 1 or stack.shape[1] < cell or stack.shape[2] < cell:
        raise ValueError(f"need (N, H, W) patches of at least one {cell}-px cell, got {stack.shape}")
    n = stack.shape[0]
    ch, cw = stack.shape[1] // cell, stack.shape[2] // cell
    h, w = ch * cell, cw * cell
    stack = np.ascontiguousarray(stack[:, :h, :w], dtype=np.float32)
    gx = np.zeros_like(stack)
    gy = np.zeros_like(stack)
    gx[:, :, 1:-1] = stack[:, :, 2:] - stack[:, :, :-2]
    gy[:, 1:-1, :] = stack[:, 2:, :] - stack[:, :-2, :]
    mag, ang = cv2.cartToPolar(gx.reshape(n * h, w), gy.reshape(n * h, w))  # angle in [0, 2pi)
    ang = ang.reshape(n, h, w) * (_BINS / math.pi)
    ang[ang >= _BINS] -= _BINS  # unsigned: [0, 9)
    mag = mag.reshape(n, h, w)
    lo = ang.astype(np.int64)
    frac = ang - lo
    lo[lo >= _BINS] = 0
    hi = lo + 1
    hi[hi == _BINS] = 0
    cell_id = ((np.arange(h) // cell)[:, None] * cw + (np.arange(w) // cell)[None, :])
    base = (np.arange(n)[:, None, None] * (ch * cw) + cell_id[None]) * _BINS
    size = n * ch * cw * _BINS
    hist = np.bincount((base + lo).ravel(), weights=(mag * (1.0 - frac)).ravel(), minlength=size)
    hist += np.bincount((base + hi).ravel(), weights=(mag * frac).ravel(), minlength=size)
    hist = hist.reshape(n, ch, cw, _BINS)
    energy = np.pad((hist ** 2).sum(axis=3), ((0, 0), (1, 1), (1, 1)), mode="edge")
    block = sum(energy[:, i:i + ch, j:j + cw] for i in range(3) for j in range(3))
    hist = np.minimum(hist / np.sqrt(block + _EPS)[..., None] * 3.0, _CLIP)
    means = stack.reshape(n, ch, cell, cw, cell).mean(axis=(2, 4))
    means = (means - means.mean(axis=(1, 2), keepdims=True)) / (means.std(axis=(1, 2), keepdims=True) + 1.0)
    out = np.empty((n, HOG_CHANNELS, ch, cw), dtype=np.float64)
    out[:, :_BINS] = hist.transpose(0, 3, 1, 2)
    out[:, _BINS] = 0.5 * means
    return out
