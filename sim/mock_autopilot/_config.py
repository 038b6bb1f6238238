"""Configuration of the mock autopilot: frozen, self-validating, all defaults in one place."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

__all__ = [
    "Flavour",
    "GcsConfig",
    "GimbalConfig",
    "MockAutopilotConfig",
    "MotionKind",
    "VehicleConfig",
    "VehicleMotion",
]


class Flavour(enum.Enum):
    """Which flight stack the mock imitates (reference/MAVLINK.md §3.1 ArduPilot, §3.2 PX4)."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"

    @classmethod
    def parse(cls, text: str) -> Flavour:
        """``"ardupilot"`` / ``"px4"`` (case-insensitive) → the flavour; anything else ValueError."""
        try:
            return cls(text.strip().lower())
        except ValueError:
            raise ValueError(f"unknown flavour {text!r}: expected 'ardupilot' or 'px4'") from None


class MotionKind(enum.Enum):
    HOVER = "hover"
    LINE = "line"        # constant velocity along ``course_deg``
    CIRCLE = "circle"    # constant speed on a circle through home (home is on the circle)


def _check_interval(name: str, value: int | None) -> None:
    if value is not None and value <= 0:
        raise ValueError(f"{name} must be > 0 µs or None (off), got {value}")


def _check_ids(name: str, sysid: int, compid: int) -> None:
    if not 1 <= sysid <= 255 or not 1 <= compid <= 255:
        raise ValueError(f"{name} ids must be 1..255, got {sysid}/{compid}")


