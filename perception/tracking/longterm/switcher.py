"""The switcher (seed C §3.3): after N consecutive low-confidence frames the re-detector runs.

Pure and deterministic: the state is a frozen :class:`SwitcherState` and :func:`advance` returns
the next one; nothing else is kept.

A frame is *low* when any of its :class:`Evidence` is below :class:`SwitcherConfig`'s threshold
or not finite (NaN counts as low), or when the local tracker reported no box. With ``agree`` set,
a low similarity alone is not enough: the local tracker must be unsure too (its score below
``unsure_score`` or its PSR below ``unsure_psr``): the verifier and the DCF agree on the loss.
The local tracker's PSR is optional (``None``: the tracker exposes none, e.g. OpenCV's
wrappers); a ``None`` PSR is not checked, a NaN one is low.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Evidence", "SwitcherConfig", "SwitcherState", "advance", "is_low"]


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")


@dataclass(frozen=True, slots=True)
class Evidence:
    """What one frame says about the local tracker's box.

    ``score``: the local tracker's own confidence (``TrackResult.score``: the DCF response peak for
    the fusion tracker, 1 / 0 found flags for OpenCV's). ``psr``: its peak-to-sidelobe ratio when
    it reports one (``None`` otherwise). ``similarity``: the verifier's appearance score of the box
    against the stored reliable samples (NCC, -1..1 for :class:`~perception.tracking.longterm.
    redetect.NCCVerifier`). ``has_box``: the local tracker reported a box at all.
    """

    score: float
    psr: float | None
    similarity: float
    has_box: bool = True


@dataclass(frozen=True, slots=True)
class SwitcherConfig:
    """Switcher thresholds. ``patience`` = seed C's "five continuous frames"."""

    patience: int = 5
    """Consecutive low frames after which the tracker is *uncertain* (re-detection runs)."""
    min_score: float = 0.1
    """A local score below this is low (fusion: its own COASTING gate is ``min_peak`` 0.15)."""
    min_psr: float = 3.0
    """A PSR below this is low (when the tracker reports one)."""
    min_similarity: float = 0.45
    """A verifier similarity below this is low (with ``agree``: only on an unsure frame)."""
    agree: bool = False
    """A low similarity makes a low frame only when the local tracker is unsure as well."""
    unsure_score: float = 0.3
    unsure_psr: float = 8.0
    """With ``agree``: the local tracker is unsure below this score or this PSR (these sit above
    ``min_score`` / ``min_psr``, which make a low frame on their own)."""
    unsure_both: bool = False
    """With ``agree``: the local tracker is unsure only when its score *and* its PSR are below
    ``unsure_score`` / ``unsure_psr`` (a tracker that reports no PSR: its score alone)."""

    def __post_init__(self) -> None:
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"patience must be an int >= 1, got {self.patience!r}")
        _check_finite("min_score", self.min_score)
        _check_finite("min_psr", self.min_psr)
        _check_finite("min_similarity", self.min_similarity)
        _check_finite("unsure_score", self.unsure_score)
        _check_finite("unsure_psr", self.unsure_psr)


@dataclass(frozen=True, slots=True)
class SwitcherState:
    """``low_run``: consecutive low frames so far; ``uncertain``: ``low_run >= patience``."""

    low_run: int = 0
    uncertain: bool = False


def _below(value: float, threshold: float) -> bool:
    """``value < threshold``, and true for NaN (``not value >= threshold``)."""
    return not value >= threshold


def is_low(evidence: Evidence, config: SwitcherConfig) -> bool:
    """Whether ``evidence`` is a low-confidence frame (module docstring)."""
    if not evidence.has_box:
        return True
    psr = evidence.psr
    if _below(evidence.score, config.min_score) or (psr is not None and _below(psr, config.min_psr)):
        return True
    if not _below(evidence.similarity, config.min_similarity):
        return False
    if not config.agree:
        return True
    low_score = _below(evidence.score, config.unsure_score)
    if psr is None:
        return low_score
    low_psr = _below(psr, config.unsure_psr)
    return (low_score and low_psr) if config.unsure_both else (low_score or low_psr)


def advance(state: SwitcherState, evidence: Evidence, config: SwitcherConfig) -> SwitcherState:
    """The state after one more frame: a confident frame resets the run, a low one extends it."""
    if not is_low(evidence, config):
        return SwitcherState()
    run = state.low_run + 1
    return SwitcherState(low_run=run, uncertain=run >= config.patience)
