"""Fuzz harnesses for the sans-IO MAVLink code: one function per target, one input per call.

Each target takes the fuzzer's bytes, drives the code under test and checks its invariants,
raising :class:`InvariantViolation` when one breaks (any other exception is a crash of the code
under test). The same functions serve atheris (:mod:`flightsvc.lab.fuzz.worker`), the bounded
in-suite runs (hypothesis and ``-runs=N``) and the replay of a crash file.

``codec``
    :class:`~mav_bridge.codec.Codec` fed arbitrary bytes: raw, or with every candidate frame's CRC
    (and, for even link ids, its signature) repaired so mutations reach the decoder; with and
    without signing; as one stream, in chunks and as datagrams. Invariants: ``feed`` never raises;
    chunking does not change what is decoded; every input byte is accounted for (decoded frames,
    dropped frames, ``garbage_bytes``, ``pending_bytes``) and every dropped frame is counted;
    no unexpected decoder failure (``decode_errors``); every decoded message re-parses from its
    own bytes with an independent pymavlink parser and re-encodes; with signing on, every decoded
    message carries a valid signature (or is on the allow-list).
``camera``
    :class:`~mav_bridge.camera.CameraComponent` fed a program of operations: messages built from
    the fuzzer's bytes (COMMAND_LONG/COMMAND_INT with hostile parameters: NaN, ±inf, denormals,
    negative and huge ids, wrong payload lengths, MAVLink 1 and 2, signed, badly signed and
    replayed), raw frames, polls, tracker and geolocation updates. Invariants: no exception
    escapes; every command is accounted for exactly once (one ACK, or one ``ignored_*`` count) and
    every ACK goes to its sender; a DENIED ACK is counted in ``denied_bad_input``; every ACCEPTED
    track command yields exactly one operator request, whose geometry is trackable (finite, inside
    the image, at least ``min_target_px``); every message the component produces encodes and
    re-parses.
``gimbal``
    :class:`~mav_bridge.gimbal.GimbalController` fed hostile heartbeats, COMMAND_ACKs, manager and
    device status (NaN/inf quaternions, foreign ids), ``step`` inputs (NaN/inf errors, hostile box
    sizes, long gaps), polls, starts and stops. Invariants: no exception escapes; every output
    encodes and re-parses; setpoint rates are finite and within ``max_rate_rad_s``; legacy angles
    finite and within the pitch limits; CONFIGURE retries bounded; ``stats.steps`` and
    ``stats.stops_lost`` count every step and every invalid one.

The seed corpus (:func:`seed_corpus`) is made of valid frames built with
``pymavlink.dialects.v20.common`` (never ``mavutil``), in each target's input format.
"""

from __future__ import annotations

import copy
import hashlib
import math
import struct
from collections.abc import Callable, Iterable
from typing import Any, Final

from pymavlink.dialects.v20 import common as _mav

from flightsvc.lab.fuzz._frames import (
    SIG_LEN,
    STX_V2,
    ByteReader,
    build_frame,
    patch,
    payload_size,
    repair_frames,
)
from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    GeoStatusInput,
    GimbalConfig,
    GimbalController,
    GimbalFlavour,
    MavMessage,
    SigningConfig,
    StopTrackingRequest,
    TrackingMode,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
)
from mav_bridge.camera import OperatorRequest

__all__ = [
    "KEY",
    "TARGETS",
    "InvariantViolation",
    "camera_target",
    "codec_target",
    "gimbal_target",
    "mixed_target",
    "seed_corpus",
]

KEY: Final = bytes(range(1, 33))
"""The harnesses' signing key (a test value, not a secret)."""
T0: Final = 50_000_000_000
"""The receiving codec's signing timestamp (10 µs units); frames signed later are fresh."""

_MAX_OPS: Final = 64
_MAX_FRAME: Final = 10 + 255 + 2 + SIG_LEN