@dataclass(frozen=True, slots=True)
class VehicleMotion:
    """Kinematics of the simulated vehicle (local NED about home; headings from north, clockwise)."""

    kind: MotionKind = MotionKind.HOVER
    speed_m_s: float = 0.0        # LINE / CIRCLE ground speed
    course_deg: float = 0.0       # LINE direction of travel; CIRCLE initial direction of travel
    radius_m: float = 50.0        # CIRCLE radius
    clockwise: bool = True        # CIRCLE sense seen from above
    yaw_deg: float = 0.0          # HOVER heading (LINE/CIRCLE: the heading is the course)

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "course_deg", "radius_m", "yaw_deg"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"VehicleMotion.{name} must be finite")
        if self.speed_m_s < 0:
            raise ValueError(f"speed_m_s must be >= 0, got {self.speed_m_s}")
        if self.kind is MotionKind.CIRCLE and self.radius_m <= 0:
            raise ValueError(f"CIRCLE needs radius_m > 0, got {self.radius_m}")


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """The vehicle role: what it streams and how it moves. Intervals in µs; ``None`` = not streamed."""

    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_amsl_m: float = 488.0
    altitude_m: float = 50.0                      # above home (relative_alt), constant
    motion: VehicleMotion = field(default_factory=VehicleMotion)
    armed: bool = True
    custom_mode: int | None = None                # None: the flavour's (AP GUIDED=4, PX4 AUTO.LOITER)
    attitude_interval_us: int | None = 100_000            # ATTITUDE 10 Hz
    global_position_interval_us: int | None = 200_000     # GLOBAL_POSITION_INT 5 Hz
    home_position_interval_us: int | None = None          # None: HOME_POSITION on request only
    system_time_interval_us: int | None = 1_000_000       # SYSTEM_TIME 1 Hz
    timesync_interval_us: int | None = None               # autopilot-initiated TIMESYNC requests
    unix_time_at_boot_us: int = 1_767_225_600_000_000     # SYSTEM_TIME.time_unix_usec at boot

    def __post_init__(self) -> None:
        if not (-90 <= self.home_lat_deg <= 90 and -180 <= self.home_lon_deg <= 180):
            raise ValueError(f"home lat/lon out of range: {self.home_lat_deg}, {self.home_lon_deg}")
        if not (math.isfinite(self.home_alt_amsl_m) and math.isfinite(self.altitude_m)):
            raise ValueError("home_alt_amsl_m and altitude_m must be finite")
        for name in ("attitude_interval_us", "global_position_interval_us", "home_position_interval_us",
                     "system_time_interval_us", "timesync_interval_us"):
            _check_interval(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class GimbalConfig:
    """The gimbal manager (always the autopilot) and the simulated gimbal device.

    ``device_component_id``: ``None`` = a non-MAVLink gimbal driven by the autopilot (ArduPilot's
    mount backends: the autopilot itself sends GIMBAL_DEVICE_ATTITUDE_STATUS with gimbal_device_id 1);
    a component id (154 = MAV_COMP_ID_GIMBAL) = a MAVLink gimbal device with its own heartbeat
    (PX4 ``MNT_MODE_OUT=2``). Yaw limits spanning 360° or more mean continuous yaw.
    """

    device_component_id: int | None = None
    pitch_min_deg: float = -90.0
    pitch_max_deg: float = 30.0
    yaw_min_deg: float = -180.0
    yaw_max_deg: float = 180.0
    max_rate_deg_s: float = 90.0                  # per axis
    response_lag_s: float = 0.05                  # first-order lag of the axis rate behind the command
    angle_time_constant_s: float = 0.2            # angle mode: commanded rate = error / this
    initial_pitch_deg: float = 0.0
    initial_yaw_deg: float = 0.0                  # relative to the vehicle heading
    neutral_pitch_deg: float = 0.0
    neutral_yaw_deg: float = 0.0
    retract_pitch_deg: float = 0.0
    attitude_status_interval_us: int | None = 100_000     # GIMBAL_DEVICE_ATTITUDE_STATUS 10 Hz
    manager_status_interval_us: int | None = 200_000      # GIMBAL_MANAGER_STATUS 5 Hz
    report_angular_velocity: bool = True          # False: NaN angular velocities (ArduPilot does)
    rate_timeout_us: int | None = None            # None: a rate setpoint holds until replaced (both stacks)
    physics_step_us: int = 5_000

    def __post_init__(self) -> None:
        if self.device_component_id is not None and not 1 <= self.device_component_id <= 255:
            raise ValueError(f"device_component_id must be 1..255 or None, got {self.device_component_id}")
        values = (self.pitch_min_deg, self.pitch_max_deg, self.yaw_min_deg, self.yaw_max_deg,
                  self.max_rate_deg_s, self.response_lag_s, self.angle_time_constant_s,
                  self.initial_pitch_deg, self.initial_yaw_deg, self.neutral_pitch_deg,
                  self.neutral_yaw_deg, self.retract_pitch_deg)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("gimbal limits and angles must be finite")
        if not -180 <= self.pitch_min_deg < self.pitch_max_deg <= 180:
            raise ValueError(f"need -180 <= pitch_min < pitch_max <= 180, got "
                             f"{self.pitch_min_deg}..{self.pitch_max_deg}")
        if not -180 <= self.yaw_min_deg < self.yaw_max_deg <= 180:
            raise ValueError(f"need -180 <= yaw_min < yaw_max <= 180, got "
                             f"{self.yaw_min_deg}..{self.yaw_max_deg}")
        if self.max_rate_deg_s <= 0 or self.response_lag_s < 0 or self.angle_time_constant_s <= 0:
            raise ValueError("need max_rate_deg_s > 0, response_lag_s >= 0, angle_time_constant_s > 0")
        for name, value in (("initial_pitch_deg", self.initial_pitch_deg),
                            ("neutral_pitch_deg", self.neutral_pitch_deg),
                            ("retract_pitch_deg", self.retract_pitch_deg)):
            if not self.pitch_min_deg <= value <= self.pitch_max_deg:
                raise ValueError(f"{name}={value} outside the pitch limits")
        for name, value in (("initial_yaw_deg", self.initial_yaw_deg),
                            ("neutral_yaw_deg", self.neutral_yaw_deg)):
            if not self.yaw_min_deg <= value <= self.yaw_max_deg:
                raise ValueError(f"{name}={value} outside the yaw limits")
        _check_interval("attitude_status_interval_us", self.attitude_status_interval_us)
        _check_interval("manager_status_interval_us", self.manager_status_interval_us)
        _check_interval("rate_timeout_us", self.rate_timeout_us)
        if self.physics_step_us <= 0:
            raise ValueError(f"physics_step_us must be > 0, got {self.physics_step_us}")

    @property
    def continuous_yaw(self) -> bool:
        return self.yaw_max_deg - self.yaw_min_deg >= 360.0


@dataclass(frozen=True, slots=True)
class GcsConfig:
    """The QGroundControl-like ground station role (QGC: sysid 255, compid 190)."""

    system_id: int = 255
    component_id: int = 190
    heartbeat_interval_us: int = 1_000_000
    ack_timeout_us: int = 1_000_000               # per attempt
    command_retries: int = 3                      # retransmissions after the first attempt (QGC: 3)
    in_progress_timeout_us: int = 5_000_000       # after an IN_PROGRESS ACK, wait this long for the final
    discover_cameras: bool = True                 # REQUEST_MESSAGE(259) to each camera heartbeat seen
    camera_info_timeout_us: int = 1_000_000       # ACK ACCEPTED but no CAMERA_INFORMATION → retry
    discovery_cycles: int = 3                     # whole request cycles per camera (devguide: ≤ 3)
    tracking_status_interval_us: int = 500_000    # SET_MESSAGE_INTERVAL(275) after TRACK_* (QGC)
    request_geo_status: bool = False              # also ask 276 (QGC does not; some forks do)
    discover_video: bool = True                   # 269 (all) then 270 per stream when HAS_VIDEO_STREAM

    def __post_init__(self) -> None:
        _check_ids("GCS", self.system_id, self.component_id)
        for name in ("heartbeat_interval_us", "ack_timeout_us", "in_progress_timeout_us",
                     "camera_info_timeout_us", "tracking_status_interval_us"):
            _check_interval(name, getattr(self, name))
        if self.command_retries < 0 or self.discovery_cycles < 1:
            raise ValueError("need command_retries >= 0 and discovery_cycles >= 1")


@dataclass(frozen=True, slots=True)
class MockAutopilotConfig:
    """The whole mock: the autopilot's identity, its flavour and the optional roles.

    Use :meth:`for_flavour` for the presets; ``dataclasses.replace`` to adjust.
    """

    flavour: Flavour = Flavour.ARDUPILOT
    system_id: int = 1
    component_id: int = 1                         # the autopilot (and gimbal manager) component
    heartbeat_interval_us: int = 1_000_000
    vehicle: VehicleConfig | None = field(default_factory=VehicleConfig)
    gimbal: GimbalConfig | None = field(default_factory=GimbalConfig)
    gcs: GcsConfig | None = None

    def __post_init__(self) -> None:
        _check_ids("autopilot", self.system_id, self.component_id)
        _check_interval("heartbeat_interval_us", self.heartbeat_interval_us)
        if self.gcs is not None and (self.gcs.system_id, self.gcs.component_id) == (
                self.system_id, self.component_id):
            raise ValueError("the GCS role needs ids different from the autopilot's")
        if self.gimbal is not None and self.gimbal.device_component_id == self.component_id:
            raise ValueError("a MAVLink gimbal device needs a component id other than the autopilot's")

    @property
    def has_autopilot(self) -> bool:
        return self.vehicle is not None or self.gimbal is not None

    @classmethod
    def for_flavour(cls, flavour: Flavour, *, vehicle: bool = True, gimbal: bool = True,
                    gcs: bool = False) -> MockAutopilotConfig:
        """The preset for a stack: ArduPilot = autopilot-driven mount (gimbal_device_id 1, NaN
        angular velocities); PX4 = MAVLink gimbal device at compid 154, PX4 sends TIMESYNC."""
        if flavour is Flavour.ARDUPILOT:
            gimbal_cfg = GimbalConfig(device_component_id=None, report_angular_velocity=False)
            vehicle_cfg = VehicleConfig()
        else:
            gimbal_cfg = GimbalConfig(device_component_id=154, report_angular_velocity=True)
            vehicle_cfg = VehicleConfig(timesync_interval_us=1_000_000,
                                        home_position_interval_us=2_000_000)
        return cls(flavour=flavour,
                   vehicle=vehicle_cfg if vehicle else None,
                   gimbal=gimbal_cfg if gimbal else None,
                   gcs=GcsConfig() if gcs else None)

    def with_vehicle_motion(self, motion: VehicleMotion) -> MockAutopilotConfig:
        """Same config with another vehicle motion (vehicle role on)."""
        vehicle = self.vehicle if self.vehicle is not None else VehicleConfig()
        return replace(self, vehicle=replace(vehicle, motion=motion))
