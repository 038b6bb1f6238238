"""Model choice and DCF response of the fusion tracker (:mod:`perception.tracking.fusion` docstring,
step 4).

:func:`select_branch` picks the model a step uses (fused when both inputs exist, else the branch
present); :func:`branch_response` computes that model's DCF response over the searched crops, and
with response-level fusion (``FusionConfig.fusion = "responses"``) weighs the two branch responses
by their confidence and reports the branches too unsure to learn from the step.
"""

from __future__ import annotations

import torch

from perception.tracking.dcf import dcf_response, peak_to_sidelobe, response_peak
from perception.tracking.fusion_config import FusionConfig
from perception.tracking.fusion_state import Branch, BranchModel, FusionState

__all__ = ["branch_response", "select_branch"]


def select_branch(available: dict[Branch, torch.Tensor], models: dict[Branch, BranchModel],
                  fusion: str) -> Branch | None:
    """Which model this step uses: fused when both inputs exist (response fusion: when both
    branch models exist), else the branch present."""
    both = all(b in available and b in models for b in ("frames", "events"))
    if fusion == "responses" and both:
        return "fused"
    order: tuple[Branch, ...] = ("fused", "frames", "events")
    for name in order:
        if name in available and name in models:
            return name
    return None


def branch_response(spectra: dict[Branch, torch.Tensor], st: FusionState, branch: Branch,
                    cfg: FusionConfig, feat: int,
                    ) -> tuple[torch.Tensor, frozenset[Branch], dict[Branch, float]]:
    """DCF response ``(S, H, W)`` of the step's model (see ``FusionConfig.fusion``) and the
    branches too unsure to learn from this step (response fusion gates each branch's update
    on its own peak and PSR, so a blacked-out frame cannot overwrite the frame model), with each
    branch's peak (for the ``update_ratio`` statistics; empty for a single response). ``feat`` is
    the feature map's side in cells."""
    models = st.models
    if branch != "fused" or cfg.fusion == "features":
        model = models[branch]
        return dcf_response(spectra[branch], model.zf, model.alphaf, feat), frozenset(), {}
    parts: list[tuple[float, torch.Tensor]] = []
    unsure: set[Branch] = set()
    peaks: dict[Branch, float] = {}
    names: tuple[Branch, ...] = ("frames", "events")
    for b in names:
        if b not in models:
            continue
        r = dcf_response(spectra[b], models[b].zf, models[b].alphaf, feat)
        top = r[int(r.flatten(1).amax(dim=1).argmax())]
        pk = response_peak(top)
        psr = peak_to_sidelobe(top, pk)
        peaks[b] = pk.value
        sure = pk.value >= cfg.min_peak and psr >= cfg.min_psr
        if not (sure and st.confident(b, pk.value, cfg.update_ratio)):
            unsure.add(b)
        parts.append((max(pk.value, 0.0) * max(psr - 1.0, 0.0), r))
    total = sum(q for q, _ in parts)
    zero = torch.zeros_like(parts[0][1])
    if total <= 0.0:
        return sum((r for _, r in parts), zero) / len(parts), frozenset(unsure), peaks
    return sum((r * (q / total) for q, r in parts), zero), frozenset(unsure), peaks