HEARTBEAT, ATTITUDE, COMMAND_INT, COMMAND_LONG, COMMAND_ACK = 0, 30, 75, 76, 77
GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS = 281, 285
SET_ATTITUDE, SET_PITCHYAW = 282, 287
_TRACK_COMMANDS: Final = frozenset({2004, 2005, 2010})
_CAMERA_COMMANDS: Final = (512, 521, 511, 2004, 2005, 2010, 400, 0, 65535, 1001, 2004, 2005)
_GIMBAL_ACK_COMMANDS: Final = (1001, 205, 1001, 2004, 0, 65535)


class InvariantViolation(Exception):  # noqa: N818 - it is what it says
    """The code under test broke an invariant of its harness (a finding, like a crash)."""


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise InvariantViolation(what)


# ------------------------------------------------------------------------------------------------
# checks shared by the targets


def _parser() -> Any:
    """An independent receiver: pymavlink's own parser (no key: signatures are not its job)."""
    mav = _mav.MAVLink(None, srcSystem=0, srcComponent=0)
    mav.robust_parsing = True
    return mav


def _reparse(frame: bytes, what: str) -> Any:
    """The one message ``frame`` holds, as pymavlink parses it; a violation if it is not one."""
    msgs = [m for m in (_parser().parse_buffer(frame) or []) if m.get_type() != "BAD_DATA"]
    _require(len(msgs) == 1, f"{what}: {len(msgs)} messages re-parsed from a {len(frame)}-byte frame")
    return msgs[0]


def _same_value(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _check_message_out(codec: Codec, msg: MavMessage, source: tuple[int, int] | None) -> Any:
    """A produced message encodes (with ``source``) and re-parses to the same type and fields."""
    _require(source is not None, f"{msg.get_type()} produced while the source ids are unknown")
    frame = codec.encode(msg, source=source)
    back = _reparse(frame, f"produced {msg.get_type()}")
    _require(back.get_msgId() == msg.get_msgId(), f"{msg.get_type()} re-parsed as {back.get_type()}")
    for name in back.get_fieldnames():
        mine, theirs = _wire(getattr(msg, name)), getattr(back, name)
        if not isinstance(mine, str | bytes):
            _require(_same_value(mine, theirs),
                     f"{msg.get_type()}.{name}: sent {mine!r}, re-parsed {theirs!r}")
    return back


def _wire(value: object) -> object:
    """A field value as float32 makes it (the encoder already refused what does not fit)."""
    if isinstance(value, float):
        f32: float = struct.unpack("<f", struct.pack("<f", value))[0]
        return f32
    if isinstance(value, list):
        return [_wire(v) for v in value]
    return value


def _check_decoded(msg: MavMessage, signing: SigningConfig | None) -> None:
    """What the codec hands out: a known message whose own bytes re-parse and re-encode."""
    msg_id = msg.get_msgId()
    _require(msg_id in _mav.mavlink_map, f"decoded message with unknown id {msg_id}")
    frame = bytes(msg.get_msgbuf())
    back = _reparse(frame, f"decoded {msg.get_type()}")
    _require(back.get_msgId() == msg_id, f"decoded {msg.get_type()} re-parsed as {back.get_type()}")
    if signing is not None and msg_id not in signing.allow_unsigned_msg_ids:
        _require(frame[0] == STX_V2 and bool(frame[2] & 1), f"unsigned {msg.get_type()} accepted")
        good = hashlib.sha256(signing.secret_key + frame[:-6]).digest()[:6]
        _require(good == frame[-6:], f"{msg.get_type()} with a bad signature accepted")
        _require(bool(msg.get_signed()), f"signed {msg.get_type()} not marked signed")
    _check_message_out(Codec(2, 1), copy.copy(msg), (2, 1))  # packing rewrites the header


# ------------------------------------------------------------------------------------------------
# codec


_CHUNKS: Final = (1, 2, 3, 7, 16, 64, 255, 1 << 20)


def _chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i:i + size] for i in range(0, len(data), size)] or [b""]


