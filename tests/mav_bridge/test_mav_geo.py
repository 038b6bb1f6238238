"""Geolocation against the sim camera as independent ground truth, with real MAVLink state messages.

Ground truth: ``sim.camera`` poses a pinhole camera on a stabilised gimbal in a flat local-NED world
(ground ``z = 0``). Lat/lon <-> NED in this file uses an *exact* WGS-84 geodetic/ECEF/ENU conversion
around a home point (independent of ``mav_bridge.geo``'s flat-earth shortcut). The vehicle and gimbal
state reach ``geolocate`` as ATTITUDE, GLOBAL_POSITION_INT and GIMBAL_DEVICE_ATTITUDE_STATUS packed by
an independent pymavlink instance and decoded by our codec.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    GeoConfig,
    GeoStateCache,
    GeoTracker,
    GimbalState,
    VehicleState,
    geolocate,
)
from mav_bridge.geo import ned_offset_to_latlon
from pinhole import Intrinsics
from sim.camera import GimbalAttitude, VehiclePose, posed_camera

HOME = (47.397742, 8.545594, 488.0)   # lat, lon, alt AMSL; the sim ground z = 0 is at this altitude
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
NOW = 10_000_000


# ------------------------------------------------------------------------------ exact WGS-84 helpers
def _ecef(lat: float, lon: float, h: float) -> np.ndarray:
    la, lo = math.radians(lat), math.radians(lon)
    n = A / math.sqrt(1 - E2 * math.sin(la) ** 2)
    return np.array([(n + h) * math.cos(la) * math.cos(lo), (n + h) * math.cos(la) * math.sin(lo),
                     (n * (1 - E2) + h) * math.sin(la)])


def _r_enu(lat: float, lon: float) -> np.ndarray:
    la, lo = math.radians(lat), math.radians(lon)
    return np.array([[-math.sin(lo), math.cos(lo), 0.0],
                     [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
                     [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)]])


def ned_to_geodetic(n: float, e: float, d: float, origin: tuple[float, float, float] = HOME,
                    ) -> tuple[float, float, float]:
    lat0, lon0, h0 = origin
    p = _ecef(lat0, lon0, h0) + _r_enu(lat0, lon0).T @ np.array([e, n, -d])
    x, y, z = p
    lon = math.atan2(y, x)
    r = math.hypot(x, y)
    lat = math.atan2(z, r * (1 - E2))
    for _ in range(8):
        nn = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
        h = r / math.cos(lat) - nn
        lat = math.atan2(z, r * (1 - E2 * nn / (nn + h)))
    nn = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return math.degrees(lat), math.degrees(lon), r / math.cos(lat) - nn


def geodetic_to_ned(lat: float, lon: float, h: float, origin: tuple[float, float, float] = HOME,
                    ) -> tuple[float, float, float]:
    lat0, lon0, h0 = origin
    enu = _r_enu(lat0, lon0) @ (_ecef(lat, lon, h) - _ecef(lat0, lon0, h0))
    return float(enu[1]), float(enu[0]), float(-enu[2])


def quat_zyx(yaw: float, pitch: float, roll: float) -> list[float]:
    """Hamilton quaternion (w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll) (independent of mav_bridge)."""
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qy = np.array([math.cos(pitch / 2), 0, math.sin(pitch / 2), 0])
    qx = np.array([math.cos(roll / 2), math.sin(roll / 2), 0, 0])

    def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        w1, x1, y1, z1 = a
        w2, x2, y2, z2 = b
        return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])

    return [float(v) for v in mul(mul(qz, qy), qx)]


# ------------------------------------------------------------------------------ a vehicle on the link
class Vehicle:
    """Autopilot (1/1) and gimbal device (1/154) on an independent pymavlink instance."""

    def __init__(self) -> None:
        self.ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gd = mavlink2.MAVLink(None, srcSystem=1, srcComponent=154)
        self.codec = Codec(1, 100)
        self.cache = GeoStateCache(vehicle_sysid=1)

    def send(self, mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message, t_us: int) -> None:
        for m in self.codec.feed(bytes(msg.pack(mav))):
            self.cache.handle(m, t_us)

    def publish(self, pose: VehiclePose, gimbal: GimbalAttitude, t_us: int = NOW, *,
                flags: int | None = None) -> None:
        lat, lon, h = ned_to_geodetic(pose.north_m, pose.east_m, pose.down_m)
        self.send(self.ap, mavlink2.MAVLink_attitude_message(
            1000, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, 0, 0, 0), t_us)
        self.send(self.ap, mavlink2.MAVLink_global_position_int_message(
            1000, round(lat * 1e7), round(lon * 1e7), round(h * 1000), round(-pose.down_m * 1000),
            0, 0, 0, 65535), t_us)
        if flags is None:
            flags = 12 | (64 if gimbal.yaw_in_earth_frame else 32)  # ROLL/PITCH_LOCK + frame flag
        q = quat_zyx(gimbal.yaw_rad, gimbal.pitch_rad, gimbal.roll_rad)
        self.send(self.gd, mavlink2.MAVLink_gimbal_device_attitude_status_message(
            0, 0, 1000, flags, q, NAN, NAN, NAN, 0, NAN, NAN, 0), t_us)


NAN = math.nan
SIM_INTR = Intrinsics.from_fov(640, 480, math.radians(60.0))
INTR = Intrinsics(SIM_INTR.fx, SIM_INTR.fy, SIM_INTR.cx, SIM_INTR.cy, 640, 480)


def _scenario(rng: np.random.Generator) -> tuple[VehiclePose, GimbalAttitude]:
    pose = VehiclePose(north_m=rng.uniform(-80, 80), east_m=rng.uniform(-80, 80),
                       down_m=-rng.uniform(30, 120), yaw_rad=rng.uniform(-math.pi, math.pi),
                       pitch_rad=rng.uniform(-0.2, 0.2), roll_rad=rng.uniform(-0.2, 0.2))
    gimbal = GimbalAttitude(pitch_rad=math.radians(rng.uniform(-90, -40)),
                            yaw_rad=rng.uniform(-math.pi, math.pi),
                            roll_rad=math.radians(rng.uniform(-3, 3)),
                            yaw_in_earth_frame=bool(rng.random() < 0.3))
    return pose, gimbal


def _trials(n: int, seed: int, *, noise: bool) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal errors (m) and reported h_acc (m) for n random targets."""
    rng = np.random.default_rng(seed)
    veh = Vehicle()
    errors, accs = [], []
    while len(errors) < n:
        pose, gimbal = _scenario(rng)
        cam = posed_camera(SIM_INTR, pose, gimbal)
        u0, v0 = rng.uniform(5, 635), rng.uniform(5, 475)
        target = cam.intersect_plane(u0, v0, 0.0)
        if not np.all(np.isfinite(target)):
            continue
        u, v = cam.project(target)          # the sim's projection of a ground point is our input
        if noise:
            s = math.radians(0.75)
            meas_pose = VehiclePose(pose.north_m + rng.normal(0, 1), pose.east_m + rng.normal(0, 1),
                                    pose.down_m + rng.normal(0, 1), pose.yaw_rad + rng.normal(0, s),
                                    pose.pitch_rad + rng.normal(0, s), pose.roll_rad + rng.normal(0, s))
            meas_gimbal = GimbalAttitude(gimbal.pitch_rad + rng.normal(0, s),
                                         gimbal.yaw_rad + rng.normal(0, s),
                                         gimbal.roll_rad + rng.normal(0, s), gimbal.yaw_in_earth_frame)
        else:
            meas_pose, meas_gimbal = pose, gimbal
        veh.publish(meas_pose, meas_gimbal)
        fix = geolocate(float(u), float(v), INTR, veh.cache.vehicle(), veh.cache.gimbal(), HOME[2], NOW)
        assert fix is not None
        n_m, e_m, _ = geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_amsl_m)
        errors.append(math.hypot(n_m - target[0], e_m - target[1]))
        accs.append(fix.h_acc_m)
    return np.array(errors), np.array(accs)


