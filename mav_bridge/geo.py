"""Target geolocation: a pixel ray through the camera, the gimbal and the vehicle onto flat ground.

Pure functions and frozen values; no clocks (``now_us`` is passed in), no I/O.

Frames and conventions (the same as :mod:`sim.camera` and MAVLink):

* **Pixels** ``(u, v)`` = (column, row), origin top-left, integer values at pixel centres (OpenCV),
  so a centred principal point is ``((W-1)/2, (H-1)/2)``. Pixels outside the image are rejected.
* **Camera optical frame**: x right, y down, z along the optical axis; the camera looks along the
  gimbal's forward axis: ``forward = z_cam``, ``right = x_cam``, ``down = y_cam``.
* **Gimbal attitude** (GIMBAL_DEVICE_ATTITUDE_STATUS ``q``, w x y z): roll and pitch relative to the
  horizon; yaw relative to the vehicle heading or to North. Which one follows the message's frame
  rule: ``YAW_IN_VEHICLE_FRAME`` → heading, ``YAW_IN_EARTH_FRAME`` → North, neither (older devices) →
  ``YAW_LOCK`` set means North, else heading. Heading-relative: ``R_ned_from_gimbal = Rz(vehicle
  yaw) · R(q)``; North-relative: ``R(q)``. The vehicle's roll and pitch do not enter (the gimbal is
  stabilised against them); the camera's lever arm is neglected (centimetres to decimetres).
* **Ground**: a horizontal surface at ``terrain_alt_m`` (AMSL, config or home altitude). The ray is
  intersected with it in a local NED tangent plane at the vehicle; the earth's curvature drop
  ``d²/(2R)`` is applied once (so at 1 km ground range the remaining error is millimetres instead of
  ``0.078 m / tan(grazing)``).
* **NED → lat/lon**: flat-earth (local tangent plane) conversion with the WGS-84 meridian and prime
  vertical radii at the vehicle latitude. Against an
  exact ECEF/ENU conversion its horizontal error is < 1 mm at 1 km and ~2 cm at 5 km (second-order
  terms for the poleward curve of parallels and the converging meridians included; measured in
  ``tests/test_mav_geo.py``).

Accuracy model (1-sigma, "honest": NaN as soon as one input sigma is unknown). With slant range ``R``, ground
range ``d``, height above ground ``H`` and grazing angle ``g`` (ray below the horizon):

* elevation error ``s_el`` (gimbal pitch sigma, pixel sigma / f) moves the point down-range by
  ``R·s_el/sin g``;
* azimuth error ``s_az`` (gimbal yaw sigma, vehicle yaw sigma if heading-relative, pixel sigma / f)
  cross-range by ``d·s_az``; gimbal roll sigma rotates the ray about the optical axis by
  ``s_roll·(off-axis angle)``, added to both;
* height error ``s_H = sqrt(s_alt² + s_terrain²)`` down-range by ``s_H / tan g``;
* the vehicle's horizontal position sigma adds directly.

``h_acc_m = sqrt(s_down² + s_cross² + s_pos²)`` (distance RMS), ``v_acc_m = s_terrain`` (the target
is assumed on the ground). First-order only: at grazing angles of a few degrees it underestimates.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import Final

from mav_bridge.camera import GeoStatusInput
from mav_bridge.messages import (
    AttitudeIn,
    GimbalDeviceAttitudeIn,
    GlobalPositionIn,
    MavMessage,
    as_attitude,
    as_gimbal_device_attitude_status,
    as_global_position_int,
)
from pinhole import Intrinsics

__all__ = [
    "GeoConfig",
    "GeoFix",
    "GeoStateCache",
    "GeoTracker",
    "GimbalState",
    "VehicleState",
    "geolocate",
    "ned_offset_to_latlon",
    "rotation_ned_from_gimbal",
]

WGS84_A_M: Final = 6_378_137.0
WGS84_F: Final = 1.0 / 298.257223563
WGS84_E2: Final = WGS84_F * (2.0 - WGS84_F)

Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Vec3 = tuple[float, float, float]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ------------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Vehicle position (WGS-84, AMSL) and body attitude (Z-Y-X Euler, rad); ``t_us`` = the older of
    the two receive times (ATTITUDE, GLOBAL_POSITION_INT) on the caller's monotonic clock."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    t_us: int

    @classmethod
    def from_messages(cls, attitude: AttitudeIn, attitude_t_us: int, position: GlobalPositionIn,
                      position_t_us: int) -> VehicleState:
        return cls(position.lat_deg, position.lon_deg, position.alt_amsl_m, attitude.roll_rad,
                   attitude.pitch_rad, attitude.yaw_rad, min(attitude_t_us, position_t_us))

    @property
    def valid(self) -> bool:
        return (_finite(self.lat_deg, self.lon_deg, self.alt_amsl_m, self.roll_rad, self.pitch_rad,
                        self.yaw_rad) and abs(self.lat_deg) < 89.0 and abs(self.lon_deg) <= 180.0)


@dataclass(frozen=True, slots=True)
class GimbalState:
    """Gimbal attitude as GIMBAL_DEVICE_ATTITUDE_STATUS reports it: ``q_wxyz`` plus its ``flags``.

    :attr:`yaw_in_earth_frame` applies the message's frame rule (module docstring).
    """

    q_wxyz: tuple[float, float, float, float]
    flags: int
    t_us: int

    @classmethod
    def from_message(cls, status: GimbalDeviceAttitudeIn, t_us: int) -> GimbalState:
        return cls(status.q_wxyz, status.flags, t_us)

    @classmethod
    def from_euler(cls, roll_rad: float, pitch_rad: float, yaw_rad: float, *, t_us: int,
                   yaw_in_earth_frame: bool = False) -> GimbalState:
        """From Z-Y-X Euler angles (roll/pitch from the horizon); sets exactly one YAW_IN_* flag."""
        cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
        cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
        cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return cls(q, 64 if yaw_in_earth_frame else 32, t_us)

    @property
    def yaw_in_earth_frame(self) -> bool:
        if self.flags & 32:   # YAW_IN_VEHICLE_FRAME
            return False
        if self.flags & 64:   # YAW_IN_EARTH_FRAME
            return True
        return bool(self.flags & 16)  # legacy: YAW_LOCK → North

    @property
    def valid(self) -> bool:
        n = math.sqrt(sum(v * v for v in self.q_wxyz)) if _finite(*self.q_wxyz) else math.nan
        return math.isfinite(n) and abs(n - 1.0) < 0.05


@dataclass(frozen=True, slots=True)
class GeoConfig:
    """Staleness limits and the 1-sigma uncertainties the accuracy model propagates (NaN = unknown)."""

    max_age_us: int = 500_000               # vehicle/gimbal state older than this → no fix
    min_depression_rad: float = math.radians(1.0)  # rays flatter than this below the horizon → no fix
    max_range_m: float = 5_000.0
    sigma_gimbal_angle_rad: float = math.radians(1.0)   # gimbal roll/pitch/yaw (each)
    sigma_vehicle_yaw_rad: float = math.radians(1.0)    # matters when gimbal yaw is heading-relative
    sigma_pixel_px: float = 2.0                         # tracker's centre error
    sigma_position_h_m: float = 1.5                     # GNSS horizontal (per axis, combined in quadrature)
    sigma_alt_m: float = 2.0                            # vehicle altitude
    sigma_terrain_m: float = 1.0                        # flat-ground assumption
    earth_curvature: bool = True

    def __post_init__(self) -> None:
        if self.max_age_us <= 0 or not self.min_depression_rad >= 0 or not self.max_range_m > 0:
            raise ValueError("max_age_us and max_range_m must be > 0, min_depression_rad >= 0")


# ------------------------------------------------------------------------------------------------
# geometry helpers


def _matmul(a: Mat3, b: Mat3) -> Mat3:
    rows = [tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3)]
    return ((rows[0][0], rows[0][1], rows[0][2]), (rows[1][0], rows[1][1], rows[1][2]),
            (rows[2][0], rows[2][1], rows[2][2]))


def _apply(m: Mat3, v: Vec3) -> Vec3:
    return (m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2])


def _quat_to_matrix(q: tuple[float, float, float, float]) -> Mat3:
    n = math.sqrt(sum(v * v for v in q))
    w, x, y, z = (v / n for v in q)
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def quat_to_euler_zyx(q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a Z-Y-X (yaw-pitch-roll) attitude quaternion ``(w, x, y, z)``."""
    w, x, y, z = q_wxyz
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _rz(yaw_rad: float) -> Mat3:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def rotation_ned_from_gimbal(vehicle_yaw_rad: float, gimbal: GimbalState) -> Mat3:
    """Gimbal FRD axes → NED, honouring the gimbal's yaw frame."""
    r = _quat_to_matrix(gimbal.q_wxyz)
    return r if gimbal.yaw_in_earth_frame else _matmul(_rz(vehicle_yaw_rad), r)