def _check_accounting(codec: Codec, fed: int, msgs: list[MavMessage], *, datagram: bool) -> None:
    s = codec.stats
    _require(s.bytes_in == fed, f"bytes_in {s.bytes_in} != {fed} fed")
    _require(s.decoded == len(msgs), f"decoded {s.decoded} != {len(msgs)} messages returned")
    _require(s.decode_errors == 0, f"{s.decode_errors} unexpected decoder failures")
    pending = codec.pending_bytes
    _require(pending == 0 if datagram else pending < _MAX_FRAME, f"{pending} bytes pending")
    consumed = s.bytes_in - s.garbage_bytes - pending
    decoded_bytes = sum(len(m.get_msgbuf()) for m in msgs)
    dropped = s.unknown_msgid + s.unsigned_refused + s.bad_signature
    extra = consumed - decoded_bytes
    _require(consumed >= decoded_bytes, f"{consumed} bytes consumed but {decoded_bytes} decoded")
    if dropped == 0:
        _require(extra == 0, f"{extra} bytes consumed by no frame that was decoded or counted")
    else:
        _require(extra >= 8 * dropped, f"{dropped} dropped frames in only {extra} bytes")


def codec_target(data: bytes) -> None:
    """One input for the codec (see the module docstring). Byte 0 picks the mode: bit 0 signing,
    bit 1 repair CRCs/signatures, bit 2 datagrams, bit 3 HEARTBEAT allowed unsigned, bits 4-6 the
    chunk size; the rest is the byte stream."""
    if not data:
        return
    mode, body = data[0], data[1:]
    signing = None
    if mode & 1:
        allowed = frozenset({HEARTBEAT}) if mode & 8 else frozenset()
        signing = SigningConfig(KEY, link_id=0, initial_timestamp=T0, allow_unsigned_msg_ids=allowed)
    if mode & 2:
        body = repair_frames(body, KEY)
    parts = _chunks(body, _CHUNKS[(mode >> 4) & 7])
    if mode & 4:
        codec = Codec(1, 100, signing=signing)
        msgs: list[MavMessage] = []
        for part in parts:
            msgs.extend(codec.feed(part, datagram=True))
            _require(codec.pending_bytes == 0, "datagram mode kept bytes")
        _check_accounting(codec, len(body), msgs, datagram=True)
    else:
        whole = Codec(1, 100, signing=signing)
        msgs = whole.feed(body)
        chunked = Codec(1, 100, signing=signing)
        pieces = [m for part in parts for m in chunked.feed(part)]
        _require([bytes(m.get_msgbuf()) for m in msgs] == [bytes(m.get_msgbuf()) for m in pieces],
                 "chunking changed what was decoded")
        _require(whole.stats == chunked.stats and whole.pending_bytes == chunked.pending_bytes,
                 f"chunking changed the counters: {whole.stats} vs {chunked.stats}")
        _check_accounting(whole, len(body), msgs, datagram=False)
    for msg in msgs:
        _check_decoded(msg, signing)


# ------------------------------------------------------------------------------------------------
# frames from fuzzer bytes (camera and gimbal)


class _Signer:
    """Signing state of the hostile peers: fresh, replayed, stale, forged or no signatures."""

    def __init__(self) -> None:
        self.timestamp = T0 + 1

    def signing(self, sel: int) -> tuple[tuple[bytes, int, int] | None, bool]:
        """``(key, link, timestamp)`` or ``None`` (unsigned), and whether to forge it."""
        kind = sel % 6
        if kind == 0:
            return None, False
        if kind in (1, 2):  # fresh
            self.timestamp += 1 + sel
            return (KEY, 0, self.timestamp), False
        if kind == 3:  # replay of the last timestamp
            return (KEY, 0, self.timestamp), False
        if kind == 4:  # a new stream far behind ours: stale
            return (KEY, 1 + sel % 7, T0 - 10_000_000), False
        self.timestamp += 1
        return (KEY, 0, self.timestamp), True  # forged


_SOURCES: Final = ((255, 190), (1, 1), (1, 100), (2, 1), (0, 0), (255, 255))


def _source(r: ByteReader) -> tuple[int, int]:
    sel = r.u8()
    if sel < 33 * len(_SOURCES):
        return _SOURCES[sel % len(_SOURCES)]
    return r.u8(), r.u8()


