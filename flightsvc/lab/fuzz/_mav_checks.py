"""What every MAVLink harness checks, and the vocabulary they share (private to :mod:`flightsvc.lab.fuzz`).

Owns :class:`InvariantViolation` and :func:`require` (how a harness reports a broken invariant),
the signing key and clock of the harnesses' peers, the message ids they speak, and the checks the
targets of :mod:`flightsvc.lab.fuzz.mavlink` share: a message the code under test produces encodes
and re-parses with pymavlink's own parser to the same fields (:func:`check_message_out`), a
message the codec hands out is a known one whose bytes re-parse and whose signature holds
(:func:`check_decoded`), and the codec's counters account for every byte fed
(:func:`check_accounting`).
"""

from __future__ import annotations

import copy
import hashlib
import math
import struct
from typing import Any, Final

from pymavlink.dialects.v20 import common as _mav

from flightsvc.lab.fuzz._frames import SIG_LEN, STX_V2
from mav_bridge import Codec, MavMessage, SigningConfig

KEY: Final = bytes(range(1, 33))
"""The harnesses' signing key (a test value, not a secret)."""
T0: Final = 50_000_000_000
"""The receiving codec's signing timestamp (10 µs units); frames signed later are fresh."""

_MAX_FRAME: Final = 10 + 255 + 2 + SIG_LEN

HEARTBEAT, ATTITUDE, COMMAND_INT, COMMAND_LONG, COMMAND_ACK = 0, 30, 75, 76, 77


class InvariantViolation(Exception):  # noqa: N818 - it is what it says
    """The code under test broke an invariant of its harness (a finding, like a crash)."""


def require(ok: bool, what: str) -> None:
    if not ok:
        raise InvariantViolation(what)


def _parser() -> Any:
    """An independent receiver: pymavlink's own parser (no key: signatures are not its job)."""
    mav = _mav.MAVLink(None, srcSystem=0, srcComponent=0)
    mav.robust_parsing = True
    return mav


def _reparse(frame: bytes, what: str) -> Any:
    """The one message ``frame`` holds, as pymavlink parses it; a violation if it is not one."""
    msgs = [m for m in (_parser().parse_buffer(frame) or []) if m.get_type() != "BAD_DATA"]
    require(len(msgs) == 1, f"{what}: {len(msgs)} messages re-parsed from a {len(frame)}-byte frame")
    return msgs[0]


def _same_value(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def check_message_out(codec: Codec, msg: MavMessage, source: tuple[int, int] | None) -> Any:
    """A produced message encodes (with ``source``) and re-parses to the same type and fields."""
    require(source is not None, f"{msg.get_type()} produced while the source ids are unknown")
    frame = codec.encode(msg, source=source)
    back = _reparse(frame, f"produced {msg.get_type()}")
    require(back.get_msgId() == msg.get_msgId(), f"{msg.get_type()} re-parsed as {back.get_type()}")
    for name in back.get_fieldnames():
        mine, theirs = _wire(getattr(msg, name)), getattr(back, name)
        if not isinstance(mine, str | bytes):
            require(_same_value(mine, theirs),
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


def check_decoded(msg: MavMessage, signing: SigningConfig | None) -> None:
    """What the codec hands out: a known message whose own bytes re-parse and re-encode."""
    msg_id = msg.get_msgId()
    require(msg_id in _mav.mavlink_map, f"decoded message with unknown id {msg_id}")
    frame = bytes(msg.get_msgbuf())
    back = _reparse(frame, f"decoded {msg.get_type()}")
    require(back.get_msgId() == msg_id, f"decoded {msg.get_type()} re-parsed as {back.get_type()}")
    if signing is not None and msg_id not in signing.allow_unsigned_msg_ids:
        require(frame[0] == STX_V2 and bool(frame[2] & 1), f"unsigned {msg.get_type()} accepted")
        good = hashlib.sha256(signing.secret_key + frame[:-6]).digest()[:6]
        require(good == frame[-6:], f"{msg.get_type()} with a bad signature accepted")
        require(bool(msg.get_signed()), f"signed {msg.get_type()} not marked signed")
    check_message_out(Codec(2, 1), copy.copy(msg), (2, 1))  # packing rewrites the header


def check_accounting(codec: Codec, fed: int, msgs: list[MavMessage], *, datagram: bool) -> None:
    s = codec.stats
    require(s.bytes_in == fed, f"bytes_in {s.bytes_in} != {fed} fed")
    require(s.decoded == len(msgs), f"decoded {s.decoded} != {len(msgs)} messages returned")
    require(s.decode_errors == 0, f"{s.decode_errors} unexpected decoder failures")
    pending = codec.pending_bytes
    require(pending == 0 if datagram else pending < _MAX_FRAME, f"{pending} bytes pending")
    consumed = s.bytes_in - s.garbage_bytes - pending
    decoded_bytes = sum(len(m.get_msgbuf()) for m in msgs)
    dropped = s.unknown_msgid + s.unsigned_refused + s.bad_signature
    extra = consumed - decoded_bytes
    require(consumed >= decoded_bytes, f"{consumed} bytes consumed but {decoded_bytes} decoded")
    if dropped == 0:
        require(extra == 0, f"{extra} bytes consumed by no frame that was decoded or counted")
    else:
        require(extra >= 8 * dropped, f"{dropped} dropped frames in only {extra} bytes")
