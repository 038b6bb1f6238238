"""The SITL-free mock autopilot: sans-IO core driven with injected time (messages go through real
MAVLink bytes), plus short real-UDP-loopback tests against pymavlink stubs and mav_bridge's camera."""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator, Callable
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav

from sim.camera import GimbalAttitude, VehiclePose
from sim.mock_autopilot import (
    CommandState,
    Direction,
    Flavour,
    GcsConfig,
    GimbalConfig,
    GimbalMode,
    LinkMode,
    MockAutopilot,
    MockAutopilotConfig,
    MockAutopilotRunner,
    MotionKind,
    Recorder,
    VehicleMotion,
    euler_from_quaternion,
    parse_mock_link,
    quaternion_from_euler,
    run_mock_autopilot,
)

NAN = math.nan
CLIENT = (1, 191)        # our "camera component / companion" test client
OTHER = (1, 192)         # a second client that never takes control
STEP_US = 1_000
CAMERA_HB = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


# ------------------------------------------------------------------------------------------ helpers
def wire(msg: Any, src: tuple[int, int]) -> Any:
    """Pack as ``src`` and decode again: the mock only ever sees real MAVLink 2 bytes."""
    tx = mav.MAVLink(None, src[0], src[1])
    rx = mav.MAVLink(None, 0, 0)
    out = rx.parse_buffer(bytes(msg.pack(tx, force_mavlink1=False)))
    assert out is not None
    assert len(out) == 1
    return out[0]


def cmd(command: int, *params: float, src: tuple[int, int] = CLIENT, target: tuple[int, int] = (1, 1),
        confirmation: int = 0) -> Any:
    p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
    return wire(mav.MAVLink_command_long_message(target[0], target[1], command, confirmation, *p), src)


def pitchyaw(pitch: float, yaw: float, pitch_rate: float, yaw_rate: float, *, flags: int = 0,
             src: tuple[int, int] = CLIENT, device_id: int = 0) -> Any:
    return wire(mav.MAVLink_gimbal_manager_set_pitchyaw_message(
        1, 1, flags, device_id, pitch, yaw, pitch_rate, yaw_rate), src)


def set_attitude(q: tuple[float, float, float, float], wx: float, wy: float, wz: float, *, flags: int = 0,
                 src: tuple[int, int] = CLIENT) -> Any:
    return wire(mav.MAVLink_gimbal_manager_set_attitude_message(1, 1, flags, 0, q, wx, wy, wz), src)


