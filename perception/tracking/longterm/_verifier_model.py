"""The verifier's network and its weights files, for :mod:`perception.tracking.longterm.verifier_net`
(whose docstring describes the net): :class:`VerifierNetConfig` (the net's shape and the clip
geometry it was trained with), :class:`VerifierNet` (frame and event 3D-conv branches, fusion,
one self-attention block, the common-feature MLP and the target/background head) and the weights
file format (:func:`dumps_verifier` / :func:`loads_verifier`: :mod:`perception.netfile` with
:data:`VERIFIER_FORMAT` as its tag; bytes only, no file I/O). Import these names from
``verifier_net``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from perception.events import DEFAULT_NUM_BINS
from perception.netfile import NetFileError, dump_net, load_net
from perception.tracking.weights import WeightsError

__all__ = ["VERIFIER_FORMAT", "LoadedVerifier", "VerifierNet", "VerifierNetConfig", "dumps_verifier",
           "loads_verifier"]

VERIFIER_FORMAT = "flightsvc-verifiernet/1"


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
    """The dual-input net (the :mod:`~perception.tracking.longterm.verifier_net` docstring). The init
    is seeded through a local generator."""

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



@dataclass(frozen=True, slots=True, eq=False)
class LoadedVerifier:
    """A :class:`VerifierNet` in eval mode and the provenance stored with it."""

    net: VerifierNet
    provenance: dict[str, Any]


def dumps_verifier(net: VerifierNet, provenance: Mapping[str, Any]) -> bytes:
    """The weights file of ``net`` as bytes (:mod:`perception.netfile`, tag
    :data:`VERIFIER_FORMAT`); ``provenance`` must be JSON-serialisable."""
    return dump_net(net, VERIFIER_FORMAT, net.config, provenance)


def loads_verifier(data: bytes) -> LoadedVerifier:
    """Parse a verifier weights file's bytes; :class:`~perception.tracking.weights.WeightsError`
    when truncated, corrupt, edited (digest) or a file of another net."""
    try:
        net, prov = load_net(data, VERIFIER_FORMAT, lambda cfg: VerifierNet(VerifierNetConfig(**cfg)))
    except NetFileError as exc:
        raise WeightsError(str(exc)) from exc
    return LoadedVerifier(net, prov)
