"""Seed A's dual-input network as the long-term layer's verifier (RT-MDNet-style target/background
classifier over short clips of frame crops and event voxel patches).

**Input** (one *clip* per box): the window ``box x context`` per axis (about the box's centre)
cut from the last ``T = clip_len`` frames at the *same* place and warped onto ``S x S``
(:func:`crop_clip`): gray crops ``(T, S, S)`` and the voxel patches of each frame's events
``[t_{k-1}, t_k)`` (:func:`perception.events.voxel_patch`, ``B`` bins) ``(T, B, S, S)``. Clips
older than the history repeat the oldest frame with empty voxels. :func:`clip_input` standardises
each gray clip (zero mean, unit standard deviation plus a floor of 2 grey levels) and compresses
the voxels (``sign(v) log(1 + |v|)``).

**Net** (:class:`VerifierNet`, ~172 k parameters with the defaults):

* frame branch: three 3D convs (3x3x3, strides (1,2,2), (1,2,2), (2,2,2)) with ReLU on
  ``(N, 1, T, S, S)``, averaged over time → ``(N, C, S/8, S/8)``; the event branch the same on
  ``(N, B, T, S, S)``. **Frames-only** input (thermal IR, no event camera) skips the event branch
  and uses a *learned* constant event feature map (``no_events``, trained with modality dropout).
* fusion: the two maps concatenated, a 3x3 conv with ReLU → ``(N, E, S/8, S/8)``.
* self-attention: the frame, event (each projected to ``E``) and fused maps as ``3 (S/8)²``
  tokens with learned position/type embeddings, one pre-norm transformer block (multi-head
  attention + MLP, residual), averaged over the tokens.
* a two-layer MLP → the *common feature* ``(N, E)``; the RT-MDNet *domain-specific* head is a
  linear layer → one target/background logit (binary cross-entropy = the two-class softmax's).

**Online** (:class:`NetVerifier`, the :class:`~perception.tracking.longterm.verifier.Verifier`
slot): the common features are frozen; only the head is fitted per target. At
:meth:`~NetVerifier.initialize` positives (Gaussian around the first box, IoU >= 0.7), negatives
(near and uniform boxes, IoU < 0.3) and the template-matching look-alikes in the first frame
(IoU < 0.3) get 30 SGD steps on the head (balanced binary cross-entropy), from the trained head,
with an L2 pull towards it; the features are computed once, so the steps cost little next to the
forward pass (timings: ``tests/perception/longterm/bench_verifier_net.py``).
:meth:`~NetVerifier.learn` adds a small sample set per reliable frame (bounded bank, the first
pinned) and takes 5 more steps. Scores are probabilities in ``[0, 1]``; a sensible acceptance
threshold is stored in the weights' provenance (``metrics.threshold``, chosen on validation).

Weights files (:func:`dumps_verifier` / :func:`loads_verifier`) use the format of
:mod:`perception.tracking.weights` (``param/<name>`` float32 members and a ``__meta__`` JSON with
the digest and provenance) with their own format tag; bytes only, no file I/O here.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import zipfile
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from perception.boxes import clip_px, iou
from perception.events import DEFAULT_NUM_BINS, EventPacket, patch_affine, voxel_patch
from perception.tracking.longterm.redetect import RedetectConfig, Template, shape_ok, template_candidates
from perception.tracking.longterm.updater import DEFAULT_MIN_CROP_PX, Sample, context_box, crop_box
from perception.tracking.weights import WeightsError, _digest, _state_arrays
from perception.types import BoxPx

__all__ = [
    "VERIFIER_FORMAT",
    "LoadedVerifier",
    "NetVerifier",
    "NetVerifierConfig",
    "VerifierNet",
    "VerifierNetConfig",
    "clip_input",
    "crop_clip",
    "dumps_verifier",
    "loads_verifier",
    "lookalike_boxes",
    "negative_boxes",
    "positive_boxes",
]

VERIFIER_FORMAT = "flightsvc-verifiernet/1"
_META, _PREFIX = "__meta__", "param/"
_STD_FLOOR = 2.0
"""Grey levels added to a clip's standard deviation so a flat clip is not amplified to noise."""
_BATCH_WINDOWS = 4
"""From this many windows on, :func:`crop_clip` bins a frame's events once for all of them."""
FrameEvents = tuple[npt.NDArray[np.uint8], EventPacket | None]
"""One remembered frame: uint8 ``H x W`` gray and its events (``None``: no event camera)."""


