"""Per-track state of the fusion tracker (:class:`~perception.tracking.fusion.FusionTracker`).

:class:`FusionState` is what the tracker keeps between updates (the DCF's box, the models per branch,
the peak statistics of the high-confidence update, the box net's template and corrections);
:class:`Confidence` is the latest step's peak and PSR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import torch

from perception.types import BoxPx

__all__ = ["Branch", "BranchModel", "Confidence", "FusionState", "Window"]

Branch = Literal["frames", "events", "fused"]
Window = tuple[float, float, float, float]
"""A search window ``(x0, y0, w, h)`` in image pixels."""


@dataclass(frozen=True, slots=True)
class Confidence:
    """Confidence of the latest step: DCF response peak and peak-to-sidelobe ratio."""

    peak: float
    psr: float


@dataclass(slots=True)
class BranchModel:
    """One branch's DCF model: the template spectrum ``zf`` and the filter ``alphaf``."""

    zf: torch.Tensor
    alphaf: torch.Tensor


@dataclass(slots=True)
class FusionState:
    """Per-track state of :class:`~perception.tracking.fusion.FusionTracker`: the DCF's box, its
    size limits, the models per branch and the box net's corrections."""

    cx: float
    cy: float
    w: float
    h: float
    min_wh: tuple[float, float]
    max_wh: tuple[float, float]
    models: dict[Branch, BranchModel] = field(default_factory=dict)
    steps: int = 0
    low_conf: bool = False
    peak_sum: dict[Branch, float] = field(default_factory=dict)
    peak_n: dict[Branch, int] = field(default_factory=dict)
    template: npt.NDArray[np.float32] | None = None
    """Gray crop of the first frame around the initial box (box net input), if refining."""
    box_log: tuple[float, float] = (0.0, 0.0)
    """log(reported size / DCF size) per axis (:mod:`perception.tracking.fusion` docstring, step 6)."""
    box_shift: tuple[float, float] = (0.0, 0.0)
    """(reported centre - DCF centre) / reported size per axis (:mod:`perception.tracking.fusion`
    docstring, step 6)."""

    def box(self) -> BoxPx:
        """The reported box: the DCF's box, refined."""
        w, h = self.w * math.exp(self.box_log[0]), self.h * math.exp(self.box_log[1])
        cx, cy = self.cx + self.box_shift[0] * w, self.cy + self.box_shift[1] * h
        return BoxPx(cx - w / 2.0, cy - h / 2.0, w, h)

    def confident(self, branch: Branch, peak: float, ratio: float) -> bool:
        """The high-confidence update test (``FusionConfig.update_ratio``) for one branch."""
        n = self.peak_n.get(branch, 0)
        return ratio <= 0.0 or n == 0 or peak >= ratio * self.peak_sum[branch] / n

    def remember(self, branch: Branch, peak: float) -> None:
        self.peak_sum[branch] = self.peak_sum.get(branch, 0.0) + peak
        self.peak_n[branch] = self.peak_n.get(branch, 0) + 1