def _radii_m(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridian (north) and prime-vertical (east) radii of curvature."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A_M * (1.0 - WGS84_E2) / (w * math.sqrt(w)), WGS84_A_M / math.sqrt(w)


def ned_offset_to_latlon(lat_deg: float, lon_deg: float, alt_m: float, north_m: float, east_m: float,
                         ) -> tuple[float, float]:
    """Flat-earth (tangent-plane) offset → lat/lon with WGS-84 radii; < 1 mm error at 1 km."""
    r_n, r_e = _radii_m(lat_deg)
    # a tangent-plane east offset lies south of the parallel (which curves poleward): e²·tan(lat)/(2R)
    north_m = north_m - east_m * east_m * math.tan(math.radians(lat_deg)) / (2.0 * (r_e + alt_m))
    lat = lat_deg + math.degrees(north_m / (r_n + alt_m))
    # distance from the polar axis at the offset point of the plane (not at the origin): 2nd-order term
    phi0 = math.radians(lat_deg)
    axis_m = (r_e + alt_m) * math.cos(phi0) - north_m * math.sin(phi0)
    lon = lon_deg + math.degrees(math.atan2(east_m, axis_m))
    lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon


# ------------------------------------------------------------------------------------------------
# the fix


@dataclass(frozen=True, slots=True)
class GeoFix:
    """One geolocated target position; accuracies 1-sigma (NaN where unknown)."""

    t_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    north_m: float          # offset from the vehicle (NED, m)
    east_m: float
    slant_range_m: float    # camera → target
    ground_range_m: float
    grazing_rad: float      # ray's depression below the horizon
    h_acc_m: float
    v_acc_m: float

    def to_status(self, vel_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan),
                  vel_acc_m_s: float = math.nan, hdg_rad: float = math.nan, hdg_acc_rad: float = math.nan,
                  ) -> GeoStatusInput:
        """What :meth:`mav_bridge.camera.CameraComponent.update_geo` takes."""
        return GeoStatusInput(
            t_us=self.t_us, lat_deg=self.lat_deg, lon_deg=self.lon_deg, alt_amsl_m=self.alt_amsl_m,
            h_acc_m=self.h_acc_m, v_acc_m=self.v_acc_m, vel_ned_m_s=vel_ned_m_s, vel_acc_m_s=vel_acc_m_s,
            dist_m=self.slant_range_m, hdg_rad=hdg_rad, hdg_acc_rad=hdg_acc_rad,
        )


