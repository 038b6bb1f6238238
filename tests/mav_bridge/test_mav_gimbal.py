"""Gimbal-manager client: exact messages per flavour (decoded by an independent pymavlink), control
arbitration with retries, stream rate, and the PID in a closed loop with a simulated gimbal."""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    Codec,
    ControlState,
    GimbalConfig,
    GimbalController,
    GimbalFlavour,
    MavMessage,
    flavour_from_autopilot,
)

NAN = math.nan
HFOV = math.radians(60.0)
VFOV = math.radians(47.0)


class Autopilot:
    """The gimbal manager's side: an independent pymavlink instance (sysid 1, compid 1)."""

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        return [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


class Rig:
    def __init__(self, **cfg: object) -> None:
        cfg.setdefault("hfov_rad", HFOV)
        cfg.setdefault("vfov_rad", VFOV)
        self.ctrl = GimbalController(GimbalConfig(**cfg))  # type: ignore[arg-type]
        self.codec = Codec(1, 100)
        self.ap = Autopilot()
        self.now_us = 1_000_000

    def out(self, msgs: list[MavMessage]) -> list[mavlink2.MAVLink_message]:
        data = b"".join(self.codec.encode(m, source=self.ctrl.source) for m in msgs)
        return self.ap.parse(data)

    def feed(self, msg: mavlink2.MAVLink_message, src: tuple[int, int] = (1, 1),
             ) -> list[mavlink2.MAVLink_message]:
        mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        out: list[MavMessage] = []
        for m in self.codec.feed(bytes(msg.pack(mav))):
            out += self.ctrl.handle(m, self.now_us)
        return self.out(out)

    def heartbeat(self, autopilot: int) -> list[mavlink2.MAVLink_message]:
        return self.feed(mavlink2.MAVLink_heartbeat_message(2, autopilot, 0, 0, 4, 3))

    def ack(self, command: int = 1001, result: int = 0) -> list[mavlink2.MAVLink_message]:
        return self.feed(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, 1, 100))

    def start(self) -> list[mavlink2.MAVLink_message]:
        return self.out(self.ctrl.start(self.now_us))

    def step(self, ex: float, ey: float, valid: bool = True, coasting: bool = False,
             ) -> list[mavlink2.MAVLink_message]:
        return self.out(self.ctrl.step(ex, ey, self.now_us, valid, coasting=coasting))


def _started(flavour: str) -> Rig:
    rig = Rig()
    rig.heartbeat({"ardupilot": 3, "px4": 12}[flavour])
    rig.start()
    rig.ack()
    assert rig.ctrl.state is ControlState.IN_CONTROL
    return rig


# ------------------------------------------------------------------------------------------- flavours
def test_flavour_from_heartbeat_and_config() -> None:
    assert flavour_from_autopilot(3) is GimbalFlavour.ARDUPILOT
    assert flavour_from_autopilot(12) is GimbalFlavour.PX4
    assert flavour_from_autopilot(8) is None
    rig = Rig()
    assert rig.start() == []                         # ids and flavour unknown: wait
    assert rig.ctrl.state is ControlState.WAITING_IDS
    # a GCS heartbeat is not the vehicle
    assert rig.feed(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), src=(255, 190)) == []
    got = rig.heartbeat(12)
    assert rig.ctrl.flavour is GimbalFlavour.PX4
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    cfg_rig = Rig(flavour=GimbalFlavour.MOUNT_LEGACY, system_id=1, target_system=1)
    cfg_rig.heartbeat(3)                             # configured flavour wins over the heartbeat
    assert cfg_rig.ctrl.flavour is GimbalFlavour.MOUNT_LEGACY


