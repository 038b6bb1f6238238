"""Outgoing: builders of the messages we send (part of :mod:`mav_bridge.messages`).

Each returns an opaque :class:`MavMessage` to be handed to :meth:`mav_bridge.codec.Codec.encode`.
Private: import these names from :mod:`mav_bridge.messages`.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as _mav

from mav_bridge._msg_defs import (
    LANDING_TARGET_TYPE_VISION_OTHER,
    MAV_AUTOPILOT_INVALID,
    MAV_MOUNT_MODE_MAVLINK_TARGETING,
    MAV_STATE_ACTIVE,
    MAV_TYPE_CAMERA,
    MAVLINK_VERSION,
    NAN,
    MavCmd,
    MavMessage,
    MavResult,
    TrackingMode,
    TrackingStatusFlags,
    VideoStreamEncoding,
    VideoStreamStatusFlags,
    VideoStreamType,
)


def _char_array(text: str, size: int) -> list[int]:
    raw = text.encode("utf-8")[:size]
    return list(raw.ljust(size, b"\0"))


def heartbeat(*, mav_type: int = MAV_TYPE_CAMERA, autopilot: int = MAV_AUTOPILOT_INVALID,
              system_status: int = MAV_STATE_ACTIVE) -> MavMessage:
    msg: MavMessage = _mav.MAVLink_heartbeat_message(
        mav_type, autopilot, 0, 0, system_status, MAVLINK_VERSION)
    return msg


def command_ack(*, command: int, result: MavResult, target_system: int, target_component: int,
                progress: int = 0, result_param2: int = 0) -> MavMessage:
    msg: MavMessage = _mav.MAVLink_command_ack_message(
        command, int(result), progress, result_param2, target_system, target_component,
    )
    return msg


def command_long(*, target_system: int, target_component: int, command: int,
                 params: tuple[float, ...] = (), confirmation: int = 0) -> MavMessage:
    """COMMAND_LONG; missing trailing params are 0 (pass ``math.nan`` explicitly to mimic MAVSDK)."""
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG has 7 params, got {len(params)}")
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    msg: MavMessage = _mav.MAVLink_command_long_message(
        target_system, target_component, command, confirmation, *p,
    )
    return msg


def command_int(*, target_system: int, target_component: int, command: int,
                params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                x: int = 0, y: int = 0, z: float = 0.0, frame: int = 0) -> MavMessage:
    msg: MavMessage = _mav.MAVLink_command_int_message(
        target_system, target_component, frame, command, 0, 0, *params, x, y, z,
    )
    return msg


def camera_information(*, time_boot_ms: int, vendor_name: str, model_name: str, firmware_version: int,
                       focal_length_mm: float, sensor_size_h_mm: float, sensor_size_v_mm: float,
                       resolution_h_px: int, resolution_v_px: int, flags: int,
                       gimbal_device_id: int, cam_definition_uri: str = "") -> MavMessage:
    msg: MavMessage = _mav.MAVLink_camera_information_message(
        time_boot_ms & 0xFFFFFFFF, _char_array(vendor_name, 32), _char_array(model_name, 32),
        firmware_version, focal_length_mm, sensor_size_h_mm, sensor_size_v_mm,
        resolution_h_px, resolution_v_px, 0, flags, 0, cam_definition_uri.encode("utf-8")[:140],
        gimbal_device_id, 0,
    )
    return msg


def video_stream_information(*, stream_id: int, count: int, stream_type: VideoStreamType,
                             flags: VideoStreamStatusFlags, framerate_hz: float, resolution_h_px: int,
                             resolution_v_px: int, bitrate_bps: int, rotation_deg: int, hfov_deg: int,
                             name: str, uri: str, encoding: VideoStreamEncoding) -> MavMessage:
    """VIDEO_STREAM_INFORMATION (269): one stream of ``count`` (ids from 1); ``name`` and ``uri``
    are cut to their fields (32 and 160 bytes, NUL-padded); ``camera_device_id`` 0 (a MAVLink camera)."""
    msg: MavMessage = _mav.MAVLink_video_stream_information_message(
        stream_id, count, int(stream_type), int(flags), framerate_hz, resolution_h_px, resolution_v_px,
        bitrate_bps, rotation_deg, hfov_deg, name.encode("utf-8")[:32], uri.encode("utf-8")[:160],
        int(encoding), 0,
    )
    return msg


def video_stream_status(*, stream_id: int, flags: VideoStreamStatusFlags, framerate_hz: float,
                        resolution_h_px: int, resolution_v_px: int, bitrate_bps: int, rotation_deg: int,
                        hfov_deg: int) -> MavMessage:
    """VIDEO_STREAM_STATUS (270) of one stream (``camera_device_id`` 0)."""
    msg: MavMessage = _mav.MAVLink_video_stream_status_message(
        stream_id, int(flags), framerate_hz, resolution_h_px, resolution_v_px, bitrate_bps,
        rotation_deg, hfov_deg, 0,
    )
    return msg


def tracking_image_status(*, status: TrackingStatusFlags, mode: TrackingMode, target_data: int,
                          point: tuple[float, float] | None = None, radius: float = NAN,
                          rect: tuple[float, float, float, float] | None = None) -> MavMessage:
    """CAMERA_TRACKING_IMAGE_STATUS; ``rect`` is (top-left x, y, bottom-right x, y), all normalised.

    Fields that do not apply are NaN (the message's ``invalid="NaN"``); ``camera_device_id`` is 0
    because we are a MAVLink camera with our own component id.
    """
    px, py = point if point is not None else (NAN, NAN)
    tx, ty, bx, by = rect if rect is not None else (NAN, NAN, NAN, NAN)
    msg: MavMessage = _mav.MAVLink_camera_tracking_image_status_message(
        int(status), int(mode), target_data, px, py, radius, tx, ty, bx, by, 0,
    )
    return msg


def tracking_geo_status(*, status: TrackingStatusFlags, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                        h_acc_m: float = NAN, v_acc_m: float = NAN, vel_ned_m_s: tuple[float, float, float]
                        = (NAN, NAN, NAN), vel_acc_m_s: float = NAN, dist_m: float = NAN,
                        hdg_rad: float = NAN, hdg_acc_rad: float = NAN) -> MavMessage:
    """CAMERA_TRACKING_GEO_STATUS (lat/lon sent as degE7)."""
    msg: MavMessage = _mav.MAVLink_camera_tracking_geo_status_message(
        int(status), round(lat_deg * 1e7), round(lon_deg * 1e7), alt_amsl_m, h_acc_m, v_acc_m,
        vel_ned_m_s[0], vel_ned_m_s[1], vel_ned_m_s[2], vel_acc_m_s, dist_m, hdg_rad, hdg_acc_rad, 0,
    )
    return msg


def do_gimbal_manager_configure(*, target_system: int, target_component: int, primary_sysid: int,
                                primary_compid: int, secondary_sysid: int = -1, secondary_compid: int = -1,
                                gimbal_device_id: int = 0, confirmation: int = 0) -> MavMessage:
    """COMMAND_LONG MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE (1001).

    Each id: ``>= 0`` explicit (0 = nobody), ``-1`` leave unchanged, ``-2`` "set itself" (PX4: the
    *autopilot* itself, not the sender — so send explicit ids), ``-3`` remove control if currently in
    control. p5/p6 reserved (0), p7 gimbal device id (0 = primary/all).
    """
    return command_long(
        target_system=target_system, target_component=target_component,
        command=MavCmd.DO_GIMBAL_MANAGER_CONFIGURE, confirmation=confirmation,
        params=(float(primary_sysid), float(primary_compid), float(secondary_sysid), float(secondary_compid),
                0.0, 0.0, float(gimbal_device_id)),
    )


def gimbal_manager_set_pitchyaw(*, target_system: int, target_component: int, flags: int,
                                gimbal_device_id: int, pitch_rad: float = NAN, yaw_rad: float = NAN,
                                pitch_rate_rad_s: float = NAN, yaw_rate_rad_s: float = NAN) -> MavMessage:
    """GIMBAL_MANAGER_SET_PITCHYAW (287): pitch positive up, yaw positive right; NaN = ignore."""
    msg: MavMessage = _mav.MAVLink_gimbal_manager_set_pitchyaw_message(
        target_system, target_component, int(flags), gimbal_device_id,
        pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_rate_rad_s,
    )
    return msg


def gimbal_manager_set_attitude(*, target_system: int, target_component: int, flags: int,
                                gimbal_device_id: int,
                                q_wxyz: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN),
                                angular_velocity_rad_s: tuple[float, float, float] = (NAN, NAN, NAN),
                                ) -> MavMessage:
    """GIMBAL_MANAGER_SET_ATTITUDE (282): angular velocity x roll right, y pitch up, z yaw right."""
    wx, wy, wz = angular_velocity_rad_s
    msg: MavMessage = _mav.MAVLink_gimbal_manager_set_attitude_message(
        target_system, target_component, int(flags), gimbal_device_id,
        [float(v) for v in q_wxyz], wx, wy, wz,
    )
    return msg


def do_mount_control(*, target_system: int, target_component: int, pitch_deg: float, roll_deg: float,
                     yaw_deg: float, mount_mode: int = MAV_MOUNT_MODE_MAVLINK_TARGETING,
                     confirmation: int = 0) -> MavMessage:
    """Legacy COMMAND_LONG MAV_CMD_DO_MOUNT_CONTROL (205): p1 pitch, p2 roll, p3 yaw (deg; angles in
    MAVLINK_TARGETING mode), p4..p6 ROI alt/lat/lon (unused, 0), p7 MAV_MOUNT_MODE."""
    return command_long(
        target_system=target_system, target_component=target_component, command=MavCmd.DO_MOUNT_CONTROL,
        confirmation=confirmation,
        params=(pitch_deg, roll_deg, yaw_deg, 0.0, 0.0, 0.0, float(mount_mode)),
    )


def follow_target(*, timestamp_ms: int, est_capabilities: int, lat_deg: float, lon_deg: float,
                  alt_amsl_m: float, vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  acc_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  attitude_q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                  rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  position_cov: tuple[float, float, float] = (NAN, NAN, NAN),
                  custom_state: int = 0) -> MavMessage:
    """FOLLOW_TARGET (144): lat/lon sent as degE7, ``alt`` AMSL (m), vel/acc NED.

    Defaults are the message's own "unknown" values: vel and acc ``(0, 0, 0)``, ``attitude_q``
    ``(1, 0, 0, 0)``, rates ``(0, 0, 0)``; ``position_cov`` is "eph epv" (NaN = unknown). Which of
    them the receiver may use is said by ``est_capabilities`` (:class:`FollowTargetCaps`).
    ``timestamp_ms`` is time since boot on the sender's clock (clamped to >= 0).
    """
    msg: MavMessage = _mav.MAVLink_follow_target_message(
        max(0, int(timestamp_ms)), int(est_capabilities), round(lat_deg * 1e7), round(lon_deg * 1e7),
        float(alt_amsl_m), [float(v) for v in vel_ned_m_s], [float(v) for v in acc_ned_m_s2],
        [float(v) for v in attitude_q_wxyz], [float(v) for v in rates_rad_s],
        [float(v) for v in position_cov], int(custom_state),
    )
    return msg


def landing_target(*, time_usec: int, target_num: int, frame: int, angle_x: float, angle_y: float,
                   distance_m: float, size_x: float, size_y: float, x_m: float = 0.0, y_m: float = 0.0,
                   z_m: float = 0.0, q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                   target_type: int = LANDING_TARGET_TYPE_VISION_OTHER,
                   position_valid: bool = False) -> MavMessage:
    """LANDING_TARGET (149), fields written as given.

    ``angle_x``/``angle_y``/``size_x``/``size_y`` are radians per the spec; PX4 copies them unchanged
    into ``irlock_report.pos_x/pos_y/size_x/size_y``, which it uses as tan(angle) — the caller picks
    the encoding (:mod:`mav_bridge.targets`). ``x``/``y``/``z``/``q``/``type`` are meaningful only with
    ``position_valid``. ``time_usec`` is clamped to >= 0.
    """
    msg: MavMessage = _mav.MAVLink_landing_target_message(
        max(0, int(time_usec)), int(target_num), int(frame), float(angle_x), float(angle_y),
        float(distance_m), float(size_x), float(size_y), float(x_m), float(y_m), float(z_m),
        [float(v) for v in q_wxyz], int(target_type), 1 if position_valid else 0,
    )
    return msg
