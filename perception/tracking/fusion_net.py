"""ED-DCFNet-shaped feature network, re-costed for one CPU core.

Architecture (ED-DCFNet paper §2.2, Fig. 1; reference shapes in TRACKING.md §1.3), kept
recognisable:

* frame encoder ``enc_f`` and event encoder ``enc_e``: conv3x3 → ReLU → conv3x3 → MaxPool2
  (eqs. 3-4);
* one *shared* decoder: ConvT(k2, s1) → ReLU → ConvT(k2, s2, pad 1) → LRN (eq. 5);
* DCFNet skip branches ``feat_f``/``feat_e``: conv3x3 → ReLU → conv3x3 → LRN (eqs. 6-7);
* fusion (eqs. 8, 17, 18): ``F_G = dec(enc_f(G)) + p·feat_f(G)``, ``F_V = dec(enc_e(V)) +
  feat_e(V)``, ``F = F_G + F_V``; ``p = 1`` is eq. 17 (``combined``), ``p < 1`` eq. 18
  (``combined*``, the paper uses p = 0.3).

CPU re-design (TRACKING.md §5 levers 1/4, §8 "s2, 96 px, 16 ch", 18,816 parameters at B = 5):

* every first conv has stride 2, so the whole net runs at crop/2 (the published 32→64 encoder
  conv at full resolution was most of its 1.06 GMAC per crop);
* 16 feature channels (encoders 16 → 32), instead of 32 (32 → 64);
* small power-of-two crops: the tracker defaults to 64 (features 32²), 96 and 128 also work
  (any multiple of 4·stride; powers of two / 2^k·3 keep the FFT cheap);
* :class:`FastLRN`: the same maths as ``nn.LocalResponseNorm(5, 1e-4, 0.75, 1)`` via a fixed
  banded 1x1 conv over ``x²`` and ``rsqrt`` (7-9x faster on CPU, TRACKING.md §5);
* the decoder runs once on the frame and event encodings stacked along the batch axis;
* ``MaxPool2d(2)`` as three elementwise maxima (the same values; the pooling kernel was ~7x slower).

All convs are padded (the tracking variant of the reference); training uses the same net, so
train and track features have the same size. No tensors are built at import time; the random
init is seeded through a local ``torch.Generator`` (no global RNG state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 (the torch idiom)

__all__ = ["BranchFeatures", "FastLRN", "FusionNet", "NetConfig", "frame_to_input"]


@dataclass(frozen=True, slots=True)
class NetConfig:
    """Shape of :class:`FusionNet`. Defaults: the §8 prototype (16 channels, stride-2 first convs)."""

    num_bins: int = 5
    """Voxel bins B (event input channels)."""
    channels: int = 16
    """Output feature channels (published: 32)."""
    enc_channels: int = 32
    """Encoder output channels (published: 64)."""
    first_stride: int = 2
    """Stride of every branch's first conv (published: 1)."""
    bias: bool = True
    """Conv biases. ``False`` keeps "no input, no feature" true after training: a voxel crop with no
    events (or a flat frame) cannot light up a fixed pattern from the biases and the zero padding,
    which is a zero-loss answer to the UDT consistency loss that says "the target is at the centre"
    for every crop. The random init has zero biases, so both settings give the same random net."""
    lrn_size: int = 5
    lrn_alpha: float = 1e-4
    lrn_beta: float = 0.75
    lrn_k: float = 1.0

    def __post_init__(self) -> None:
        if min(self.num_bins, self.channels, self.enc_channels, self.first_stride, self.lrn_size) < 1:
            raise ValueError(f"NetConfig sizes must be >= 1: {self}")

    @property
    def stride(self) -> int:
        """Crop pixels per feature cell."""
        return self.first_stride


