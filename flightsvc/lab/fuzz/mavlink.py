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

This module holds the codec target, :func:`mixed_target` and :data:`TARGETS`. The rest lives in
private siblings, re-exported here where public: the shared checks, :class:`InvariantViolation`
and :data:`KEY` in ``_mav_checks``, the frames built from fuzzer bytes in ``_mav_hostile``, the
camera and gimbal targets in ``_camera_target`` and ``_gimbal_target``, the seed corpus in
``_mav_seeds``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

from flightsvc.lab.fuzz._camera_target import camera_target
from flightsvc.lab.fuzz._frames import repair_frames
from flightsvc.lab.fuzz._gimbal_target import gimbal_target
from flightsvc.lab.fuzz._mav_checks import (
    HEARTBEAT,
    KEY,
    T0,
    InvariantViolation,
    check_accounting,
    check_decoded,
    require,
)
from flightsvc.lab.fuzz._mav_seeds import seed_corpus
from mav_bridge import Codec, MavMessage, SigningConfig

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


# ------------------------------------------------------------------------------------------------
# codec


_CHUNKS: Final = (1, 2, 3, 7, 16, 64, 255, 1 << 20)


def _chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i:i + size] for i in range(0, len(data), size)] or [b""]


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
            require(codec.pending_bytes == 0, "datagram mode kept bytes")
        check_accounting(codec, len(body), msgs, datagram=True)
    else:
        whole = Codec(1, 100, signing=signing)
        msgs = whole.feed(body)
        chunked = Codec(1, 100, signing=signing)
        pieces = [m for part in parts for m in chunked.feed(part)]
        require([bytes(m.get_msgbuf()) for m in msgs] == [bytes(m.get_msgbuf()) for m in pieces],
                "chunking changed what was decoded")
        require(whole.stats == chunked.stats and whole.pending_bytes == chunked.pending_bytes,
                f"chunking changed the counters: {whole.stats} vs {chunked.stats}")
        check_accounting(whole, len(body), msgs, datagram=False)
    for msg in msgs:
        check_decoded(msg, signing)


_SINGLE: Final = (codec_target, camera_target, gimbal_target)


def mixed_target(data: bytes) -> None:
    """All three in one process (the bounded in-suite atheris run): byte 0 picks the target."""
    if data:
        _SINGLE[data[0] % 3](data[1:])


TARGETS: Final[dict[str, Callable[[bytes], None]]] = {
    "codec": codec_target, "camera": camera_target, "gimbal": gimbal_target, "mixed": mixed_target,
}
"""The fuzz targets by name."""
