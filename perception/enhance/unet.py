"""Seed A's enhancement U-Net (Figure 4), small enough for a search region on one core.

Three levels (encoder: two 3x3 conv + ReLU per level, 2x2 max-pool between; decoder: 2x2
transposed conv up, concatenation with the encoder's skip, two 3x3 conv + ReLU), then a 1x1 conv
to a residual added to the objective: ``out = clamp(objective + residual, 0, 1)``.

Input channels (``(N, 4, S, S)``, ``S`` a multiple of 4): the objective crop, the aligned
reference crop, where the aligned reference is real, and the key-point map
(:func:`perception.enhance.align.keypoint_map`); all in [0, 1]. Seed A uses batch norm; with one
crop per frame at inference there is no batch to normalise, so it is left out (a documented
deviation). Training: :mod:`flightsvc.lab.train_enhancer`, the loss :func:`enhancement_loss`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional

from perception.netfile import dump_net, load_net

__all__ = [
    "ENHANCER_FORMAT",
    "EnhanceNet",
    "EnhanceNetConfig",
    "LoadedEnhancer",
    "dumps_enhancer",
    "enhancement_loss",
    "loads_enhancer",
    "structure_similarity",
]

IN_CHANNELS = 4


@dataclass(frozen=True, slots=True)
class EnhanceNetConfig:
    """Channel widths of the three levels and the crop side the net runs at."""

    channels: tuple[int, int, int] = (8, 16, 32)
    size_px: int = 64

    def __post_init__(self) -> None:
        if len(self.channels) != 3 or any(c < 1 for c in self.channels):
            raise ValueError(f"three positive channel widths needed, got {self.channels}")
        if self.size_px < 8 or self.size_px % 4:
            raise ValueError(f"size_px must be a multiple of 4 and >= 8, got {self.size_px}")


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.ReLU(inplace=True))


class EnhanceNet(nn.Module):
    """The 3-level U-Net (module docstring)."""

    def __init__(self, config: EnhanceNetConfig | None = None, seed: int = 0) -> None:
        super().__init__()
        self.config = config if config is not None else EnhanceNetConfig()
        c1, c2, c3 = self.config.channels
        gen = torch.random.fork_rng(devices=[])
        with gen:
            torch.manual_seed(seed)
            self.enc1, self.enc2, self.enc3 = _block(IN_CHANNELS, c1), _block(c1, c2), _block(c2, c3)
            self.up2, self.dec2 = nn.ConvTranspose2d(c3, c2, 2, stride=2), _block(2 * c2, c2)
            self.up1, self.dec1 = nn.ConvTranspose2d(c2, c1, 2, stride=2), _block(2 * c1, c1)
            self.head = nn.Conv2d(c1, 1, 1)
            nn.init.zeros_(self.head.weight)  # starts as the identity: out = objective
            assert self.head.bias is not None
            nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != IN_CHANNELS or x.shape[2] % 4 or x.shape[3] % 4:
            raise ValueError(f"EnhanceNet takes (N, {IN_CHANNELS}, S, S) with S % 4 == 0, "
                             f"got {tuple(x.shape)}")
        e1 = self.enc1(x)
        e2 = self.enc2(functional.max_pool2d(e1, 2))
        e3 = self.enc3(functional.max_pool2d(e2, 2))
        d2 = self.dec2(torch.cat([self.up2(e3), e2], dim=1))
        d1 = self.dec1(torch.cat([self.up1(d2), e1], dim=1))
        return torch.clamp(x[:, :1] + self.head(d1), 0.0, 1.0)


def structure_similarity(a: torch.Tensor, b: torch.Tensor, window: int = 7, c3: float = 1e-4) -> torch.Tensor:
    """SSIM's structure term per pixel, ``(cov_ab + c) / (sd_a sd_b + c)`` over ``window``-pixel local
    windows (``(N, 1, H, W)`` each). It ignores local gain and offset, which an exposure repair must
    change, and keeps the edges: the weight-free stand-in for seed A's LPIPS term."""
    pad = window // 2
    mu_a = functional.avg_pool2d(a, window, 1, pad, count_include_pad=False)
    mu_b = functional.avg_pool2d(b, window, 1, pad, count_include_pad=False)
    var_a = functional.avg_pool2d(a * a, window, 1, pad, count_include_pad=False) - mu_a**2
    var_b = functional.avg_pool2d(b * b, window, 1, pad, count_include_pad=False) - mu_b**2
    cov = functional.avg_pool2d(a * b, window, 1, pad, count_include_pad=False) - mu_a * mu_b
    return (cov + c3) / (torch.sqrt(var_a.clamp_min(0) * var_b.clamp_min(0) + 1e-10) + c3)


def enhancement_loss(out: torch.Tensor, inputs: torch.Tensor, alpha: float = 0.05) -> torch.Tensor:
    """Seed A's eq. 2 with a weight-free structural term: MSE to the aligned reference at the key
    points ``k`` (the key-point map as weights) + ``alpha`` x (1 - structure similarity to the
    objective) over the other pixels ``¬k``. ``inputs``: the net's input batch (channel 0 the
    objective, 1 the aligned reference, 2 its validity, 3 the key-point map)."""
    obj, ref, valid, kp = inputs[:, 0:1], inputs[:, 1:2], inputs[:, 2:3], inputs[:, 3:4]
    w_k = kp * valid
    mse = ((out - ref) ** 2 * w_k).sum() / w_k.sum().clamp_min(1.0)
    w_rest = 1.0 - kp
    struct = ((1.0 - structure_similarity(out, obj)) * w_rest).sum() / w_rest.sum().clamp_min(1.0)
    return mse + alpha * struct


ENHANCER_FORMAT = "flightsvc-enhancenet/1"


@dataclass(frozen=True, slots=True, eq=False)
class LoadedEnhancer:
    """The net (eval mode) and the provenance stored with it."""

    net: EnhanceNet
    provenance: dict[str, Any]


def dumps_enhancer(net: EnhanceNet, provenance: Mapping[str, Any]) -> bytes:
    """The weights file of ``net`` (:mod:`perception.netfile`, tag :data:`ENHANCER_FORMAT`)."""
    return dump_net(net, ENHANCER_FORMAT, net.config, provenance)


def loads_enhancer(data: bytes) -> LoadedEnhancer:
    """Parse a weights file's bytes; :class:`~perception.netfile.NetFileError` when it is invalid."""
    net, prov = load_net(data, ENHANCER_FORMAT, lambda cfg: EnhanceNet(EnhanceNetConfig(**cfg)))
    return LoadedEnhancer(net, prov)
