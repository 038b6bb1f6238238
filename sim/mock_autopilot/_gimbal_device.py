"""The simulated gimbal device behind the mock autopilot's gimbal manager
(:mod:`sim.mock_autopilot._gimbal`).

:class:`GimbalSim` integrates two stabilised axes (pitch, yaw; roll held level) with angle and rate
limits, a first-order lag of the axis rate behind the command and P-control to angle targets, in
the mode the manager last set (:class:`GimbalMode`); :class:`GimbalState` is its reported state.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from sim.camera import GimbalAttitude
from sim.mock_autopilot._config import GimbalConfig

__all__ = ["GimbalMode", "GimbalSim", "GimbalState", "wrap_pi"]


class GimbalMode(enum.Enum):
    NEUTRAL = "neutral"
    RETRACT = "retract"
    ANGLE = "angle"
    RATE = "rate"


@dataclass(frozen=True, slots=True)
class GimbalState:
    """Device state: pitch/roll from the horizon, yaw from the vehicle heading (rad, rad/s)."""

    pitch_rad: float
    yaw_rad: float
    roll_rad: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    mode: GimbalMode
    yaw_lock: bool                # the current target's yaw is earth-frame (GIMBAL_MANAGER_FLAGS_YAW_LOCK)


def wrap_pi(a: float) -> float:
    """``a`` wrapped to ``[-pi, pi]``."""
    return math.atan2(math.sin(a), math.cos(a))


class GimbalSim:
    """Two stabilised axes (pitch, yaw; roll held level) with angle limits, rate limits, a first-order
    lag of the axis rate behind the command, and P-control to angle targets."""

    def __init__(self, config: GimbalConfig) -> None:
        self.config = config
        self._pitch = math.radians(config.initial_pitch_deg)
        self._yaw = math.radians(config.initial_yaw_deg)
        self._rate = [0.0, 0.0]                       # actual pitch, yaw(body) rates
        self._mode = GimbalMode.ANGLE
        self._target = (self._pitch, self._yaw)       # angle targets (pitch, yaw); yaw earth if lock
        self._target_rate = (0.0, 0.0)                # rate targets (pitch, yaw); yaw earth if lock
        self._yaw_lock = False
        self._rate_set_us: int | None = None
        self._t_us: int | None = None
        self._max_rate = math.radians(config.max_rate_deg_s)
        self._pitch_lim = (math.radians(config.pitch_min_deg), math.radians(config.pitch_max_deg))
        self._yaw_lim = (math.radians(config.yaw_min_deg), math.radians(config.yaw_max_deg))

    # --------------------------------------------------------------------------- setpoints
    def set_angle(self, pitch: float, yaw: float, *, yaw_lock: bool) -> None:
        self._mode, self._target, self._yaw_lock = GimbalMode.ANGLE, (pitch, yaw), yaw_lock

    def set_rate(self, pitch_rate: float, yaw_rate: float, *, yaw_lock: bool, now_us: int) -> None:
        self._mode, self._target_rate, self._yaw_lock = GimbalMode.RATE, (pitch_rate, yaw_rate), yaw_lock
        self._rate_set_us = now_us

    def set_neutral(self, *, retract: bool = False) -> None:
        cfg = self.config
        self._mode = GimbalMode.RETRACT if retract else GimbalMode.NEUTRAL
        pitch = cfg.retract_pitch_deg if retract else cfg.neutral_pitch_deg
        self._target = (math.radians(pitch), math.radians(cfg.neutral_yaw_deg))
        self._yaw_lock = False

    def hold(self) -> None:
        """Angle mode at the current attitude (e.g. a rate setpoint timed out)."""
        self.set_angle(self._pitch, self._yaw, yaw_lock=False)

    # --------------------------------------------------------------------------- state
    @property
    def t_us(self) -> int | None:
        """The time the physics has been advanced to (``None`` before the first step)."""
        return self._t_us

    def state(self) -> GimbalState:
        return GimbalState(self._pitch, self._yaw, 0.0, self._rate[0], self._rate[1], self._mode,
                           self._yaw_lock)

    def attitude(self) -> GimbalAttitude:
        return GimbalAttitude(pitch_rad=self._pitch, yaw_rad=self._yaw, roll_rad=0.0,
                              yaw_in_earth_frame=False)

    # --------------------------------------------------------------------------- physics
    def step_to(self, now_us: int, vehicle_yaw: float, vehicle_yaw_rate: float) -> None:
        """Advance to ``now_us`` in steps of at most ``physics_step_us`` (vehicle yaw held constant
        over the interval, which is exact for the mock's constant-rate turns to first order)."""
        if self._t_us is None or now_us <= self._t_us:
            self._t_us = now_us if self._t_us is None else self._t_us
            return
        cfg = self.config
        if (self._mode is GimbalMode.RATE and cfg.rate_timeout_us is not None
                and self._rate_set_us is not None and now_us - self._rate_set_us > cfg.rate_timeout_us):
            self.hold()
        step = cfg.physics_step_us
        t = self._t_us
        while t < now_us:
            dt_us = min(step, now_us - t)
            elapsed = (t - self._t_us) * 1e-6
            self._integrate(dt_us * 1e-6, vehicle_yaw + vehicle_yaw_rate * elapsed, vehicle_yaw_rate)
            t += dt_us
        self._t_us = now_us

    def _integrate(self, dt: float, vehicle_yaw: float, vehicle_yaw_rate: float) -> None:
        cfg = self.config
        if self._mode is GimbalMode.RATE:
            cmd_pitch, cmd_yaw = self._target_rate
            if self._yaw_lock:          # earth-frame yaw rate → joint rate
                cmd_yaw -= vehicle_yaw_rate
        else:
            tp, ty = self._target
            if self._yaw_lock:
                ty -= vehicle_yaw
            if cfg.continuous_yaw:
                err_yaw = wrap_pi(ty - self._yaw)
            else:
                err_yaw = min(max(ty, self._yaw_lim[0]), self._yaw_lim[1]) - self._yaw
            tp = min(max(tp, self._pitch_lim[0]), self._pitch_lim[1])
            cmd_pitch = (tp - self._pitch) / cfg.angle_time_constant_s
            cmd_yaw = err_yaw / cfg.angle_time_constant_s
            if self._yaw_lock:
                cmd_yaw -= vehicle_yaw_rate   # feed-forward the vehicle's turn
        cmds = [min(max(c, -self._max_rate), self._max_rate) for c in (cmd_pitch, cmd_yaw)]
        alpha = 1.0 if cfg.response_lag_s == 0 else 1.0 - math.exp(-dt / cfg.response_lag_s)
        for i in (0, 1):
            r = self._rate[i] + (cmds[i] - self._rate[i]) * alpha
            self._rate[i] = min(max(r, -self._max_rate), self._max_rate)
        pitch = self._pitch + self._rate[0] * dt
        if pitch <= self._pitch_lim[0] or pitch >= self._pitch_lim[1]:
            pitch = min(max(pitch, self._pitch_lim[0]), self._pitch_lim[1])
            self._rate[0] = 0.0
        yaw = self._yaw + self._rate[1] * dt
        if cfg.continuous_yaw:
            yaw = wrap_pi(yaw)
        elif yaw <= self._yaw_lim[0] or yaw >= self._yaw_lim[1]:
            yaw = min(max(yaw, self._yaw_lim[0]), self._yaw_lim[1])
            self._rate[1] = 0.0
        self._pitch, self._yaw = pitch, yaw