@dataclass(frozen=True, slots=True)
class VerifierNetConfig:
    """Shape of :class:`VerifierNet` and the clip geometry it was trained with."""

    clip_len: int = 4
    """``T``: frames per clip (the newest last)."""
    crop_px: int = 32
    """``S``: side of the square crops (a multiple of 8: three stride-2 convs)."""
    num_bins: int = DEFAULT_NUM_BINS
    """``B``: voxel bins per frame interval."""
    context: float = 1.5
    """Crop window = box x ``context`` per axis."""
    channels: tuple[int, int, int] = (16, 32, 32)
    embed: int = 64
    """``E``: token and common-feature width."""
    heads: int = 4
    hidden: int = 128
    """Width of the transformer block's MLP."""

    def __post_init__(self) -> None:
        if self.clip_len < 1 or self.num_bins < 1:
            raise ValueError(f"clip_len and num_bins must be >= 1 in {self}")
        if self.crop_px < 8 or self.crop_px % 8:
            raise ValueError(f"crop_px must be a positive multiple of 8, got {self.crop_px}")
        if not self.context >= 1.0:
            raise ValueError(f"context must be >= 1 (the crop holds the box), got {self.context}")
        if len(self.channels) != 3 or min(self.channels) < 1 or self.hidden < 1:
            raise ValueError(f"bad channels/hidden in {self}")
        if self.embed < 1 or self.heads < 1 or self.embed % self.heads:
            raise ValueError(f"embed must be a positive multiple of heads in {self}")


def _branch(cin: int, channels: tuple[int, int, int]) -> nn.Sequential:
    c1, c2, c3 = channels
    return nn.Sequential(
        nn.Conv3d(cin, c1, 3, stride=(1, 2, 2), padding=1), nn.ReLU(),
        nn.Conv3d(c1, c2, 3, stride=(1, 2, 2), padding=1), nn.ReLU(),
        nn.Conv3d(c2, c3, 3, stride=(2, 2, 2), padding=1), nn.ReLU(),
    )


class VerifierNet(nn.Module):
    """The dual-input net (module docstring). The init is seeded through a local generator."""

    def __init__(self, config: VerifierNetConfig | None = None, *, seed: int = 0) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else VerifierNetConfig()
        c3, e, side = cfg.channels[2], cfg.embed, cfg.crop_px // 8
        self.frame_branch = _branch(1, cfg.channels)
        self.event_branch = _branch(cfg.num_bins, cfg.channels)
        self.no_events = nn.Parameter(torch.zeros(c3, side, side))
        self.fuse = nn.Sequential(nn.Conv2d(2 * c3, e, 3, padding=1), nn.ReLU())
        self.proj_f = nn.Linear(c3, e)
        self.proj_e = nn.Linear(c3, e)
        self.tokens = nn.Parameter(torch.zeros(1, 3 * side * side, e))
        self.norm1 = nn.LayerNorm(e)
        self.attn = nn.MultiheadAttention(e, cfg.heads, batch_first=True)
        self.norm2 = nn.LayerNorm(e)
        self.ffn = nn.Sequential(nn.Linear(e, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, e))
        self.norm_out = nn.LayerNorm(e)
        self.mlp = nn.Sequential(nn.Linear(e, e), nn.ReLU(), nn.Linear(e, e), nn.ReLU())
        self.head = nn.Linear(e, 1)
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for m in self.modules():
                if isinstance(m, (nn.Conv3d, nn.Conv2d, nn.Linear)):
                    bound = math.sqrt(3.0 / m.weight[0].numel())  # variance 1/fan_in (LeCun)
                    m.weight.uniform_(-bound, bound, generator=gen)
                    if m.bias is not None:
                        m.bias.zero_()
            bound = math.sqrt(3.0 / e)
            self.attn.in_proj_weight.uniform_(-bound, bound, generator=gen)
            self.attn.in_proj_bias.zero_()
            self.tokens.normal_(0.0, 0.02, generator=gen)

    def features(self, frames: torch.Tensor, voxels: torch.Tensor | None,
                 has_events: torch.Tensor | None = None) -> torch.Tensor:
        """The common feature ``(N, E)``.

        ``frames``: ``(N, 1, T, S, S)`` and ``voxels``: ``(N, B, T, S, S)`` from
        :func:`clip_input`; ``voxels=None`` is frames-only (the learned ``no_events`` map for every
        clip, the event branch not run); ``has_events`` ``(N,)`` bool picks it per clip.
        """
        f = self.frame_branch(frames).mean(dim=2)
        n = f.shape[0]
        blank = self.no_events.unsqueeze(0).expand(n, -1, -1, -1)
        if voxels is None:
            ev = blank
        else:
            ev = self.event_branch(voxels).mean(dim=2)
            if has_events is not None:
                ev = torch.where(has_events.view(-1, 1, 1, 1), ev, blank)
        fused = self.fuse(torch.cat([f, ev], dim=1))
        tok = torch.cat([self.proj_f(f.flatten(2).transpose(1, 2)),
                         self.proj_e(ev.flatten(2).transpose(1, 2)),
                         fused.flatten(2).transpose(1, 2)], dim=1) + self.tokens
        h = self.norm1(tok)
        tok = tok + self.attn(h, h, h, need_weights=False)[0]
        tok = tok + self.ffn(self.norm2(tok))
        out: torch.Tensor = self.mlp(self.norm_out(tok.mean(dim=1)))
        return out

    def forward(self, frames: torch.Tensor, voxels: torch.Tensor | None,
                has_events: torch.Tensor | None = None) -> torch.Tensor:
        """Target/background logits ``(N,)`` (:meth:`features`, then the head)."""
        out: torch.Tensor = self.head(self.features(frames, voxels, has_events)).squeeze(1)
        return out