def test_perfect_state_matches_sim_ground_truth() -> None:
    err, _ = _trials(300, seed=1, noise=False)
    # Measured (seed 1): median 0.004 m, p95 0.007 m, max 0.015 m (degE7 / mm quantisation of
    # GLOBAL_POSITION_INT, float32 quaternion). The bar is a median <= 2 m.
    assert np.median(err) <= 0.02
    assert err.max() <= 0.1


def test_noisy_state_bound_and_honest_accuracy() -> None:
    """sigma 0.75 deg on gimbal roll/pitch/yaw and vehicle attitude, 1 m on vehicle N/E/D; 30-120 m AGL,
    gimbal pitch -40..-90 deg, targets anywhere in a 60 deg x 47 deg image.
    Measured (400 targets): seed 2 median 1.87 m, p95 5.3 m (max 41 m: a ray ~17 deg below the
    horizon); seed 3 median 1.85 m, p95 5.9 m. The reported 1-sigma h_acc (default GeoConfig sigmas:
    1 deg, 1.5 m, 2 m alt, 1 m terrain; median 3.1 m) covers 82-84 % of the errors."""
    err, acc = _trials(400, seed=2, noise=True)
    p50, p95 = np.percentile(err, [50, 95])
    assert p50 <= 2.5
    assert p95 <= 7.0
    covered = float(np.mean(err <= acc))
    assert 0.55 <= covered <= 0.98


