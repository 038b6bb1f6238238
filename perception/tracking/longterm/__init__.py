"""The long-term layer (seed C): camera-motion estimation, switcher, gated updates, re-detection
and a verifier slot around any local tracker; :class:`LongTermTracker` puts them together.

Classical parts only (no learned weights); the learned verifier plugs in as a
:class:`~perception.tracking.longterm.verifier.Verifier`.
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
from perception.tracking.longterm.verifier import NCCVerifier, Verifier

__all__ = [
    "CameraMotion",
    "Candidate",
    "Evidence",
    "GatedLearning",
    "LongTermConfig",
    "LongTermTracker",
    "MotionConfig",
    "NCCVerifier",
    "RedetectConfig",
    "ReferenceBuffer",
    "ReportsConfidence",
    "Repositionable",
    "SampleMemory",
    "ShapeLimits",
    "SwitcherConfig",
    "SwitcherState",
    "UpdateGate",
    "Verifier",
]