def _payload(r: ByteReader, msg_id: int) -> bytearray:
    """A payload of the message's length or a wrong one (shorter, longer, zero-trimmed, any)."""
    size = payload_size(msg_id)
    sel = r.u8()
    kind = sel & 7
    n = size
    if kind == 4:
        n = size - 1 - (sel >> 3) % size
    elif kind == 5:
        n = min(255, size + 1 + (sel >> 3))
    elif kind == 6:
        n = (sel >> 3) * 8
    payload = bytearray(r.take(n))
    if kind == 7:
        payload = bytearray(payload.rstrip(b"\0"))
    return payload


def _patch_targets(r: ByteReader, payload: bytearray, msg_id: int, ours: tuple[int, int]) -> None:
    sel = r.u8() & 3
    if sel < 3:
        sysid, compid = (ours, (0, 0), (ours[0], 0))[sel]
        patch(payload, msg_id, "target_system", sysid)
        patch(payload, msg_id, "target_component", compid)


def _hostile_frame(r: ByteReader, msg_id: int, payload: bytearray, signer: _Signer) -> bytes:
    ctl = r.u8()
    signing, forged = signer.signing(ctl >> 1)
    return build_frame(msg_id, payload, src=_source(r), seq=r.u8(), v1=bool(ctl & 1),
                       signing=signing, corrupt_signature=forged)


def _command_payload(r: ByteReader, msg_id: int, commands: tuple[int, ...],
                     ours: tuple[int, int]) -> bytearray:
    payload = _payload(r, msg_id)
    _patch_targets(r, payload, msg_id, ours)
    sel = r.u8()
    if sel < 224:
        patch(payload, msg_id, "command", commands[sel % len(commands)])
    names = ("param1", "param2", "param3", "param4") + (
        ("param5", "param6", "param7") if msg_id == COMMAND_LONG else ("z",))
    for name in names:
        patch(payload, msg_id, name, r.f32())
    if msg_id == COMMAND_INT:
        patch(payload, msg_id, "x", r.u32())
        patch(payload, msg_id, "y", r.u32())
    return payload


def _heartbeat_payload(r: ByteReader) -> bytearray:
    payload = _payload(r, HEARTBEAT)
    sel = r.u8()
    patch(payload, HEARTBEAT, "type", (2, 1, 6, 30, 26, 13, sel)[sel % 7])
    patch(payload, HEARTBEAT, "autopilot", (12, 3, 8, 0, sel)[(sel >> 3) % 5])
    return payload


def _raw_frames(r: ByteReader, key: bytes | None) -> bytes:
    """Raw bytes from the program (its embedded frames), CRCs repaired unless asked not to."""
    n = r.u16() % 4096
    raw = r.take(n)
    return raw if n % 2 else repair_frames(raw, key)


# ------------------------------------------------------------------------------------------------
# camera


_RESOLUTIONS: Final = (640, 1, 3, 4096, 65535, 2)


def _camera_config(r: ByteReader) -> tuple[CameraConfig, bool]:
    mode = r.u8()
    res = r.u8()
    cfg = CameraConfig(
        system_id=1 if mode & 1 else None,
        allowed_system_ids=frozenset({255}) if mode & 2 else None,
        stream_on_track=bool(mode & 4), advertise_geo_status=not mode & 8,
        resolution_h_px=_RESOLUTIONS[res % 6], resolution_v_px=_RESOLUTIONS[(res >> 3) % 6],
        min_target_px=(2.0, 1e-9, 50.0)[(mode >> 5) % 3],
    )
    return cfg, bool(mode & 16)


def _trackable(cfg: CameraConfig, req: OperatorRequest) -> str | None:
    """Why an accepted request cannot start a tracker (``None``: it can)."""
    w_img, h_img = cfg.resolution_h_px, cfg.resolution_v_px
    if isinstance(req, TrackRectangleRequest):
        values = (req.top_left_x, req.top_left_y, req.bottom_right_x, req.bottom_right_y)
        if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
            return f"rectangle {values} not finite inside 0..1"
        w_px, h_px = (values[2] - values[0]) * w_img, (values[3] - values[1]) * h_img
    elif isinstance(req, TrackPointRequest):
        if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in (req.x, req.y)):
            return f"point ({req.x}, {req.y}) not finite inside 0..1"
        if req.radius is not None and not (math.isfinite(req.radius) and 0.0 <= req.radius <= 1.0):
            return f"radius {req.radius} not finite inside 0..1"
        r_px = (cfg.default_point_radius if req.radius is None else req.radius) * w_img
        w_px = min(req.x * w_img + r_px, w_img) - max(req.x * w_img - r_px, 0.0)
        h_px = min(req.y * h_img + r_px, h_img) - max(req.y * h_img - r_px, 0.0)
    else:
        return None
    if not (math.isfinite(w_px) and math.isfinite(h_px)) or min(w_px, h_px) < cfg.min_target_px:
        return f"target {w_px} x {h_px} px, need {cfg.min_target_px}"
    return None


