"""The seed corpus of the MAVLink harnesses (private to :mod:`flightsvc.lab.fuzz`).

Owns :func:`seed_corpus`: valid frames built with ``pymavlink.dialects.v20.common`` (never
``mavutil``) from peers that sign or do not, in MAVLink 1 and 2, replayed, stale and forged, put
in each target's input format (a codec mode byte, camera and gimbal programs, the mixed target's
selector byte); deterministic, so every run starts from the same corpus. :func:`seed_frames` hands
out the frames themselves (the live fuzz's raw material).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as _mav

from flightsvc.lab.fuzz._frames import build_frame
from flightsvc.lab.fuzz._mav_checks import KEY, T0


def _peer(sysid: int = 255, compid: int = 190, *, signed_at: int | None = None, link: int = 0) -> Any:
    mav = _mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signed_at is not None:
        mav.signing.secret_key = KEY
        mav.signing.link_id = link
        mav.signing.timestamp = signed_at
        mav.signing.sign_outgoing = True
    return mav


def _pack(mav: Any, msg: Any, *, v1: bool = False) -> bytes:
    data = bytes(msg.pack(mav, force_mavlink1=v1))
    mav.seq = (mav.seq + 1) % 256
    return data


def _valid_messages() -> list[tuple[Any, bool]]:
    """(message, may go as MAVLink 1) pairs covering what the targets react to."""
    nan = math.nan
    m = _mav
    return [
        (m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), True),
        (m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3), True),
        (m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), True),
        (m.MAVLink_command_long_message(1, 100, 2005, 0, 0.4, 0.4, 0.6, 0.6, nan, nan, nan), True),
        (m.MAVLink_command_long_message(0, 0, 2005, 1, 0.0, 0.0, 1.0, 1.0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 2004, 0, 0.5, 0.5, nan, nan, nan, nan, nan), True),
        (m.MAVLink_command_long_message(1, 100, 2004, 0, 0.5, 0.5, 0.02, 100, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 2010, 0, nan, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 512, 0, 259, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 512, 0, 275, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 512, 0, 276, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 521, 0, 1, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 511, 0, 275, 100_000, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 100, 511, 0, 276, -1, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_long_message(1, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0), True),
        (m.MAVLink_command_int_message(1, 100, 0, 2005, 0, 0, 0.2, 0.2, 0.3, 0.3, 0, 0, 0.0), True),
        (m.MAVLink_command_ack_message(1001, 0, 0, 0, 1, 100), True),
        (m.MAVLink_command_ack_message(1001, 2, 0, 0, 1, 100), True),
        (m.MAVLink_command_ack_message(205, 0, 0, 0, 1, 100), True),
        (m.MAVLink_gimbal_manager_status_message(1000, 0, 0, 1, 100, 0, 0), False),
        (m.MAVLink_gimbal_manager_status_message(1000, 0, 0, 2, 1, 0, 0), False),
        (m.MAVLink_gimbal_device_attitude_status_message(
            1, 1, 1000, 16, [0.92, 0.0, -0.38, 0.0], 0, 0, 0, 0, nan, nan, 0), False),
        (m.MAVLink_attitude_message(1000, 0.01, -0.02, 1.5, 0, 0, 0), True),
        (m.MAVLink_global_position_int_message(1000, 473_977_420, 85_455_940, 500_000, 30_000,
                                               0, 0, 0, 65535), True),
        (m.MAVLink_camera_tracking_image_status_message(1, 2, 4, nan, nan, nan, 0.1, 0.1, 0.2, 0.2, 0),
         False),
    ]


def _frames(*, v1: bool = False, signed_at: int | None = None, forged: bool = False) -> list[bytes]:
    out = []
    peers = {(255, 190): _peer(signed_at=signed_at), (1, 1): _peer(1, 1, signed_at=signed_at)}
    for msg, v1_ok in _valid_messages():
        src = (1, 1) if msg.get_type() in ("HEARTBEAT", "COMMAND_ACK", "ATTITUDE",
                                           "GLOBAL_POSITION_INT") or "GIMBAL" in msg.get_type() \
            else (255, 190)
        frame = _pack(peers[src], msg, v1=v1 and v1_ok and signed_at is None)
        if forged and signed_at is not None:
            frame = frame[:-1] + bytes([frame[-1] ^ 0x55])
        out.append(frame)
    return out


def _program_raw(frames: bytes) -> bytes:
    """A camera/gimbal program op that feeds ``frames`` as they are (kind 4 / 2, no repair)."""
    n = len(frames) if len(frames) % 2 else len(frames) + 1
    return (n & 0xFFFF).to_bytes(2, "little") + (frames + b"\0")[:n]


def seed_frames() -> dict[str, list[bytes]]:
    """The valid frames behind the corpus, by kind: ``v2``, ``v1`` (MAVLink 1 where the message
    fits it), ``signed``, ``forged`` (bad signatures), ``stale`` (signed far behind the receiver's
    clock); what :mod:`flightsvc.lab.fuzz.live` mutates and sends as they are (deterministic)."""
    return {"v2": _frames(), "v1": _frames(v1=True), "signed": _frames(signed_at=T0 + 1000),
            "forged": _frames(signed_at=T0 + 100_000, forged=True),
            "stale": _frames(signed_at=T0 - 20_000_000)}


def seed_corpus() -> dict[str, list[bytes]]:
    """Valid inputs for each target, built from pymavlink-generated frames (deterministic)."""
    v2, v1 = _frames(), _frames(v1=True)
    signed = _frames(signed_at=T0 + 1000)
    forged = _frames(signed_at=T0 + 100_000, forged=True)
    replayed = _frames(signed_at=T0 + 1000)  # same timestamps again
    stale = _frames(signed_at=T0 - 20_000_000)
    unknown = build_frame(60_000, b"\x01\x02\x03", src=(255, 190))
    mixed = b"".join(a + b for a, b in zip(v2, v1, strict=True))
    codec: list[bytes] = []
    for mode in (0x00, 0x02, 0x04, 0x30, 0x70):
        codec += [bytes([mode]) + f for f in v2[:6]]
        codec.append(bytes([mode]) + mixed)
        codec.append(bytes([mode]) + b"\xfd\xff" + mixed[:200] + unknown + b"\xfe")
    for mode in (0x01, 0x03, 0x05, 0x09, 0x31):
        codec.append(bytes([mode]) + b"".join(signed))
        codec.append(bytes([mode]) + b"".join(signed[:5] + replayed[:5] + forged[:5] + stale[:3]))
        codec.append(bytes([mode]) + b"".join(v2[:4] + signed[:4]))
    codec += [bytes([0x10]) + f[:cut] for f in v2[:4] for cut in (1, 3, 9, len(f) - 1)]
    camera: list[bytes] = []
    for mode in (0x01, 0x05, 0x00, 0x03, 0x11):
        frames = signed if mode & 16 else v2
        hb = frames[0]
        ops = bytes([4]) + b"\0\0" + _program_raw(hb)
        for f in frames[3:15]:
            ops += bytes([4]) + b"\x10\0" + _program_raw(f) + bytes([5]) + b"\x01\0"
        ops += bytes([6]) + b"\x10\0" + bytes([0x89, 24, 24, 8, 8])  # ACTIVE, box (.25, .25, .5, .5)
        ops += bytes([5]) + b"\xff\x01" + bytes([7 | 0x40]) + b"\x01\0" + bytes([4, 4, 20, 0, 0, 0, 0, 0, 0])
        camera.append(bytes([mode, 0]) + ops)
        camera.append(bytes([mode, 0]) + bytes([4]) + b"\0\0" + _program_raw(b"".join(frames)))
    gimbal: list[bytes] = []
    hb_frames = {12: v2[0], 3: v2[1]}
    for mode in (0x00, 0x01, 0x02, 0x03, 0x0F, 0x2C, 0x11):
        autopilot = 3 if mode & 3 == 1 else 12
        ops = bytes([2]) + b"\0\0" + _program_raw(hb_frames[autopilot])
        ops += bytes([6]) + b"\0\0"  # start
        ops += bytes([2]) + b"\x10\0" + _program_raw(v2[16])  # CONFIGURE ACK accepted
        ops += bytes([2]) + b"\x10\0" + _program_raw(v2[21])  # device attitude
        for i in range(12):  # steps at 20 fps: error (0.25 or 0.5, 0), box 0.25 wide
            ops += bytes([3 | 0x40]) + b"\xf4\x01" + bytes([24 if i % 2 else 8, 4, 0x05, 24, 24])
            ops += bytes([5]) + b"\x10\0"
        ops += bytes([2]) + b"\x10\0" + _program_raw(v2[20])  # control taken by someone else
        ops += bytes([7]) + b"\0\0" + bytes([5 | 0xC0]) + b"\xff\xff"  # stop, long wait
        gimbal.append(bytes([mode]) + ops)
    combined = [bytes([i]) + data for i, seeds in enumerate((codec, camera, gimbal)) for data in seeds]
    return {"codec": codec, "camera": camera, "gimbal": gimbal, "mixed": combined}
