"""The gimbal manager (on the autopilot); the simulated gimbal device it drives is in
:mod:`sim.mock_autopilot._gimbal_device` (re-exported here).

Arbitration and NaN rules per stack follow reference/MAVLINK.md §2-§3:

ArduPilot-like (``AP_Mount``):
* DO_GIMBAL_MANAGER_CONFIGURE: p1 ``-1`` unchanged, ``-2`` the *sender* takes control, ``-3`` release if
  the sender is in control, otherwise p1/p2 are the new primary ids; p1/p2 outside -3..255 → FAILED.
  Secondary control is always reported 0. Setpoints and commands are **not** filtered by control.
* GIMBAL_MANAGER_SET_PITCHYAW: RETRACT/NEUTRAL flags switch mode; all four values set → ignored
  ("do not allow both angle and rate"); pitch and yaw set → angle target; else pitch_rate and
  yaw_rate both set → rate target; else ignored. YAW_LOCK → yaw in the earth frame.
* GIMBAL_MANAGER_SET_ATTITUDE: a finite quaternion → angle target; else rates, but only when
  ``angular_velocity_x`` and ``_y`` are finite (the stored AP code tests x, y, y); NaN z → 0.
* DO_GIMBAL_MANAGER_PITCHYAW (deg, deg/s): same pairs as SET_PITCHYAW; neither pair → FAILED.
* gimbal_device_id: 0 = primary, 1 = the (only) mount instance; others ignored / FAILED.

PX4-like (``gimbal/input_mavlink.cpp``):
* CONFIGURE: ``>=0`` explicit ids, ``-1`` unchanged, ``-2`` → **PX4's own** sysid/compid, ``-3``
  release if the sender is in control; secondary not supported (reported 0).
* GIMBAL_MANAGER_SET_ATTITUDE applied only from the primary controller, otherwise ignored (counted);
  finite quaternion → angle (ROLL/PITCH/YAW_LOCK select absolute frames), NaN quaternion + angular
  velocities → rate control; NEUTRAL (and RETRACT, unsupported) → neutral.
* GIMBAL_MANAGER_SET_PITCHYAW (287) has **no inbound handler**: ignored (counted).
* DO_GIMBAL_MANAGER_PITCHYAW from a non-primary sender → DENIED; from the primary: p1/p2 deg → rad,
  p3/p4 passed straight through as rad/s (the code read does not convert, MAVLINK.md §3.2).
* gimbal_device_id: 0, 1 or the device's compid accepted; others ignored / DENIED.

Both: legacy MAV_CMD_DO_MOUNT_CONTROL (p1 pitch, p2 roll, p3 yaw in deg, body-frame yaw, p7
MAV_MOUNT_MODE; NaN angle = keep that axis, NaN mode = MAVLINK_TARGETING) and DO_MOUNT_CONFIGURE (p1
mode) from any sender. NaN everywhere else means "not set", as the spec says.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

from sim.mock_autopilot._config import Flavour, GimbalConfig
from sim.mock_autopilot._gimbal_device import GimbalMode, GimbalSim, GimbalState, wrap_pi
from sim.mock_autopilot._mav import MavMsg, MavResult, euler_from_quaternion, mav, quaternion_from_euler

__all__ = ["GimbalManager", "GimbalMode", "GimbalSim", "GimbalState", "StackRules", "rules_for"]

logger = logging.getLogger(__name__)

_RESULT = MavResult


@dataclass(frozen=True, slots=True)
class StackRules:
    """What differs between the stacks' gimbal managers (see module doc)."""

    self_id_is_sender: bool               # CONFIGURE -2: True = sender (AP), False = autopilot (PX4)
    setpoints_need_primary: bool          # SET_ATTITUDE / SET_PITCHYAW only from primary control
    commands_need_primary: bool           # DO_GIMBAL_MANAGER_PITCHYAW from others → DENIED
    accepts_set_pitchyaw: bool            # GIMBAL_MANAGER_SET_PITCHYAW (287) handled at all
    attitude_rates_need_x: bool           # SET_ATTITUDE rates need finite x and y (AP's check)
    cmd_rates_are_deg_s: bool             # DO_GIMBAL_MANAGER_PITCHYAW p3/p4 converted deg/s → rad/s
    bad_device_id_result: _RESULT         # command result for an unknown gimbal_device_id
    bad_param_result: _RESULT             # CONFIGURE ids out of range


