"""Hostile datagrams for the live fuzz, and the process that throws them (private to
:mod:`flightsvc.lab.fuzz`).

:class:`HostileDatagrams` makes one UDP datagram at a time, of a kind drawn with fixed weights
(:data:`KINDS`) from a seeded RNG. Most kinds feed that RNG's bytes to the harnesses' own generators
(:mod:`flightsvc.lab.fuzz._mav_hostile`): COMMAND_LONG / COMMAND_INT with hostile targets,
commands the camera knows and float parameters (NaN, ±inf, huge), HEARTBEATs claiming any vehicle
type, the telemetry and gimbal messages the service listens to with payloads of a wrong length,
from any source with any sequence number, in MAVLink 1 or 2, with fresh, replayed, stale, forged
or no signatures, and raw byte runs with their CRCs repaired; the others take the valid seed frames
(:func:`flightsvc.lab.fuzz._mav_seeds.seed_frames`) and flip bits in them, cut them short, or pack
several (MAVLink 1 and 2 mixed, junk between) into one datagram.

A datagram holding a candidate frame from the ground station's own ids is drawn again (counted in
``redrawn``): the GCS of the live run measures its commands' ACKs, and the service's ACK to a
hostile command sent in the GCS's name would pass for one of its own.

``python -m flightsvc.lab.fuzz._live_flood --fd N --to HOST:PORT ...`` (started by
:mod:`flightsvc.lab.fuzz.live`) sends them from a duplicate of the mock autopilot's UDP socket, so
they come from the address the service's ``udpout`` link is connected to (a connected UDP socket
hears no other); it never reads from it. Paced at ``--rate`` per second, stopped after ``--count``
datagrams or ``--seconds``. On stdout: ``ready`` as it starts, then one JSON line: sent by kind,
bytes, sends the socket refused for a moment (retried), and the start and end on
``CLOCK_MONOTONIC`` (shared by all processes, so the parent can cut its windows there).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import random
import socket
import struct
import sys
import time
from collections.abc import Sequence
from typing import Final

from flightsvc.lab.fuzz._frames import STX_V1, STX_V2, ByteReader, repair_frames
from flightsvc.lab.fuzz._mav_checks import COMMAND_ACK, COMMAND_INT, COMMAND_LONG, HEARTBEAT, KEY
from flightsvc.lab.fuzz._mav_hostile import (
    Signer,
    command_payload,
    fuzz_payload,
    heartbeat_payload,
    hostile_frame,
    raw_frames,
)
from flightsvc.lab.fuzz._mav_seeds import seed_frames

KINDS: Final = ("command_long", "command_int", "heartbeat", "telemetry", "raw", "mutated",
                "truncated", "mixed")
"""The kinds of hostile datagram, in the order of :data:`_WEIGHTS`."""
_WEIGHTS: Final = (20, 10, 6, 14, 8, 20, 10, 12)

_COMMANDS: Final = (512, 521, 511, 2004, 2005, 2010, 400, 0, 65535, 1001, 2004, 2005, 2504, 2505)
"""Commands the camera component handles (REQUEST_MESSAGE, legacy camera information, message
intervals, tracking, video stream requests) and some it must refuse or ignore."""
_TELEMETRY: Final = (30, 33, COMMAND_ACK, 275, 259, 281, 285)
"""ATTITUDE, GLOBAL_POSITION_INT, COMMAND_ACK, tracking status, CAMERA_INFORMATION, gimbal
manager status, gimbal device attitude (which the synthetic camera follows)."""
_MAX_RAW: Final = 1024
"""The longest raw byte run (the harness allows 4 KiB; a radio link's datagrams are short)."""


def candidate_sources(data: bytes) -> set[tuple[int, int]]:
    """``(sysid, compid)`` of every candidate frame header in ``data`` (any start byte whose header
    fits, complete frame or not): what a re-synchronising parser could read as a sender."""
    out: set[tuple[int, int]] = set()
    for stx, at in ((STX_V2, 5), (STX_V1, 3)):
        i = data.find(stx)
        while 0 <= i < len(data) - at - 1:
            out.add((data[i + at], data[i + at + 1]))
            i = data.find(stx, i + 1)
    return out


@functools.cache
def _seeds() -> tuple[bytes, ...]:
    frames = seed_frames()
    return tuple(f for kind in ("v2", "v1", "signed", "forged", "stale") for f in frames[kind])


class HostileDatagrams:
    """Seeded source of hostile datagrams for a camera at ``ours`` (never from ``gcs``)."""

    def __init__(self, seed: int, *, ours: tuple[int, int] = (1, 100),
                 gcs: tuple[int, int] = (250, 190)) -> None:
        self._rng = random.Random(seed)
        self._signer = Signer()
        self._ours = ours
        self._gcs = gcs
        self._seeds = _seeds()
        self.redrawn = 0

    def next(self) -> tuple[str, bytes]:
        """One ``(kind, datagram)``."""
        while True:
            kind = self._rng.choices(KINDS, _WEIGHTS)[0]
            data = self._make(kind)
            if self._gcs not in candidate_sources(data):
                return kind, data
            self.redrawn += 1

    def _reader(self, n: int = 256) -> ByteReader:
        return ByteReader(self._rng.randbytes(n))

    def _make(self, kind: str) -> bytes:
        rng = self._rng
        if kind in ("command_long", "command_int"):
            return self._command(COMMAND_LONG if kind == "command_long" else COMMAND_INT)
        if kind in ("heartbeat", "telemetry"):
            r = self._reader()
            msg_id = HEARTBEAT if kind == "heartbeat" else _TELEMETRY[r.u8() % len(_TELEMETRY)]
            payload = heartbeat_payload(r) if msg_id == HEARTBEAT else fuzz_payload(r, msg_id)
            return hostile_frame(r, msg_id, payload, self._signer)
        if kind == "raw":  # raw_frames' length prefix, then the bytes (an even length: CRCs repaired)
            n = rng.randrange(_MAX_RAW)
            return raw_frames(ByteReader(struct.pack("<H", n) + rng.randbytes(n)), KEY)
        if kind in ("mutated", "truncated"):
            frame = rng.choice(self._seeds)
            return self._mutate(frame) if kind == "mutated" else frame[:rng.randrange(len(frame))]
        parts = []
        for _ in range(rng.randint(2, 6)):
            sel = rng.randrange(4)
            parts.append(rng.choice(self._seeds) if sel < 2 else self._command(COMMAND_LONG)
                         if sel == 2 else rng.randbytes(rng.randrange(1, 16)))
        return b"".join(parts)

    def _command(self, msg_id: int) -> bytes:
        r = self._reader()
        return hostile_frame(r, msg_id, command_payload(r, msg_id, _COMMANDS, self._ours), self._signer)

    def _mutate(self, frame: bytes) -> bytes:
        """1-4 bit flips, byte substitutions, insertions or deletions; CRC (and even-link
        signatures) repaired half of the time, so the change reaches the decoder."""
        rng = self._rng
        data = bytearray(frame)
        for _ in range(rng.randint(1, 4)):
            pos = rng.randrange(len(data))
            op = rng.randrange(4)
            if op == 0:
                data[pos] ^= 1 << rng.randrange(8)
            elif op == 1:
                data[pos] = rng.choice((0x00, 0xFF, 0x7F, 0x80, STX_V1, STX_V2))
            elif op == 2:
                data.insert(pos, rng.randrange(256))
            elif len(data) > 1:
                del data[pos]
        return repair_frames(bytes(data), KEY) if rng.random() < 0.5 else bytes(data)


def flood(sock: socket.socket, to: tuple[str, int], source: HostileDatagrams, *, count: int,
          rate_hz: float, seconds: float, burst: int = 16) -> dict[str, object]:
    """Send ``count`` datagrams (or for ``seconds``) at ``rate_hz``; what was sent. SIGINT
    (:class:`KeyboardInterrupt`: the parent saw the service die) ends it early, still counted."""
    sent = dict.fromkeys(KINDS, 0)
    total = n_bytes = blocked = 0
    t0 = time.monotonic()
    deadline = t0 + seconds
    interrupted = False
    try:
        while total < count and (now := time.monotonic()) < deadline:
            due = min(count, int((now - t0) * rate_hz) + 1) - total
            if due <= 0:
                time.sleep(min(0.002, 1.0 / rate_hz))
                continue
            for _ in range(min(due, burst)):
                kind, data = source.next()
                while True:
                    try:
                        sock.sendto(data, to)
                        break
                    except (BlockingIOError, InterruptedError):  # the shared socket is non-blocking
                        blocked += 1
                        time.sleep(0.0005)
                sent[kind] += 1
                total += 1
                n_bytes += len(data)
    except KeyboardInterrupt:
        interrupted = True
    return {"sent": total, "by_kind": sent, "bytes": n_bytes, "blocked": blocked,
            "redrawn": source.redrawn, "interrupted": interrupted, "t_start": t0, "t_end": time.monotonic()}


def main(argv: Sequence[str] | None = None) -> int:
    """The flooder process (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m flightsvc.lab.fuzz._live_flood")
    ap.add_argument("--fd", type=int, required=True, help="a UDP socket to send from (inherited)")
    ap.add_argument("--to", required=True, help="HOST:PORT of the service")
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nice", type=int, default=0)
    ap.add_argument("--ours", default="1,100", help="the camera's sysid,compid")
    ap.add_argument("--gcs", default="250,190", help="the ground station's sysid,compid (never sent)")
    args = ap.parse_args(argv)
    host, port = args.to.rsplit(":", 1)
    ours = tuple(int(v) for v in args.ours.split(","))
    gcs = tuple(int(v) for v in args.gcs.split(","))
    if args.nice:
        os.nice(args.nice)
    source = HostileDatagrams(args.seed, ours=(ours[0], ours[1]), gcs=(gcs[0], gcs[1]))
    print("ready", flush=True)  # the parent takes its first sample of the window now
    with socket.socket(fileno=args.fd) as sock:
        result = flood(sock, (host, int(port)), source, count=args.count, rate_hz=args.rate,
                       seconds=args.seconds)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
