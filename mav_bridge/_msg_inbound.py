"""Incoming: typed views of the few messages the components react to (part of :mod:`mav_bridge.messages`).

pymavlink ships no type information, so every field read here is converted to a plain int/float/tuple
in one of our frozen dataclasses. Private: import these names from :mod:`mav_bridge.messages`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mav_bridge._msg_defs import (
    MAV_AUTOPILOT_INVALID,
    NAN,
    NON_VEHICLE_TYPES,
    GimbalManagerFlags,
    MavMessage,
    MsgId,
)


@dataclass(frozen=True, slots=True)
class HeartbeatIn:
    src_system: int
    src_component: int
    type: int
    autopilot: int
    system_status: int

    @property
    def probably_vehicle(self) -> bool:
        """An autopilot heartbeat (not a GCS, camera, gimbal, companion ... and a real autopilot field)
        from a real system id (0 is the broadcast address: adopting it as ours would make every
        message we send unencodable)."""
        return (self.src_system != 0 and self.autopilot != MAV_AUTOPILOT_INVALID
                and self.type not in NON_VEHICLE_TYPES)


@dataclass(frozen=True, slots=True)
class CommandIn:
    """COMMAND_LONG or COMMAND_INT, normalised to seven float params (COMMAND_INT x/y/z → p5/p6/p7)."""

    src_system: int
    src_component: int
    target_system: int
    target_component: int
    command: int
    confirmation: int
    params: tuple[float, float, float, float, float, float, float]
    is_int: bool = False
    signed: bool = False

    def param(self, index: int) -> float:
        """1-based parameter, as the MAVLink docs number them."""
        return self.params[index - 1]


def _f(msg: Any, name: str) -> float:
    return float(getattr(msg, name))


def _i(msg: Any, name: str) -> int:
    return int(getattr(msg, name))


def as_heartbeat(msg: MavMessage) -> HeartbeatIn | None:
    if msg.get_msgId() != MsgId.HEARTBEAT:
        return None
    return HeartbeatIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        type=_i(msg, "type"), autopilot=_i(msg, "autopilot"), system_status=_i(msg, "system_status"),
    )


def as_command(msg: MavMessage) -> CommandIn | None:
    mid = msg.get_msgId()
    if mid == MsgId.COMMAND_LONG:
        params = tuple(_f(msg, f"param{i}") for i in range(1, 8))
        confirmation = _i(msg, "confirmation")
        is_int = False
    elif mid == MsgId.COMMAND_INT:
        params = (
            _f(msg, "param1"), _f(msg, "param2"), _f(msg, "param3"), _f(msg, "param4"),
            float(_i(msg, "x")), float(_i(msg, "y")), _f(msg, "z"),
        )
        confirmation = 0  # COMMAND_INT has no confirmation counter
        is_int = True
    else:
        return None
    return CommandIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        target_system=_i(msg, "target_system"), target_component=_i(msg, "target_component"),
        command=_i(msg, "command"), confirmation=confirmation,
        params=params,  # type: ignore[arg-type]  # length 7 by construction
        is_int=is_int, signed=bool(msg.get_signed()),
    )


@dataclass(frozen=True, slots=True)
class CommandAckIn:
    src_system: int
    src_component: int
    command: int
    result: int
    target_system: int
    target_component: int


def as_command_ack(msg: MavMessage) -> CommandAckIn | None:
    if msg.get_msgId() != MsgId.COMMAND_ACK:
        return None
    return CommandAckIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        command=_i(msg, "command"), result=_i(msg, "result"),
        target_system=_i(msg, "target_system"), target_component=_i(msg, "target_component"),
    )


@dataclass(frozen=True, slots=True)
class AttitudeIn:
    """ATTITUDE (30): vehicle body attitude, aerospace Z-Y-X Euler angles, rad and rad/s."""

    src_system: int
    src_component: int
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float


def as_attitude(msg: MavMessage) -> AttitudeIn | None:
    if msg.get_msgId() != MsgId.ATTITUDE:
        return None
    return AttitudeIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        time_boot_ms=_i(msg, "time_boot_ms"), roll_rad=_f(msg, "roll"), pitch_rad=_f(msg, "pitch"),
        yaw_rad=_f(msg, "yaw"), rollspeed_rad_s=_f(msg, "rollspeed"), pitchspeed_rad_s=_f(msg, "pitchspeed"),
        yawspeed_rad_s=_f(msg, "yawspeed"),
    )


@dataclass(frozen=True, slots=True)
class GlobalPositionIn:
    """GLOBAL_POSITION_INT (33), converted from degE7 / mm / cm/s / cdeg (``hdg_deg`` NaN if unknown)."""

    src_system: int
    src_component: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    vel_ned_m_s: tuple[float, float, float]
    hdg_deg: float


def as_global_position_int(msg: MavMessage) -> GlobalPositionIn | None:
    if msg.get_msgId() != MsgId.GLOBAL_POSITION_INT:
        return None
    hdg = _i(msg, "hdg")
    return GlobalPositionIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        time_boot_ms=_i(msg, "time_boot_ms"), lat_deg=_i(msg, "lat") * 1e-7, lon_deg=_i(msg, "lon") * 1e-7,
        alt_amsl_m=_i(msg, "alt") * 1e-3, relative_alt_m=_i(msg, "relative_alt") * 1e-3,
        vel_ned_m_s=(_i(msg, "vx") * 1e-2, _i(msg, "vy") * 1e-2, _i(msg, "vz") * 1e-2),
        hdg_deg=NAN if hdg == 65535 else hdg * 1e-2,
    )


@dataclass(frozen=True, slots=True)
class GimbalDeviceAttitudeIn:
    """GIMBAL_DEVICE_ATTITUDE_STATUS (285). ``q_wxyz`` frame: see :attr:`yaw_in_earth_frame`.

    Extension fields absent from a MAVLink 1-style short payload decode as 0 in pymavlink; the spec's
    "unknown" for ``delta_yaw*`` is NaN.
    """

    src_system: int
    src_component: int
    time_boot_ms: int
    flags: int
    q_wxyz: tuple[float, float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]
    failure_flags: int
    delta_yaw_rad: float
    delta_yaw_velocity_rad_s: float
    gimbal_device_id: int

    @property
    def yaw_in_earth_frame(self) -> bool:
        """The spec's frame rule: YAW_IN_VEHICLE_FRAME → heading-relative; YAW_IN_EARTH_FRAME → North;
        neither (older devices) → YAW_LOCK set means North, else heading-relative."""
        f = GimbalManagerFlags(self.flags & 0xFFFF)
        if f & GimbalManagerFlags.YAW_IN_VEHICLE_FRAME:
            return False
        if f & GimbalManagerFlags.YAW_IN_EARTH_FRAME:
            return True
        return bool(f & GimbalManagerFlags.YAW_LOCK)


def as_gimbal_device_attitude_status(msg: MavMessage) -> GimbalDeviceAttitudeIn | None:
    if msg.get_msgId() != MsgId.GIMBAL_DEVICE_ATTITUDE_STATUS:
        return None
    q = tuple(float(v) for v in getattr(msg, "q"))  # noqa: B009 - untyped pymavlink attribute
    return GimbalDeviceAttitudeIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        time_boot_ms=_i(msg, "time_boot_ms"), flags=_i(msg, "flags"),
        q_wxyz=(q[0], q[1], q[2], q[3]),
        angular_velocity_rad_s=(_f(msg, "angular_velocity_x"), _f(msg, "angular_velocity_y"),
                                _f(msg, "angular_velocity_z")),
        failure_flags=_i(msg, "failure_flags"), delta_yaw_rad=_f(msg, "delta_yaw"),
        delta_yaw_velocity_rad_s=_f(msg, "delta_yaw_velocity"), gimbal_device_id=_i(msg, "gimbal_device_id"),
    )


@dataclass(frozen=True, slots=True)
class GimbalManagerStatusIn:
    """GIMBAL_MANAGER_STATUS (281): who is in control (0/0 = nobody)."""

    src_system: int
    src_component: int
    time_boot_ms: int
    flags: int
    gimbal_device_id: int
    primary_control: tuple[int, int]
    secondary_control: tuple[int, int]


def as_gimbal_manager_status(msg: MavMessage) -> GimbalManagerStatusIn | None:
    if msg.get_msgId() != MsgId.GIMBAL_MANAGER_STATUS:
        return None
    return GimbalManagerStatusIn(
        src_system=msg.get_srcSystem(), src_component=msg.get_srcComponent(),
        time_boot_ms=_i(msg, "time_boot_ms"), flags=_i(msg, "flags"),
        gimbal_device_id=_i(msg, "gimbal_device_id"),
        primary_control=(_i(msg, "primary_control_sysid"), _i(msg, "primary_control_compid")),
        secondary_control=(_i(msg, "secondary_control_sysid"), _i(msg, "secondary_control_compid")),
    )