class Sim:
    """A mock driven on an injected clock, polled every millisecond."""

    def __init__(self, config: MockAutopilotConfig) -> None:
        self.mock = MockAutopilot(config)
        self.t_us = 0
        self.mock.poll(0)

    def run(self, seconds: float) -> None:
        end = self.t_us + round(seconds * 1e6)
        while self.t_us < end:
            self.t_us += STEP_US
            self.mock.poll(self.t_us)

    def send(self, msg: Any) -> list[Any]:
        return [o.msg for o in self.mock.handle(msg, self.t_us)]

    def ack(self, msg: Any) -> int:
        acks = [m for m in self.send(msg) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, acks
        assert (acks[0].target_system, acks[0].target_component) == (
            msg.get_srcSystem(), msg.get_srcComponent())
        return int(acks[0].result)

    @property
    def gimbal(self) -> GimbalAttitude:
        return self.mock.gimbal_attitude()


def sim_for(flavour: Flavour, **gimbal: Any) -> Sim:
    cfg = MockAutopilotConfig.for_flavour(flavour)
    assert cfg.gimbal is not None
    return Sim(replace(cfg, gimbal=replace(cfg.gimbal, **gimbal)))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Peer(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[bytes, tuple[str, int]]] = asyncio.Queue()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.queue.put_nowait((data, addr))


class UdpPeer:
    """A pymavlink endpoint on a loopback UDP socket (tests only)."""

    def __init__(self, ids: tuple[int, int], transport: asyncio.DatagramTransport, proto: _Peer) -> None:
        self.tx = mav.MAVLink(None, ids[0], ids[1])
        self.transport, self.proto = transport, proto
        self.addr: tuple[str, int] | None = None

    @property
    def port(self) -> int:
        return int(self.transport.get_extra_info("sockname")[1])

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        target = addr or self.addr
        assert target is not None
        self.transport.sendto(bytes(msg.pack(self.tx, force_mavlink1=False)), target)
        self.tx.seq = (self.tx.seq + 1) % 256

    async def recv(self) -> list[Any]:
        data, addr = await self.proto.queue.get()
        self.addr = addr
        rx = mav.MAVLink(None, 0, 0)
        rx.robust_parsing = True
        return [m for m in (rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


@contextlib.asynccontextmanager
async def udp_peer(ids: tuple[int, int], port: int = 0) -> AsyncIterator[UdpPeer]:
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(_Peer, local_addr=("127.0.0.1", port))
    try:
        yield UdpPeer(ids, transport, proto)
    finally:
        transport.close()


# ------------------------------------------------------------------------------------------ links
def test_parse_mock_link_strict() -> None:
    assert parse_mock_link("udpin://127.0.0.1:14550").mode is LinkMode.UDP_IN
    link = parse_mock_link("udpout://localhost:14551")
    assert (link.mode, link.host, link.port, link.url) == (LinkMode.UDP_OUT, "127.0.0.1", 14551,
                                                           "udpout://127.0.0.1:14551")
    assert parse_mock_link("udpin://[::1]:0").url == "udpin://[::1]:0"
    for bad in ("udp://127.0.0.1:1", "udpin:127.0.0.1:14550", "udpin://127.0.0.1", "tcpin://127.0.0.1:5",
                "udpin://0.0.0.0:14550", "udpout://10.0.0.1:14550", "udpout://127.0.0.1:0",
                "udpin://127.0.0.1:70000", "udpin://127.0.0.1:1/x", "udpin://example.com:5"):
        with pytest.raises(ValueError, match=r"mock link|loopback|port"):
            parse_mock_link(bad)


# ------------------------------------------------------------------------------------------ vehicle
@pytest.mark.parametrize("flavour", list(Flavour))
def test_vehicle_streams_at_configured_rates(flavour: Flavour) -> None:
    cfg = MockAutopilotConfig.for_flavour(flavour)
    assert cfg.vehicle is not None
    cfg = replace(cfg, vehicle=replace(cfg.vehicle, attitude_interval_us=50_000,
                                       global_position_interval_us=100_000))
    s = Sim(cfg)
    s.run(4.0)
    rec, window = s.mock.recorder, {"since_us": 1_000_000, "until_us": 4_000_000}
    assert rec.rate_hz("ATTITUDE", Direction.TX, **window) == pytest.approx(20.0, rel=0.1)
    assert rec.rate_hz("GLOBAL_POSITION_INT", Direction.TX, **window) == pytest.approx(10.0, rel=0.1)
    assert rec.rate_hz("HEARTBEAT", Direction.TX, source=(1, 1), **window) == pytest.approx(1.0, rel=0.1)
    assert rec.rate_hz("GIMBAL_DEVICE_ATTITUDE_STATUS", Direction.TX, **window) == pytest.approx(10, rel=0.1)
    assert rec.rate_hz("GIMBAL_MANAGER_STATUS", Direction.TX, **window) == pytest.approx(5.0, rel=0.1)
    hb = rec.last("HEARTBEAT", Direction.TX, source=(1, 1))
    assert hb is not None
    assert hb.msg.type == mav.MAV_TYPE_QUADROTOR
    expected_ap = mav.MAV_AUTOPILOT_ARDUPILOTMEGA if flavour is Flavour.ARDUPILOT else mav.MAV_AUTOPILOT_PX4
    assert hb.msg.autopilot == expected_ap
    assert hb.msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if flavour is Flavour.PX4:   # PX4: MAVLink gimbal device with its own heartbeat; TIMESYNC requests
        dev = rec.last("HEARTBEAT", Direction.TX, source=(1, 154))
        assert dev is not None
        assert dev.msg.type == mav.MAV_TYPE_GIMBAL
        assert rec.count("TIMESYNC", Direction.TX) >= 3
        assert rec.count("HOME_POSITION", Direction.TX) >= 1
    else:
        assert rec.count("HEARTBEAT", Direction.TX, source=(1, 154)) == 0


def test_vehicle_circle_kinematics_and_pose() -> None:
    motion = VehicleMotion(kind=MotionKind.CIRCLE, speed_m_s=10.0, radius_m=40.0, course_deg=0.0)
    s = Sim(MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT).with_vehicle_motion(motion))
    period_s = 2 * math.pi * 40.0 / 10.0
    s.run(period_s / 4)                       # a quarter circle clockwise from heading north
    pose = s.mock.vehicle_pose()
    assert isinstance(pose, VehiclePose)
    assert (pose.north_m, pose.east_m, pose.down_m) == pytest.approx((40.0, 40.0, -50.0), abs=0.3)
    assert pose.yaw_rad == pytest.approx(math.pi / 2, abs=0.01)
    assert pose.roll_rad > 0                  # banked into a right turn
    gpi = s.mock.recorder.last("GLOBAL_POSITION_INT", Direction.TX)
    assert gpi is not None
    assert gpi.msg.relative_alt == 50_000
    assert abs(gpi.msg.hdg - 9000) < 200
    lat, lon = s.mock.vehicle_lat_lon()
    assert lat > 47.397742
    assert lon > 8.545594
    assert math.hypot(gpi.msg.vx, gpi.msg.vy) == pytest.approx(1000, abs=5)


def test_line_motion_and_requests() -> None:
    motion = VehicleMotion(kind=MotionKind.LINE, speed_m_s=5.0, course_deg=90.0)
    s = Sim(MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT).with_vehicle_motion(motion))
    s.run(2.0)
    assert s.mock.vehicle_pose().east_m == pytest.approx(10.0, abs=0.01)
    replies = s.send(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "HOME_POSITION"]
    assert replies[1].latitude == round(47.397742e7)
    replies = s.send(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert replies[1].capabilities & mav.MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER
    assert s.ack(cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 20_000)) == 0
    t0 = s.t_us
    s.run(1.0)
    assert s.mock.recorder.rate_hz("ATTITUDE", Direction.TX, since_us=t0, until_us=s.t_us) \
        == pytest.approx(50, rel=0.1)
    assert s.ack(cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)) == 0
    t1 = s.t_us
    s.run(0.5)
    assert s.mock.recorder.count("ATTITUDE", Direction.TX, since_us=t1 + 1) == 0
    # the autopilot answers unknown commands UNSUPPORTED (a TRACK_* sent to the FC, as ArduPilot does),
    # TIMESYNC requests, and does not answer commands for other components
    assert s.ack(cmd(mav.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.5, 0.1)) == mav.MAV_RESULT_UNSUPPORTED
    assert s.send(cmd(mav.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.5, target=(1, 100))) == []
    assert s.send(cmd(mav.MAV_CMD_REQUEST_MESSAGE, 30, target=(2, 1))) == []
    reply = s.send(wire(mav.MAVLink_timesync_message(0, 123456), CLIENT))
    assert reply[0].get_type() == "TIMESYNC"
    assert reply[0].ts1 == 123456
    assert reply[0].tc1 > 0