def test_configure_once_with_explicit_ids_then_release() -> None:
    rig = Rig()
    rig.heartbeat(3)
    (cfg,) = rig.start()
    assert cfg.get_type() == "COMMAND_LONG"
    assert (cfg.get_srcSystem(), cfg.get_srcComponent()) == (1, 100)
    assert (cfg.target_system, cfg.target_component, cfg.command) == (1, 1, 1001)
    assert [cfg.param1, cfg.param2, cfg.param3, cfg.param4, cfg.param7] == [1, 100, -1, -1, 0]
    assert cfg.confirmation == 0
    rig.ack()
    assert rig.ctrl.state is ControlState.IN_CONTROL
    kinds: collections.Counter[str] = collections.Counter()
    for _ in range(300):                              # 3 s of frames: no second CONFIGURE
        kinds.update(m.get_type() for m in rig.step(0.1, 0.0))
        rig.now_us += 10_000
    assert kinds["COMMAND_LONG"] == 0
    assert rig.ctrl.stats.configure_sent == 1
    stop = rig.out(rig.ctrl.stop(rig.now_us))
    assert [m.get_type() for m in stop] == ["GIMBAL_MANAGER_SET_PITCHYAW", "COMMAND_LONG"]
    assert (stop[0].pitch_rate, stop[0].yaw_rate) == (0.0, 0.0)
    rel = stop[1]
    assert (rel.command, rel.param1, rel.param2, rel.param3, rel.param4) == (1001, -3, -3, -1, -1)
    assert rig.ctrl.state is ControlState.RELEASING
    rig.ack()
    assert rig.ctrl.state is ControlState.RELEASED
    rig.now_us += 2_000_000
    assert rig.step(0.2, 0.0) == []                   # nothing streamed once released


def test_configure_retried_until_acked_and_bounded() -> None:
    rig = Rig(configure_retries=3, configure_timeout_us=1_000_000)
    rig.heartbeat(12)
    sent = [m for m in rig.start() if m.get_type() == "COMMAND_LONG"]
    for _ in range(600):                              # 6 s, never ACKed
        rig.now_us += 10_000
        sent += [m for m in rig.step(0.0, 0.0) if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]
    assert all(m.command == 1001 and m.param1 == 1 and m.param2 == 100 for m in sent)
    assert rig.ctrl.state is ControlState.FAILED
    assert rig.ctrl.stats.configure_gave_up == 1
    # an ACK on the second try stops the retries
    rig2 = Rig()
    rig2.heartbeat(12)
    rig2.start()
    rig2.now_us += 1_000_000
    assert [m.confirmation for m in rig2.step(0, 0) if m.get_type() == "COMMAND_LONG"] == [1]
    rig2.ack(result=0)
    rig2.now_us += 5_000_000
    assert [m for m in rig2.step(0, 0) if m.get_type() == "COMMAND_LONG"] == []
    assert rig2.ctrl.state is ControlState.IN_CONTROL
    # ACKs for other components / commands are not ours
    rig3 = Rig()
    rig3.heartbeat(3)
    rig3.start()
    rig3.feed(mavlink2.MAVLink_command_ack_message(1001, 0, 0, 0, 1, 101))
    rig3.feed(mavlink2.MAVLink_command_ack_message(1000, 0, 0, 0, 1, 100))
    assert rig3.ctrl.state is ControlState.REQUESTED
    # a manager status naming us as primary counts as success; someone else later = control lost
    rig3.feed(mavlink2.MAVLink_gimbal_manager_status_message(0, 0, 1, 1, 100, 0, 0))
    assert rig3.ctrl.state is ControlState.IN_CONTROL
    rig3.feed(mavlink2.MAVLink_gimbal_manager_status_message(0, 0, 1, 255, 190, 0, 0))
    assert rig3.ctrl.state is ControlState.FAILED
    assert rig3.ctrl.stats.control_lost == 1
    assert rig3.ctrl.primary_control == (255, 190)


def test_ardupilot_set_pitchyaw_fields() -> None:
    rig = _started("ardupilot")
    rig.now_us += 100_000
    got = rig.step(0.2, 0.1)
    (sp,) = [m for m in got if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]
    assert (sp.get_srcSystem(), sp.get_srcComponent()) == (1, 100)
    assert (sp.target_system, sp.target_component) == (1, 1)
    assert sp.gimbal_device_id == 0 and sp.flags == 0
    assert math.isnan(sp.pitch) and math.isnan(sp.yaw)
    assert math.isfinite(sp.pitch_rate) and math.isfinite(sp.yaw_rate)
    assert sp.yaw_rate > 0          # target right → yaw right
    assert sp.pitch_rate < 0        # target below → pitch down
    locked = Rig(yaw_lock=True)
    locked.heartbeat(3)
    locked.start()
    (sp2,) = [m for m in locked.step(0.1, 0.0) if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]
    assert sp2.flags == 16


