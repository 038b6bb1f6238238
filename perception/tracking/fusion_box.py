"""Frame crops of the fusion tracker and its box refinement (:mod:`perception.tracking.fusion`
docstring, steps 2 and 6).

:func:`crop_frame` warps the search windows of a frame onto the net's square patches (the same affine
map as the voxel crops); :func:`box_crop` is the box net's crop around a box, shared with the box
net's training data; :func:`refine_box` moves the reported box's corrections towards the box net's
estimate.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.events import patch_affine
from perception.tracking.box_net import BoxNet, BoxNetConfig, box_input
from perception.tracking.fusion_config import FusionConfig
from perception.tracking.fusion_net import frame_to_input
from perception.tracking.fusion_state import FusionState, Window
from perception.tracking.hog import cell_features
from perception.types import BoxPx

__all__ = ["box_crop", "chroma_cells", "crop_frame", "frame_branch_input", "fused_spectrum", "refine_box"]


def crop_frame(image: npt.NDArray[np.uint8], windows: list[Window], out_size: int) -> npt.NDArray[np.float32]:
    """Bilinear gray crops of ``image`` for each window ``(x0, y0, w, h)`` -> ``(S, 1, out, out)`` float32.

    Same affine map as the voxel crops (:func:`perception.events._voxel.patch_affine`); the border is
    replicated (a black border would add a strong false edge near the image rim). A BGR image is
    cropped first and converted to gray per crop (OpenCV's weights), which is cheaper than
    converting the whole frame.
    """
    out = np.empty((len(windows), 1, out_size, out_size), dtype=np.float32)
    for i, win in enumerate(windows):
        patch = cv2.warpAffine(image, patch_affine(win, out_size), (out_size, out_size),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if patch.ndim == 3:
            patch = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY)
        out[i, 0] = patch
    return out


def chroma_cells(image: npt.NDArray[np.uint8], windows: list[Window], feat: int,
                 weight: float) -> npt.NDArray[np.float32]:
    """``FusionConfig.colour_weight``'s channels of a BGR ``image``: ``(S, 2, feat, feat)``."""
    side = 2 * feat
    out = np.empty((len(windows), 2, feat, feat), dtype=np.float32)
    for i, win in enumerate(windows):
        patch = cv2.warpAffine(image, patch_affine(win, side), (side, side),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        lab = cv2.cvtColor(patch, cv2.COLOR_BGR2LAB).astype(np.float32)
        cells = cv2.resize(lab, (feat, feat), interpolation=cv2.INTER_AREA)  # 2x2 px means
        mean = cv2.mean(cells)
        for c in (0, 1):
            out[i, c] = (cells[..., c + 1] - np.float32(mean[c + 1])) * np.float32(weight / 16.0)
    return out


def frame_branch_input(image: npt.NDArray[np.uint8], windows: list[Window], config: FusionConfig,
                       feat: int) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The frame branch's input for the search windows: the feature net's (``crop_px`` crops,
    :func:`frame_to_input`-scaled; ``None`` with ``frame_features = "hog"``) and the hand-made
    features (``None`` if none): ``hog``/``both``: :func:`cell_features` of ``feat·hog_cell`` px
    crops, ``(S, 10, feat, feat)``, times ``hog_weight`` in ``both``; then, for a colour frame
    with ``colour_weight`` > 0, the two :func:`chroma_cells` channels."""
    kind = config.frame_features
    net_in = None
    hand: list[npt.NDArray[np.float32]] = []
    if kind != "hog":
        net_in = frame_to_input(torch.from_numpy(crop_frame(image, windows, config.crop_px)))
    if kind != "net":
        cell = config.hog_cell
        crops = crop_frame(image, windows, feat * cell)[:, 0]
        weight = config.hog_weight if kind == "both" else 1.0
        hand.append((cell_features(crops, cell) * weight).astype(np.float32))
    if config.colour_weight > 0 and image.ndim == 3:
        hand.append(chroma_cells(image, windows, feat, config.colour_weight))
    if not hand:
        return net_in, None
    return net_in, torch.from_numpy(np.concatenate(hand, axis=1) if len(hand) > 1 else hand[0])


def fused_spectrum(frames: torch.Tensor, events: torch.Tensor, net: bool) -> torch.Tensor:
    """Feature fusion's spectrum (or model): with the feature net's frame channels (``net``: the
    frame branch's first ones, as many as the event branch's) those plus the event branch's,
    channel by channel, then the frame branch's hand-made channels (HOG, chroma) as they are;
    without (``frame_features = "hog"``) the event channels and then the hand-made ones."""
    if not net:
        return torch.cat([events, frames], dim=1)
    n = events.shape[1]
    summed = frames[:, :n] + events
    return summed if frames.shape[1] == n else torch.cat([summed, frames[:, n:]], dim=1)


def box_crop(image: npt.NDArray[np.uint8], box: BoxPx, config: BoxNetConfig) -> npt.NDArray[np.float32]:
    """The box net's gray crop of ``image`` around ``box`` (``config.context`` times the box per
    axis, ``config.crop_px`` square); the tracker and the training data both use it."""
    c = config.context
    win = (box.cx - box.w * c / 2.0, box.cy - box.h * c / 2.0, box.w * c, box.h * c)
    crop: npt.NDArray[np.float32] = crop_frame(image, [win], config.crop_px)[0, 0]
    return crop


def _clip(value: float, lo: float, hi: float) -> float:
    """``value`` limited to ``[lo, max(lo, hi)]``."""
    return min(max(value, lo), max(lo, hi))


def _with_aspect(box: BoxPx, a: float) -> BoxPx:
    """``box`` with its width times ``e^a`` and its height times ``e^-a`` (same centre and area)."""
    w, h = box.w * math.exp(a), box.h * math.exp(-a)
    return BoxPx(box.cx - w / 2.0, box.cy - h / 2.0, w, h)


def refine_box(st: FusionState, image: npt.NDArray[np.uint8] | None, box_net: BoxNet | None,
               cfg: FusionConfig) -> None:
    """Move ``st``'s size, aspect and centre corrections towards the box net's estimate
    (:mod:`perception.tracking.fusion` docstring, step 6); nothing without a net, a template or a
    frame."""
    if box_net is None or st.template is None or image is None:
        return
    box = st.box()
    probe = cfg.box_aspect_probe
    boxes = [box] + ([_with_aspect(box, -probe), _with_aspect(box, probe)] if probe > 0.0 else [])
    out = box_net(box_input(st.template, np.stack([box_crop(image, b, box_net.config) for b in boxes])))
    dx, dy, dw, dh = out[0].tolist()
    step = cfg.box_max_step
    ow = st.box_log[0] + _clip(cfg.box_rate * dw, -step, step)
    oh = st.box_log[1] + _clip(cfg.box_rate * dh, -step, step)
    size = _clip((ow + oh) / 2.0, -cfg.box_authority, cfg.box_authority)
    aspect = _clip((ow - oh) / 2.0, -cfg.box_aspect_authority, cfg.box_aspect_authority)
    if probe > 0.0:
        at_narrow, at_wide = ((out[1:, 2] - out[1:, 3]) / 2.0).tolist()  # each one's aspect answer
        if (at_narrow - at_wide) / (2.0 * probe) < cfg.box_aspect_gain:  # it does not see the shape
            aspect = (st.box_log[0] - st.box_log[1]) / 2.0
    st.box_log = (_clip(size + aspect, math.log(st.min_wh[0] / st.w), math.log(st.max_wh[0] / st.w)),
                  _clip(size - aspect, math.log(st.min_wh[1] / st.h), math.log(st.max_wh[1] / st.h)))
    c, shift = cfg.box_centre_authority, cfg.box_max_shift
    st.box_shift = (_clip(st.box_shift[0] + _clip(cfg.box_rate * dx, -shift, shift), -c, c),
                    _clip(st.box_shift[1] + _clip(cfg.box_rate * dy, -shift, shift), -c, c))
