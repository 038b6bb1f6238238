"""Target trajectories: smooth horizontal paths (a seeded sum of sinusoids per axis, or a
constant-speed ellipse) with an optional drift velocity and vertical bob for flying targets,
scaled to a chosen mean speed and starting at the origin (:class:`Trajectory`,
:func:`make_trajectory`), and the nominal speed of each target kind.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sim._procedural import F64
from sim._sprites import TargetKind


class TrajectoryKind(enum.StrEnum):
    WANDER = "wander"
    """Seeded sum of sinusoids per axis (smooth, curvy)."""
    ELLIPSE = "ellipse"
    """Constant-speed ellipse around the scene centre."""


def nominal_speed_m_s(kind: TargetKind) -> float:
    """Typical speed: car 8 m/s (~30 km/h), person 1.4 m/s, quadrotor 5 m/s, hot blob 2 m/s."""
    return {TargetKind.CAR: 8.0, TargetKind.PERSON: 1.4, TargetKind.QUADROTOR: 5.0,
            TargetKind.HOT_BLOB: 2.0, TargetKind.TRUCK: 7.0, TargetKind.CYCLIST: 4.5}[kind]


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """Smooth horizontal path: ``p(t) = centre + v0 t + sum_k a_k sin(2 pi f_k t + phi_k)``.

    Arrays have shape ``(2, K)`` for (north, east). Height above ground ``height_m`` with a small
    sinusoidal bob for flying targets. Times in seconds, positions NED metres.
    """

    centre_ne_m: F64
    velocity_ne_m_s: F64
    amplitudes_m: F64
    frequencies_hz: F64
    phases_rad: F64
    height_m: float
    bob_m: float = 0.0
    bob_hz: float = 0.3

    def position_ned_m(self, t_s: float) -> F64:
        w = 2.0 * math.pi * self.frequencies_hz
        ne = self.centre_ne_m + self.velocity_ne_m_s * t_s + (
            self.amplitudes_m * np.sin(w * t_s + self.phases_rad)).sum(axis=1)
        z = -self.height_m - self.bob_m * math.sin(2.0 * math.pi * self.bob_hz * t_s)
        return np.array([ne[0], ne[1], z])

    def velocity_ned_m_s(self, t_s: float) -> F64:
        w = 2.0 * math.pi * self.frequencies_hz
        vne = self.velocity_ne_m_s + (self.amplitudes_m * w * np.cos(w * t_s + self.phases_rad)
                                      ).sum(axis=1)
        vz = -self.bob_m * 2.0 * math.pi * self.bob_hz * math.cos(2.0 * math.pi * self.bob_hz * t_s)
        return np.array([vne[0], vne[1], vz])

    def heading_rad(self, t_s: float) -> float:
        """Direction of horizontal motion (from north towards east)."""
        v = self.velocity_ned_m_s(t_s)
        return math.atan2(v[1], v[0])


def make_trajectory(
    kind: TrajectoryKind, rng: np.random.Generator, *, speed_m_s: float, duration_s: float,
    height_m: float, velocity_ne_m_s: tuple[float, float] = (0.0, 0.0), bob_m: float = 0.0,
) -> Trajectory:
    """A seeded path whose mean speed over ``[0, duration_s]`` (relative to ``velocity_ne_m_s``)
    is ``speed_m_s``."""
    v0 = np.asarray(velocity_ne_m_s, dtype=np.float64)
    if kind is TrajectoryKind.ELLIPSE:
        r = speed_m_s * max(duration_s, 4.0) / (2 * math.pi)  # about one lap per duration
        f = speed_m_s / (2 * math.pi * r)
        ph = rng.uniform(0, 2 * math.pi)
        amp = np.array([[r], [0.7 * r]])
        freq = np.array([[f], [f]])
        phase = np.array([[ph + math.pi / 2], [ph]])
    else:
        k = 3
        freq = rng.uniform(0.04, 0.2, size=(2, k))
        phase = rng.uniform(0, 2 * math.pi, size=(2, k))
        amp = rng.uniform(0.3, 1.0, size=(2, k)) / freq
    traj = Trajectory(np.zeros(2), np.zeros(2), amp, freq, phase, height_m, bob_m)
    ts = np.linspace(0.0, max(duration_s, 1e-3), 64)
    mean_speed = float(np.mean([np.linalg.norm(traj.velocity_ned_m_s(t)[:2]) for t in ts]))
    amp = amp * (speed_m_s / max(mean_speed, 1e-9))
    centre = -(amp * np.sin(phase)).sum(axis=1)  # start at the origin
    return Trajectory(centre, v0, amp, freq, phase, height_m, bob_m)
