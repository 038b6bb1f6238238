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

This module holds the online part; the net and its weights files live in
:mod:`~perception.tracking.longterm._verifier_model`, the clips and box samplers in
:mod:`~perception.tracking.longterm._verifier_clips`; every public name is importable from here.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from perception.events import EventPacket
from perception.tracking.longterm._verifier_clips import (
    FrameEvents,
    clip_input,
    crop_clip,
    lookalike_boxes,
    negative_boxes,
    positive_boxes,
)
from perception.tracking.longterm._verifier_model import (
    VERIFIER_FORMAT,
    LoadedVerifier,
    VerifierNet,
    VerifierNetConfig,
    dumps_verifier,
    loads_verifier,
)
from perception.tracking.longterm.updater import DEFAULT_MIN_CROP_PX, Sample, context_box
from perception.tracking.longterm.verifier import SimilarityThresholds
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

    :attr:`thresholds` (probabilities), chosen on ``longterm-dev`` and hdr-val (docs/NOTES.md,
    session 9): a local box below 0.5 is low only when the DCF is unsure too (``agree``; the net
    scores small targets erratically), a candidate must score 0.98 to re-acquire (the net's
    scores saturate: at 0.56 false re-acquisitions were 63 on longterm-dev, at 0.98 18).
    """

    thresholds: ClassVar[SimilarityThresholds] = SimilarityThresholds(low=0.5, learn=0.6, accept=0.98,
                                                                      agree=True)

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

