"""The synthetic world: a procedural textured ground, targets, occluders and trajectories.

World frame: local NED metres (``x`` north, ``y`` east, ``z`` down, ground at ``z = 0``), as in
:mod:`sim.camera`. Every generator takes an injected, seeded ``np.random.Generator``; nothing is
downloaded and nothing is cached between calls.

Reflectances are linear (a mid-grey surface is ~0.18); thermal images are "IR radiance" in the
same linear units with low background contrast (~0.22-0.32) and hot targets (0.5-0.9).

This module is the public face of the world; the code lives in private modules: ``_ground``
(the ground texture), ``_sprites`` (targets, occluders and their placement), ``_trajectory``
(target paths) and ``_procedural`` (the noise and array helpers they share).
"""

from __future__ import annotations

from sim._ground import GroundStyle, GroundTexture, make_ground
from sim._procedural import to_gray
from sim._sprites import (
    OccluderKind,
    Placed,
    Sprite,
    TargetKind,
    make_band_occluder,
    make_occluder,
    make_target,
)
from sim._trajectory import Trajectory, TrajectoryKind, make_trajectory, nominal_speed_m_s

__all__ = [
    "GroundStyle",
    "GroundTexture",
    "OccluderKind",
    "Placed",
    "Sprite",
    "TargetKind",
    "Trajectory",
    "TrajectoryKind",
    "make_band_occluder",
    "make_ground",
    "make_occluder",
    "make_target",
    "make_trajectory",
    "nominal_speed_m_s",
    "to_gray",
]