# ------------------------------------------------------------------------------------------ gimbal
def test_px4_arbitration_ignores_and_denies_non_primary() -> None:
    s = sim_for(Flavour.PX4)
    rates = set_attitude((NAN, NAN, NAN, NAN), NAN, 0.5, 0.0)
    s.send(rates)                                 # nobody in control yet → ignored
    s.run(0.5)
    assert s.gimbal.pitch_rad == pytest.approx(0.0, abs=1e-9)
    # take primary control with explicit own ids
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, *CLIENT, -1, -1, 0, 0, 0)) == 0
    status = s.mock.recorder.last("GIMBAL_MANAGER_STATUS", Direction.TX)
    assert status is not None
    assert (status.msg.primary_control_sysid, status.msg.primary_control_compid) == CLIENT
    assert status.msg.gimbal_device_id == 154
    # a non-primary sender: setpoints ignored, commands DENIED
    s.send(set_attitude((NAN, NAN, NAN, NAN), NAN, -0.5, 0.0, src=OTHER))
    s.run(0.3)
    assert s.gimbal.pitch_rad == pytest.approx(0.0, abs=1e-9)
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -20, 0, NAN, NAN, 0, 0, 0, src=OTHER)) \
        == mav.MAV_RESULT_DENIED
    assert s.mock.gimbal is not None
    assert s.mock.gimbal.stats.ignored["set_attitude_not_primary"] == 2
    # PX4 has no handler for GIMBAL_MANAGER_SET_PITCHYAW, even from the primary
    s.send(pitchyaw(NAN, NAN, 0.5, 0.0))
    s.run(0.3)
    assert s.gimbal.pitch_rad == pytest.approx(0.0, abs=1e-9)
    assert s.mock.gimbal.stats.ignored["set_pitchyaw_unsupported"] == 1
    # the primary: NaN quaternion + angular velocities → rate control
    s.send(set_attitude((NAN, NAN, NAN, NAN), NAN, -0.5, 0.2))
    s.run(1.0)
    assert s.gimbal.pitch_rad == pytest.approx(-0.5 * (1.0 - 0.05), abs=0.02)
    assert s.gimbal.yaw_rad == pytest.approx(0.2 * (1.0 - 0.05), abs=0.02)
    # the primary's DO_GIMBAL_MANAGER_PITCHYAW (angles in deg) is accepted
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -30, 10, NAN, NAN, 0, 0, 0)) == 0
    s.run(2.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(-30, abs=0.2)
    assert math.degrees(s.gimbal.yaw_rad) == pytest.approx(10, abs=0.2)
    # -2 means PX4 itself, not the sender; -3 from a non-controller changes nothing
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1, src=OTHER)) == 0
    assert s.mock.gimbal.primary == CLIENT
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)) == 0
    assert s.mock.gimbal.primary == (1, 1)
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, *CLIENT, -1, -1)) == 0
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1)) == 0   # release
    assert s.mock.gimbal.primary == (0, 0)
    denied = cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 0, NAN, NAN, 0, 0, 0)
    assert s.ack(denied) == mav.MAV_RESULT_DENIED


