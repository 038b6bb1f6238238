"""MAVLink constants, enums and the :class:`MavMessage` protocol (the base of :mod:`mav_bridge.messages`).

Private: import these names from :mod:`mav_bridge.messages`.
"""

from __future__ import annotations

import enum
import math
from typing import Any, Final, Protocol

from pymavlink.dialects.v20 import common as _mav

NAN: Final = math.nan

MAV_TYPE_CAMERA: Final = 30
MAV_TYPE_GCS: Final = 6
MAV_AUTOPILOT_INVALID: Final = 8
MAV_AUTOPILOT_ARDUPILOTMEGA: Final = 3
MAV_AUTOPILOT_PX4: Final = 12
MAV_MOUNT_MODE_MAVLINK_TARGETING: Final = 2
MAV_STATE_ACTIVE: Final = 4
MAVLINK_VERSION: Final = 3

#: HEARTBEAT.type values that are never "the vehicle" (same idea as mavutil.probably_vehicle_heartbeat).
NON_VEHICLE_TYPES: Final = frozenset({
    6,   # GCS
    18,  # ONBOARD_CONTROLLER
    26,  # GIMBAL
    27,  # ADSB
    30,  # CAMERA
    34,  # ODID
})


class MavMessage(Protocol):
    """The part of a pymavlink message object we rely on (pymavlink itself is untyped)."""

    def get_type(self) -> str: ...
    def get_msgId(self) -> int: ...  # noqa: N802 - pymavlink's spelling
    def get_msgbuf(self) -> bytearray: ...  # the frame's bytes once packed or parsed
    def get_srcSystem(self) -> int: ...  # noqa: N802
    def get_srcComponent(self) -> int: ...  # noqa: N802
    def get_signed(self) -> bool: ...


class MsgId(enum.IntEnum):
    HEARTBEAT = 0
    COMMAND_INT = 75
    COMMAND_LONG = 76
    COMMAND_ACK = 77
    ATTITUDE = 30
    GLOBAL_POSITION_INT = 33
    FOLLOW_TARGET = 144
    LANDING_TARGET = 149
    CAMERA_INFORMATION = 259
    VIDEO_STREAM_INFORMATION = 269
    VIDEO_STREAM_STATUS = 270
    CAMERA_TRACKING_IMAGE_STATUS = 275
    CAMERA_TRACKING_GEO_STATUS = 276
    GIMBAL_MANAGER_STATUS = 281
    GIMBAL_MANAGER_SET_ATTITUDE = 282
    GIMBAL_DEVICE_ATTITUDE_STATUS = 285
    GIMBAL_MANAGER_SET_PITCHYAW = 287


class MavCmd(enum.IntEnum):
    DO_MOUNT_CONTROL = 205  # legacy (gimbal v1): p1 pitch, p2 roll, p3 yaw (deg), p7 MAV_MOUNT_MODE
    DO_GIMBAL_MANAGER_CONFIGURE = 1001
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_CAMERA_INFORMATION = 521  # superseded by REQUEST_MESSAGE(259); cameras must handle both
    CAMERA_TRACK_POINT = 2004
    CAMERA_TRACK_RECTANGLE = 2005
    CAMERA_STOP_TRACKING = 2010
    REQUEST_VIDEO_STREAM_INFORMATION = 2504  # superseded by REQUEST_MESSAGE(269); QGC still sends it
    REQUEST_VIDEO_STREAM_STATUS = 2505       # superseded by REQUEST_MESSAGE(270)


class MavResult(enum.IntEnum):
    """MAV_RESULT as in pymavlink 2.4.50 (no CANCELLED/NOT_IN_CONTROL there)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class CameraCapFlags(enum.IntFlag):
    HAS_VIDEO_STREAM = 256
    HAS_TRACKING_POINT = 512
    HAS_TRACKING_RECTANGLE = 1024
    HAS_TRACKING_GEO_STATUS = 2048


class TrackingStatusFlags(enum.IntFlag):
    """CAMERA_TRACKING_STATUS_FLAGS (a bitmask; IDLE is "no flags")."""

    IDLE = 0
    ACTIVE = 1
    ERROR = 2
    COASTING = 8


class VideoStreamType(enum.IntEnum):
    """VIDEO_STREAM_TYPE: how a ground station reaches a stream (VIDEO_STREAM_INFORMATION.type)."""

    RTSP = 0        # uri: the RTSP URL the ground station connects to
    RTPUDP = 1      # uri: the UDP port the ground station listens on (the camera sends to it)
    TCP_MPEG = 2    # uri: the TCP URL to connect to
    MPEG_TS = 3     # uri: the UDP port the ground station listens on


class VideoStreamEncoding(enum.IntEnum):
    """VIDEO_STREAM_ENCODING (VIDEO_STREAM_INFORMATION.encoding, an extension field)."""

    UNKNOWN = 0
    H264 = 1
    H265 = 2


class VideoStreamStatusFlags(enum.IntFlag):
    """VIDEO_STREAM_STATUS_FLAGS (a bitmask; 0: the stream is not running)."""

    NONE = 0
    RUNNING = 1
    THERMAL = 2


class TrackingMode(enum.IntEnum):
    NONE = 0
    POINT = 1
    RECTANGLE = 2


class GimbalManagerFlags(enum.IntFlag):
    """GIMBAL_MANAGER_FLAGS; the low 16 bits equal GIMBAL_DEVICE_FLAGS (also used for device status)."""

    NONE = 0
    RETRACT = 1
    NEUTRAL = 2
    ROLL_LOCK = 4
    PITCH_LOCK = 8
    YAW_LOCK = 16               # yaw (and z angular velocity) relative to North, else to the heading
    YAW_IN_VEHICLE_FRAME = 32   # device status: yaw relative to the vehicle heading (overrides YAW_LOCK)
    YAW_IN_EARTH_FRAME = 64     # device status: yaw relative to North (overrides YAW_LOCK)
    ACCEPTS_YAW_IN_EARTH_FRAME = 128
    RC_EXCLUSIVE = 256
    RC_MIXED = 512


class FollowTargetCaps(enum.IntFlag):
    """FOLLOW_TARGET.est_capabilities: "bit positions ... POS = 0, VEL = 1, ACCEL = 2, ATT + RATES = 3"."""

    NONE = 0
    POS = 1
    VEL = 2
    ACCEL = 4
    ATT_RATES = 8


#: MAV_FRAME_BODY_FRD: body-fixed, x forward, y right, z down (ArduPilot's LANDING_TARGET frame).
MAV_FRAME_BODY_FRD: Final = 12
#: LANDING_TARGET_TYPE_VISION_OTHER: a target found by a camera, not a fiducial or a beacon.
LANDING_TARGET_TYPE_VISION_OTHER: Final = 3


#: CAMERA_TRACKING_TARGET_DATA_IN_STATUS; there is no ``..._NONE`` in 2.4.50, "none" is literal 0.
TARGET_DATA_IN_STATUS: Final = 4


def dialect_name() -> str:
    """The generated dialect in use (for logs and diagnostics)."""
    return "v20.common"


def new_mavlink(system_id: int, component_id: int) -> Any:
    """A generated ``MAVLink`` protocol object with no file attached (we move bytes ourselves)."""
    return _mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
