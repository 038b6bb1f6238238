"""Building MAVLink frames byte by byte for the fuzz harnesses (private to :mod:`flightsvc.lab.fuzz`).

A coverage-guided fuzzer mutating raw frames almost never gets past the 16-bit CRC, so the
harnesses build frames from the fuzzer's bytes instead: the payload *is* fuzzer bytes (any 32-bit
float pattern, any id), the header fields and the length come from control bytes, and the CRC
(and, when asked, the MAVLink 2 signature) is computed here so the frame reaches the decoder and
the state machines behind it. Message metadata (wire format, ``crc_extra``) comes from
``pymavlink.dialects.v20.common`` (never ``mavutil``).
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
from typing import Any, Final

from pymavlink.dialects.v20 import common as _mav

STX_V1: Final = 0xFE
STX_V2: Final = 0xFD
SIGNED: Final = 0x01
SIG_LEN: Final = 13

#: Floats worth trying in every float field: NaN (two payloads), ±inf, ±0, the unit interval's
#: edges and just outside them, denormals, the largest float32, ids and intervals the camera knows.
SPECIAL_FLOATS: Final[tuple[float, ...]] = (
    math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, -1e-45, 1e-38,
    3.4028234e38, -3.4028234e38, 0.9999999, 1.0000001, 1e-7, 0.001, 0.999, 2.0, 100.0, 259.0,
    275.0, 276.0, 0.25, 0.75, 1e5, 1e7, -2.0, 65535.0, 4.2e9, 0.003,
)


class ByteReader:
    """Consumes fuzzer bytes front to back; past the end it reads zeros (never raises)."""

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._pos = 0

    @property
    def remaining(self) -> int:
        return max(0, len(self._data) - self._pos)

    def take(self, n: int) -> bytes:
        chunk = self._data[self._pos:self._pos + n]
        self._pos += n
        return chunk + bytes(n - len(chunk))

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def f32(self) -> float:
        """A float: one of :data:`SPECIAL_FLOATS` or any 32-bit pattern (NaN payloads included)."""
        sel = self.u8()
        if sel < 96:
            return SPECIAL_FLOATS[sel % len(SPECIAL_FLOATS)]
        value: float = struct.unpack("<f", self.take(4))[0]
        return value

    def f32_bytes(self) -> bytes:
        return struct.pack("<f", self.f32())


def message_type(msg_id: int) -> Any:
    """The generated pymavlink class of ``msg_id`` (``KeyError`` if not in the dialect)."""
    return _mav.mavlink_map[msg_id]


def payload_size(msg_id: int) -> int:
    """Full wire payload length of ``msg_id`` (MAVLink 2, extensions included)."""
    return int(message_type(msg_id).unpacker.size)


@functools.cache
def field_offsets(msg_id: int) -> dict[str, tuple[int, str]]:
    """Wire offset and struct code of every scalar field (arrays: their first element)."""
    t = message_type(msg_id)
    fmt = str(t.unpacker.format)[1:]
    out: dict[str, tuple[int, str]] = {}
    pos = 0
    items = _format_items(fmt)
    for name, (count, code) in zip(t.ordered_fieldnames, items, strict=True):
        out[name] = (pos, code)
        pos += struct.calcsize("<" + code) * count
    return out


def _format_items(fmt: str) -> list[tuple[int, str]]:
    """``'I4ff32B'`` → ``[(1, 'I'), (4, 'f'), (1, 'f'), (32, 'B')]``; ``s`` fields count as one."""
    items: list[tuple[int, str]] = []
    count = ""
    for ch in fmt:
        if ch.isdigit():
            count += ch
            continue
        n = int(count) if count else 1
        items.append((1, f"{n}s") if ch == "s" else (n, ch))
        count = ""
    return items


def patch(payload: bytearray, msg_id: int, name: str, value: float) -> None:
    """Write ``value`` into field ``name`` of a payload (skipped when the payload is too short)."""
    off, code = field_offsets(msg_id)[name]
    size = struct.calcsize("<" + code)
    if off + size <= len(payload):
        if code in "fd":
            struct.pack_into("<" + code, payload, off, value)
        else:
            bits = 8 * size
            raw = int(value) & ((1 << bits) - 1)
            if code.islower() and raw >= 1 << (bits - 1):  # signed field: two's complement
                raw -= 1 << bits
            struct.pack_into("<" + code, payload, off, raw)


def crc_of(header_and_payload: bytes, msg_id: int) -> int:
    """X.25 CRC over everything after the start byte, with the message's ``crc_extra``."""
    extra = message_type(msg_id).crc_extra if msg_id in _mav.mavlink_map else 0
    crc = _mav.x25crc(bytes(header_and_payload))
    crc.accumulate(bytes([extra]))
    return int(crc.crc)