class FastLRN(nn.Module):
    """``nn.LocalResponseNorm`` as a banded channel matmul + sqrt (TRACKING.md §5, same output ±1e-6).

    ``b_c = a_c · (k + alpha/n · Σ_{|c'-c| ≤ n/2} a_{c'}²)^(-beta)`` with zero padding over channels,
    exactly torch's definition.
    """

    band: torch.Tensor

    def __init__(self, channels: int, size: int = 5, alpha: float = 1e-4, beta: float = 0.75,
                 k: float = 1.0) -> None:
        super().__init__()
        lo, hi = size // 2, (size - 1) // 2
        idx = torch.arange(channels)
        diff = idx[None, :] - idx[:, None]  # c' - c
        band = ((diff >= -lo) & (diff <= hi)).to(torch.float32) * (alpha / size)
        self.register_buffer("band", band, persistent=False)
        self.beta = beta
        self.k = k

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        s = torch.matmul(self.band, (x * x).reshape(n, c, h * w)).reshape(n, c, h, w)
        s = s + self.k
        if self.beta == 0.75:
            # s^-0.75 = s^0.25 / s: two sqrt and a divide (rsqrt is unvectorised in the CPU build).
            return x * s.sqrt().sqrt() / s
        return x * s.pow(-self.beta)


def _max_pool2(x: torch.Tensor) -> torch.Tensor:
    """``F.max_pool2d(x, 2)`` for even sizes as three elementwise maxima (7x faster on one CPU core)."""
    top = torch.maximum(x[..., 0::2, 0::2], x[..., 0::2, 1::2])
    bottom = torch.maximum(x[..., 1::2, 0::2], x[..., 1::2, 1::2])
    return torch.maximum(top, bottom)