def test_px4_set_attitude_fields() -> None:
    rig = _started("px4")
    rig.now_us += 100_000
    (sa,) = [m for m in rig.step(-0.2, -0.1) if m.get_type() == "GIMBAL_MANAGER_SET_ATTITUDE"]
    assert (sa.target_system, sa.target_component, sa.gimbal_device_id) == (1, 1, 0)
    assert sa.flags == 4 | 8        # ROLL_LOCK | PITCH_LOCK
    assert all(math.isnan(v) for v in sa.q)
    assert sa.angular_velocity_x == 0.0
    assert sa.angular_velocity_z < 0 and sa.angular_velocity_y > 0  # target left/up → yaw left, pitch up
    assert not [m for m in rig.step(0.1, 0.1) if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]


def test_legacy_mount_control_integrates_rates_into_angles() -> None:
    rig = Rig(flavour=GimbalFlavour.MOUNT_LEGACY)
    rig.heartbeat(3)
    assert rig.start() == []        # no CONFIGURE in gimbal v1
    # seed from the device: pitch -30 deg, yaw 10 deg (vehicle frame)
    p, y = math.radians(-30) / 2, math.radians(10) / 2
    q = [math.cos(p) * math.cos(y), -math.sin(p) * math.sin(y),
         math.sin(p) * math.cos(y), math.cos(p) * math.sin(y)]
    rig.feed(mavlink2.MAVLink_gimbal_device_attitude_status_message(0, 0, 0, 12 | 32, q, NAN, NAN, NAN, 0,
                                                                     NAN, NAN, 0), src=(1, 154))
    cmds = []
    for _ in range(50):
        cmds += [m for m in rig.step(0.2, 0.0) if m.get_type() == "COMMAND_LONG"]
        rig.now_us += 20_000
    assert len(cmds) == 25          # 25 Hz for 1 s
    first, last = cmds[0], cmds[-1]
    assert all(m.command == 205 and m.param7 == 2 and (m.target_system, m.target_component) == (1, 1)
               for m in cmds)
    assert first.param1 == pytest.approx(-30.0, abs=0.5)
    assert first.param3 == pytest.approx(10.0, abs=0.5)
    assert last.param3 > first.param3 + 10   # yawing right, as angles in deg
    assert last.param1 == pytest.approx(-30.0, abs=0.5)
    rig.ack(command=205)
    assert rig.ctrl.stats.mount_acks["ACCEPTED"] == 1