def test_yaw_frames_follow_the_mavlink_rule() -> None:
    """YAW_IN_VEHICLE_FRAME / YAW_IN_EARTH_FRAME win; with neither, legacy YAW_LOCK means North."""
    veh = Vehicle()
    pose = VehiclePose(0.0, 0.0, -50.0, yaw_rad=math.radians(90))
    q_yaw = GimbalAttitude(pitch_rad=math.radians(-45), yaw_rad=0.0)
    centre = (INTR.cx, INTR.cy)
    expected = {32: (0.0, 50.0), 64: (50.0, 0.0), 16: (50.0, 0.0), 0: (0.0, 50.0), 16 | 32: (0.0, 50.0)}
    for flags, (n_exp, e_exp) in expected.items():
        veh.publish(pose, q_yaw, flags=flags)
        fix = geolocate(*centre, INTR, veh.cache.vehicle(), veh.cache.gimbal(), HOME[2], NOW)
        assert fix is not None
        assert fix.north_m == pytest.approx(n_exp, abs=0.05), flags
        assert fix.east_m == pytest.approx(e_exp, abs=0.05), flags
        assert fix.slant_range_m == pytest.approx(50 * math.sqrt(2), rel=1e-3)


def _state(t_us: int = NOW, pitch_deg: float = -45.0) -> tuple[VehicleState, GimbalState]:
    v = VehicleState(HOME[0], HOME[1], HOME[2] + 60.0, 0.0, 0.0, 0.3, t_us)
    g = GimbalState.from_euler(0.0, math.radians(pitch_deg), 0.0, t_us=t_us)
    return v, g


def test_stale_missing_and_above_horizon_give_none() -> None:
    v, g = _state()
    cfg = GeoConfig(max_age_us=200_000)
    assert geolocate(320, 240, INTR, v, g, HOME[2], NOW, cfg) is not None
    old_v, old_g = _state(NOW - 300_000)
    assert geolocate(320, 240, INTR, old_v, g, HOME[2], NOW, cfg) is None
    assert geolocate(320, 240, INTR, v, old_g, HOME[2], NOW, cfg) is None
    assert geolocate(320, 240, INTR, None, g, HOME[2], NOW, cfg) is None
    assert geolocate(320, 240, INTR, v, None, HOME[2], NOW, cfg) is None
    # above the horizon: gimbal up, or the top rows of a shallow view
    _, up = _state(pitch_deg=10.0)
    assert geolocate(320, 240, INTR, v, up, HOME[2], NOW) is None
    _, shallow = _state(pitch_deg=-10.0)
    assert geolocate(320, 0, INTR, v, shallow, HOME[2], NOW) is None
    assert geolocate(320, 479, INTR, v, shallow, HOME[2], NOW) is not None
    # outside the image, vehicle below the terrain
    assert geolocate(-3, 240, INTR, v, g, HOME[2], NOW) is None
    assert geolocate(320, 240, INTR, v, g, HOME[2] + 100.0, NOW) is None
    # an empty cache
    cache = GeoStateCache()
    assert cache.vehicle() is None
    assert cache.gimbal() is None