def _accounted(comp: CameraComponent) -> int:
    s = comp.stats
    return (s.ignored_no_sysid + s.ignored_own_echo + s.ignored_other_target + s.ignored_not_allowed
            + s.ignored_broadcast + sum(s.acks.values()))


def _track_input(r: ByteReader, now_us: int) -> TrackStatusInput | None:
    """A tracker state from fuzzer bytes; ``None`` when :class:`TrackStatusInput` refuses it (its
    own validation is the application's contract, not something to fuzz past)."""
    sel = r.u8()
    states = tuple(TrackState)
    box = (r.f32(), r.f32(), r.f32(), r.f32()) if sel & 1 else None
    point = (r.f32(), r.f32()) if sel & 2 else None
    radius = r.f32() if sel & 4 else None
    try:
        return TrackStatusInput(now_us, states[((sel >> 3) & 7) % len(states)], box, point, radius,
                                tuple(TrackingMode)[(sel >> 6) % 3])
    except ValueError:
        return None


def _geo_input(r: ByteReader, now_us: int) -> GeoStatusInput | None:
    try:
        return GeoStatusInput(now_us, r.f32(), r.f32(), r.f32(), h_acc_m=r.f32(),
                              vel_ned_m_s=(r.f32(), r.f32(), r.f32()), dist_m=r.f32(), hdg_rad=r.f32())
    except ValueError:
        return None


class _CameraRun:
    """One camera program: the component, its receive codec and the expectations kept alongside."""

    def __init__(self, cfg: CameraConfig, signed: bool) -> None:
        self.cfg = cfg
        self.comp = CameraComponent(cfg)
        signing = SigningConfig(KEY, initial_timestamp=T0) if signed else None
        self.signing = signing
        self.rx = Codec(1, 100, signing=signing)
        self.tx = Codec(1, 100)
        self.expected_requests = 0

    def check_out(self, msgs: Iterable[MavMessage]) -> None:
        for msg in msgs:
            back = _check_message_out(self.tx, msg, self.comp.source)
            if msg.get_msgId() == 275:
                values = [back.point_x, back.point_y, back.radius, back.rec_top_x, back.rec_top_y,
                          back.rec_bottom_x, back.rec_bottom_y]
                _require(all(math.isnan(v) or 0.0 <= v <= 1.0 for v in values),
                         f"tracking image status outside 0..1: {values}")

    def handle(self, msg: MavMessage, now_us: int) -> None:
        comp = self.comp
        before, acks0 = _accounted(comp), sum(comp.stats.acks.values())
        dup0, denied0 = comp.stats.duplicates, comp.stats.denied_bad_input
        replies = comp.handle(msg, now_us)
        self.check_out(replies)
        acks = [m for m in replies if m.get_msgId() == COMMAND_ACK]
        _require(len(acks) == sum(comp.stats.acks.values()) - acks0,
                 f"{len(acks)} ACKs sent, {sum(comp.stats.acks.values()) - acks0} counted")
        if msg.get_msgId() not in (COMMAND_LONG, COMMAND_INT):
            _require(not acks and _accounted(comp) == before, f"{msg.get_type()} was answered")
            return
        _require(_accounted(comp) - before == 1,
                 f"a command accounted for {_accounted(comp) - before} times")
        _require(len(acks) <= 1, f"{len(acks)} ACKs for one command")
        if not acks:
            return
        ack = acks[0]
        command = int(getattr(msg, "command"))  # noqa: B009 - untyped pymavlink attribute
        _require((int(getattr(ack, "command")), int(getattr(ack, "target_system")),  # noqa: B009
                  int(getattr(ack, "target_component")))  # noqa: B009
                 == (command, msg.get_srcSystem(), msg.get_srcComponent()), "ACK not to its sender")
        result = int(getattr(ack, "result"))  # noqa: B009
        fresh = comp.stats.duplicates == dup0
        if fresh:
            _require(comp.stats.denied_bad_input - denied0 == int(result == 2),
                     "denied_bad_input does not count DENIED ACKs")
            if result == 0 and command in _TRACK_COMMANDS:
                self.expected_requests += 1

    def drain(self) -> None:
        requests = self.comp.drain_requests()
        _require(len(requests) == self.expected_requests,
                 f"{len(requests)} operator requests for {self.expected_requests} accepted commands")
        self.expected_requests = 0
        for req in requests:
            why = _trackable(self.cfg, req)
            _require(why is None, f"accepted untrackable {req}: {why}")
            _require(isinstance(req, TrackRectangleRequest | TrackPointRequest | StopTrackingRequest),
                     f"unknown request {req!r}")


