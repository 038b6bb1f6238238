"""The camera component's data types: what the application feeds in and the operator requests it gets back.

Private: import these names from :mod:`mav_bridge.camera` (or :mod:`mav_bridge`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mav_bridge.messages import TrackingMode

# ------------------------------------------------------------------------------------------------
# inputs from the application


class TrackState(enum.Enum):
    """Tracker state as the camera component reports it (the application maps its own states).

    ``LOST``: a track command is still in effect (it holds until STOP_TRACKING) but the target is
    not in view and the tracker searches for it; reported as ``tracking_status`` IDLE ("camera is
    not tracking") with no target data, which a ground station shows as no box (QGroundControl
    clears its rectangle on IDLE). ``ERROR`` is for a tracker that failed, not for a target that
    left the view."""

    IDLE = "idle"
    ACTIVE = "active"
    COASTING = "coasting"  # predicted through occlusion → CAMERA_TRACKING_STATUS_FLAGS_COASTING
    LOST = "lost"          # engaged, no target: IDLE flags, mode NONE, no target data
    ERROR = "error"


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class TrackStatusInput:
    """The latest tracker output, in normalised image coordinates (0..1, origin top-left).

    ``box_norm`` is ``(x, y, w, h)`` with ``x, y`` the top-left corner — the same tuple as
    ``perception.types.BoxNorm.as_tuple()``. ``point_norm`` is ``(x, y)``; ``radius_norm`` is a
    fraction of the image width. ACTIVE/COASTING need a box or a point; POINT mode without a point
    reports the box centre. Values outside 0..1 are clipped when the status message is built.
    """

    t_us: int
    state: TrackState
    box_norm: tuple[float, float, float, float] | None = None
    point_norm: tuple[float, float] | None = None
    radius_norm: float | None = None
    mode: TrackingMode = TrackingMode.RECTANGLE

    def __post_init__(self) -> None:
        if self.box_norm is not None:
            if len(self.box_norm) != 4 or not _finite(*self.box_norm):
                raise ValueError(f"box_norm must be 4 finite numbers (x, y, w, h), got {self.box_norm}")
            if self.box_norm[2] < 0 or self.box_norm[3] < 0:
                raise ValueError(f"box_norm needs w, h >= 0, got {self.box_norm}")
        if self.point_norm is not None and (len(self.point_norm) != 2 or not _finite(*self.point_norm)):
            raise ValueError(f"point_norm must be 2 finite numbers (x, y), got {self.point_norm}")
        if self.radius_norm is not None and not (_finite(self.radius_norm) and self.radius_norm >= 0):
            raise ValueError(f"radius_norm must be finite and >= 0, got {self.radius_norm}")
        if self.state in (TrackState.ACTIVE, TrackState.COASTING):
            if self.mode is TrackingMode.NONE:
                raise ValueError(f"{self.state.name} track status needs mode POINT or RECTANGLE")
            if self.box_norm is None and self.point_norm is None:
                raise ValueError(f"{self.state.name} track status needs box_norm or point_norm")
            if self.mode is TrackingMode.RECTANGLE and self.box_norm is None:
                raise ValueError("RECTANGLE mode needs box_norm")


@dataclass(frozen=True, slots=True)
class GeoStatusInput:
    """Target position estimate for CAMERA_TRACKING_GEO_STATUS (WGS84; NaN = unknown)."""

    t_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    h_acc_m: float = math.nan
    v_acc_m: float = math.nan
    vel_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    vel_acc_m_s: float = math.nan
    dist_m: float = math.nan
    hdg_rad: float = math.nan
    hdg_acc_rad: float = math.nan

    def __post_init__(self) -> None:
        if not (_finite(self.lat_deg, self.lon_deg, self.alt_amsl_m)
                and -90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"GeoStatusInput needs finite lat/lon/alt in range, got "
                             f"{self.lat_deg}, {self.lon_deg}, {self.alt_amsl_m}")


# ------------------------------------------------------------------------------------------------
# outputs to the application


@dataclass(frozen=True, slots=True)
class TrackRectangleRequest:
    """Operator asked to track a rectangle (normalised corners, origin top-left)."""

    t_us: int
    source: tuple[int, int]
    top_left_x: float
    top_left_y: float
    bottom_right_x: float
    bottom_right_y: float

    @property
    def box_norm(self) -> tuple[float, float, float, float]:
        """``(x, y, w, h)``, ready for ``perception.types.BoxNorm(*req.box_norm)``."""
        return (self.top_left_x, self.top_left_y,
                self.bottom_right_x - self.top_left_x, self.bottom_right_y - self.top_left_y)


@dataclass(frozen=True, slots=True)
class TrackPointRequest:
    """Operator asked to track a point; ``radius`` is a fraction of image width, ``None`` if unset."""

    t_us: int
    source: tuple[int, int]
    x: float
    y: float
    radius: float | None


@dataclass(frozen=True, slots=True)
class StopTrackingRequest:
    t_us: int
    source: tuple[int, int]


OperatorRequest = TrackRectangleRequest | TrackPointRequest | StopTrackingRequest