# ---------------------------------------------------------------------------- clips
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


# ---------------------------------------------------------------------------- the verifier
@dataclass(frozen=True, slots=True)
class NetVerifierConfig:
    """The online part of :class:`NetVerifier` (module docstring). ``finetune_steps=0`` and
    ``learn_steps=0`` keep the trained head (no per-target adaptation)."""

    min_crop_px: float = DEFAULT_MIN_CROP_PX
    """Boxes given to :meth:`NetVerifier.initialize`/``learn`` are grown to this context box, as
    the layer grows the boxes it scores."""
    init_pos: int = 8
    init_neg: int = 16
    init_lookalikes: int = 4
    """Sample counts at :meth:`NetVerifier.initialize` (twice these scored the same on validation
    at twice the cost)."""
    finetune_steps: int = 30
    learn_pos: int = 2
    learn_neg: int = 4
    learn_steps: int = 5
    lr: float = 0.01
    """SGD learning rate of the head fit (chosen on the training seeds' validation sequences: 0.005
    to 0.02 score alike there; 0.05 and more overshoot)."""
    momentum: float = 0.9
    anchor: float = 0.1
    """L2 pull of the head towards the trained head (per step, on the weight difference)."""
    bank_size: int = 6
    """Sample sets kept for the head fit: the first (initialisation) pinned, the newest others."""
    seed: int = 0

    def __post_init__(self) -> None:
        counts = ("init_pos", "init_neg", "init_lookalikes", "finetune_steps", "learn_pos", "learn_neg",
                  "learn_steps")
        if any(getattr(self, k) < 0 for k in counts) or self.bank_size < 1 or self.init_pos < 1:
            raise ValueError(f"counts must be >= 0 (init_pos, bank_size >= 1) in {self}")
        if not (self.lr > 0 and 0 <= self.momentum < 1 and self.anchor >= 0 and self.min_crop_px >= 3):
            raise ValueError(f"bad lr/momentum/anchor/min_crop_px in {self}")