def camera_target(data: bytes) -> None:
    """One camera program (see the module docstring)."""
    r = ByteReader(data)
    cfg, signed = _camera_config(r)
    run = _CameraRun(cfg, signed)
    signer = _Signer()
    ours = (1, cfg.component_id)
    now = 1_000_000
    fed, decoded = 0, []
    for _ in range(_MAX_OPS):
        if not r.remaining:
            break
        op = r.u8()
        now += r.u16() * (1 if op & 0x80 else 1000)
        kind = op & 7
        frames = b""
        if kind in (0, 1):
            frames = _hostile_frame(r, (COMMAND_LONG, COMMAND_INT)[kind],
                                    _command_payload(r, (COMMAND_LONG, COMMAND_INT)[kind],
                                                     _CAMERA_COMMANDS, ours), signer)
        elif kind == 2:
            frames = _hostile_frame(r, HEARTBEAT, _heartbeat_payload(r), signer)
        elif kind == 3:
            other = (ATTITUDE, COMMAND_ACK, 275, 259, 285)[r.u8() % 5]
            frames = _hostile_frame(r, other, _payload(r, other), signer)
        elif kind == 4:
            frames = _raw_frames(r, KEY if signed else None)
        elif kind == 5:
            run.check_out(run.comp.poll(now))
        elif kind == 6:
            status = _track_input(r, now)
            if status is not None:
                run.comp.update_track(status)
        else:
            run.comp.update_geo(_geo_input(r, now) if op & 0x40 else None)
        fed += len(frames)
        for msg in run.rx.feed(frames, datagram=True):
            decoded.append(msg)
            if run.signing is not None:
                _check_decoded(msg, run.signing)
            run.handle(msg, now)
        run.drain()
    run.check_out(run.comp.poll(now + 10_000_000))
    _check_accounting(run.rx, fed, decoded, datagram=True)


# ------------------------------------------------------------------------------------------------
# gimbal


_FLAVOURS: Final = (None, GimbalFlavour.ARDUPILOT, GimbalFlavour.PX4, GimbalFlavour.MOUNT_LEGACY)


def _gimbal_config(r: ByteReader) -> GimbalConfig:
    mode = r.u8()
    return GimbalConfig(
        flavour=_FLAVOURS[mode & 3], system_id=1 if mode & 4 else None,
        target_system=1 if mode & 8 else None, yaw_lock=bool(mode & 16),
        configure_retries=(mode >> 5) & 3, rate_hz=(25.0, 20.0, 50.0)[(mode >> 7) + (mode & 1)],
    )


