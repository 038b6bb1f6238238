"""The camera component's configuration (:class:`CameraConfig`, every default in one place, checked on
construction; the capability flags and the tracking placement it implies) and its running counters
(:class:`CameraStats`).

Private: import these names from :mod:`mav_bridge.camera` (or :mod:`mav_bridge`).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from mav_bridge.messages import CameraCapFlags
from mav_bridge.video import Placement, VideoStream


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Everything configurable about the camera component, with all defaults in one place."""

    component_id: int = 100                 # MAV_COMP_ID_CAMERA .. CAMERA6 (100..105)
    system_id: int | None = None            # None: learn from the autopilot's heartbeat
    vendor_name: str = "flightsvc"
    model_name: str = "event-frame tracker"
    firmware_version: int = 0
    resolution_h_px: int = 640
    resolution_v_px: int = 480
    focal_length_mm: float = math.nan
    sensor_size_h_mm: float = math.nan
    sensor_size_v_mm: float = math.nan
    gimbal_device_id: int = 0               # compid of our gimbal device, 1..6 non-MAVLink, 0 none
    advertise_geo_status: bool = True       # HAS_TRACKING_GEO_STATUS; 276 is only sent once update_geo() fed
    heartbeat_interval_us: int = 1_000_000
    default_stream_interval_us: int = 500_000   # SET_MESSAGE_INTERVAL p2 = 0 (QGC itself asks 500 ms)
    min_stream_interval_us: int = 10_000        # fastest accepted stream: 100 Hz
    max_stream_interval_us: int = 60_000_000    # slowest accepted stream: one a minute
    stream_on_track: bool = False           # start 275 at the default rate on TRACK_* if nobody asked
    duplicate_window_us: int = 3_000_000
    allowed_system_ids: frozenset[int] | None = None  # None: accept commands from any sysid
    min_target_px: float = 2.0
    """TRACK_RECTANGLE / TRACK_POINT whose target, inside the image, is narrower or lower than this
    are DENIED (a tracker cannot start on them)."""
    default_point_radius: float = 0.05
    """TRACK_POINT without a radius (NaN): a target this fraction of the image width across each way."""
    refusal_log_burst: int = 5
    refusal_log_interval_us: int = 10_000_000
    """Refused commands are logged one line each for the first ``refusal_log_burst`` in an interval,
    then once per interval as a count (a flood of hostile commands must not flood the log)."""
    video_streams: tuple[VideoStream, ...] = ()
    """Video streams to advertise (ids 1, 2, ... in this order; empty: no HAS_VIDEO_STREAM). The
    first one's ``placement`` is the frame TRACK_* commands and tracking statuses refer to."""
    stream_burst: float = 2.0
    """Streams are rate-limited by a token bucket (one token per interval, this many at most). A
    fresh tracker result (update_track / update_geo) goes out on its 275/276 stream at the next
    poll instead of waiting for the stream's next slot: while results come at about the stream's
    rate, up to half an interval ahead of the bucket (their jitter); repeats of an unchanged result
    fill in on the schedule when a whole token is there. The long-run rate is the requested one."""

    def __post_init__(self) -> None:
        if not 100 <= self.component_id <= 105:
            raise ValueError(f"camera component id must be 100..105, got {self.component_id}")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system id must be 1..255 or None, got {self.system_id}")
        if self.resolution_h_px <= 0 or self.resolution_v_px <= 0:
            raise ValueError(
                f"resolution must be positive, got {self.resolution_h_px}x{self.resolution_v_px}")
        if not 0 <= self.gimbal_device_id <= 255:
            raise ValueError(f"gimbal_device_id must be 0..255, got {self.gimbal_device_id}")
        if self.heartbeat_interval_us <= 0 or self.duplicate_window_us < 0:
            raise ValueError("heartbeat interval must be > 0 and duplicate window >= 0")
        if not 0 < self.min_stream_interval_us <= self.max_stream_interval_us:
            raise ValueError("need 0 < min_stream_interval_us <= max_stream_interval_us")
        if not self.min_stream_interval_us <= self.default_stream_interval_us <= self.max_stream_interval_us:
            raise ValueError("default_stream_interval_us must lie within [min, max]")
        if not (self.min_target_px > 0 and 0 < self.default_point_radius <= 1 and self.refusal_log_burst >= 0
                and self.refusal_log_interval_us > 0):
            raise ValueError("min_target_px, default_point_radius, refusal_log_* out of range")
        if not 1.0 <= self.stream_burst <= 10.0:
            raise ValueError(f"stream_burst must be in [1, 10], got {self.stream_burst}")
        if len(self.video_streams) > 255:
            raise ValueError(f"at most 255 video streams, got {len(self.video_streams)}")
        for s in self.video_streams:
            p = s.placement
            if p is not None and (p.image_w, p.image_h) != (self.resolution_h_px, self.resolution_v_px):
                raise ValueError(f"stream {s.name!r} places a {p.image_w}x{p.image_h} image, the camera's "
                                 f"is {self.resolution_h_px}x{self.resolution_v_px}")

    @property
    def tracking_placement(self) -> Placement | None:
        """Where the tracker's image lies in the picture TRACK_* coordinates refer to (the first
        stream's; ``None``: they are the tracker's image itself)."""
        p = self.video_streams[0].placement if self.video_streams else None
        return None if p is None or p.is_identity else p

    @property
    def cap_flags(self) -> int:
        flags = CameraCapFlags.HAS_TRACKING_POINT | CameraCapFlags.HAS_TRACKING_RECTANGLE
        if self.advertise_geo_status:
            flags |= CameraCapFlags.HAS_TRACKING_GEO_STATUS
        if self.video_streams:
            flags |= CameraCapFlags.HAS_VIDEO_STREAM
        return int(flags)


@dataclass(slots=True)
class CameraStats:
    """Running counters of the component (for health reporting and tests)."""

    acks: collections.Counter[str] = field(default_factory=collections.Counter)  # by MAV_RESULT name
    commands: collections.Counter[int] = field(default_factory=collections.Counter)  # ours, by MAV_CMD id
    denied_bad_input: int = 0           # DENIED because of parameter values
    duplicates: int = 0                 # retransmissions answered without re-executing
    ignored_other_target: int = 0       # addressed to another system/component
    ignored_broadcast: int = 0          # broadcast command we do not implement
    ignored_no_sysid: int = 0           # arrived before our system id was known
    ignored_own_echo: int = 0           # our own messages looped back
    ignored_not_allowed: int = 0        # sender not in allowed_system_ids
    autopilot_conflicts: int = 0        # vehicle heartbeats from a second sysid
    sent: collections.Counter[str] = field(default_factory=collections.Counter)  # by message name