def test_ardupilot_pitchyaw_rates_limits_and_lag() -> None:
    s = sim_for(Flavour.ARDUPILOT, max_rate_deg_s=60.0, response_lag_s=0.1)
    # ArduPilot does not filter by control: setpoints work before anyone configured
    s.send(pitchyaw(NAN, NAN, math.radians(-30), math.radians(20)))
    s.run(0.1)                                          # one lag time constant: ~63 % of the rate
    g = s.mock.gimbal
    assert g is not None
    expected = math.radians(-30) * (1 - math.exp(-1))
    assert g.device.state().pitch_rate_rad_s == pytest.approx(expected, rel=0.05)
    s.run(0.9)
    st = g.device.state()
    assert st.mode is GimbalMode.RATE
    assert st.pitch_rate_rad_s == pytest.approx(math.radians(-30), rel=0.01)
    assert st.yaw_rate_rad_s == pytest.approx(math.radians(20), rel=0.01)
    # angle after 1 s at rate r with lag tau: r * (1 - tau (1 - e^{-1/tau}))
    assert math.degrees(st.pitch_rad) == pytest.approx(-30 * (1 - 0.1), abs=0.3)
    # a rate above the limit is clamped, and the angle stops at the pitch limit (-90°)
    s.send(pitchyaw(NAN, NAN, math.radians(-200), 0.0))
    s.run(0.5)
    assert math.degrees(g.device.state().pitch_rate_rad_s) == pytest.approx(-60, abs=0.5)
    s.run(2.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(-90.0, abs=1e-6)
    # all four values set → ignored; one rate missing → ignored
    before = s.gimbal
    s.send(pitchyaw(0.0, 0.0, 0.1, 0.1))
    s.send(pitchyaw(NAN, NAN, 0.3, NAN))
    assert g.stats.ignored["set_pitchyaw_angle_and_rate"] == 1
    assert g.stats.ignored["set_pitchyaw_incomplete"] == 1
    s.send(pitchyaw(NAN, NAN, 0.0, 0.0))
    s.run(0.5)
    assert s.gimbal.yaw_rad == pytest.approx(before.yaw_rad, abs=0.05)
    # angles → angle target, honouring the +30° pitch limit
    s.send(pitchyaw(math.radians(45), math.radians(-100), NAN, NAN))
    s.run(4.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(30.0, abs=0.01)
    assert math.degrees(s.gimbal.yaw_rad) == pytest.approx(-100.0, abs=0.1)


def test_ardupilot_configure_and_attitude_rules() -> None:
    s = sim_for(Flavour.ARDUPILOT)
    g = s.mock.gimbal
    assert g is not None
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)) == 0
    assert g.primary == CLIENT                          # -2 = the sender on ArduPilot
    s.send(pitchyaw(NAN, NAN, 0.2, 0.0, src=OTHER))     # not filtered by control
    assert g.stats.applied["set_pitchyaw_rate"] == 1
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, 0, -1, -1)) == 0
    assert g.primary == (0, 0)
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 300, 0)) == mav.MAV_RESULT_FAILED
    # SET_ATTITUDE: rates need x and y finite on ArduPilot (x, y, y check) — PX4-style x = NaN is ignored
    s.send(set_attitude((NAN, NAN, NAN, NAN), NAN, 0.3, 0.0))
    assert g.stats.ignored["set_attitude_rates_need_x_y"] == 1
    s.send(set_attitude(quaternion_from_euler(0.0, math.radians(-45), math.radians(30)), NAN, NAN, NAN))
    s.run(3.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(-45, abs=0.1)
    assert math.degrees(s.gimbal.yaw_rad) == pytest.approx(30, abs=0.1)
    # DO_GIMBAL_MANAGER_PITCHYAW: neither pair complete → FAILED; rates in deg/s
    incomplete = cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, NAN, 10, NAN, 5, 0, 0, 0)
    assert s.ack(incomplete) == mav.MAV_RESULT_FAILED
    assert s.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, NAN, NAN, 10, 0, 0, 0, 0)) == 0
    s.run(1.0)
    assert math.degrees(g.device.state().pitch_rate_rad_s) == pytest.approx(10, rel=0.01)
    # unknown gimbal device id → FAILED
    bad_device = cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 0, NAN, NAN, 0, 0, 7)
    assert s.ack(bad_device) == mav.MAV_RESULT_FAILED


