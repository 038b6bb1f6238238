"""Clip preparation and box sampling for :mod:`perception.tracking.longterm.verifier_net` (whose
docstring describes the input): :func:`crop_clip` cuts each box's context window from the newest
frames and their event voxel patches, :func:`clip_input` turns those arrays into the net's
standardised tensors, and :func:`positive_boxes` / :func:`negative_boxes` / :func:`lookalike_boxes`
draw the target, background and template-matching look-alike boxes that the online head fit and
the training (``flightsvc train verifier``) learn from. Import these names from ``verifier_net``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.boxes import clip_px, iou
from perception.events import EventPacket, patch_affine, voxel_patch
from perception.tracking.longterm.redetect import RedetectConfig, Template, shape_ok, template_candidates
from perception.tracking.longterm.updater import DEFAULT_MIN_CROP_PX, Sample, context_box, crop_box
from perception.types import BoxPx

if TYPE_CHECKING:
    from perception.tracking.longterm._verifier_model import VerifierNetConfig

__all__ = ["FrameEvents", "clip_input", "crop_clip", "lookalike_boxes", "negative_boxes", "positive_boxes"]

_STD_FLOOR = 2.0
"""Grey levels added to a clip's standard deviation so a flat clip is not amplified to noise."""
_BATCH_WINDOWS = 4
"""From this many windows on, :func:`crop_clip` bins a frame's events once for all of them."""
FrameEvents = tuple[npt.NDArray[np.uint8], EventPacket | None]
"""One remembered frame: uint8 ``H x W`` gray and its events (``None``: no event camera)."""


def _window(box: BoxPx, context: float) -> tuple[float, float, float, float]:
    w, h = box.w * context, box.h * context
    return (box.cx - w / 2.0, box.cy - h / 2.0, w, h)


