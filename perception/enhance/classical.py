"""The enhancer with no weights: exposure matched to the aligned reference, clipped pixels filled.

1. Tone: a *local* exposure gain, in linear light (display gamma 2.2 undone), from the ratio of the
   low-passed aligned reference to the low-passed objective (a Gaussian of a quarter of the crop
   side, about the target's size: a finer gain field copies the reference's own structure, the
   target where it was, into the repair; on hdr-val a twelfth took val2-10's small person from
   AUC 0.713 to 0.271): a shadow band or a glare gradient across the region gets its own gain
   (with a halo of about that width at its edge), and no edge moves. Where the warped reference
   is not real, the global gain of the real part is used.
2. Detail: where the objective is clipped (black or white: nothing left to stretch) and the
   alignment is confident (``min_inliers`` agreeing key points), the aligned reference is used
   instead, feathered over a few pixels. Without a confident alignment clipped pixels stay: a
   reference pasted at the wrong place would show the tracker a target where it was, not where it is.

Without a usable reference (fewer than ``min_valid`` real pixels) it falls back to CLAHE;
:func:`match_histogram` tones a crop to a reference that is not aligned (a frame long ago).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from perception.enhance.align import Aligned

__all__ = ["clahe", "classical_enhance", "local_gain", "match_histogram"]

F32 = npt.NDArray[np.float32]

_BINS = 256
CLIP_LOW = 3.0 / 255.0
CLIP_HIGH = 252.0 / 255.0


def match_histogram(source: F32, reference: F32, mask: npt.NDArray[np.bool_] | None = None) -> F32:
    """``source`` (values in [0, 1]) mapped so that its histogram matches ``reference``'s (both over
    ``mask`` when given); a new array."""
    src = source if mask is None else source[mask]
    ref = reference if mask is None else reference[mask]
    if src.size == 0 or ref.size == 0:
        return source.astype(np.float32, copy=True)
    s_cdf = np.cumsum(np.bincount(_bins(src).ravel(), minlength=_BINS)) / src.size
    r_cdf = np.cumsum(np.bincount(_bins(ref).ravel(), minlength=_BINS)) / ref.size
    lut = np.interp(s_cdf, r_cdf, np.arange(_BINS) / (_BINS - 1)).astype(np.float32)
    return lut[_bins(source)]


def _bins(values: F32) -> npt.NDArray[np.intp]:
    return np.clip(np.rint(values * (_BINS - 1)), 0, _BINS - 1).astype(np.intp)


def clahe(image: F32, clip_limit: float = 3.0, tiles: int = 4) -> F32:
    """OpenCV's CLAHE of a [0, 1] gray crop (the fallback with nothing to match)."""
    u8 = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    op = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(tiles, tiles))
    return op.apply(u8).astype(np.float32) * np.float32(1.0 / 255.0)


GAMMA = 2.2
_MAX_GAIN = 256.0


def smooth_planes(planes: F32, sigma: float, *, cell_sigma: float = 8.0) -> F32:
    """Gaussian blur of ``sigma`` px of each plane of ``planes`` (``(H, W, C)``), computed on a copy
    area-averaged by ``k = floor(sigma / cell_sigma)`` (blur ``sigma / k``) and resized back
    bilinearly: a field this smooth loses nothing at 1/k of the resolution, and the blur costs
    ``k²`` times less (the local gain's sigma is a quarter of the crop)."""
    h, w = planes.shape[:2]
    k = int(sigma // cell_sigma)
    if k < 2 or min(h, w) < 4 * k:
        return np.asarray(cv2.GaussianBlur(planes, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE),
                          np.float32).reshape(planes.shape)
    small = cv2.resize(planes, (max(1, round(w / k)), max(1, round(h / k))), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / k, borderType=cv2.BORDER_REPLICATE)
    out = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.asarray(out, np.float32).reshape(planes.shape)


def local_gain(objective: F32, reference: F32, valid: F32) -> F32:
    """``objective`` re-exposed pixel by pixel to ``reference``'s local level (step 1)."""
    lin_obj = np.power(objective, GAMMA, dtype=np.float32)
    lin_ref = np.power(reference, GAMMA, dtype=np.float32)
    eps = np.float32(1e-4)
    smooth = smooth_planes(np.dstack([valid, lin_ref * valid, lin_obj * valid]), max(objective.shape) / 4.0)
    weight = smooth[..., 0]
    mean_ref = smooth[..., 1] / np.maximum(weight, eps)
    mean_obj = smooth[..., 2] / np.maximum(weight, eps)
    real = valid > 0.5
    global_gain = (float(lin_ref[real].mean()) + 1e-4) / (float(lin_obj[real].mean()) + 1e-4)
    gain = np.where(weight > 0.2, (mean_ref + eps) / (mean_obj + eps), np.float32(global_gain))
    gain = np.clip(gain, 1.0 / _MAX_GAIN, _MAX_GAIN).astype(np.float32)
    return np.asarray(np.power(np.clip(lin_obj * gain, 0.0, 1.0), 1.0 / GAMMA), np.float32)


def classical_enhance(objective: F32, aligned: Aligned | None, *, min_valid: int = 64,
                      min_inliers: int = 6, feather_px: float = 2.0) -> F32:
    """The objective crop (HxW in [0, 1]) repaired from the aligned reference (module docstring)."""
    if aligned is None or int(aligned.valid.sum()) < min_valid:
        return clahe(objective)
    valid = aligned.valid > 0.5
    out = local_gain(objective, aligned.image, aligned.valid)
    clipped = ((objective <= CLIP_LOW) | (objective >= CLIP_HIGH)) & valid
    if aligned.inliers >= min_inliers and clipped.any():
        w = clipped.astype(np.float32)
        if feather_px > 0:
            w = np.maximum(cv2.GaussianBlur(w, (0, 0), feather_px), w)
        w *= aligned.valid
        out = out * (1.0 - w) + aligned.image * w
    return np.clip(out, 0.0, 1.0).astype(np.float32)