@pytest.mark.parametrize("flavour", list(Flavour))
def test_legacy_do_mount_control(flavour: Flavour) -> None:
    s = sim_for(flavour)
    # legacy mount control works from anyone on both stacks: p1 pitch, p3 yaw (deg), p7 mode
    assert s.ack(cmd(mav.MAV_CMD_DO_MOUNT_CONTROL, -40, 0, 25, 0, 0, 0,
                     mav.MAV_MOUNT_MODE_MAVLINK_TARGETING, src=OTHER)) == 0
    s.run(3.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(-40, abs=0.1)
    assert math.degrees(s.gimbal.yaw_rad) == pytest.approx(25, abs=0.1)
    assert s.ack(cmd(mav.MAV_CMD_DO_MOUNT_CONTROL, -10, NAN, NAN, NAN, NAN, NAN, NAN)) == 0  # NaN: keep yaw
    s.run(3.0)
    assert math.degrees(s.gimbal.pitch_rad) == pytest.approx(-10, abs=0.1)
    assert math.degrees(s.gimbal.yaw_rad) == pytest.approx(25, abs=0.1)
    assert s.ack(cmd(mav.MAV_CMD_DO_MOUNT_CONTROL, 0, 0, 0, 0, 0, 0, mav.MAV_MOUNT_MODE_NEUTRAL)) == 0
    assert s.mock.gimbal is not None
    assert s.mock.gimbal.device.state().mode is GimbalMode.NEUTRAL
    assert s.ack(cmd(mav.MAV_CMD_DO_MOUNT_CONTROL, 0, 0, 0, 0, 0, 0, 99)) == mav.MAV_RESULT_FAILED


def test_attitude_status_flags_and_frames() -> None:
    motion = VehicleMotion(kind=MotionKind.HOVER, yaw_deg=90.0)
    # ArduPilot: sent by the autopilot (1/1), gimbal_device_id 1, vehicle-frame yaw, NaN rates
    ap = Sim(MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT).with_vehicle_motion(motion))
    ap.send(pitchyaw(math.radians(-20), math.radians(30), NAN, NAN, flags=mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
    ap.run(3.0)
    st = ap.mock.recorder.last("GIMBAL_DEVICE_ATTITUDE_STATUS", Direction.TX)
    assert st is not None
    assert (st.src_system, st.src_component, st.msg.gimbal_device_id) == (1, 1, 1)
    assert st.msg.flags & mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    assert not st.msg.flags & mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
    assert math.isnan(st.msg.angular_velocity_y)
    _, pitch, yaw = euler_from_quaternion(tuple(st.msg.q))
    assert math.degrees(pitch) == pytest.approx(-20, abs=0.1)
    assert math.degrees(yaw) == pytest.approx(30 - 90, abs=0.1)       # earth 30° seen from heading 90°
    earth = ap.mock.gimbal_attitude(earth_frame=True)
    assert earth.yaw_in_earth_frame
    assert math.degrees(earth.yaw_rad) == pytest.approx(30, abs=0.1)
    # PX4 / MAVLink device (1/154): earth-frame flags while yaw-locked, delta_yaw = heading
    px = Sim(MockAutopilotConfig.for_flavour(Flavour.PX4).with_vehicle_motion(motion))
    px.ack(cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, *CLIENT, -1, -1))
    px.send(set_attitude(quaternion_from_euler(0, math.radians(-20), math.radians(30)), NAN, NAN, NAN,
                         flags=mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK))
    px.run(3.0)
    st = px.mock.recorder.last("GIMBAL_DEVICE_ATTITUDE_STATUS", Direction.TX)
    assert st is not None
    assert (st.src_system, st.src_component, st.msg.gimbal_device_id) == (1, 154, 0)
    want = mav.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mav.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
    assert st.msg.flags & want == want
    assert not st.msg.flags & mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    assert st.msg.delta_yaw == pytest.approx(math.pi / 2, abs=1e-3)
    assert st.msg.angular_velocity_z == pytest.approx(0.0, abs=1e-3)
    _, pitch, yaw = euler_from_quaternion(tuple(st.msg.q))
    assert math.degrees(yaw) == pytest.approx(30, abs=0.1)
    body = px.mock.gimbal_attitude()
    assert math.degrees(body.yaw_rad) == pytest.approx(-60, abs=0.1)
    # device / manager information on request
    replies = px.send(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION,
                          target=(1, 154)))
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "GIMBAL_DEVICE_INFORMATION"]
    replies = px.send(cmd(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION))
    info = replies[1]
    assert info.pitch_min == pytest.approx(-math.pi / 2)
    assert info.cap_flags & mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK


def test_rate_setpoint_in_earth_frame_compensates_vehicle_turn() -> None:
    motion = VehicleMotion(kind=MotionKind.CIRCLE, speed_m_s=10.0, radius_m=20.0)   # 0.5 rad/s turn
    cfg = MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT).with_vehicle_motion(motion)
    s = Sim(cfg)
    s.send(pitchyaw(NAN, NAN, 0.0, 0.0, flags=mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK))   # hold north
    s.run(1.0)
    e0 = s.mock.gimbal_attitude(earth_frame=True).yaw_rad
    s.run(1.0)
    e1 = s.mock.gimbal_attitude(earth_frame=True).yaw_rad
    assert e1 == pytest.approx(e0, abs=0.01)
    assert s.mock.gimbal.device.state().yaw_rate_rad_s == pytest.approx(-0.5, abs=0.01)  # type: ignore[union-attr]