def rules_for(flavour: Flavour) -> StackRules:
    if flavour is Flavour.ARDUPILOT:
        return StackRules(self_id_is_sender=True, setpoints_need_primary=False, commands_need_primary=False,
                          accepts_set_pitchyaw=True, attitude_rates_need_x=True, cmd_rates_are_deg_s=True,
                          bad_device_id_result=MavResult.FAILED, bad_param_result=MavResult.FAILED)
    return StackRules(self_id_is_sender=False, setpoints_need_primary=True, commands_need_primary=True,
                      accepts_set_pitchyaw=False, attitude_rates_need_x=False, cmd_rates_are_deg_s=False,
                      bad_device_id_result=MavResult.DENIED, bad_param_result=MavResult.DENIED)


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


@dataclass(slots=True)
class GimbalStats:
    applied: Counter[str] = field(default_factory=Counter)   # setpoints / commands applied, by kind
    ignored: Counter[str] = field(default_factory=Counter)   # dropped setpoints, by reason


class GimbalManager:
    """Arbitration and message handling of the autopilot's gimbal manager for one gimbal.

    ``own_ids`` are the autopilot's (sysid, compid). Returned command results are MAV_RESULT values;
    the caller builds the COMMAND_ACK.
    """

    def __init__(self, config: GimbalConfig, flavour: Flavour, own_ids: tuple[int, int]) -> None:
        self.config = config
        self.flavour = flavour
        self.rules = rules_for(flavour)
        self.own_ids = own_ids
        self.device = GimbalSim(config)
        self.primary: tuple[int, int] = (0, 0)
        self.stats = GimbalStats()
        self.control_changed = False        # set when primary control changed (status sent at once)

    # --------------------------------------------------------------------------- identities
    @property
    def device_id_in_status(self) -> int:
        """gimbal_device_id reported in GIMBAL_MANAGER_STATUS / _INFORMATION."""
        if self.flavour is Flavour.ARDUPILOT or self.config.device_component_id is None:
            return 1                        # AP: instance + 1; non-MAVLink device: 1..6
        return self.config.device_component_id

    def _device_id_ok(self, device_id: int) -> bool:
        if device_id in (0, 1):
            return True
        return self.flavour is Flavour.PX4 and device_id == self.config.device_component_id

    def _is_primary(self, sender: tuple[int, int]) -> bool:
        return sender == self.primary and sender != (0, 0)

    # --------------------------------------------------------------------------- messages
    def on_set_pitchyaw(self, msg: MavMsg, sender: tuple[int, int], now_us: int) -> None:
        if not self.rules.accepts_set_pitchyaw:
            self.stats.ignored["set_pitchyaw_unsupported"] += 1
            return
        if not self._setpoint_allowed(sender, int(msg.gimbal_device_id), "set_pitchyaw"):
            return
        flags = int(msg.flags)
        if self._mode_flags(flags, "set_pitchyaw"):
            return
        lock = bool(flags & mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
        p, y, pr, yr = float(msg.pitch), float(msg.yaw), float(msg.pitch_rate), float(msg.yaw_rate)
        if _finite(p, y, pr, yr):
            self.stats.ignored["set_pitchyaw_angle_and_rate"] += 1
        elif _finite(p, y):
            self.device.set_angle(p, y, yaw_lock=lock)
            self.stats.applied["set_pitchyaw_angle"] += 1
        elif _finite(pr, yr):
            self.device.set_rate(pr, yr, yaw_lock=lock, now_us=now_us)
            self.stats.applied["set_pitchyaw_rate"] += 1
        else:
            self.stats.ignored["set_pitchyaw_incomplete"] += 1

    def on_set_attitude(self, msg: MavMsg, sender: tuple[int, int], now_us: int) -> None:
        if not self._setpoint_allowed(sender, int(msg.gimbal_device_id), "set_attitude"):
            return
        flags = int(msg.flags)
        if self._mode_flags(flags, "set_attitude"):
            return
        lock = bool(flags & mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
        q = tuple(float(v) for v in msg.q)
        wx, wy = float(msg.angular_velocity_x), float(msg.angular_velocity_y)
        wz = float(msg.angular_velocity_z)
        if _finite(*q) and any(abs(v) > 0 for v in q):
            _roll, pitch, yaw = euler_from_quaternion((q[0], q[1], q[2], q[3]))
            self.device.set_angle(pitch, yaw, yaw_lock=lock)
            self.stats.applied["set_attitude_angle"] += 1
            return
        if self.rules.attitude_rates_need_x:
            if not _finite(wx, wy):
                self.stats.ignored["set_attitude_rates_need_x_y"] += 1
                return
            rates = (wy, wz if math.isfinite(wz) else 0.0)
        else:
            if not (math.isfinite(wy) or math.isfinite(wz)):
                self.stats.ignored["set_attitude_no_rates"] += 1
                return
            rates = (wy if math.isfinite(wy) else 0.0, wz if math.isfinite(wz) else 0.0)
        self.device.set_rate(rates[0], rates[1], yaw_lock=lock, now_us=now_us)
        self.stats.applied["set_attitude_rate"] += 1

    def _setpoint_allowed(self, sender: tuple[int, int], device_id: int, kind: str) -> bool:
        if not self._device_id_ok(device_id):
            self.stats.ignored[f"{kind}_bad_device_id"] += 1
            return False
        if self.rules.setpoints_need_primary and not self._is_primary(sender):
            self.stats.ignored[f"{kind}_not_primary"] += 1
            logger.debug("ignoring %s from %d/%d (primary is %d/%d)", kind, *sender, *self.primary)
            return False
        return True

    def _mode_flags(self, flags: int, kind: str) -> bool:
        if flags & mav.GIMBAL_MANAGER_FLAGS_RETRACT:
            # PX4 has no retract: it goes neutral instead
            self.device.set_neutral(retract=self.flavour is Flavour.ARDUPILOT)
            self.stats.applied[f"{kind}_retract"] += 1
            return True
        if flags & mav.GIMBAL_MANAGER_FLAGS_NEUTRAL:
            self.device.set_neutral()
            self.stats.applied[f"{kind}_neutral"] += 1
            return True
        return False

    # --------------------------------------------------------------------------- commands
    def cmd_configure(self, params: tuple[float, ...], sender: tuple[int, int]) -> _RESULT:
        p1, p2 = params[0], params[1]
        if not _finite(p1):
            p1 = -1.0                   # NaN = unset = leave unchanged
        if not _finite(p2):
            p2 = -1.0
        if not (-3 <= p1 <= 255 and -3 <= p2 <= 255):
            return self.rules.bad_param_result
        device_id = params[6]
        if _finite(device_id) and not self._device_id_ok(round(device_id)):
            return self.rules.bad_device_id_result
        sysid, compid = round(p1), round(p2)
        before = self.primary
        if sysid == -1:
            pass
        elif sysid == -2:
            self.primary = sender if self.rules.self_id_is_sender else self.own_ids
        elif sysid == -3:
            if self.primary == sender:
                self.primary = (0, 0)
        elif self.flavour is Flavour.PX4 and compid < 0:
            return self.rules.bad_param_result      # PX4 needs both explicit ids
        else:
            self.primary = (sysid, max(compid, 0))
        if self.primary != before:
            self.control_changed = True
            logger.info("gimbal primary control %d/%d -> %d/%d", *before, *self.primary)
        self.stats.applied["configure"] += 1
        return MavResult.ACCEPTED

    def cmd_pitchyaw(self, params: tuple[float, ...], sender: tuple[int, int], now_us: int) -> _RESULT:
        if self.rules.commands_need_primary and not self._is_primary(sender):
            self.stats.ignored["cmd_pitchyaw_not_primary"] += 1
            return MavResult.DENIED
        device_id = params[6]
        if _finite(device_id) and not self._device_id_ok(round(device_id)):
            return self.rules.bad_device_id_result
        flags = round(params[4]) if _finite(params[4]) else 0
        if self._mode_flags(flags, "cmd_pitchyaw"):
            return MavResult.ACCEPTED
        lock = bool(flags & mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
        pitch, yaw, pr, yr = params[0], params[1], params[2], params[3]
        scale = math.radians(1.0) if self.rules.cmd_rates_are_deg_s else 1.0
        if self.flavour is Flavour.ARDUPILOT:
            if _finite(pitch, yaw):
                self.device.set_angle(math.radians(pitch), math.radians(yaw), yaw_lock=lock)
            elif _finite(pr, yr):
                self.device.set_rate(pr * scale, yr * scale, yaw_lock=lock, now_us=now_us)
            else:
                return MavResult.FAILED
        elif _finite(pitch) or _finite(yaw):
            st = self.device.state()
            self.device.set_angle(math.radians(pitch) if _finite(pitch) else st.pitch_rad,
                                  math.radians(yaw) if _finite(yaw) else st.yaw_rad, yaw_lock=lock)
        elif _finite(pr) or _finite(yr):
            self.device.set_rate(pr * scale if _finite(pr) else 0.0, yr * scale if _finite(yr) else 0.0,
                                 yaw_lock=lock, now_us=now_us)
        else:
            return MavResult.DENIED
        self.stats.applied["cmd_pitchyaw"] += 1
        return MavResult.ACCEPTED

    def cmd_mount_control(self, params: tuple[float, ...]) -> _RESULT:
        mode = round(params[6]) if _finite(params[6]) else mav.MAV_MOUNT_MODE_MAVLINK_TARGETING
        if mode == mav.MAV_MOUNT_MODE_RETRACT:
            self.device.set_neutral(retract=self.flavour is Flavour.ARDUPILOT)
        elif mode == mav.MAV_MOUNT_MODE_NEUTRAL:
            self.device.set_neutral()
        elif mode == mav.MAV_MOUNT_MODE_MAVLINK_TARGETING:
            st = self.device.state()
            pitch = math.radians(params[0]) if _finite(params[0]) else st.pitch_rad
            yaw = math.radians(params[2]) if _finite(params[2]) else st.yaw_rad
            self.device.set_angle(pitch, yaw, yaw_lock=False)
        elif 0 <= mode <= mav.MAV_MOUNT_MODE_ENUM_END:
            return MavResult.UNSUPPORTED      # RC / GPS / sysid targeting: not simulated
        else:
            return MavResult.FAILED
        self.stats.applied["mount_control"] += 1
        return MavResult.ACCEPTED

    def cmd_mount_configure(self, params: tuple[float, ...]) -> _RESULT:
        mode = round(params[0]) if _finite(params[0]) else -1
        if mode == mav.MAV_MOUNT_MODE_RETRACT:
            self.device.set_neutral(retract=self.flavour is Flavour.ARDUPILOT)
        elif mode == mav.MAV_MOUNT_MODE_NEUTRAL:
            self.device.set_neutral()
        elif mode == mav.MAV_MOUNT_MODE_MAVLINK_TARGETING:
            self.device.hold()
        else:
            return MavResult.FAILED
        self.stats.applied["mount_configure"] += 1
        return MavResult.ACCEPTED

    # --------------------------------------------------------------------------- outputs
    def manager_flags(self) -> int:
        flags = mav.GIMBAL_MANAGER_FLAGS_ROLL_LOCK | mav.GIMBAL_MANAGER_FLAGS_PITCH_LOCK
        st = self.device.state()
        if st.yaw_lock:
            flags |= mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK
        if st.mode is GimbalMode.NEUTRAL:
            flags |= mav.GIMBAL_MANAGER_FLAGS_NEUTRAL
        elif st.mode is GimbalMode.RETRACT:
            flags |= mav.GIMBAL_MANAGER_FLAGS_RETRACT
        return int(flags)

    def manager_status(self, time_boot_ms: int) -> MavMsg:
        return mav.MAVLink_gimbal_manager_status_message(
            time_boot_ms, self.manager_flags(), self.device_id_in_status, self.primary[0], self.primary[1],
            0, 0)

    def _limits_rad(self) -> tuple[float, float, float, float]:
        c = self.config
        yaw_min, yaw_max = (-math.pi, math.pi) if c.continuous_yaw else (
            math.radians(c.yaw_min_deg), math.radians(c.yaw_max_deg))
        return (math.radians(c.pitch_min_deg), math.radians(c.pitch_max_deg), yaw_min, yaw_max)

    def manager_information(self, time_boot_ms: int) -> MavMsg:
        caps = (mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_NEUTRAL | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
                | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK)
        if self.flavour is Flavour.ARDUPILOT:
            caps |= mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_RETRACT
        if self.config.continuous_yaw:
            caps |= mav.GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_INFINITE_YAW
        pmin, pmax, ymin, ymax = self._limits_rad()
        return mav.MAVLink_gimbal_manager_information_message(
            time_boot_ms, caps, self.device_id_in_status, 0.0, 0.0, pmin, pmax, ymin, ymax)

    def device_information(self, time_boot_ms: int) -> MavMsg:
        caps = (mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_NEUTRAL | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS
                | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
                | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK)
        if self.config.continuous_yaw:
            caps |= mav.GIMBAL_DEVICE_CAP_FLAGS_SUPPORTS_INFINITE_YAW
        pmin, pmax, ymin, ymax = self._limits_rad()
        integrated = self.config.device_component_id is None
        return mav.MAVLink_gimbal_device_information_message(
            time_boot_ms, b"flightsvc", b"mock gimbal", b"", 0, 0, 0, caps, 0, 0.0, 0.0,
            pmin, pmax, ymin, ymax, 1 if integrated else 0)

    def device_attitude_status(self, time_boot_ms: int, vehicle_yaw: float,
                               vehicle_yaw_rate: float) -> MavMsg:
        """GIMBAL_DEVICE_ATTITUDE_STATUS as each stack's device sends it.

        ArduPilot: flags ROLL_LOCK|PITCH_LOCK|YAW_IN_VEHICLE_FRAME always (quaternion with
        vehicle-relative yaw), NaN angular velocities and delta_yaw (configurable), gimbal_device_id 1.
        PX4 / MAVLink device: vehicle frame in follow mode, YAW_LOCK|YAW_IN_EARTH_FRAME with north-relative
        yaw while the target is yaw-locked; angular velocities in the same frame; delta_yaw = the
        vehicle heading relating the two frames; gimbal_device_id 0 (its own component).
        """
        st = self.device.state()
        base = mav.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mav.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
        integrated = self.config.device_component_id is None
        earth = st.yaw_lock and self.flavour is Flavour.PX4
        if earth:
            flags = base | mav.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
            yaw, yaw_rate = wrap_pi(st.yaw_rad + vehicle_yaw), st.yaw_rate_rad_s + vehicle_yaw_rate
        else:
            flags = base | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
            yaw, yaw_rate = st.yaw_rad, st.yaw_rate_rad_s
        if st.mode is GimbalMode.NEUTRAL:
            flags |= mav.GIMBAL_DEVICE_FLAGS_NEUTRAL
        elif st.mode is GimbalMode.RETRACT:
            flags |= mav.GIMBAL_DEVICE_FLAGS_RETRACT
        q = quaternion_from_euler(st.roll_rad, st.pitch_rad, yaw)
        if self.config.report_angular_velocity:
            wx, wy, wz = 0.0, st.pitch_rate_rad_s, yaw_rate
        else:
            wx = wy = wz = math.nan
        if self.flavour is Flavour.PX4:
            delta_yaw, delta_yaw_rate = vehicle_yaw, vehicle_yaw_rate
        else:
            delta_yaw = delta_yaw_rate = math.nan
        return mav.MAVLink_gimbal_device_attitude_status_message(
            0, 0, time_boot_ms, flags, q, wx, wy, wz, 0, delta_yaw, delta_yaw_rate, 1 if integrated else 0)
