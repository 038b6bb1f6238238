"""The long-term layer (seed C): camera-motion estimation, switcher, gated updates, re-detection
and a verifier slot around any local tracker; :class:`LongTermTracker` puts them together.

The parts here are classical; the learned verifier (:mod:`.verifier_net`, torch, imported on
demand) plugs in as a :class:`~perception.tracking.longterm.verifier.Verifier` and declares its
own :class:`SimilarityThresholds`.
"""

from perception.tracking.longterm.layer import (
    GatedLearning,
    LongTermConfig,
    LongTermTracker,
    ReportsConfidence,
    Repositionable,
)
from perception.tracking.longterm.motion import CameraMotion, MotionConfig, ReferenceBuffer
from perception.tracking.longterm.redetect import Candidate, RedetectConfig, ShapeLimits
from perception.tracking.longterm.switcher import Evidence, SwitcherConfig, SwitcherState
from perception.tracking.longterm.updater import SampleMemory, UpdateGate
from perception.tracking.longterm.verifier import NCCVerifier, ObservesFrames, SimilarityThresholds, Verifier

__all__ = [
    "CameraMotion",
    "Candidate",
    "Evidence",
    "GatedLearning",
    "LongTermConfig",
    "LongTermTracker",
    "MotionConfig",
    "NCCVerifier",
    "ObservesFrames",
    "RedetectConfig",
    "ReferenceBuffer",
    "ReportsConfidence",
    "Repositionable",
    "SampleMemory",
    "ShapeLimits",
    "SimilarityThresholds",
    "SwitcherConfig",
    "SwitcherState",
    "UpdateGate",
    "Verifier",
]
