"""Camera drivers as plugins: roles, bounded hand-over queues, the registry and the built-ins.

Built-ins (entry points in group ``flightsvc.drivers``): ``synthetic``, ``replay``, ``opencv``,
``dv``. Use :func:`load_driver` with the name from the config, then ``async with`` the source.
Importing this package imports no driver module and no vendor SDK.
"""

from flightsvc.drivers._queues import (
    BoundedEvents,
    BoundedQueue,
    EndOfStream,
    LatestFrame,
    SourceStalledError,
    call_in_loop,
)
from flightsvc.drivers.base import (
    DEFAULT_HFOV_DEG,
    CameraModel,
    DescribedSource,
    Driver,
    DriverError,
    DriverNotFoundError,
    DriverOptionError,
    DriverUnavailableError,
    EventSource,
    FrameSource,
    FrameTruth,
    GimbalFollower,
    Role,
    Source,
    SourceStats,
    TruthSource,
    camera_model_of,
    event_role,
    observations,
    truth_of,
)
from flightsvc.drivers.registry import (
    BUILTIN_DRIVERS,
    ENTRY_POINT_GROUP,
    driver_names,
    get_driver,
    load_driver,
)
from flightsvc.drivers.tlog import TlogRecord, encode_tlog_record, mavlink_frame_length, read_tlog

__all__ = [
    "BUILTIN_DRIVERS",
    "DEFAULT_HFOV_DEG",
    "ENTRY_POINT_GROUP",
    "BoundedEvents",
    "BoundedQueue",
    "CameraModel",
    "DescribedSource",
    "Driver",
    "DriverError",
    "DriverNotFoundError",
    "DriverOptionError",
    "DriverUnavailableError",
    "EndOfStream",
    "EventSource",
    "FrameSource",
    "FrameTruth",
    "GimbalFollower",
    "LatestFrame",
    "Role",
    "Source",
    "SourceStalledError",
    "SourceStats",
    "TlogRecord",
    "TruthSource",
    "call_in_loop",
    "camera_model_of",
    "driver_names",
    "encode_tlog_record",
    "event_role",
    "get_driver",
    "load_driver",
    "mavlink_frame_length",
    "observations",
    "read_tlog",
    "truth_of",
]