class _Encoder(nn.Module):
    """conv3x3(stride s) → ReLU → conv3x3 → MaxPool2 (ED-DCFNet ``EventEnc``/``GreyEnc``)."""

    def __init__(self, c_in: int, cfg: NetConfig) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, cfg.channels, 3, stride=cfg.first_stride, padding=1, bias=cfg.bias)
        self.conv2 = nn.Conv2d(cfg.channels, cfg.enc_channels, 3, padding=1, bias=cfg.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _max_pool2(self.conv2(F.relu(self.conv1(x))))


class _Decoder(nn.Module):
    """ConvT(k2, s1) → ReLU → ConvT(k2, s2, pad 1) → LRN (ED-DCFNet ``Decoder``, track variant)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.up1 = nn.ConvTranspose2d(cfg.enc_channels, cfg.channels, 2, stride=1, bias=cfg.bias)
        self.up2 = nn.ConvTranspose2d(cfg.channels, cfg.channels, 2, stride=2, padding=1, bias=cfg.bias)
        self.lrn = FastLRN(cfg.channels, cfg.lrn_size, cfg.lrn_alpha, cfg.lrn_beta, cfg.lrn_k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.lrn(self.up2(F.relu(self.up1(x))))
        return out


class _DCFNetFeature(nn.Module):
    """DCFNet feature: conv3x3(stride s) → ReLU → conv3x3 → LRN (the skip branch)."""

    def __init__(self, c_in: int, cfg: NetConfig) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, cfg.channels, 3, stride=cfg.first_stride, padding=1, bias=cfg.bias)
        self.conv2 = nn.Conv2d(cfg.channels, cfg.channels, 3, padding=1, bias=cfg.bias)
        self.lrn = FastLRN(cfg.channels, cfg.lrn_size, cfg.lrn_alpha, cfg.lrn_beta, cfg.lrn_k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.lrn(self.conv2(F.relu(self.conv1(x))))
        return out


@dataclass(frozen=True, slots=True)
class BranchFeatures:
    """Per-modality features ``F_G`` (frames, eq. 7/18) and ``F_V`` (events, eq. 6); ``None`` if absent."""

    frames: torch.Tensor | None
    events: torch.Tensor | None

    def fused(self) -> torch.Tensor:
        """``F = F_G + F_V`` (eq. 8), or the one branch present."""
        if self.frames is not None and self.events is not None:
            return self.frames + self.events
        if self.frames is not None:
            return self.frames
        if self.events is not None:
            return self.events
        raise ValueError("no features")


def frame_to_input(gray: torch.Tensor) -> torch.Tensor:
    """uint8-valued gray crops → net input ``gray/255 - 0.5``.

    ED-DCFNet feeds raw 0-255; centring keeps the random-init and trained activations in the
    range where the LRN constants were chosen (a documented deviation).
    """
    return gray * (1.0 / 255.0) - 0.5


class FusionNet(nn.Module):
    """Frame encoder + event encoder, shared decoder, DCFNet skips (module docstring).

    :meth:`forward` takes ``frames`` ``(N, 1, S, S)`` (already :func:`frame_to_input`-scaled)
    and/or ``voxels`` ``(N, B, S, S)`` and returns :class:`BranchFeatures` of size ``S/stride``.
    ``S`` must be a multiple of ``2·stride`` (64, 96 and 128 are).
    """

    def __init__(self, config: NetConfig | None = None, *, seed: int = 0) -> None:
        super().__init__()
        cfg = config if config is not None else NetConfig()
        self.config = cfg
        self.enc_f = _Encoder(1, cfg)
        self.enc_e = _Encoder(cfg.num_bins, cfg)
        self.dec = _Decoder(cfg)
        self.feat_f = _DCFNetFeature(1, cfg)
        self.feat_e = _DCFNetFeature(cfg.num_bins, cfg)
        self.reset_parameters(seed)

    def reset_parameters(self, seed: int) -> None:
        """Deterministic He-uniform weights, zero biases, from a local generator seeded by ``seed``.

        Zero biases make an all-zero voxel give exactly zero event features at init.
        """
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for mod in self.modules():
                if isinstance(mod, nn.Conv2d | nn.ConvTranspose2d):
                    w = mod.weight
                    k = w.shape[2] * w.shape[3]
                    if isinstance(mod, nn.ConvTranspose2d):
                        fan_in = w.shape[0] * k / (mod.stride[0] * mod.stride[1])
                    else:
                        fan_in = w.shape[1] * k
                    bound = math.sqrt(6.0 / fan_in)
                    w.uniform_(-bound, bound, generator=gen)
                    if mod.bias is not None:
                        mod.bias.zero_()

    def num_parameters(self) -> int:
        """Trainable parameter count (18,816 with the defaults; the published net has 71,424)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def forward(
        self, frames: torch.Tensor | None, voxels: torch.Tensor | None, frame_weight: float = 1.0
    ) -> BranchFeatures:
        """Features for either or both modalities; ``frame_weight`` is eq. 18's ``p``.

        Same maths as :meth:`forward_reference`; when both inputs have the same batch size the
        shared decoder runs once on both encodings stacked along the batch axis (measured the
        fastest arrangement on one core; fusing the first convs or the LRN calls was slower).
        """
        if frames is None or voxels is None or frames.shape[0] != voxels.shape[0]:
            return self.forward_reference(frames, voxels, frame_weight)
        n = frames.shape[0]
        dec = self.dec(torch.cat([self.enc_f(frames), self.enc_e(voxels)]))
        f_g = dec[:n] + self.feat_f(frames) * frame_weight
        f_v = dec[n:] + self.feat_e(voxels)
        return BranchFeatures(f_g, f_v)

    def forward_reference(
        self, frames: torch.Tensor | None, voxels: torch.Tensor | None, frame_weight: float = 1.0
    ) -> BranchFeatures:
        """Per-branch form (eqs. 6-8, 18): ``dec(enc_f(G)) + p·feat_f(G)``, ``dec(enc_e(V)) + feat_e(V)``."""
        if frames is None and voxels is None:
            raise ValueError("FusionNet needs frames, voxels or both")
        f_g = None if frames is None else self.dec(self.enc_f(frames)) + self.feat_f(frames) * frame_weight
        f_v = None if voxels is None else self.dec(self.enc_e(voxels)) + self.feat_e(voxels)
        return BranchFeatures(f_g, f_v)