@pytest.mark.parametrize("rate_hz", [20.0, 25.0, 50.0])
def test_stream_rate_with_injected_clock(rate_hz: float) -> None:
    rig = Rig(rate_hz=rate_hz)
    rig.heartbeat(3)
    rig.start()
    rig.ack()
    n = 0
    t_end = rig.now_us + 4_000_000
    while rig.now_us < t_end:       # frames at 60 Hz, polls at 1 kHz in between
        msgs = rig.step(0.05, 0.0) if rig.now_us % 16_000 == 0 else rig.out(rig.ctrl.poll(rig.now_us))
        n += sum(m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW" for m in msgs)
        rig.now_us += 1_000
    assert abs(n / 4.0 - rate_hz) <= 0.1 * rate_hz
    with pytest.raises(ValueError, match=r"20\.\.50"):
        GimbalConfig(rate_hz=60.0)


# ------------------------------------------------------------------------------------------ closed loop
@dataclass
class SimGimbal:
    """Rate-controlled gimbal: setpoints applied after a transport delay, first-order rate lag, rate limit."""

    tau_s: float = 0.08
    max_rate_rad_s: float = 2.0
    delay_s: float = 0.04
    yaw: float = 0.0
    pitch: float = 0.0
    yaw_rate: float = 0.0
    pitch_rate: float = 0.0

    def __post_init__(self) -> None:
        self.queue: collections.deque[tuple[float, float, float]] = collections.deque()
        self.cmd = (0.0, 0.0)

    def receive(self, t_s: float, msg: mavlink2.MAVLink_message) -> None:
        if msg.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW":
            self.queue.append((t_s + self.delay_s, msg.yaw_rate, msg.pitch_rate))
        elif msg.get_type() == "GIMBAL_MANAGER_SET_ATTITUDE":
            self.queue.append((t_s + self.delay_s, msg.angular_velocity_z, msg.angular_velocity_y))

    def advance(self, t_s: float, dt_s: float) -> None:
        while self.queue and self.queue[0][0] <= t_s:
            _, y, p = self.queue.popleft()
            self.cmd = (y, p)
        a = dt_s / (self.tau_s + dt_s)
        lim = self.max_rate_rad_s
        self.yaw_rate += a * (max(-lim, min(lim, self.cmd[0])) - self.yaw_rate)
        self.pitch_rate += a * (max(-lim, min(lim, self.cmd[1])) - self.pitch_rate)
        self.yaw += self.yaw_rate * dt_s
        self.pitch += self.pitch_rate * dt_s


def _norm(angle: float, fov: float) -> float:
    return math.tan(angle) / (2 * math.tan(fov / 2))


def closed_loop(flavour: str, ex0: float, ey0: float, seconds: float = 4.0, fps: float = 30.0,
                target_yaw_rate_rad_s: float = 0.0, **cfg: object) -> list[tuple[float, float, float]]:
    """(t_s, ex, ey) per frame; the target starts at the angles of the initial error and then moves in
    yaw at ``target_yaw_rate_rad_s``."""
    rig = Rig(**cfg)
    rig.heartbeat({"ardupilot": 3, "px4": 12}[flavour])
    rig.start()
    rig.ack()
    gim = SimGimbal()
    tgt_yaw = math.atan(2 * ex0 * math.tan(HFOV / 2))
    tgt_pitch = -math.atan(2 * ey0 * math.tan(VFOV / 2))
    dt, t, next_frame = 0.002, 0.0, 0.0
    trace = []
    while t < seconds:
        if t >= next_frame - 1e-9:
            next_frame += 1 / fps
            ex = _norm(tgt_yaw + target_yaw_rate_rad_s * t - gim.yaw, HFOV)
            ey = _norm(-(tgt_pitch - gim.pitch), VFOV)
            trace.append((t, ex, ey))
            rig.now_us = 1_000_000 + round(t * 1e6)
            for m in rig.step(ex, ey):
                gim.receive(t, m)
        else:
            rig.now_us = 1_000_000 + round(t * 1e6)
            for m in rig.out(rig.ctrl.poll(rig.now_us)):
                gim.receive(t, m)
        gim.advance(t, dt)
        t += dt
    return trace


def settle_metrics(trace: list[tuple[float, float, float]], axis: int, band: float = 0.05,
                   ) -> tuple[float, float]:
    """(settling time s: last time outside ±band, overshoot as a fraction of the initial error)."""
    e0 = trace[0][axis]
    outside = [t for t, *e in trace if abs(e[axis - 1]) > band]
    settle = outside[-1] if outside else 0.0
    overshoot = max(0.0, *(-math.copysign(1, e0) * e[axis - 1] for _, *e in trace)) / abs(e0)
    return settle, overshoot


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_pid_settles_quarter_width_step(flavour: str) -> None:
    """25 % width (and 15 % height) step; gimbal: 40 ms delay, 80 ms lag, 2 rad/s limit; 30 fps.
    Measured with the default (flight) gains kp 4, ki 1.5, kd 0.1: yaw settles into ±5 % in 0.37 s
    with 7.8 % overshoot, pitch in 0.27 s with 11.4 % overshoot (identical for both flavours; the
    earlier bench gains kp 2.5, ki 0.6, kd 0.08 gave 0.50 s / 2.5 % and 0.40 s / 0.3 %)."""
    trace = closed_loop(flavour, 0.25, 0.15)
    settle_x, over_x = settle_metrics(trace, 1)
    settle_y, over_y = settle_metrics(trace, 2)
    assert settle_x < 3.0 and settle_y < 3.0
    assert settle_x < 1.0
    assert over_x < 0.15 and over_y < 0.15
    assert all(abs(ex) < 0.01 for t, ex, _ in trace if t > 2.5)


def test_anti_windup_limits_overshoot_after_saturation() -> None:
    """Actuator saturated (controller limit 0.15 rad/s) for ~1.8 s: conditional integration keeps the
    overshoot small; the same loop without anti-windup overshoots several times as much.
    Measured: 0 % overshoot with anti-windup, 22 % without."""
    common = {"max_rate_rad_s": 0.15, "seconds": 6.0}
    with_aw = closed_loop("ardupilot", 0.25, 0.0, **common)  # type: ignore[arg-type]
    without = closed_loop("ardupilot", 0.25, 0.0, anti_windup=False, **common)  # type: ignore[arg-type]
    _, over_aw = settle_metrics(with_aw, 1)
    _, over_no = settle_metrics(without, 1)
    assert over_aw < 0.05
    assert over_no > 3 * max(over_aw, 0.02)


def test_moving_target_stays_centred() -> None:
    """Target 25 % off-centre and crossing at 10 deg/s: after 3 s every frame is within ±5 % (the PI's
    integral removes the ramp lag, slowly). Measured: within ±5 % from 0.9 s on, max |ex| after 3 s 0.021."""
    trace = closed_loop("px4", 0.25, 0.0, seconds=8.0, target_yaw_rate_rad_s=math.radians(10))
    late = [abs(ex) for t, ex, _ in trace if t >= 3.0]
    assert sum(e < 0.05 for e in late) >= 0.9 * len(late)
    assert max(late) < 0.035


def test_deadband_holds_still() -> None:
    rig = _started("ardupilot")
    tiny = _norm(math.radians(0.3), HFOV)  # inside the 0.5 deg deadband
    rates = []
    for _ in range(100):
        rig.now_us += 20_000
        rates += [(m.yaw_rate, m.pitch_rate) for m in rig.step(tiny, -tiny)
                  if m.get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"]
    assert rates and all(r == (0.0, 0.0) for r in rates)


def test_lost_or_coasting_target_stops_and_resets() -> None:
    rig = _started("px4")

    def rates(ex: float, ey: float, **kw: bool) -> list[tuple[float, float]]:
        rig.now_us += 40_000
        return [(m.angular_velocity_z, m.angular_velocity_y) for m in rig.step(ex, ey, **kw)
                if m.get_type() == "GIMBAL_MANAGER_SET_ATTITUDE"]

    for _ in range(20):
        moving = rates(0.3, 0.0)
    assert moving[-1][0] > 0.3
    assert rates(0.3, 0.0, valid=False) == [(0.0, 0.0)]
    assert rig.ctrl.stats.stops_lost == 1
    assert rates(NAN, 0.0) == [(0.0, 0.0)]
    # the integrator was reset: the first command after re-acquisition is P only (no D kick either)
    rig.now_us += 40_000
    rig.ctrl.step(0.1, 0.0, rig.now_us, True)
    p_only = rig.ctrl.config.yaw.kp * math.atan(2 * 0.1 * math.tan(HFOV / 2))
    assert rig.ctrl.command.yaw_rate_rad_s == pytest.approx(p_only, rel=0.05)
    # coasting: keeps steering up to max_coast_us (1 s), then zero rates
    coast = [rates(0.3, 0.0, coasting=True) for _ in range(40)]
    assert coast[5][0][0] > 0
    assert coast[-1] == [(0.0, 0.0)]
    assert rig.ctrl.stats.stops_coasting > 0
    # no step() at all for a while (tracker stalled) → zeros from poll()
    rates(0.3, 0.0)
    rig.now_us += 500_000
    (late,) = rig.out(rig.ctrl.poll(rig.now_us))
    assert (late.angular_velocity_z, late.angular_velocity_y) == (0.0, 0.0)


@pytest.mark.parametrize(("interval_us", "size_norm"), [(500_000, (0.1, 0.1)), (150_000, (0.05, 0.08)),
                                                       (40_000, (0.02, 0.02))])
def test_slow_updates_cap_the_rate_to_half_a_box_per_update(interval_us: int,
                                                            size_norm: tuple[float, float]) -> None:
    # a large error (0.4 of the width) would saturate at max_rate; with updates interval_us apart
    # the image may move at most half a box per update instead (box floored at 5 % of the image)
    rig = _started("px4")
    cfg = rig.ctrl.config
    for _ in range(30):
        rig.now_us += interval_us
        rig.ctrl.step(0.4, -0.4, rig.now_us, True, target_size_norm=size_norm)
    cmd = rig.ctrl.command
    dt = interval_us / 1e6
    w, h = (max(cfg.min_search_norm, v) for v in size_norm)
    yaw_cap = math.atan(2 * 0.5 * w * math.tan(HFOV / 2)) / dt
    pitch_cap = math.atan(2 * 0.5 * h * math.tan(VFOV / 2)) / dt
    assert abs(cmd.yaw_rate_rad_s) == pytest.approx(min(cfg.max_rate_rad_s, yaw_cap), rel=1e-6)
    assert abs(cmd.pitch_rate_rad_s) == pytest.approx(min(cfg.max_rate_rad_s, pitch_cap), rel=1e-6)
    # the image moves by at most half a box (of the floored size) in one interval at that rate
    assert math.tan(abs(cmd.yaw_rate_rad_s) * dt) / (2 * math.tan(HFOV / 2)) <= 0.5 * w + 1e-9


def test_fast_updates_of_a_big_box_leave_the_rate_alone() -> None:
    def yaw_rates(size: tuple[float, float] | None) -> list[float]:
        rig = _started("px4")
        out = []
        for _ in range(30):
            rig.now_us += 40_000
            rig.ctrl.step(0.45, 0.0, rig.now_us, True, target_size_norm=size)
            out.append(rig.ctrl.command.yaw_rate_rad_s)
        return out

    free = yaw_rates(None)  # no box size given: only max_rate limits
    assert max(free) == pytest.approx(GimbalConfig().max_rate_rad_s, rel=1e-6)
    big = yaw_rates((0.3, 0.3))
    # the first step knows no interval yet and plans for input_timeout_us (0.3 s): half a 0.3 box
    assert big[0] == pytest.approx(math.atan(2 * 0.15 * math.tan(HFOV / 2)) / 0.3, rel=1e-6)
    assert big[0] < free[0]
    assert big[3:] == free[3:]  # a big box at 25 Hz: from then on the cap does not bind
    # a small one: it does, from the 2nd step on (once the update interval is known): half of the
    # min_search_norm floor (0.05 of the image) per 40 ms update
    small = yaw_rates((0.02, 0.02))
    cap = math.atan(2 * 0.025 * math.tan(HFOV / 2)) / 0.04
    assert cap < max(free)
    assert small[2:] == pytest.approx([cap] * len(small[2:]), rel=1e-6)


def test_rate_cap_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="max_shift_boxes_per_update"):
        GimbalConfig(max_shift_boxes_per_update=0.0)
    with pytest.raises(ValueError, match="min_search_norm"):
        GimbalConfig(min_search_norm=1.5)


def test_the_rate_cap_plans_for_the_longest_recent_interval() -> None:
    # updates 50 ms apart, one 400 ms gap (the tracker stalled), then 50 ms again: the cap stays
    # at the 400 ms figure for the next few updates instead of springing back at once
    rig = _started("px4")
    caps = []
    for dt_us in [50_000] * 5 + [400_000] + [50_000] * 6:
        rig.now_us += dt_us
        rig.ctrl.step(0.4, 0.0, rig.now_us, True, target_size_norm=(0.05, 0.05))
        caps.append(abs(rig.ctrl.command.yaw_rate_rad_s))
    slow_cap = math.atan(2 * 0.5 * 0.05 * math.tan(HFOV / 2)) / 0.4
    assert caps[5] == pytest.approx(slow_cap, rel=1e-6)
    assert all(c <= slow_cap * (1 + 1e-9) for c in caps[5:10])  # the stall is in the last 5 intervals
    assert caps[11] > 2 * slow_cap                               # then it has aged out