# ------------------------------------------------------------------------------------------ GCS (sans-IO)
def gcs_sim(**gcs: Any) -> Sim:
    return Sim(MockAutopilotConfig(vehicle=None, gimbal=None, gcs=GcsConfig(**gcs)))


def test_gcs_retries_then_times_out() -> None:
    s = gcs_sim(ack_timeout_us=200_000, command_retries=2)
    camera_hb = wire(CAMERA_HB, (1, 100))
    s.send(camera_hb)
    s.run(1.0)
    assert s.mock.gcs is not None
    handle = s.mock.gcs.commands[0]
    assert handle.command == mav.MAV_CMD_REQUEST_MESSAGE
    assert handle.state is CommandState.TIMED_OUT
    assert handle.attempts == 3
    sent = s.mock.recorder.messages("COMMAND_LONG", Direction.TX, command=mav.MAV_CMD_REQUEST_MESSAGE,
                                    target=(1, 100))
    assert [m.msg.confirmation for m in sent[:3]] == [0, 1, 2]
    assert [m.t_us - sent[0].t_us for m in sent[:3]] == [0, 200_000, 400_000]
    assert s.mock.gcs.cameras[(1, 100)].cycles >= 2          # a new discovery cycle started
    s.run(3.0)
    assert s.mock.gcs.cameras[(1, 100)].discovery_failed
    assert s.mock.recorder.count("COMMAND_LONG", Direction.TX) == 9          # 3 cycles x 3 attempts


def test_gcs_in_progress_and_unmatched_acks() -> None:
    s = gcs_sim(ack_timeout_us=100_000, discover_cameras=False)
    assert s.mock.gcs is not None
    h = s.mock.gcs.send_command((1, 100), mav.MAV_CMD_CAMERA_STOP_TRACKING, 0)
    s.run(0.01)
    ack = mav.MAVLink_command_ack_message(mav.MAV_CMD_CAMERA_STOP_TRACKING, mav.MAV_RESULT_IN_PROGRESS, 50, 0,
                                          255, 190)
    s.send(wire(ack, (1, 100)))
    s.run(0.5)
    assert h.state is CommandState.IN_PROGRESS
    assert h.attempts == 1                                    # no retransmission while in progress
    s.send(wire(mav.MAVLink_command_ack_message(2004, 0, 0, 0, 255, 190), (1, 100)))   # not ours
    assert s.mock.gcs.unmatched_acks == 1
    s.send(wire(mav.MAVLink_command_ack_message(mav.MAV_CMD_CAMERA_STOP_TRACKING, 0, 0, 0, 255, 190),
                (1, 100)))
    assert h.accepted


# ------------------------------------------------------------------------------------------ recorder
def test_recorder_queries() -> None:
    s = Sim(MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT))
    s.run(1.0)
    s.ack(cmd(mav.MAV_CMD_REQUEST_MESSAGE, 30))
    rec = s.mock.recorder
    assert rec.count("COMMAND_LONG", Direction.RX) == 1
    assert rec.counts(Direction.RX) == {"COMMAND_LONG": 1}
    ack = rec.last("COMMAND_ACK", Direction.TX, command=mav.MAV_CMD_REQUEST_MESSAGE)
    assert ack is not None
    assert (ack.target_system, ack.target_component, ack.msg.result) == (*CLIENT, 0)
    assert rec.messages("COMMAND_LONG", source=CLIENT)[0].target_component == 1
    ts = [e.t_us for e in rec]
    assert ts == sorted(ts)
    assert rec.messages(since_us=500_000, until_us=500_001, name="ATTITUDE")[0].t_us == 500_000
    assert rec.messages(where=lambda e: e.name == "ATTITUDE" and e.msg.time_boot_ms == 100)
    with pytest.raises(ValueError, match="empty window"):
        rec.rate_hz("ATTITUDE", Direction.TX, since_us=5, until_us=5)
    small = Recorder(limit=3)
    for i in range(5):
        small.record(i, Direction.TX, mav.MAVLink_timesync_message(0, i), source=(1, 1))
    assert len(small) == 3
    assert small.dropped == 2
    assert [e.msg.ts1 for e in small] == [2, 3, 4]


# ------------------------------------------------------------------------------------------ real sockets
async def _until(pred: Callable[[], bool], peer: UdpPeer, on_msg: Callable[[Any], None], timeout_s: float,
                 ) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():
            for m in await peer.recv():
                on_msg(m)


