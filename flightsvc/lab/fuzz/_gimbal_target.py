"""The gimbal target of :mod:`flightsvc.lab.fuzz.mavlink` (private to :mod:`flightsvc.lab.fuzz`).

Owns :func:`gimbal_target`: one program of operations (hostile heartbeats, COMMAND_ACKs, manager
and device status, raw frames, ``step`` inputs, polls, starts and stops) run against a
:class:`~mav_bridge.gimbal.GimbalController` built from a fuzzer-chosen configuration, and the
checks on what it sends: setpoint rates finite and within ``max_rate_rad_s``, legacy angles within
the pitch limits, its step and CONFIGURE-retry counters consistent.
"""

from __future__ import annotations

import math
from typing import Any, Final

from flightsvc.lab.fuzz._frames import ByteReader, patch
from flightsvc.lab.fuzz._mav_checks import (
    ATTITUDE,
    COMMAND_ACK,
    COMMAND_LONG,
    HEARTBEAT,
    check_message_out,
    require,
)
from flightsvc.lab.fuzz._mav_hostile import (
    MAX_OPS,
    Signer,
    command_payload,
    fuzz_payload,
    heartbeat_payload,
    hostile_frame,
    patch_targets,
    raw_frames,
)
from mav_bridge import Codec, GimbalConfig, GimbalController, GimbalFlavour, MavMessage

GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS = 281, 285
SET_ATTITUDE, SET_PITCHYAW = 282, 287
_GIMBAL_ACK_COMMANDS: Final = (1001, 205, 1001, 2004, 0, 65535)

_FLAVOURS: Final = (None, GimbalFlavour.ARDUPILOT, GimbalFlavour.PX4, GimbalFlavour.MOUNT_LEGACY)


def _gimbal_config(r: ByteReader) -> GimbalConfig:
    mode = r.u8()
    return GimbalConfig(
        flavour=_FLAVOURS[mode & 3], system_id=1 if mode & 4 else None,
        target_system=1 if mode & 8 else None, yaw_lock=bool(mode & 16),
        configure_retries=(mode >> 5) & 3, rate_hz=(25.0, 20.0, 50.0)[(mode >> 7) + (mode & 1)],
    )


def _gimbal_message(r: ByteReader, signer: Signer) -> bytes:
    msg_id = (HEARTBEAT, COMMAND_ACK, GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS,
              ATTITUDE, COMMAND_LONG)[r.u8() % 6]
    if msg_id == HEARTBEAT:
        payload = heartbeat_payload(r)
    elif msg_id == COMMAND_LONG:
        payload = command_payload(r, msg_id, _GIMBAL_ACK_COMMANDS, (1, 100))
    else:
        payload = fuzz_payload(r, msg_id)
        sel = r.u8()
        if msg_id == COMMAND_ACK:
            patch(payload, msg_id, "command", _GIMBAL_ACK_COMMANDS[sel % 6])
            patch(payload, msg_id, "result", (0, 1, 2, 3, 4, 5, 6, 255)[(sel >> 3) & 7])
            patch_targets(r, payload, msg_id, (1, 100))
        elif msg_id == GIMBAL_MANAGER_STATUS:
            ids = ((1, 100), (2, 1), (0, 0), (1, 1))[sel & 3]
            patch(payload, msg_id, "primary_control_sysid", ids[0])
            patch(payload, msg_id, "primary_control_compid", ids[1])
        elif msg_id == GIMBAL_DEVICE_ATTITUDE_STATUS:
            q = b"".join(r.f32_bytes() for _ in range(4))  # q[4] at offset 4
            room = max(0, min(16, len(payload) - 4))
            payload[4:4 + room] = q[:room]
    return hostile_frame(r, msg_id, payload, signer)


def _check_setpoint(cfg: GimbalConfig, back: Any) -> None:
    limit = cfg.max_rate_rad_s * (1 + 1e-6)
    msg_id = back.get_msgId()
    if msg_id == SET_PITCHYAW:
        rates: tuple[float, ...] = (back.pitch_rate, back.yaw_rate)
        require(all(math.isfinite(v) and abs(v) <= limit for v in rates), f"SET_PITCHYAW rates {rates}")
        require(math.isnan(back.pitch) and math.isnan(back.yaw), "SET_PITCHYAW with angles")
    elif msg_id == SET_ATTITUDE:
        rates = (back.angular_velocity_x, back.angular_velocity_y, back.angular_velocity_z)
        require(all(math.isfinite(v) and abs(v) <= limit for v in rates), f"SET_ATTITUDE rates {rates}")
        require(all(math.isnan(v) for v in back.q), "SET_ATTITUDE with a quaternion")
    elif msg_id == COMMAND_LONG and back.command == 205:
        lo, hi = cfg.legacy_pitch_limits_deg
        pitch, yaw = back.param1, back.param3
        require(math.isfinite(pitch) and lo - 1e-3 <= pitch <= hi + 1e-3, f"legacy pitch {pitch}")
        require(math.isfinite(yaw) and -180.0 - 1e-3 <= yaw <= 180.0 + 1e-3, f"legacy yaw {yaw}")


def gimbal_target(data: bytes) -> None:
    """One gimbal program (see :mod:`flightsvc.lab.fuzz.mavlink`)."""
    r = ByteReader(data)
    cfg = _gimbal_config(r)
    ctrl = GimbalController(cfg)
    rx, tx = Codec(1, 100), Codec(1, 100)
    signer = Signer()
    now = 1_000_000
    steps = invalid = requests = 0
    for _ in range(MAX_OPS):
        if not r.remaining:
            break
        op = r.u8()
        now += r.u16() * ((1, 100, 1000, 10_000)[(op >> 6) & 3])
        kind = op & 7
        out: list[MavMessage] = []
        if kind in (0, 1):
            for msg in rx.feed(_gimbal_message(r, signer), datagram=True):
                out += ctrl.handle(msg, now)
        elif kind == 2:
            for msg in rx.feed(raw_frames(r, None), datagram=True):
                out += ctrl.handle(msg, now)
        elif kind in (3, 4):
            ex, ey, flags = r.f32(), r.f32(), r.u8()
            size = (r.f32(), r.f32()) if flags & 4 else None
            valid = bool(flags & 1)
            steps += 1
            invalid += int(not (valid and math.isfinite(ex) and math.isfinite(ey)))
            out = ctrl.step(ex, ey, now, valid, coasting=bool(flags & 2), target_size_norm=size)
        elif kind == 5:
            out = ctrl.poll(now)
        elif kind == 6:
            requests += 1
            out = ctrl.start(now)
        else:
            requests += 1
            out = ctrl.stop(now)
        for msg in out:
            _check_setpoint(cfg, check_message_out(tx, msg, ctrl.source))
        c = ctrl.command
        require(math.isfinite(c.yaw_rate_rad_s) and math.isfinite(c.pitch_rate_rad_s),
                f"rate command {c}")
    s = ctrl.stats
    require(s.steps == steps and s.stops_lost == invalid,
            f"steps {s.steps}/{steps}, stops_lost {s.stops_lost}/{invalid}")
    require(s.configure_retries <= cfg.configure_retries * max(1, requests),
            f"{s.configure_retries} CONFIGURE retries for {requests} starts/stops")
