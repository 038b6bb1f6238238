"""MAVLink frames built from the fuzzer's bytes for the camera and gimbal programs (private to
:mod:`flightsvc.lab.fuzz`).

Owns the hostile peers' side of a program: the signing state behind fresh, replayed, stale, forged
and missing signatures (:class:`Signer`), payloads of the right or a wrong length, COMMAND_LONG /
COMMAND_INT and HEARTBEAT payloads with fuzzer-chosen fields, frames from any source with any
sequence number in MAVLink 1 or 2 (:func:`hostile_frame`), and raw byte runs with their CRCs
repaired (:func:`raw_frames`); :data:`MAX_OPS` bounds the operations of one program.
"""

from __future__ import annotations

from typing import Final

from flightsvc.lab.fuzz._frames import ByteReader, build_frame, patch, payload_size, repair_frames
from flightsvc.lab.fuzz._mav_checks import COMMAND_INT, COMMAND_LONG, HEARTBEAT, KEY, T0

MAX_OPS: Final = 64
"""The most operations one camera or gimbal program runs."""


class Signer:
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


def fuzz_payload(r: ByteReader, msg_id: int) -> bytearray:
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


def patch_targets(r: ByteReader, payload: bytearray, msg_id: int, ours: tuple[int, int]) -> None:
    sel = r.u8() & 3
    if sel < 3:
        sysid, compid = (ours, (0, 0), (ours[0], 0))[sel]
        patch(payload, msg_id, "target_system", sysid)
        patch(payload, msg_id, "target_component", compid)


def hostile_frame(r: ByteReader, msg_id: int, payload: bytearray, signer: Signer) -> bytes:
    ctl = r.u8()
    signing, forged = signer.signing(ctl >> 1)
    return build_frame(msg_id, payload, src=_source(r), seq=r.u8(), v1=bool(ctl & 1),
                       signing=signing, corrupt_signature=forged)


def command_payload(r: ByteReader, msg_id: int, commands: tuple[int, ...],
                    ours: tuple[int, int]) -> bytearray:
    payload = fuzz_payload(r, msg_id)
    patch_targets(r, payload, msg_id, ours)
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


def heartbeat_payload(r: ByteReader) -> bytearray:
    payload = fuzz_payload(r, HEARTBEAT)
    sel = r.u8()
    patch(payload, HEARTBEAT, "type", (2, 1, 6, 30, 26, 13, sel)[sel % 7])
    patch(payload, HEARTBEAT, "autopilot", (12, 3, 8, 0, sel)[(sel >> 3) % 5])
    return payload


def raw_frames(r: ByteReader, key: bytes | None) -> bytes:
    """Raw bytes from the program (its embedded frames), CRCs repaired unless asked not to."""
    n = r.u16() % 4096
    raw = r.take(n)
    return raw if n % 2 else repair_frames(raw, key)
