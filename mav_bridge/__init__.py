"""MAVLink side of flightsvc: a sans-IO codec, the camera component state machine, link URLs and a thin
asyncio transport that only moves bytes.

Nothing here imports :mod:`perception`; the application converts track results into
:class:`TrackStatusInput` and operator requests back into tracker calls.
"""

from mav_bridge.camera import (
    CameraComponent,
    CameraConfig,
    CameraStats,
    GeoStatusInput,
    OperatorRequest,
    StopTrackingRequest,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
)
from mav_bridge.codec import Codec, CodecStats, SigningConfig, signing_timestamp
from mav_bridge.geo import (
    GeoConfig,
    GeoFix,
    GeoStateCache,
    GeoTracker,
    GimbalState,
    VehicleState,
    geolocate,
)
from mav_bridge.gimbal import (
    ControlState,
    GimbalConfig,
    GimbalController,
    GimbalFlavour,
    GimbalStats,
    PidGains,
    RateCommand,
    flavour_from_autopilot,
)
from mav_bridge.link import LinkConfig, LinkKind, SerialConfig, SocketConfig, parse_link_url
from mav_bridge.messages import MavMessage, MavResult, TrackingMode
from mav_bridge.targets import (
    LandingAngles,
    LandingFlavour,
    TargetOutputs,
    TargetOutputsConfig,
    TargetStats,
    landing_angles_from_frd,
    landing_angles_from_pixel,
    landing_flavour_from_autopilot,
)
from mav_bridge.transport import MavlinkTransport, open_transport
from mav_bridge.video import Fit, Placement, VideoStream, VideoStreamEncoding, VideoStreamType, fit_placement

__all__ = [
    "CameraComponent",
    "CameraConfig",
    "CameraStats",
    "Codec",
    "CodecStats",
    "ControlState",
    "Fit",
    "GeoConfig",
    "GeoFix",
    "GeoStateCache",
    "GeoStatusInput",
    "GeoTracker",
    "GimbalConfig",
    "GimbalController",
    "GimbalFlavour",
    "GimbalState",
    "GimbalStats",
    "LandingAngles",
    "LandingFlavour",
    "LinkConfig",
    "LinkKind",
    "MavMessage",
    "MavResult",
    "MavlinkTransport",
    "OperatorRequest",
    "PidGains",
    "Placement",
    "RateCommand",
    "SerialConfig",
    "SigningConfig",
    "SocketConfig",
    "StopTrackingRequest",
    "TargetOutputs",
    "TargetOutputsConfig",
    "TargetStats",
    "TrackPointRequest",
    "TrackRectangleRequest",
    "TrackState",
    "TrackStatusInput",
    "TrackingMode",
    "VehicleState",
    "VideoStream",
    "VideoStreamEncoding",
    "VideoStreamType",
    "fit_placement",
    "flavour_from_autopilot",
    "geolocate",
    "landing_angles_from_frd",
    "landing_angles_from_pixel",
    "landing_flavour_from_autopilot",
    "open_transport",
    "parse_link_url",
    "signing_timestamp",
]