def _gimbal_message(r: ByteReader, signer: _Signer) -> bytes:
    msg_id = (HEARTBEAT, COMMAND_ACK, GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS,
              ATTITUDE, COMMAND_LONG)[r.u8() % 6]
    if msg_id == HEARTBEAT:
        payload = _heartbeat_payload(r)
    elif msg_id == COMMAND_LONG:
        payload = _command_payload(r, msg_id, _GIMBAL_ACK_COMMANDS, (1, 100))
    else:
        payload = _payload(r, msg_id)
        sel = r.u8()
        if msg_id == COMMAND_ACK:
            patch(payload, msg_id, "command", _GIMBAL_ACK_COMMANDS[sel % 6])
            patch(payload, msg_id, "result", (0, 1, 2, 3, 4, 5, 6, 255)[(sel >> 3) & 7])
            _patch_targets(r, payload, msg_id, (1, 100))
        elif msg_id == GIMBAL_MANAGER_STATUS:
            ids = ((1, 100), (2, 1), (0, 0), (1, 1))[sel & 3]
            patch(payload, msg_id, "primary_control_sysid", ids[0])
            patch(payload, msg_id, "primary_control_compid", ids[1])
        elif msg_id == GIMBAL_DEVICE_ATTITUDE_STATUS:
            q = b"".join(r.f32_bytes() for _ in range(4))  # q[4] at offset 4
            room = max(0, min(16, len(payload) - 4))
            payload[4:4 + room] = q[:room]
    return _hostile_frame(r, msg_id, payload, signer)


def _check_setpoint(cfg: GimbalConfig, back: Any) -> None:
    limit = cfg.max_rate_rad_s * (1 + 1e-6)
    msg_id = back.get_msgId()
    if msg_id == SET_PITCHYAW:
        rates: tuple[float, ...] = (back.pitch_rate, back.yaw_rate)
        _require(all(math.isfinite(v) and abs(v) <= limit for v in rates), f"SET_PITCHYAW rates {rates}")
        _require(math.isnan(back.pitch) and math.isnan(back.yaw), "SET_PITCHYAW with angles")
    elif msg_id == SET_ATTITUDE:
        rates = (back.angular_velocity_x, back.angular_velocity_y, back.angular_velocity_z)
        _require(all(math.isfinite(v) and abs(v) <= limit for v in rates), f"SET_ATTITUDE rates {rates}")
        _require(all(math.isnan(v) for v in back.q), "SET_ATTITUDE with a quaternion")
    elif msg_id == COMMAND_LONG and back.command == 205:
        lo, hi = cfg.legacy_pitch_limits_deg
        pitch, yaw = back.param1, back.param3
        _require(math.isfinite(pitch) and lo - 1e-3 <= pitch <= hi + 1e-3, f"legacy pitch {pitch}")
        _require(math.isfinite(yaw) and -180.0 - 1e-3 <= yaw <= 180.0 + 1e-3, f"legacy yaw {yaw}")


def gimbal_target(data: bytes) -> None:
    """One gimbal program (see the module docstring)."""
    r = ByteReader(data)
    cfg = _gimbal_config(r)
    ctrl = GimbalController(cfg)
    rx, tx = Codec(1, 100), Codec(1, 100)
    signer = _Signer()
    now = 1_000_000
    steps = invalid = requests = 0
    for _ in range(_MAX_OPS):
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
            for msg in rx.feed(_raw_frames(r, None), datagram=True):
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
            _check_setpoint(cfg, _check_message_out(tx, msg, ctrl.source))
        c = ctrl.command
        _require(math.isfinite(c.yaw_rate_rad_s) and math.isfinite(c.pitch_rate_rad_s),
                 f"rate command {c}")
    s = ctrl.stats
    _require(s.steps == steps and s.stops_lost == invalid,
             f"steps {s.steps}/{steps}, stops_lost {s.stops_lost}/{invalid}")
    _require(s.configure_retries <= cfg.configure_retries * max(1, requests),
             f"{s.configure_retries} CONFIGURE retries for {requests} starts/stops")


_SINGLE: Final = (codec_target, camera_target, gimbal_target)


def mixed_target(data: bytes) -> None:
    """All three in one process (the bounded in-suite atheris run): byte 0 picks the target."""
    if data:
        _SINGLE[data[0] % 3](data[1:])


TARGETS: Final[dict[str, Callable[[bytes], None]]] = {
    "codec": codec_target, "camera": camera_target, "gimbal": gimbal_target, "mixed": mixed_target,
}
"""The fuzz targets by name."""


# ------------------------------------------------------------------------------------------------
# seed corpus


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