_weird = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([NAN, math.inf, -math.inf]))


@settings(max_examples=150, deadline=None)
@given(u=_weird, v=_weird, lat=_weird, alt=_weird, yaw=_weird, qw=_weird, terrain=_weird)
def test_bad_numbers_never_raise(u: float, v: float, lat: float, alt: float, yaw: float, qw: float,
                                 terrain: float) -> None:
    veh = VehicleState(lat, HOME[1], alt, 0.0, 0.0, yaw, NOW)
    gim = GimbalState((qw, 0.0, -0.38, 0.0), 32, NOW)
    fix = geolocate(u, v, INTR, veh, gim, terrain, NOW)
    if fix is not None:
        assert all(math.isfinite(x) for x in (fix.lat_deg, fix.lon_deg, fix.alt_amsl_m, fix.slant_range_m))


def test_nan_inputs_give_none() -> None:
    v, g = _state()
    assert geolocate(NAN, 240, INTR, v, g, HOME[2], NOW) is None
    assert geolocate(320, 240, INTR, v, g, NAN, NOW) is None
    nan_v = VehicleState(NAN, HOME[1], 500.0, 0.0, 0.0, 0.0, NOW)
    assert geolocate(320, 240, INTR, nan_v, g, HOME[2], NOW) is None
    nan_g = GimbalState((NAN, NAN, NAN, NAN), 32, NOW)
    assert geolocate(320, 240, INTR, v, nan_g, HOME[2], NOW) is None


def test_flat_earth_conversion_error_at_1km() -> None:
    """The tangent-plane lat/lon conversion against the exact one: < 1 mm at 1 km (measured 0.8 mm)."""
    worst = 0.0
    for bearing in np.linspace(0, 2 * math.pi, 16, endpoint=False):
        n, e = 1000 * math.cos(bearing), 1000 * math.sin(bearing)
        lat, lon = ned_offset_to_latlon(HOME[0], HOME[1], HOME[2], n, e)
        n2, e2, _ = geodetic_to_ned(lat, lon, HOME[2])
        worst = max(worst, math.hypot(n2 - n, e2 - e))
    assert worst < 0.001


def test_tracker_velocity_and_camera_hook() -> None:
    """A target driving at (4, -3) m/s seen at 10 Hz: the LS window recovers velocity and heading."""
    tracker = GeoTracker()
    v0 = VehicleState(HOME[0], HOME[1], HOME[2] + 80.0, 0.0, 0.0, 0.0, 0)
    cam = CameraComponent(CameraConfig(system_id=1))
    status = None
    for k in range(30):
        t = k * 100_000
        n, e = 20.0 + 4.0 * t * 1e-6, -3.0 * t * 1e-6
        # point the gimbal exactly at the target: pitch = -atan(80 / ground range), yaw = bearing
        g = GimbalState.from_euler(0.0, -math.atan2(80.0, math.hypot(n, e)), math.atan2(e, n), t_us=t)
        v = VehicleState(v0.lat_deg, v0.lon_deg, v0.alt_amsl_m, 0.0, 0.0, 0.0, t)
        fix = geolocate(INTR.cx, INTR.cy, INTR, v, g, HOME[2], t)
        status = tracker.update(fix)
        assert status is not None
    assert status is not None
    vn, ve, vd = status.vel_ned_m_s
    assert vn == pytest.approx(4.0, abs=0.02)
    assert ve == pytest.approx(-3.0, abs=0.02)
    assert math.isnan(vd)
    assert status.hdg_rad == pytest.approx(math.atan2(-3, 4) % (2 * math.pi), abs=0.01)
    assert math.isfinite(status.vel_acc_m_s) and status.vel_acc_m_s > 0
    assert status.dist_m == pytest.approx(math.hypot(80.0, math.hypot(20 + 4 * 2.9, -3 * 2.9)), rel=1e-3)
    cam.update_geo(status)  # the camera component takes it as is
    assert tracker.update(None) is None