def build_frame(msg_id: int, payload: bytes | bytearray, *, src: tuple[int, int], seq: int = 0,
                v1: bool = False, signing: tuple[bytes, int, int] | None = None,
                corrupt_signature: bool = False, bad_crc: bool = False) -> bytes:
    """One MAVLink frame with a correct CRC (unless ``bad_crc``). MAVLink 1 when ``v1`` (ids < 256
    only; larger ids fall back to MAVLink 2). ``signing`` ``(key, link_id, timestamp)`` signs it
    (MAVLink 2); ``corrupt_signature`` then flips the signature's last byte."""
    payload = bytes(payload[:255])
    sysid, compid = src[0] & 0xFF, src[1] & 0xFF
    if v1 and msg_id < 256:
        header = bytes([STX_V1, len(payload), seq & 0xFF, sysid, compid, msg_id])
        signing = None
    else:
        incompat = SIGNED if signing is not None else 0
        header = bytes([STX_V2, len(payload), incompat, 0, seq & 0xFF, sysid, compid]) + (
            msg_id & 0xFFFFFF).to_bytes(3, "little")
    crc = crc_of(header[1:] + payload, msg_id) ^ (0xFFFF if bad_crc else 0)
    frame = header + payload + crc.to_bytes(2, "little")
    if signing is None:
        return frame
    key, link_id, timestamp = signing
    body = frame + bytes([link_id & 0xFF]) + (timestamp % (1 << 48)).to_bytes(6, "little")
    sig = bytearray(hashlib.sha256(key + body).digest()[:6])
    if corrupt_signature:
        sig[-1] ^= 0x01
    return body + bytes(sig)


def frame_length(buf: bytes | bytearray, pos: int) -> int | None:
    """Length of the candidate frame at ``pos`` from its header, ``None`` if not a start byte or
    the header is incomplete."""
    if pos >= len(buf):
        return None
    if buf[pos] == STX_V1 and pos + 1 < len(buf):
        return 8 + buf[pos + 1]
    if buf[pos] == STX_V2 and pos + 2 < len(buf):
        return 12 + buf[pos + 1] + (SIG_LEN if buf[pos + 2] & SIGNED else 0)
    return None


def repair_frames(data: bytes, key: bytes | None) -> bytes:
    """Every complete candidate frame in ``data`` (scanned front to back, a repaired frame skipped
    whole) gets a correct CRC; signed ones are re-signed with ``key`` when their link id is even
    (odd: the signature is left as the fuzzer wrote it, almost surely wrong). Other bytes stay."""
    out = bytearray(data)
    pos = 0
    while pos < len(out):
        n = frame_length(out, pos)
        if n is None or pos + n > len(out):
            pos += 1
            continue
        frame = out[pos:pos + n]
        v2 = frame[0] == STX_V2
        hlen = 10 if v2 else 6
        signed = v2 and bool(frame[2] & SIGNED)
        msg_id = int.from_bytes(frame[7:10], "little") if v2 else frame[5]
        plen = frame[1]
        crc = crc_of(bytes(frame[1:hlen + plen]), msg_id)
        frame[hlen + plen:hlen + plen + 2] = crc.to_bytes(2, "little")
        if signed and key is not None and frame[-SIG_LEN] % 2 == 0:
            frame[-6:] = hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]
        out[pos:pos + n] = frame
        pos += n
    return bytes(out)