def _fresh(t_us: int, now_us: int, max_age_us: int) -> bool:
    return abs(now_us - t_us) <= max_age_us


def geolocate(  # noqa: PLR0911 - one early exit per reason for "no fix"
        pixel_u: float, pixel_v: float, intr: Intrinsics, vehicle: VehicleState | None,
              gimbal: GimbalState | None, terrain_alt_m: float, now_us: int,
              config: GeoConfig | None = None) -> GeoFix | None:
    """Target position for pixel ``(u, v)``, or ``None`` when it cannot be trusted.

    ``None`` for: missing or stale (``> max_age_us``) vehicle or gimbal state, non-finite inputs, a
    pixel outside the image, a ray above or within ``min_depression_rad`` of the horizon, a vehicle
    at or below the terrain, or a ground range beyond ``max_range_m``. Never raises on bad numbers.
    """
    cfg = config if config is not None else GeoConfig()
    if vehicle is None or gimbal is None or not (vehicle.valid and gimbal.valid):
        return None
    if not (_fresh(vehicle.t_us, now_us, cfg.max_age_us) and _fresh(gimbal.t_us, now_us, cfg.max_age_us)):
        return None
    if not _finite(pixel_u, pixel_v, terrain_alt_m):
        return None
    if not (-0.5 <= pixel_u <= intr.width - 0.5 and -0.5 <= pixel_v <= intr.height - 0.5):
        return None
    height_m = vehicle.alt_amsl_m - terrain_alt_m
    if not height_m > 0.0:
        return None

    x_n, y_n, _ = intr.ray(pixel_u, pixel_v)
    r_ned = rotation_ned_from_gimbal(vehicle.yaw_rad, gimbal)
    d = _apply(r_ned, (1.0, x_n, y_n))  # camera (x, y, 1) in gimbal FRD = (forward 1, right x, down y)
    norm = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    dn, de, dd = d[0] / norm, d[1] / norm, d[2] / norm
    grazing = math.asin(max(-1.0, min(1.0, dd)))
    if not grazing > cfg.min_depression_rad:
        return None

    s = height_m / dd
    if cfg.earth_curvature:  # the ground falls away from the tangent plane by d²/(2R)
        r_n, r_e = _radii_m(vehicle.lat_deg)
        ground = s * math.hypot(dn, de)
        s = (height_m + ground * ground / (r_n + r_e)) / dd
    north, east = s * dn, s * de
    ground_range = math.hypot(north, east)
    if not ground_range <= cfg.max_range_m:
        return None
    lat, lon = ned_offset_to_latlon(vehicle.lat_deg, vehicle.lon_deg, vehicle.alt_amsl_m, north, east)

    # ---- first-order accuracy (see module docstring)
    f_px = math.sqrt(intr.fx * intr.fy)
    sig_pix = cfg.sigma_pixel_px / f_px
    sig_g = cfg.sigma_gimbal_angle_rad
    sig_yaw_v = 0.0 if gimbal.yaw_in_earth_frame else cfg.sigma_vehicle_yaw_rad
    off_axis = math.atan(math.hypot(x_n, y_n))
    sig_roll = sig_g * off_axis
    sig_el = math.sqrt(sig_g**2 + sig_pix**2 + sig_roll**2)
    sig_az = math.sqrt(sig_g**2 + sig_yaw_v**2 + sig_pix**2)
    sig_h = math.hypot(cfg.sigma_alt_m, cfg.sigma_terrain_m)
    down_range = math.hypot(s * sig_el / math.sin(grazing), sig_h / math.tan(grazing))
    cross_range = math.hypot(ground_range * sig_az, s * sig_roll)
    h_acc = math.sqrt(down_range**2 + cross_range**2 + cfg.sigma_position_h_m**2)

    return GeoFix(
        t_us=now_us, lat_deg=lat, lon_deg=lon, alt_amsl_m=terrain_alt_m, north_m=north, east_m=east,
        slant_range_m=s, ground_range_m=ground_range, grazing_rad=grazing,
        h_acc_m=h_acc if math.isfinite(h_acc) else math.nan,
        v_acc_m=cfg.sigma_terrain_m if math.isfinite(cfg.sigma_terrain_m) else math.nan,
    )


