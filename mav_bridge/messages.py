"""Typed wrappers over the generated pymavlink dialect: constants, message builders, field readers.

This module (with the private modules behind it, see below) is the only code that touches the
generated dialect's message classes. We use ``pymavlink.dialects.v20.common`` (imported directly,
never ``pymavlink.mavutil``, which writes ``MAVLINK_DIALECT`` into ``os.environ`` on import):

* everything the camera, tracking and gimbal-v2 protocols need is in ``common`` (MAV_CMD 2004/2005/2010,
  CAMERA_TRACKING_IMAGE/GEO_STATUS with ``camera_device_id``, GIMBAL_MANAGER_*), identical to upstream;
* PX4, QGC and MAVSDK speak ``common``; ArduPilot's extra messages (AHRS2, MOUNT_*) are not needed — the
  legacy MOUNT_CONTROL *message* is compiled out of ArduPilot 4.6+, the MAV_CMD_DO_MOUNT_CONTROL command is
  in ``common`` anyway;
* ids we do not know decode as "unknown" and are counted and skipped by the codec.

pymavlink ships no type information, so everything crossing this module's boundary is converted to
plain ints/floats/tuples or our own frozen dataclasses. Outgoing messages are returned as opaque
:class:`MavMessage` objects to be handed to :meth:`mav_bridge.codec.Codec.encode`.

The code lives in three private modules, re-exported here (import from :mod:`mav_bridge.messages`):
``_msg_defs`` (constants, enums, :class:`MavMessage`), ``_msg_inbound`` (typed views of incoming
messages, ``as_*``) and ``_msg_outbound`` (builders of outgoing messages). The ``X as X`` imports
re-export names that were always importable from here but are not part of ``__all__``.
"""

from __future__ import annotations

from mav_bridge._msg_defs import (
    LANDING_TARGET_TYPE_VISION_OTHER,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_FRAME_BODY_FRD,
    MAV_MOUNT_MODE_MAVLINK_TARGETING,
    MAV_TYPE_CAMERA,
    CameraCapFlags,
    FollowTargetCaps,
    GimbalManagerFlags,
    MavCmd,
    MavMessage,
    MavResult,
    MsgId,
    TrackingMode,
    TrackingStatusFlags,
    VideoStreamEncoding,
    VideoStreamStatusFlags,
    VideoStreamType,
    dialect_name,
)
from mav_bridge._msg_defs import MAV_STATE_ACTIVE as MAV_STATE_ACTIVE  # noqa: PLC0414
from mav_bridge._msg_defs import MAV_TYPE_GCS as MAV_TYPE_GCS  # noqa: PLC0414
from mav_bridge._msg_defs import MAVLINK_VERSION as MAVLINK_VERSION  # noqa: PLC0414
from mav_bridge._msg_defs import NAN as NAN  # noqa: PLC0414
from mav_bridge._msg_defs import NON_VEHICLE_TYPES as NON_VEHICLE_TYPES  # noqa: PLC0414
from mav_bridge._msg_defs import TARGET_DATA_IN_STATUS as TARGET_DATA_IN_STATUS  # noqa: PLC0414
from mav_bridge._msg_defs import new_mavlink as new_mavlink  # noqa: PLC0414
from mav_bridge._msg_inbound import (
    AttitudeIn,
    CommandAckIn,
    CommandIn,
    GimbalDeviceAttitudeIn,
    GimbalManagerStatusIn,
    GlobalPositionIn,
    HeartbeatIn,
    as_attitude,
    as_command,
    as_command_ack,
    as_gimbal_device_attitude_status,
    as_gimbal_manager_status,
    as_global_position_int,
    as_heartbeat,
)
from mav_bridge._msg_outbound import (
    camera_information,
    command_ack,
    command_int,
    command_long,
    do_gimbal_manager_configure,
    do_mount_control,
    follow_target,
    gimbal_manager_set_attitude,
    gimbal_manager_set_pitchyaw,
    heartbeat,
    landing_target,
    tracking_geo_status,
    tracking_image_status,
    video_stream_information,
    video_stream_status,
)

__all__ = [
    "LANDING_TARGET_TYPE_VISION_OTHER",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_INVALID",
    "MAV_AUTOPILOT_PX4",
    "MAV_FRAME_BODY_FRD",
    "MAV_MOUNT_MODE_MAVLINK_TARGETING",
    "MAV_TYPE_CAMERA",
    "AttitudeIn",
    "CameraCapFlags",
    "CommandAckIn",
    "CommandIn",
    "FollowTargetCaps",
    "GimbalDeviceAttitudeIn",
    "GimbalManagerFlags",
    "GimbalManagerStatusIn",
    "GlobalPositionIn",
    "HeartbeatIn",
    "MavCmd",
    "MavMessage",
    "MavResult",
    "MsgId",
    "TrackingMode",
    "TrackingStatusFlags",
    "VideoStreamEncoding",
    "VideoStreamStatusFlags",
    "VideoStreamType",
    "as_attitude",
    "as_command",
    "as_command_ack",
    "as_gimbal_device_attitude_status",
    "as_gimbal_manager_status",
    "as_global_position_int",
    "as_heartbeat",
    "camera_information",
    "command_ack",
    "command_int",
    "command_long",
    "dialect_name",
    "do_gimbal_manager_configure",
    "do_mount_control",
    "follow_target",
    "gimbal_manager_set_attitude",
    "gimbal_manager_set_pitchyaw",
    "heartbeat",
    "landing_target",
    "tracking_geo_status",
    "tracking_image_status",
    "video_stream_information",
    "video_stream_status",
]
