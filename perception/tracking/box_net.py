"""A small supervised box-size regressor for the fusion tracker (GOTURN-style, Held et al. 2016).

The DCF finds the centre well but its size comes from a 3-level scale pyramid at constant
aspect, which loses most of the AUC on the simulated sequences (a box-size oracle on the
tracker's centres was worth +0.06 on hdr-dev, docs/TRACKER.md). :class:`BoxNet` looks at two
gray crops, each ``context`` times its box per axis and warped onto ``crop_px`` square:

* channel 0, the **template**: the first frame around the initial box;
* channel 1, the **search**: the current frame around the tracker's current box;

and predicts ``(dx, dy, dlog_w, dlog_h)``: where the target's box lies relative to the search
box (centre offset in units of the search box, log size ratio), *measured in the template's
convention*. Training jitters the template box as well (``flightsvc.lab.train_box``), so the net
cannot learn how tightly the simulator draws its boxes; it learns how much larger or smaller
the target is in the search crop than in the template crop. A loose hand-drawn first box then
stays as loose on later frames.

Inputs are standardised per crop (:func:`box_input`), so a global gain or offset of the frame
does not change the prediction (harsh light). ~100 k parameters, about 0.3 ms per call on one
core. The tracker moves its reported box (not the DCF's window) towards the prediction, with
bounded authority over size and centre (:class:`~perception.tracking.fusion.FusionConfig`
``box_*``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

__all__ = ["BoxNet", "BoxNetConfig", "box_input"]

_STD_FLOOR = 2.0
"""Added to each crop's standard deviation (grey levels) so a flat crop is not amplified to noise."""


@dataclass(frozen=True, slots=True)
class BoxNetConfig:
    """Shape of :class:`BoxNet` and the crop geometry it was trained with."""

    crop_px: int = 64
    """Side of both input crops (a multiple of 16: four stride-2 convs)."""
    context: float = 3.0
    """Crop window = box x ``context`` per axis (the tracker's ``1 + padding``)."""
    channels: tuple[int, int, int, int] = (16, 32, 32, 64)
    hidden: int = 64

    def __post_init__(self) -> None:
        if self.crop_px < 16 or self.crop_px % 16:
            raise ValueError(f"crop_px must be a positive multiple of 16, got {self.crop_px}")
        if not self.context > 1.0:
            raise ValueError(f"context must be > 1 (the crop holds the box), got {self.context}")
        if len(self.channels) != 4 or min(self.channels) < 1 or self.hidden < 1:
            raise ValueError(f"bad channels/hidden in {self}")


class BoxNet(nn.Module):
    """Four stride-2 conv + ReLU layers on the 2-channel (template, search) input, then two fully
    connected layers to ``(dx, dy, dlog_w, dlog_h)`` (module docstring). The init is seeded through a
    local generator (no global RNG state)."""

    def __init__(self, config: BoxNetConfig | None = None, *, seed: int = 0) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else BoxNetConfig()
        c1, c2, c3, c4 = cfg.channels
        self.features = nn.Sequential(
            nn.Conv2d(2, c1, 5, 2, 2), nn.ReLU(),
            nn.Conv2d(c1, c2, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(c2, c3, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(c3, c4, 3, 2, 1), nn.ReLU(),
        )
        side = cfg.crop_px // 16
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(c4 * side * side, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, 4),
        )
        gen = torch.Generator().manual_seed(seed)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                bound = 1.0 / m.weight[0].numel() ** 0.5 * 3 ** 0.5  # variance 1/fan_in (LeCun)
                assert m.bias is not None
                with torch.no_grad():
                    m.weight.uniform_(-bound, bound, generator=gen)
                    m.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 2, S, S)`` standardised crops (:func:`box_input`) → ``(N, 4)``."""
        out: torch.Tensor = self.head(self.features(x))
        return out


def box_input(template: npt.NDArray[np.floating], search: npt.NDArray[np.floating]) -> torch.Tensor:
    """Stack gray crops ``(..., S, S)`` into the net input ``(N, 2, S, S)``, each crop standardised
    to zero mean and unit standard deviation (plus a small floor). Inputs are not modified."""
    x = np.stack(np.broadcast_arrays(np.asarray(template, np.float32), np.asarray(search, np.float32)),
                 axis=-3).reshape(-1, 2, *np.shape(search)[-2:])
    mean = x.mean(axis=(2, 3), keepdims=True)
    std = x.std(axis=(2, 3), keepdims=True)
    return torch.from_numpy(((x - mean) / (std + _STD_FLOOR)).astype(np.float32))