def _crop_gray(gray: npt.NDArray[np.uint8], window: tuple[float, float, float, float],
               size: int) -> npt.NDArray[np.float32]:
    """Bilinear ``size²`` crop of ``window`` (replicated border); a window more than 1.5x the
    crop is first area-shrunk (only its own region), so the sampler does not alias."""
    x0, y0, w, h = window
    src, win = gray, window
    shrink = max(w, h) / size
    if shrink > 1.5:
        height, width = gray.shape
        rx0, ry0 = max(0, math.floor(x0) - 2), max(0, math.floor(y0) - 2)
        rx1, ry1 = min(width, math.ceil(x0 + w) + 2), min(height, math.ceil(y0 + h) + 2)
        if rx1 - rx0 >= 2 and ry1 - ry0 >= 2:
            sw, sh = max(1, round((rx1 - rx0) / shrink)), max(1, round((ry1 - ry0) / shrink))
            src = np.asarray(cv2.resize(gray[ry0:ry1, rx0:rx1], (sw, sh), interpolation=cv2.INTER_AREA),
                             dtype=np.uint8)
            fx, fy = sw / (rx1 - rx0), sh / (ry1 - ry0)
            win = ((x0 - rx0) * fx, (y0 - ry0) * fy, w * fx, h * fy)
    patch = cv2.warpAffine(src, patch_affine(win, size), (size, size), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(patch, dtype=np.float32)


def crop_clip(history: Sequence[FrameEvents], boxes: Sequence[BoxPx], config: VerifierNetConfig
              ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The clips of ``boxes`` over the newest ``clip_len`` frames of ``history`` (oldest first).

    Returns gray crops ``(K, T, S, S)`` (0..255) and voxel patches ``(K, T, B, S, S)`` (zeros for
    a frame without events or padded in when the history is shorter than ``T``, in which case
    the oldest frame is repeated). Each packet's own window is its time normalisation.
    """
    if not history:
        raise ValueError("crop_clip needs at least one frame")
    t, s, b = config.clip_len, config.crop_px, config.num_bins
    recent = list(history)[-t:]
    pad = t - len(recent)
    windows = [_window(box, config.context) for box in boxes]
    frames = np.empty((len(boxes), t, s, s), dtype=np.float32)
    voxels = np.zeros((len(boxes), t, b, s, s), dtype=np.float32)
    # Many windows none of which is shrunk: bin the events of their union once per frame and warp
    # each (the same values: a region grid equals that window of the full grid); else one by one.
    together = len(windows) >= _BATCH_WINDOWS and all(max(w[2], w[3]) <= 1.5 * s for w in windows)
    for j, (gray, packet) in enumerate(recent):
        for i, win in enumerate(windows):
            frames[i, pad + j] = _crop_gray(gray, win, s)
        if packet is None or not len(packet):
            continue
        t_range = (packet.t0_us, max(packet.t0_us, packet.t1_us - 1))
        if together:
            voxels[:, pad + j] = voxel_patch(packet.events, packet.width, packet.height, windows, s,
                                             num_bins=b, t_range=t_range)
            continue
        for i, win in enumerate(windows):
            voxels[i, pad + j] = voxel_patch(packet.events, packet.width, packet.height, [win], s,
                                             num_bins=b, t_range=t_range)[0]
    frames[:, :pad] = frames[:, pad:pad + 1]
    return frames, voxels


def clip_input(frames: npt.NDArray[Any], voxels: npt.NDArray[Any] | None
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Net inputs from :func:`crop_clip` arrays: ``(N, 1, T, S, S)`` standardised per clip and
    ``(N, B, T, S, S)`` compressed voxels (``None`` stays ``None``). Inputs are not modified."""
    x = np.asarray(frames, dtype=np.float32)
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    std = x.std(axis=(1, 2, 3), keepdims=True)
    fr = torch.from_numpy(((x - mean) / (std + _STD_FLOOR))[:, None].astype(np.float32))
    if voxels is None:
        return fr, None
    v = np.asarray(voxels, dtype=np.float32)
    vx = np.sign(v) * np.log1p(np.abs(v))
    return fr, torch.from_numpy(np.ascontiguousarray(vx.transpose(0, 2, 1, 3, 4), dtype=np.float32))



# ---------------------------------------------------------------------------- box sampling
def positive_boxes(box: BoxPx, n: int, rng: np.random.Generator, *, centre_sd: float = 0.1,
                   scale_sd: float = 0.1, min_iou: float = 0.7) -> list[BoxPx]:
    """``n`` boxes Gaussian about ``box`` (centre ``N(0, centre_sd)`` of its size per axis, log
    size ``N(0, scale_sd)``) with IoU >= ``min_iou``; the box itself fills up a short draw."""
    out: list[BoxPx] = []
    for _ in range(20 * n):
        if len(out) == n:
            break
        d = rng.normal(0.0, centre_sd, 2)
        s = np.exp(rng.normal(0.0, scale_sd, 2))
        w, h = box.w * float(s[0]), box.h * float(s[1])
        cand = BoxPx(box.cx + float(d[0]) * box.w - w / 2.0, box.cy + float(d[1]) * box.h - h / 2.0, w, h)
        if iou(cand, box) >= min_iou:
            out.append(cand)
    return out + [box] * (n - len(out))


def negative_boxes(box: BoxPx, n: int, rng: np.random.Generator, width: int, height: int, *,
                   near_sd: float = 1.0, max_iou: float = 0.3) -> list[BoxPx]:
    """Up to ``n`` boxes of about ``box``'s size (log size ``N(0, 0.3)``) with IoU < ``max_iou``
    and mostly inside the ``width x height`` image: half near (centre ``N(0, near_sd)`` of the
    size), half uniform over the image."""
    out: list[BoxPx] = []
    for k in range(30 * n):
        if len(out) == n:
            break
        s = np.exp(rng.normal(0.0, 0.3, 2))
        w, h = max(box.w * float(s[0]), 2.0), max(box.h * float(s[1]), 2.0)
        if k % 2 == 0:
            d = rng.normal(0.0, near_sd, 2)
            cx, cy = box.cx + float(d[0]) * box.w, box.cy + float(d[1]) * box.h
        else:
            cx, cy = float(rng.uniform(0, width)), float(rng.uniform(0, height))
        cand = BoxPx(cx - w / 2.0, cy - h / 2.0, w, h)
        inside = clip_px(cand, width, height)
        if inside is not None and inside.area >= 0.7 * cand.area and iou(cand, box) < max_iou:
            out.append(cand)
    return out


def lookalike_boxes(gray: npt.NDArray[np.uint8], box: BoxPx, n: int, *,
                    templates: Sequence[Sample] = (), shape_ref: BoxPx | None = None,
                    min_crop_px: float = DEFAULT_MIN_CROP_PX, max_iou: float = 0.3) -> list[BoxPx]:
    """Hard negatives: the re-detector's best candidates in ``gray`` with IoU < ``max_iou`` with
    ``box``, at most ``n``. The ``templates`` (default: ``box``'s own context crop) are matched over
    the frame (:func:`~perception.tracking.longterm.redetect.template_candidates`) and Algorithm 1's
    shape filter against ``shape_ref`` (default ``box``) applies, as in the layer's search."""
    if templates:
        tpls = [Template(t.crop, t.target_frac) for t in templates]
    else:
        region = context_box(box, min_crop_px)
        crop = crop_box(gray, region)
        if crop is None:
            return []
        tpls = [Template(crop, (box.w / region.w, box.h / region.h))]
    cfg = RedetectConfig(top_k=n + 3)
    ref = shape_ref if shape_ref is not None else box
    found = template_candidates(gray, tpls, cfg)
    return [c.box for c in found if iou(c.box, box) < max_iou and shape_ok(c.box, ref, cfg.limits)][:n]