def test_real_udp_streams_and_garbage() -> None:
    async def go() -> tuple[dict[str, int], int, int]:
        port = free_udp_port()
        cfg = MockAutopilotConfig.for_flavour(Flavour.PX4)
        async with udp_peer(CLIENT) as peer:
            mock = MockAutopilot(cfg)
            async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{port}") as runner:
                # garbage and a truncated frame first: the mock keeps running
                peer.transport.sendto(b"\xfd\x09\x00garbage", ("127.0.0.1", port))
                hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4, 3)
                frame = bytes(hb.pack(peer.tx, force_mavlink1=False))
                peer.transport.sendto(frame[:7], ("127.0.0.1", port))
                peer.send(hb, ("127.0.0.1", port))
                counts: dict[str, int] = {}
                t0 = asyncio.get_running_loop().time()

                def count(m: Any) -> None:
                    if asyncio.get_running_loop().time() - t0 >= 0.2:
                        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
                await _until(lambda: asyncio.get_running_loop().time() - t0 > 1.2, peer, count, 2.0)
                return counts, runner.stats.bad_frames, mock.recorder.count("HEARTBEAT", Direction.RX)
    counts, bad, hb_rx = asyncio.run(go())
    assert counts["ATTITUDE"] == pytest.approx(10, abs=2)      # 10 Hz over ~1 s of wall time
    assert counts["GLOBAL_POSITION_INT"] == pytest.approx(5, abs=1)
    assert bad >= 1
    assert hb_rx == 1


