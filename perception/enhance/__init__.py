"""Event-assisted enhancement of badly exposed frames (seed A), on the tracker's search region.

:mod:`~perception.enhance.visibility` (score and objective/reference selection),
:mod:`~perception.enhance.keypoints` (event-Harris trajectories and the ablation guides),
:mod:`~perception.enhance.align` (the reference warped onto the objective),
:mod:`~perception.enhance.classical` (the weight-free repair), :mod:`~perception.enhance.unet`
(seed A's U-Net and its unsupervised loss), :mod:`~perception.enhance.region` (the online
enhancer) and :mod:`~perception.enhance.tracker` (any tracker behind it).
"""

from perception.enhance.region import EnhanceConfig, Enhancement, RegionEnhancer, WindowPair
from perception.enhance.tracker import EnhancedTracker
from perception.enhance.visibility import Region, select_pairs, visibility

__all__ = [
    "EnhanceConfig",
    "EnhancedTracker",
    "Enhancement",
    "Region",
    "RegionEnhancer",
    "WindowPair",
    "select_pairs",
    "visibility",
]
