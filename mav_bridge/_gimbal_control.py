"""The gimbal control law (sans-IO): configuration and PID gains, the pinhole error-to-angle model, one
PID axis, the gain schedule (rate caps on the tracker's update interval, yaw gain over pitch) and the
MOUNT_LEGACY angle integration. The protocol side is :class:`mav_bridge.gimbal.GimbalController`.

Private: import these names from :mod:`mav_bridge.gimbal` (or :mod:`mav_bridge`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from mav_bridge.messages import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4


class GimbalFlavour(enum.Enum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    MOUNT_LEGACY = "mount_legacy"


def flavour_from_autopilot(autopilot: int) -> GimbalFlavour | None:
    """HEARTBEAT.autopilot → flavour (ARDUPILOTMEGA 3, PX4 12); ``None`` for anything else."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return GimbalFlavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return GimbalFlavour.PX4
    return None


def norm_error_to_angle_rad(error_norm: float, fov_rad: float) -> float:
    """Pinhole: offset from the image centre as a fraction of the image size → angle off the axis."""
    return math.atan(2.0 * error_norm * math.tan(fov_rad / 2.0))


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains on angle error (rad) → rate (rad/s): kp [1/s], ki [1/s²], kd [1].

    The defaults are the flight gains (both axes), tuned on the closed-loop scenario's 20 fps loop;
    the integral may carry up to 0.8 rad/s so that a target circling at ~20-40 deg/s is followed
    without lag."""

    kp: float = 4.0
    ki: float = 1.5
    kd: float = 0.1
    derivative_tau_s: float = 0.05      # low-pass on the derivative of the measurement
    max_integral_rate_rad_s: float = 0.8  # clamp on ki·∫e (anti-windup, second line)

    def __post_init__(self) -> None:
        if not (self.kp >= 0 and self.ki >= 0 and self.kd >= 0 and self.derivative_tau_s >= 0
                and self.max_integral_rate_rad_s >= 0):
            raise ValueError(f"PID gains must be >= 0, got {self}")


@dataclass(frozen=True, slots=True)
class GimbalConfig:
    """Everything configurable about gimbal control, defaults in one place.

    ``system_id``/``target_system`` ``None``: learned from the vehicle heartbeat (same rule as the
    camera component). ``flavour`` ``None``: from that heartbeat's autopilot field.
    """

    component_id: int = 100                 # our own compid (the camera's)
    system_id: int | None = None
    target_system: int | None = None        # the gimbal manager = the autopilot
    target_component: int = 1
    flavour: GimbalFlavour | None = None
    gimbal_device_id: int = 0               # 0 = primary / all gimbals of the manager
    hfov_rad: float = math.radians(60.0)
    vfov_rad: float = math.radians(47.0)
    rate_hz: float = 25.0                   # setpoint stream, 20..50 Hz
    yaw: PidGains = field(default_factory=PidGains)
    pitch: PidGains = field(default_factory=PidGains)
    max_rate_rad_s: float = math.radians(50.0)   # faster swings blur the view and lose the target
    max_accel_rad_s2: float = math.radians(720.0)
    deadband_rad: float = math.radians(0.5)
    anti_windup: bool = True                # conditional integration (tests switch it off to compare)
    yaw_lock: bool = False                  # True: yaw rate relative to North (earth frame)
    max_coast_us: int = 1_000_000           # coasting longer than this → stop moving
    input_timeout_us: int = 300_000         # no step() for this long → stop moving
    configure_timeout_us: int = 1_000_000
    configure_retries: int = 3
    legacy_pitch_limits_deg: tuple[float, float] = (-90.0, 30.0)
    max_yaw_compensation: float = 4.0       # cap on 1/cos(pitch) (reached at ~75.5 deg down)
    # Gain schedule on the tracker's update interval: between two tracker updates the commanded
    # rate may move the image by at most this many target boxes (the box floored at
    # min_search_norm of the image). A local tracker searches a region a few boxes wide around its
    # last box; when updates come slowly (a loaded companion computer, a slow tracker, 2 fps) an
    # uncapped slew moves the target out of that region between two frames and the track is lost.
    max_shift_boxes_per_update: float = 0.5
    min_search_norm: float = 0.05

    def __post_init__(self) -> None:
        if not 20.0 <= self.rate_hz <= 50.0:
            raise ValueError(f"gimbal setpoint rate must be 20..50 Hz, got {self.rate_hz}")
        if not (0 < self.hfov_rad < math.pi and 0 < self.vfov_rad < math.pi):
            raise ValueError("hfov_rad and vfov_rad must be in (0, pi)")
        if not (self.max_rate_rad_s > 0 and self.max_accel_rad_s2 > 0 and self.deadband_rad >= 0):
            raise ValueError("max_rate_rad_s, max_accel_rad_s2 must be > 0 and deadband_rad >= 0")
        if not (self.max_shift_boxes_per_update > 0 and 0 < self.min_search_norm <= 1):
            raise ValueError("max_shift_boxes_per_update must be > 0 and min_search_norm in (0, 1], "
                             f"got {self.max_shift_boxes_per_update} and {self.min_search_norm}")
        if self.configure_retries < 0 or self.configure_timeout_us <= 0:
            raise ValueError("configure_retries must be >= 0 and configure_timeout_us > 0")
        if not 0 <= self.gimbal_device_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("gimbal_device_id must be 0..255 and component_id 1..255")

    @property
    def interval_us(self) -> int:
        return round(1e6 / self.rate_hz)


@dataclass(frozen=True, slots=True)
class RateCommand:
    """The last rate setpoint computed (rad/s; yaw positive right, pitch positive up)."""

    t_us: int
    yaw_rate_rad_s: float
    pitch_rate_rad_s: float
    moving: bool


@dataclass(slots=True)
class Axis:
    """One PID axis on angle error (rad) → rate (rad/s)."""

    gains: PidGains
    integral: float = 0.0           # ki·∫e dt, in rad/s
    prev_meas: float | None = None
    d_filt: float = 0.0
    output: float = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.prev_meas = None
        self.d_filt = 0.0
        self.output = 0.0

    def update(self, err_rad: float, dt_s: float, cfg: GimbalConfig,
               max_rate_rad_s: float) -> tuple[float, bool]:
        g = self.gains
        if self.prev_meas is not None and dt_s > 0:
            raw = (err_rad - self.prev_meas) / dt_s
            a = dt_s / (g.derivative_tau_s + dt_s)
            self.d_filt += a * (raw - self.d_filt)
        self.prev_meas = err_rad
        if abs(err_rad) <= cfg.deadband_rad:
            target = 0.0  # hold still; integrator frozen
            saturated = False
        else:
            p = g.kp * err_rad
            d = g.kd * self.d_filt
            unsat = p + self.integral + d
            saturated = abs(unsat) >= max_rate_rad_s
            pushing_out = saturated and (unsat > 0) == (err_rad > 0)
            if not (cfg.anti_windup and pushing_out):
                self.integral += g.ki * err_rad * dt_s
                if cfg.anti_windup:
                    lim = g.max_integral_rate_rad_s
                    self.integral = max(-lim, min(lim, self.integral))
            target = max(-max_rate_rad_s, min(max_rate_rad_s, p + self.integral + d))
        step = cfg.max_accel_rad_s2 * dt_s if dt_s > 0 else math.inf
        self.output = max(self.output - step, min(self.output + step, target))
        return self.output, saturated


def angle_errors_rad(cfg: GimbalConfig, error_norm_x: float, error_norm_y: float,
                     yaw_compensation: float) -> tuple[float, float]:
    """Normalised image error (clipped to -0.5..0.5) → (yaw, pitch) angle errors in rad through the
    pinhole model; yaw scaled by ``yaw_compensation``, pitch negated (target below → pitch down)."""
    ex = max(-0.5, min(0.5, error_norm_x))
    ey = max(-0.5, min(0.5, error_norm_y))
    yaw_err = norm_error_to_angle_rad(ex, cfg.hfov_rad) * yaw_compensation
    pitch_err = -norm_error_to_angle_rad(ey, cfg.vfov_rad)  # target below → pitch down
    return yaw_err, pitch_err


def rate_caps(cfg: GimbalConfig, dt_s: float, yaw_compensation: float,
              size_norm: tuple[float, float] | None) -> tuple[float, float]:
    """(yaw, pitch) rate limits for a tracker update interval of ``dt_s``: ``max_rate_rad_s``,
    lowered so that one interval at that rate moves the image by at most
    ``max_shift_boxes_per_update`` boxes of ``size_norm`` (yaw scaled like its error)."""
    if dt_s <= 0 or size_norm is None:
        return cfg.max_rate_rad_s, cfg.max_rate_rad_s
    k = cfg.max_shift_boxes_per_update
    w, h = (max(cfg.min_search_norm, abs(v)) if math.isfinite(v) else 1.0 for v in size_norm)
    yaw = norm_error_to_angle_rad(k * w, cfg.hfov_rad) / dt_s * yaw_compensation
    pitch = norm_error_to_angle_rad(k * h, cfg.vfov_rad) / dt_s
    return min(cfg.max_rate_rad_s, yaw), min(cfg.max_rate_rad_s, pitch)


def yaw_gain_compensation(cfg: GimbalConfig, gimbal_angles_deg: tuple[float, float] | None) -> float:
    """``1 / cos(pitch)``: a yaw turn about the vertical moves the image sideways only by
    ``cos(pitch)`` of its angle, so a steeply pitched gimbal needs proportionally more yaw rate
    for the same image-plane correction (clamped at ``max_yaw_compensation``)."""
    if gimbal_angles_deg is None:
        return 1.0
    c = math.cos(math.radians(gimbal_angles_deg[0]))
    return min(1.0 / max(c, 1e-6), cfg.max_yaw_compensation)


def integrate_legacy(angles_deg: tuple[float, float], command: RateCommand, dt_s: float,
                     pitch_limits_deg: tuple[float, float]) -> tuple[float, float]:
    """MOUNT_LEGACY: the (pitch, yaw) angle setpoint in deg moved on by ``dt_s`` of the rate command,
    pitch clamped to ``pitch_limits_deg``, yaw wrapped to [-180, 180)."""
    pitch, yaw = angles_deg
    lo, hi = pitch_limits_deg
    pitch = max(lo, min(hi, pitch + math.degrees(command.pitch_rate_rad_s) * dt_s))
    yaw = (yaw + math.degrees(command.yaw_rate_rad_s) * dt_s + 180.0) % 360.0 - 180.0
    return pitch, yaw