def test_gcs_against_pymavlink_camera_stub_with_dropped_command() -> None:
    """Mock (autopilot + GCS) listens on udpin; a pymavlink camera stub sends from its own socket."""

    async def go() -> tuple[MockAutopilot, list[Any]]:
        port = free_udp_port()
        cfg = MockAutopilotConfig(vehicle=None, gimbal=None,
                                  gcs=GcsConfig(ack_timeout_us=150_000, camera_info_timeout_us=300_000))
        mock = MockAutopilot(cfg)
        seen: list[Any] = []
        dropped = {"track": False}
        url = f"udpin://127.0.0.1:{port}"
        async with udp_peer((1, 100)) as cam, MockAutopilotRunner(mock, url) as runner:
            dest = ("127.0.0.1", port)
            cam.send(CAMERA_HB, dest)

            def camera(m: Any) -> None:
                if m.get_type() != "COMMAND_LONG" or (m.target_system, m.target_component) != (1, 100):
                    return
                seen.append(m)
                if m.command == mav.MAV_CMD_CAMERA_TRACK_RECTANGLE and not dropped["track"]:
                    dropped["track"] = True       # lose the first transmission
                    return
                cam.send(mav.MAVLink_command_ack_message(m.command, 0, 0, 0, 255, 190), dest)
                if m.command == mav.MAV_CMD_REQUEST_MESSAGE and m.param1 == 259:
                    cam.send(mav.MAVLink_camera_information_message(
                        0, b"stub".ljust(32, b"\0"), b"cam".ljust(32, b"\0"), 0, NAN, NAN, NAN, 640, 480, 0,
                        mav.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE, 0, b""), dest)

            async def camera_loop() -> None:
                while True:
                    for m in await cam.recv():
                        camera(m)

            task = asyncio.create_task(camera_loop())
            try:
                assert mock.gcs is not None
                await runner.wait_until(lambda: bool(mock.gcs and mock.gcs.cameras.get((1, 100))
                                                     and mock.gcs.cameras[(1, 100)].discovered), 2.0)
                handle = mock.gcs.track_rectangle((1, 100), 0.4, 0.4, 0.6, 0.6)
                await runner.wait_command(handle, 2.0)
                assert handle.accepted
                assert handle.attempts == 2
                interval = mock.gcs.last_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL)
                assert interval is not None
                await runner.wait_command(interval, 2.0)
                stop = mock.gcs.stop_tracking((1, 100))
                await runner.wait_command(stop, 2.0)
                off = mock.gcs.last_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL)
                assert off is not None
                await runner.wait_command(off, 2.0)
            finally:
                task.cancel()
                await asyncio.wait([task])
        return mock, seen

    mock, seen = asyncio.run(go())
    order = [(m.command, m.confirmation, m.param1, m.param2) for m in seen]
    assert order[0][:3] == (mav.MAV_CMD_REQUEST_MESSAGE, 0, 259)
    tracks = [o for o in order if o[0] == mav.MAV_CMD_CAMERA_TRACK_RECTANGLE]
    assert [t[1] for t in tracks] == [0, 1]                       # retransmitted with confirmation + 1
    intervals = [(o[2], o[3]) for o in order if o[0] == mav.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert intervals == [(275, 500_000), (275, -1)]              # QGC: 2 Hz after track, -1 after stop
    rect_idx = max(i for i, o in enumerate(order) if o[0] == mav.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    first_interval = next(i for i, o in enumerate(order) if o[0] == mav.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert first_interval > rect_idx
    acks = mock.recorder.messages("COMMAND_ACK", Direction.RX, command=mav.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert [a.msg.result for a in acks] == [0]
    assert mock.recorder.count("CAMERA_INFORMATION", Direction.RX) == 1


@pytest.mark.parametrize(("mock_mode", "flavour"), [("udpout", Flavour.ARDUPILOT), ("udpin", Flavour.PX4)])
def test_against_mav_bridge_camera_component(mock_mode: str, flavour: Flavour) -> None:
    """The mock (autopilot + gimbal + GCS) against our own camera component over real loopback UDP."""
    mav_bridge = pytest.importorskip("mav_bridge")

    async def go() -> tuple[Any, MockAutopilot]:
        port = free_udp_port()
        # udpin on the mock: the camera must speak first, so it is configured with the sysid
        sysid = 1 if mock_mode == "udpin" else None
        cam = mav_bridge.CameraComponent(mav_bridge.CameraConfig(system_id=sysid))
        cam_url = f"udpin://127.0.0.1:{port}" if mock_mode == "udpout" else f"udpout://127.0.0.1:{port}"
        base = MockAutopilotConfig.for_flavour(flavour, gcs=True)
        mock = MockAutopilot(replace(base, gcs=GcsConfig(ack_timeout_us=300_000)))
        loop = asyncio.get_running_loop()

        def now_us() -> int:
            return round(loop.time() * 1e6)

        cam_link = mav_bridge.parse_link_url(cam_url)
        async with mav_bridge.open_transport(cam_link, mav_bridge.Codec(1, 100)) as link:
            async def camera_loop() -> None:
                while True:
                    try:
                        async with asyncio.timeout(0.02):
                            msg = await link.recv()
                        outs = cam.handle(msg, now_us())
                    except TimeoutError:
                        outs = []
                    outs += cam.poll(now_us())
                    for out in outs:
                        link.send(out, source=cam.source)

            task = asyncio.create_task(camera_loop())
            try:
                async with MockAutopilotRunner(mock, f"{mock_mode}://127.0.0.1:{port}") as runner:
                    gcs = mock.gcs
                    assert gcs is not None
                    await runner.wait_until(
                        lambda: (1, 100) in gcs.cameras and gcs.cameras[(1, 100)].discovered, 2.5)
                    handle = gcs.track_rectangle((1, 100), 0.4, 0.4, 0.6, 0.6)
                    await runner.wait_command(handle, 1.5)
                    interval = gcs.last_command(mav.MAV_CMD_SET_MESSAGE_INTERVAL)
                    assert interval is not None
                    await runner.wait_command(interval, 1.5)
                    # on udpin the mock's first heartbeat had no peer yet; the next one comes at 1 Hz
                    await runner.wait_until(lambda: cam.autopilot is not None, 1.5)
            finally:
                task.cancel()
                await asyncio.wait([task])
        return cam, mock

    cam, mock = asyncio.run(go())
    gcs = mock.gcs
    assert gcs is not None
    info = gcs.cameras[(1, 100)].information
    assert info is not None
    assert info.flags & mav.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    track = gcs.last_command(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert track is not None
    assert track.accepted
    assert cam.stream_interval_us(275) == 500_000
    assert cam.autopilot is not None                  # the camera saw our vehicle heartbeat
    assert cam.system_id == 1


def test_run_mock_autopilot_entry_point() -> None:
    async def go() -> MockAutopilot:
        port = free_udp_port()
        async with udp_peer(CLIENT, port) as peer:
            run = asyncio.create_task(run_mock_autopilot(
                MockAutopilotConfig.for_flavour(Flavour.ARDUPILOT), f"udpout://127.0.0.1:{port}",
                duration_s=0.6))
            types: set[str] = set()
            await _until(lambda: "GLOBAL_POSITION_INT" in types, peer, lambda m: types.add(m.get_type()), 1.5)
            return await asyncio.wait_for(run, 1.5)
    mock = asyncio.run(go())
    assert mock.recorder.count("HEARTBEAT", Direction.TX, source=(1, 1)) >= 1
    with pytest.raises(ValueError, match="mock link"):
        asyncio.run(run_mock_autopilot(MockAutopilotConfig(), "tcp://127.0.0.1:1", duration_s=0.1))


def test_config_validation() -> None:
    assert Flavour.parse("PX4") is Flavour.PX4
    with pytest.raises(ValueError, match="unknown flavour"):
        Flavour.parse("inav")
    with pytest.raises(ValueError, match="pitch"):
        GimbalConfig(pitch_min_deg=10, pitch_max_deg=0)
    with pytest.raises(ValueError, match="initial_pitch"):
        GimbalConfig(initial_pitch_deg=50)
    with pytest.raises(ValueError, match="CIRCLE"):
        VehicleMotion(kind=MotionKind.CIRCLE, radius_m=0)
    with pytest.raises(ValueError, match="GCS"):
        MockAutopilotConfig(gcs=GcsConfig(system_id=1, component_id=1))
    with pytest.raises(RuntimeError, match="vehicle role"):
        MockAutopilot(MockAutopilotConfig(vehicle=None)).vehicle_pose()