class NetVerifier:
    """:class:`~perception.tracking.longterm.verifier.Verifier` (and ``ObservesFrames``) with a
    :class:`VerifierNet`: scores = sigmoid of the per-target head on the frozen common feature of
    each box's clip (module docstring). ``memory`` is not read: the head is the memory.

    Frames come from :meth:`observe` (with events); a frame that was not observed is taken from
    ``gray`` at :meth:`initialize`/:meth:`score` time without events. A verifier never observed
    with events runs frames-only. Deterministic: the sampling generator restarts from
    ``config.seed`` at every :meth:`initialize`. Torch runs with the caller's thread settings.
    """

    def __init__(self, net: VerifierNet, config: NetVerifierConfig | None = None) -> None:
        self.name = "net"
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.config = config if config is not None else NetVerifierConfig()
        self._history: deque[FrameEvents] = deque(maxlen=net.config.clip_len)
        self._w0 = net.head.weight.detach()[0].clone()
        self._b0 = net.head.bias.detach().clone()
        self._w, self._b = self._w0.clone(), self._b0.clone()
        self._first: tuple[torch.Tensor, torch.Tensor] | None = None
        self._bank: deque[tuple[torch.Tensor, torch.Tensor]] = deque(maxlen=self.config.bank_size - 1)
        self._rng = np.random.default_rng(self.config.seed)

    def __repr__(self) -> str:
        return f"NetVerifier({self.net.config}, {self.config})"

    def observe(self, gray: npt.NDArray[np.uint8], events: EventPacket | None) -> None:
        """Remember ``gray`` (uint8 ``H x W``) and its events as the newest frame of the clip."""
        if events is not None and (events.width, events.height) != (gray.shape[1], gray.shape[0]):
            events = None
        self._history.append((gray, events))

    def _ensure(self, gray: npt.NDArray[np.uint8]) -> None:
        if self._history:
            last = self._history[-1][0]
            if last is gray or (last.shape == gray.shape and np.array_equal(last, gray)):
                return
        self._history.append((gray, None))

    def features(self, gray: npt.NDArray[np.uint8], boxes: Sequence[BoxPx]) -> torch.Tensor:
        """Common features ``(K, E)`` of the boxes' clips ending at ``gray``."""
        self._ensure(gray)
        frames, voxels = crop_clip(self._history, boxes, self.net.config)
        use_events = any(packet is not None for _, packet in self._history)
        fr, vx = clip_input(frames, voxels if use_events else None)
        with torch.no_grad():  # not inference_mode: the head fit backpropagates through x @ w
            return self.net.features(fr, vx)

    def _fit(self, steps: int) -> None:
        """SGD with momentum on the head (balanced binary cross-entropy + anchor)."""
        sets = ([self._first] if self._first is not None else []) + list(self._bank)
        if steps == 0 or not sets:
            return
        x = torch.cat([s[0] for s in sets])
        y = torch.cat([s[1] for s in sets])
        n_pos = float(y.sum())
        if n_pos == 0 or n_pos == len(y):
            return
        pos_weight = torch.tensor((len(y) - n_pos) / n_pos)
        w = self._w.clone().requires_grad_(True)
        b = self._b.clone().requires_grad_(True)
        opt = torch.optim.SGD([w, b], lr=self.config.lr, momentum=self.config.momentum)
        for _ in range(steps):
            loss = nn.functional.binary_cross_entropy_with_logits(x @ w + b, y, pos_weight=pos_weight)
            loss = loss + 0.5 * self.config.anchor * ((w - self._w0) ** 2).sum()
            opt.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
        self._w, self._b = w.detach(), b.detach()

    def _sample_set(self, gray: npt.NDArray[np.uint8], box: BoxPx, n_pos: int, n_neg: int,
                    n_look: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        height, width = gray.shape
        pos = positive_boxes(box, n_pos, self._rng)
        neg = negative_boxes(box, n_neg, self._rng, width, height)
        if n_look:
            neg += lookalike_boxes(gray, box, n_look, min_crop_px=self.config.min_crop_px)
        if not pos or not neg:
            return None
        boxes = [context_box(b, self.config.min_crop_px) for b in pos + neg]
        labels = torch.tensor([1.0] * len(pos) + [0.0] * len(neg))
        return self.features(gray, boxes), labels

    def initialize(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Restart the head from the trained one and fit it to the first box (module docstring)."""
        self._rng = np.random.default_rng(self.config.seed)
        self._w, self._b = self._w0.clone(), self._b0.clone()
        self._bank.clear()
        self._first = None
        self._ensure(gray)
        cfg = self.config
        if cfg.finetune_steps and box.w > 0 and box.h > 0:
            self._first = self._sample_set(gray, box, cfg.init_pos, cfg.init_neg, cfg.init_lookalikes)
            self._fit(cfg.finetune_steps)

    def learn(self, gray: npt.NDArray[np.uint8], box: BoxPx) -> None:
        """Add a sample set around ``box`` (a reliable frame) and refit the head a little."""
        cfg = self.config
        if cfg.learn_steps == 0 or box.w <= 0 or box.h <= 0:
            return
        new = self._sample_set(gray, box, cfg.learn_pos, cfg.learn_neg, 0)
        if new is not None:
            self._bank.append(new)
            self._fit(cfg.learn_steps)

    def score(self, gray: npt.NDArray[np.uint8], boxes: Sequence[BoxPx],
              memory: Sequence[Sample]) -> tuple[float, ...]:  # noqa: ARG002 (the protocol's)
        """The target probability of each box's clip, in [0, 1] (0 for an empty box)."""
        if not boxes:
            return ()
        ok = [i for i, b in enumerate(boxes) if b.w > 0 and b.h > 0]
        out = [0.0] * len(boxes)
        if ok:
            feats = self.features(gray, [boxes[i] for i in ok])
            probs = torch.sigmoid(feats @ self._w + self._b)
            for i, p in zip(ok, probs.tolist(), strict=True):
                out[i] = float(p)
        return tuple(out)


# ---------------------------------------------------------------------------- weights
@dataclass(frozen=True, slots=True, eq=False)
class LoadedVerifier:
    """A :class:`VerifierNet` in eval mode and the provenance stored with it."""

    net: VerifierNet
    provenance: dict[str, Any]


def dumps_verifier(net: VerifierNet, provenance: Mapping[str, Any]) -> bytes:
    """The weights file of ``net`` as bytes (the :mod:`perception.tracking.weights` format, tag
    :data:`VERIFIER_FORMAT`); ``provenance`` must be JSON-serialisable."""
    arrays = _state_arrays(net)
    meta = {"format": VERIFIER_FORMAT, "net_config": dataclasses.asdict(net.config),
            "sha256": _digest(arrays), "provenance": dict(provenance)}
    try:
        meta_bytes = json.dumps(meta, sort_keys=True).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"provenance is not JSON-serialisable: {exc}") from exc
    members: dict[str, npt.NDArray[Any]] = {_PREFIX + k: v for k, v in arrays.items()}
    members[_META] = np.frombuffer(meta_bytes, dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **members)  # type: ignore[arg-type]
    return buf.getvalue()


def loads_verifier(data: bytes) -> LoadedVerifier:
    """Parse a verifier weights file's bytes; :class:`~perception.tracking.weights.WeightsError`
    when truncated, corrupt, edited (digest) or a file of another net."""
    if not data:
        raise WeightsError("empty weights data")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            members = {name: np.asarray(npz[name]) for name in npz.files}
        meta = json.loads(members.pop(_META).tobytes().decode())
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, UnicodeDecodeError) as exc:
        raise WeightsError(f"not a readable verifier weights file: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != VERIFIER_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise WeightsError(f"unsupported weights format {found!r} (expected {VERIFIER_FORMAT!r})")
    arrays = {k[len(_PREFIX):]: v.astype(np.float32, copy=False) for k, v in members.items()
              if k.startswith(_PREFIX)}
    if _digest(arrays) != meta.get("sha256"):
        raise WeightsError("weights checksum mismatch (file corrupt or edited)")
    try:
        raw = meta["net_config"]
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        net = VerifierNet(VerifierNetConfig(**fields))
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise WeightsError(f"bad net_config in weights file: {exc}") from exc
    expected = net.state_dict()
    if set(expected) != set(arrays) or any(tuple(v.shape) != arrays[k].shape for k, v in expected.items()):
        raise WeightsError("parameter names or shapes differ from the net_config's net")
    net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in arrays.items()})
    prov = meta.get("provenance", {})
    return LoadedVerifier(net.eval(), dict(prov) if isinstance(prov, dict) else {})