# ------------------------------------------------------------------------------------------------
# velocity from the track history


@dataclass(slots=True)
class _Sample:
    t_us: int
    north_m: float
    east_m: float
    h_acc_m: float


@dataclass(slots=True)
class GeoTracker:
    """Target velocity by a least-squares line fit over a sliding window of fixes (local NED).

    Positions are expressed in a tangent plane at the first fix since the last :meth:`reset`. The
    slope's 1-sigma uses the fixes' ``h_acc`` (per axis ``h_acc/√2``) — optimistic, since attitude errors
    are correlated in time. Down velocity is NaN (the target is constrained to the assumed ground, so
    there is no measurement of it). A gap longer than ``window_us`` restarts the history.
    """

    window_us: int = 2_000_000
    min_samples: int = 5
    min_span_us: int = 300_000
    min_speed_for_heading_m_s: float = 0.5
    _origin: tuple[float, float, float] | None = None
    _samples: collections.deque[_Sample] = field(default_factory=collections.deque)

    def reset(self) -> None:
        self._origin = None
        self._samples.clear()

    def update(self, fix: GeoFix | None) -> GeoStatusInput | None:
        """Add a fix (``None``: no fix this frame) and return the status to report, or ``None``."""
        if fix is None:
            return None
        if self._samples and fix.t_us - self._samples[-1].t_us > self.window_us:
            self.reset()
        if self._origin is None:
            self._origin = (fix.lat_deg, fix.lon_deg, fix.alt_amsl_m)
        lat0, lon0, alt0 = self._origin
        r_n, r_e = _radii_m(lat0)
        north = math.radians(fix.lat_deg - lat0) * (r_n + alt0)
        dlon = (fix.lon_deg - lon0 + 180.0) % 360.0 - 180.0
        east = math.radians(dlon) * (r_e + alt0) * math.cos(math.radians((lat0 + fix.lat_deg) / 2))
        self._samples.append(_Sample(fix.t_us, north, east, fix.h_acc_m))
        while self._samples and fix.t_us - self._samples[0].t_us > self.window_us:
            self._samples.popleft()
        vel = self._velocity()
        if vel is None:
            return fix.to_status()
        vn, ve, vacc = vel
        speed = math.hypot(vn, ve)
        if speed >= self.min_speed_for_heading_m_s:
            hdg = math.atan2(ve, vn) % (2 * math.pi)
            hdg_acc = min(math.pi, vacc / speed) if math.isfinite(vacc) else math.nan
        else:
            hdg, hdg_acc = math.nan, math.nan
        return fix.to_status(vel_ned_m_s=(vn, ve, math.nan), vel_acc_m_s=vacc, hdg_rad=hdg,
                             hdg_acc_rad=hdg_acc)

    def _velocity(self) -> tuple[float, float, float] | None:
        n = len(self._samples)
        if n < self.min_samples or self._samples[-1].t_us - self._samples[0].t_us < self.min_span_us:
            return None
        ts = [(s.t_us - self._samples[0].t_us) * 1e-6 for s in self._samples]
        t_mean = sum(ts) / n
        stt = sum((t - t_mean) ** 2 for t in ts)
        if stt <= 0.0:
            return None
        n_mean = sum(s.north_m for s in self._samples) / n
        e_mean = sum(s.east_m for s in self._samples) / n
        vn = sum((t - t_mean) * (s.north_m - n_mean) for t, s in zip(ts, self._samples, strict=True)) / stt
        ve = sum((t - t_mean) * (s.east_m - e_mean) for t, s in zip(ts, self._samples, strict=True)) / stt
        accs = sorted(s.h_acc_m for s in self._samples)
        sigma_axis = accs[n // 2] / math.sqrt(2.0)
        vacc = math.sqrt(2.0) * sigma_axis / math.sqrt(stt)  # horizontal speed 1-sigma
        return vn, ve, vacc if math.isfinite(vacc) else math.nan


# ------------------------------------------------------------------------------------------------
# latest state from the link


class GeoStateCache:
    """Keeps the latest ATTITUDE, GLOBAL_POSITION_INT (from the vehicle) and GIMBAL_DEVICE_ATTITUDE_STATUS
    with their receive times, and builds :class:`VehicleState` / :class:`GimbalState` from them."""

    def __init__(self, vehicle_sysid: int | None = None, vehicle_compid: int | None = 1,
                 gimbal_compid: int | None = None) -> None:
        self.vehicle_sysid = vehicle_sysid
        self.vehicle_compid = vehicle_compid
        self.gimbal_compid = gimbal_compid
        self._att: tuple[AttitudeIn, int] | None = None
        self._pos: tuple[GlobalPositionIn, int] | None = None
        self._gimbal: tuple[GimbalDeviceAttitudeIn, int] | None = None

    def _ours(self, sysid: int, compid: int, want_compid: int | None) -> bool:
        return ((self.vehicle_sysid is None or sysid == self.vehicle_sysid)
                and (want_compid is None or compid == want_compid))

    def handle(self, msg: MavMessage, now_us: int) -> None:
        att = as_attitude(msg)
        if att is not None:
            if self._ours(att.src_system, att.src_component, self.vehicle_compid):
                self._att = (att, now_us)
            return
        pos = as_global_position_int(msg)
        if pos is not None:
            if self._ours(pos.src_system, pos.src_component, self.vehicle_compid):
                self._pos = (pos, now_us)
            return
        g = as_gimbal_device_attitude_status(msg)
        if g is not None and self._ours(g.src_system, g.src_component, self.gimbal_compid):
            self._gimbal = (g, now_us)

    def vehicle(self) -> VehicleState | None:
        if self._att is None or self._pos is None:
            return None
        return VehicleState.from_messages(self._att[0], self._att[1], self._pos[0], self._pos[1])

    def gimbal(self) -> GimbalState | None:
        if self._gimbal is None:
            return None
        return GimbalState.from_message(*self._gimbal)

    def home_alt_amsl_m(self) -> float | None:
        """Altitude of home (AMSL) implied by the last GLOBAL_POSITION_INT: ``alt - relative_alt``."""
        if self._pos is None:
            return None
        pos = self._pos[0]
        value = pos.alt_amsl_m - pos.relative_alt_m
        return value if math.isfinite(value) else None
