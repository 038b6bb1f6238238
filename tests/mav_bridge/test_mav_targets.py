"""FOLLOW_TARGET / LANDING_TARGET outputs (mav_bridge.targets), decoded by an independent pymavlink peer.

Every message goes through our codec (``Codec.encode(msg, source=...)``) and is parsed back by a fresh
``pymavlink.dialects.v20.common.MAVLink`` instance, so ids, field names and units are checked on the
wire. The landing-target tests also rebuild the line of sight the way each stack does (ArduPilot
``AC_PrecLand_MAVLink``: ``(-tan(angle_y), tan(angle_x), 1)`` in body FRD; PX4: irlock
``(pos_x, pos_y, 1)`` rotated by ``LTEST_SENS_ROT = 2``, yaw 90°) and compare it with the truth.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    Codec,
    GeoStatusInput,
    GimbalState,
    LandingFlavour,
    TargetOutputs,
    TargetOutputsConfig,
    VehicleState,
    landing_angles_from_frd,
    landing_angles_from_pixel,
    landing_flavour_from_autopilot,
)
from pinhole import Intrinsics

OWN = (1, 100)          # our (= the autopilot's) sysid, the camera compid
FOLLOW = (42, 191)      # the second sysid (FOLL_SYSID) and its compid
T0 = 5_000_000
LAT, LON, ALT = 47.3977421, 8.5455938, 488.25


def _geo(t_us: int, *, vel: tuple[float, float, float] = (1.5, -0.75, math.nan),
         h_acc: float = 3.0, lat: float = LAT, lon: float = LON) -> GeoStatusInput:
    return GeoStatusInput(t_us=t_us, lat_deg=lat, lon_deg=lon, alt_amsl_m=ALT, h_acc_m=h_acc, v_acc_m=1.0,
                          vel_ned_m_s=vel, vel_acc_m_s=0.3, dist_m=80.0)


def _wire(outputs: list[tuple[Any, tuple[int, int]]]) -> list[Any]:
    """Encode with our codec, decode with an independent pymavlink instance."""
    codec = Codec(*OWN)
    peer = mavlink2.MAVLink(None)
    decoded: list[Any] = []
    for msg, source in outputs:
        decoded.extend(peer.parse_buffer(codec.encode(msg, source=source)) or [])
    assert len(decoded) == len(outputs)
    return decoded


def _run(targets: TargetOutputs, *, duration_us: int = 3_000_000, step_us: int = 10_000,
         geo_until_us: int | None = None, angles: tuple[float, float, float, float, float] | None = None,
         angles_until_us: int | None = None) -> list[tuple[int, Any]]:
    """Feed inputs every 33 ms (until the given times), poll every ``step_us``; returns (t, decoded)."""
    sent: list[tuple[int, tuple[Any, tuple[int, int]]]] = []
    next_input = T0
    for t in range(T0, T0 + duration_us, step_us):
        if t >= next_input:
            next_input += 33_000
            if geo_until_us is None or t < T0 + geo_until_us:
                targets.update_geo(_geo(t), t)
            if angles is not None and (angles_until_us is None or t < T0 + angles_until_us):
                targets.update_angles(*angles, t)
        sent.extend((t, out) for out in targets.poll(t))
    decoded = _wire([out for _, out in sent])
    return [(t, m) for (t, _), m in zip(sent, decoded, strict=True)]


def _follow_cfg(**kw: Any) -> TargetOutputsConfig:
    return TargetOutputsConfig(follow_target=True, follow_sysid=FOLLOW[0], follow_compid=FOLLOW[1],
                               system_id=OWN[0], component_id=OWN[1], **kw)


def _landing_cfg(**kw: Any) -> TargetOutputsConfig:
    return TargetOutputsConfig(landing_target=True, system_id=OWN[0], component_id=OWN[1], **kw)


# ---------------------------------------------------------------------------------------- off by default
def test_disabled_by_default_sends_nothing() -> None:
    cfg = TargetOutputsConfig()
    assert not cfg.follow_target and not cfg.landing_target
    targets = TargetOutputs()
    targets.set_identity(*OWN)
    assert _run(targets, angles=(0.1, 0.1, 10.0, 0.05, 0.05)) == []
    assert targets.stats.follow_sent == targets.stats.landing_sent == 0


# ---------------------------------------------------------------------------------------- FOLLOW_TARGET
@pytest.mark.parametrize("rate_hz", [5.0, 7.0, 10.0])
def test_follow_target_from_second_sysid_at_rate(rate_hz: float) -> None:
    targets = TargetOutputs(_follow_cfg(follow_rate_hz=rate_hz))
    got = _run(targets)
    assert abs(len(got) - 3.0 * rate_hz) <= 0.1 * 3.0 * rate_hz
    assert targets.stats.follow_sent == len(got)
    gaps = np.diff([t for t, _ in got])
    assert np.all(np.abs(gaps - 1e6 / rate_hz) <= 10_000)      # one poll step of jitter at most
    for t, m in got:
        assert m.get_type() == "FOLLOW_TARGET"
        assert (m.get_srcSystem(), m.get_srcComponent()) == FOLLOW
        assert m.lat == round(LAT * 1e7) and m.lon == round(LON * 1e7)
        assert m.alt == pytest.approx(ALT, abs=1e-3)
        assert list(m.vel) == pytest.approx([1.5, -0.75, 0.0])   # down unknown → 0 (target on ground)
        assert m.est_capabilities == 0b11                           # POS | VEL
        assert list(m.attitude_q) == [1.0, 0.0, 0.0, 0.0]           # the spec's "unknown"
        assert list(m.rates) == [0.0, 0.0, 0.0] and list(m.acc) == [0.0, 0.0, 0.0]
        assert m.position_cov[0] == pytest.approx(3.0) and m.position_cov[1] == pytest.approx(1.0)
        assert t - 33_000 <= m.timestamp * 1000 <= t                # the fix's time, ms
        assert math.isfinite(m.vel[0]) and math.isfinite(m.vel[2])


def test_follow_target_without_velocity_clears_vel_bit_and_sends_zeros() -> None:
    targets = TargetOutputs(_follow_cfg())
    targets.update_geo(_geo(T0, vel=(math.nan, math.nan, math.nan)), T0)
    (m,) = _wire(targets.poll(T0))
    assert m.est_capabilities == 0b01                 # POS only
    assert list(m.vel) == [0.0, 0.0, 0.0]             # PX4 copies vel[] regardless of the bits: no NaN
    targets.update_geo(_geo(T0, vel=(1.0, math.nan, 0.0)), T0)   # half a velocity is no velocity
    (m,) = _wire(targets.poll(T0 + 200_000))
    assert m.est_capabilities == 0b01


def test_follow_target_stops_when_geo_goes_stale_and_restarts() -> None:
    targets = TargetOutputs(_follow_cfg(follow_rate_hz=10.0, max_age_us=300_000))
    got = _run(targets, geo_until_us=1_000_000)
    last = max(t for t, _ in got) - T0
    assert 1_000_000 <= last <= 1_000_000 + 300_000 + 100_000
    assert targets.stats.follow_skipped_stale >= 1
    assert targets.stats.follow_skipped_no_input >= 10      # the stale fix was dropped afterwards
    # update_geo(None) stops it at once; a new fix brings it back
    targets.update_geo(_geo(T0 + 3_000_000), T0 + 3_000_000)
    assert len(targets.poll(T0 + 3_000_000)) == 1
    targets.update_geo(None, T0 + 3_050_000)
    assert targets.poll(T0 + 3_100_000) == []


def test_follow_target_geo_stale_on_arrival_refused() -> None:
    targets = TargetOutputs(_follow_cfg())
    assert not targets.update_geo(_geo(T0), T0 + 600_000)
    assert targets.stats.stale_on_arrival == 1
    assert targets.poll(T0 + 600_000) == []


def _nan_fix(field: str) -> GeoStatusInput:
    g = _geo(T0)
    object.__setattr__(g, field, math.nan)   # GeoStatusInput refuses NaN itself; bypass to test our check
    return g


@pytest.mark.parametrize("bad", [
    pytest.param(lambda: _nan_fix("lat_deg"), id="nan-lat"),
    pytest.param(lambda: _nan_fix("lon_deg"), id="nan-lon"),
    pytest.param(lambda: _nan_fix("alt_amsl_m"), id="nan-alt"),
    pytest.param(lambda: _geo(T0, lat=0.0, lon=0.0), id="null-island"),
    pytest.param(lambda: _geo(T0, lat=1e-8, lon=-2e-8), id="rounds-to-0,0"),
])
def test_follow_target_never_sends_invalid_positions(bad: Any) -> None:
    targets = TargetOutputs(_follow_cfg())
    targets.update_geo(_geo(T0), T0)
    assert not targets.update_geo(bad(), T0)       # also clears the previous good fix
    assert targets.poll(T0) == []
    assert targets.stats.geo_rejected == 1


def test_follow_target_nan_velocity_accuracy_and_cov_never_raise() -> None:
    targets = TargetOutputs(_follow_cfg())
    g = dataclasses.replace(_geo(T0), h_acc_m=math.nan, v_acc_m=-1.0, vel_ned_m_s=(math.inf, 0.0, 0.0))
    targets.update_geo(g, T0)
    (m,) = _wire(targets.poll(T0))
    assert m.est_capabilities == 0b01 and list(m.vel) == [0.0, 0.0, 0.0]
    assert math.isnan(m.position_cov[0]) and math.isnan(m.position_cov[1])


def test_learned_sysid_equal_to_follow_sysid_withholds_follow_target(caplog: pytest.LogCaptureFixture,
                                                                     ) -> None:
    targets = TargetOutputs(dataclasses.replace(_follow_cfg(), system_id=None))
    targets.update_geo(_geo(T0), T0)
    assert len(targets.poll(T0)) == 1                       # own sysid unknown: FOLLOW_TARGET still goes
    targets.set_identity(FOLLOW[0], OWN[1])                 # autopilot turned out to be sysid 42
    targets.update_geo(_geo(T0 + 200_000), T0 + 200_000)
    assert targets.poll(T0 + 200_000) == []
    assert targets.poll(T0 + 400_000) == []
    assert targets.stats.follow_skipped_sysid_conflict == 2
    assert sum("follow_sysid" in r.getMessage() for r in caplog.records) == 1


# ---------------------------------------------------------------------------------------- config
@pytest.mark.parametrize("kw", [
    pytest.param({"follow_target": True, "follow_sysid": 1, "system_id": 1}, id="same-sysid"),
    pytest.param({"follow_sysid": 1, "system_id": 1}, id="same-sysid-even-when-off"),
    pytest.param({"follow_target": True}, id="follow-without-sysid"),
    pytest.param({"follow_sysid": 0}, id="sysid-0"),
    pytest.param({"follow_sysid": 256}, id="sysid-256"),
    pytest.param({"follow_compid": 0, "follow_sysid": 2}, id="compid-0"),
    pytest.param({"system_id": 0}, id="own-sysid-0"),
    pytest.param({"follow_rate_hz": 0.0}, id="follow-rate-0"),
    pytest.param({"follow_rate_hz": 0.5}, id="follow-rate-slow"),
    pytest.param({"follow_rate_hz": 100.0}, id="follow-rate-fast"),
    pytest.param({"follow_rate_hz": math.nan}, id="follow-rate-nan"),
    pytest.param({"landing_rate_hz": 0.9}, id="landing-rate-below-1Hz"),
    pytest.param({"landing_rate_hz": math.inf}, id="landing-rate-inf"),
    pytest.param({"landing_rate_hz": -5.0}, id="landing-rate-negative"),
    pytest.param({"target_num": 256}, id="target-num"),
    pytest.param({"max_age_us": 0}, id="max-age"),
])
def test_config_validation(kw: dict[str, Any]) -> None:
    with pytest.raises(ValueError):  # noqa: PT011 - each case has its own message
        TargetOutputsConfig(**kw)


def test_set_identity_validates() -> None:
    with pytest.raises(ValueError, match="bad MAVLink ids"):
        TargetOutputs().set_identity(0, 100)


def test_flavour_from_autopilot() -> None:
    assert landing_flavour_from_autopilot(3) is LandingFlavour.ARDUPILOT
    assert landing_flavour_from_autopilot(12) is LandingFlavour.PX4
    assert landing_flavour_from_autopilot(8) is None


# ---------------------------------------------------------------------------------------- LANDING_TARGET
def _ap_ray(m: Any) -> np.ndarray:
    """ArduPilot AC_PrecLand_MAVLink, position_valid == 0: (-tan(angle_y), tan(angle_x), 1), body FRD."""
    assert m.frame in (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_LOCAL_FRD)
    v = np.array([-math.tan(m.angle_y), math.tan(m.angle_x), 1.0])
    return v / np.linalg.norm(v)


def _px4_ray(m: Any) -> np.ndarray:
    """PX4: irlock pos_x = angle_x, pos_y = angle_y; ray (pos_x, pos_y, 1) rotated by yaw 90° (default)."""
    s = np.array([m.angle_x, m.angle_y, 1.0])
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    v = rz90 @ s
    return v / np.linalg.norm(v)


@pytest.mark.parametrize(("flavour", "ray"),
                         [(LandingFlavour.ARDUPILOT, _ap_ray), (LandingFlavour.PX4, _px4_ray)])
@pytest.mark.parametrize("frd", [(0.0, 0.0, 1.0), (2.0, -1.0, 10.0), (-3.0, 4.0, 5.0), (6.0, 5.0, 4.0)])
def test_landing_target_direction_per_flavour(flavour: LandingFlavour, ray: Any,
                                              frd: tuple[float, float, float]) -> None:
    angles = landing_angles_from_frd(*frd)
    assert angles is not None
    targets = TargetOutputs(_landing_cfg(landing_flavour=flavour, target_num=3))
    targets.update_angles(angles[0], angles[1], 12.5, 0.1, 0.05, T0)
    (m,) = _wire(targets.poll(T0))
    assert m.get_type() == "LANDING_TARGET"
    assert (m.get_srcSystem(), m.get_srcComponent()) == OWN
    assert m.frame == mavlink2.MAV_FRAME_BODY_FRD == 12
    assert m.position_valid == 0
    assert m.target_num == 3 and m.time_usec == T0
    assert m.distance == pytest.approx(12.5)
    truth = np.array(frd) / np.linalg.norm(frd)
    np.testing.assert_allclose(ray(m), truth, atol=1e-6)
    if flavour is LandingFlavour.ARDUPILOT:
        assert (m.angle_x, m.angle_y) == pytest.approx(angles, abs=1e-6)
        assert (m.size_x, m.size_y) == pytest.approx((0.1, 0.05))
    else:   # irlock units: tan(angle)
        assert (m.angle_x, m.angle_y) == pytest.approx((math.tan(angles[0]), math.tan(angles[1])), abs=1e-6)
        assert (m.size_x, m.size_y) == pytest.approx((2 * math.tan(0.05), 2 * math.tan(0.025)))


@pytest.mark.parametrize("rate_hz", [1.0, 10.0, 30.0])
def test_landing_target_rate_and_staleness(rate_hz: float) -> None:
    targets = TargetOutputs(_landing_cfg(landing_rate_hz=rate_hz))
    got = _run(targets, angles=(0.05, -0.02, math.nan, math.nan, 0.02))
    assert abs(len(got) - 3.0 * rate_hz) <= max(1.0, 0.1 * 3.0 * rate_hz)
    assert all(m.distance == 0.0 and m.size_x == 0.0 for _, m in got)   # unknown → 0, never NaN
    targets = TargetOutputs(_landing_cfg(landing_rate_hz=rate_hz, max_age_us=200_000))
    got = _run(targets, angles=(0.05, -0.02, 9.0, 0.02, 0.02), angles_until_us=1_500_000)
    assert max(t for t, _ in got) - T0 <= 1_500_000 + 200_000
    assert targets.stats.landing_skipped_stale + targets.stats.landing_skipped_no_input >= 1


@pytest.mark.parametrize("bad", [
    (math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0), (math.pi / 2, 0.0), (0.0, -2.0),
])
def test_landing_target_bad_angles_send_nothing(bad: tuple[float, float]) -> None:
    targets = TargetOutputs(_landing_cfg())
    targets.update_angles(0.1, 0.1, 5.0, 0.1, 0.1, T0)
    assert not targets.update_angles(bad[0], bad[1], math.nan, math.nan, math.nan, T0)
    assert targets.poll(T0) == []
    assert targets.stats.angles_rejected == 1


def test_landing_target_waits_for_our_sysid() -> None:
    targets = TargetOutputs(TargetOutputsConfig(landing_target=True))
    targets.update_angles(0.1, 0.1, 5.0, 0.1, 0.1, T0)
    assert targets.poll(T0) == []
    assert targets.stats.landing_skipped_no_identity == 1
    targets.set_identity(7, 101)
    (m,) = _wire(targets.poll(T0 + 100_000))
    assert (m.get_srcSystem(), m.get_srcComponent()) == (7, 101)


def test_both_outputs_together_from_their_own_ids() -> None:
    targets = TargetOutputs(dataclasses.replace(_follow_cfg(), landing_target=True))
    got = _run(targets, duration_us=1_000_000, angles=(0.0, 0.0, 20.0, 0.1, 0.1))
    kinds = {(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for _, m in got}
    assert kinds == {("FOLLOW_TARGET", *FOLLOW), ("LANDING_TARGET", *OWN)}
    targets.clear()
    assert targets.poll(T0 + 5_000_000) == []


# ---------------------------------------------------------------------------------------- angle helpers
INTR = Intrinsics.from_fov(640, 480, math.radians(70.0))


def _vehicle(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> VehicleState:
    return VehicleState(LAT, LON, ALT + 40.0, roll, pitch, yaw, T0)


def _r_ned_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_fixed_nadir_camera_angles_are_pixel_offsets() -> None:
    u, v = 500.0, 100.0   # right of centre, above it (= ahead of the vehicle)
    la = landing_angles_from_pixel(u, v, INTR, _vehicle(), box_w_px=40.0, box_h_px=20.0)
    assert la is not None
    assert la.angle_x_rad == pytest.approx(math.atan((u - INTR.cx) / INTR.fx))
    assert la.angle_y_rad == pytest.approx(math.atan((v - INTR.cy) / INTR.fy))
    assert la.angle_x_rad > 0 and la.angle_y_rad < 0      # right, and forward (angle_y positive = rear)
    assert la.size_x_rad == pytest.approx(2 * math.atan(20.0 / INTR.fx))
    assert landing_angles_from_pixel(math.nan, v, INTR, _vehicle()) is None
    assert landing_angles_from_pixel(u, v, INTR, _vehicle(), now_us=T0 + 400_000) is not None
    assert landing_angles_from_pixel(u, v, INTR, _vehicle(), now_us=T0 + 600_000) is None   # stale state
    gim = GimbalState.from_euler(0.0, -math.pi / 2 + 1e-9, 0.0, t_us=T0 - 700_000)
    assert landing_angles_from_pixel(u, v, INTR, _vehicle(), gim, now_us=T0) is None         # stale gimbal


@pytest.mark.parametrize(("att", "gimbal_euler"), [
    ((0.0, 0.0, 0.3), (0.0, -math.pi / 2 + 1e-9, 0.0)),           # level, gimbal straight down
    ((0.15, -0.1, 1.0), (0.0, -math.radians(80.0), 0.2)),        # rolled and pitched vehicle
    ((-0.2, 0.25, -2.5), (0.05, -math.radians(60.0), -0.4)),
])
@pytest.mark.parametrize("pixel", [(319.5, 239.5), (100.0, 400.0), (600.0, 30.0)])
def test_gimbal_camera_angles_reproduce_the_world_ray(att: tuple[float, float, float],
                                                      gimbal_euler: tuple[float, float, float],
                                                      pixel: tuple[float, float]) -> None:
    """Body-fixed angles from a stabilised gimbal: both stacks' reconstruction, rotated by the vehicle
    attitude (what they do with BODY_FRD), must give the pixel's ray in NED."""
    veh = _vehicle(*att)
    gim = GimbalState.from_euler(*gimbal_euler, t_us=T0)     # yaw relative to the heading
    la = landing_angles_from_pixel(*pixel, INTR, veh, gim)
    assert la is not None
    # truth: camera ray → gimbal FRD → NED with numpy, independently of mav_bridge.geo
    r_, p_, y_ = gimbal_euler
    r_gimbal = _r_ned_from_body(r_, p_, y_ + att[2])
    x_n, y_n = (pixel[0] - INTR.cx) / INTR.fx, (pixel[1] - INTR.cy) / INTR.fy
    truth = r_gimbal @ np.array([1.0, x_n, y_n])
    truth /= np.linalg.norm(truth)
    r_body = _r_ned_from_body(*att)
    for flavour, ray in ((LandingFlavour.ARDUPILOT, _ap_ray), (LandingFlavour.PX4, _px4_ray)):
        targets = TargetOutputs(_landing_cfg(landing_flavour=flavour))
        assert targets.update_angles(la.angle_x_rad, la.angle_y_rad, math.nan, 0.0, 0.0, T0)
        (m,) = _wire(targets.poll(T0))
        np.testing.assert_allclose(r_body @ ray(m), truth, atol=1e-5)


def test_angles_refused_for_rays_not_below_the_vehicle() -> None:
    assert landing_angles_from_frd(1.0, 0.0, 0.0) is None          # straight ahead
    assert landing_angles_from_frd(0.0, 0.0, -1.0) is None         # above
    assert landing_angles_from_frd(math.nan, 0.0, 1.0) is None
    gim = GimbalState.from_euler(0.0, 0.0, 0.0, t_us=T0)            # gimbal looking at the horizon
    assert landing_angles_from_pixel(319.5, 239.5, INTR, _vehicle(), gim) is None
