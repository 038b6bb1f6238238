"""Camera drivers as plugins: roles, bounded hand-over queues, the registry and the built-ins.

Built-ins (entry points in group ``flightsvc.drivers``): ``synthetic``, ``replay``, ``opencv``,
``dv``. Use :func:`load_driver` with the name from the config, then ``async with`` the source.
Importing this package imports no driver module and no vendor SDK.
"""

from flightsvc.drivers._common import QueuedSource, ThreadedSource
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
    AnnotatedSource,
    ArrivalTimedSource,
    CameraModel,
    CpuAccountedSource,
    DescribedSource,
    Driver,
    DriverError,
    DriverNotFoundError,
    DriverOptionError,
    DriverUnavailableError,
    EventSource,
    FrameSource,
    GimbalFollower,
    RestartableSource,
    Role,
    Source,
    SourceStats,
    camera_model_of,
    event_role,
    observations,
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
    "AnnotatedSource",
    "ArrivalTimedSource",
    "BoundedEvents",
    "BoundedQueue",
    "CameraModel",
    "CpuAccountedSource",
    "DescribedSource",
    "Driver",
    "DriverError",
    "DriverNotFoundError",
    "DriverOptionError",
    "DriverUnavailableError",
    "EndOfStream",
    "EventSource",
    "FrameSource",
    "GimbalFollower",
    "LatestFrame",
    "QueuedSource",
    "RestartableSource",
    "Role",
    "Source",
    "SourceStalledError",
    "SourceStats",
    "ThreadedSource",
    "TlogRecord",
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
]
