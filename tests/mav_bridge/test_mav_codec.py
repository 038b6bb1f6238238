"""Codec: framing, robustness, signing — checked against an independent pymavlink MAVLink instance."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import Codec, SigningConfig, signing_timestamp
from mav_bridge.messages import command_long, heartbeat

KEY = bytes(range(32))
T0 = signing_timestamp(1_767_225_600.0)  # 2026-01-01, fixed so the tests do not read the clock


class Peer:
    """A ground station built straight on pymavlink (not on our codec)."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 timestamp: int = T0) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = 3
            self.mav.signing.timestamp = timestamp
            self.mav.signing.sign_outgoing = True

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(data)

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 100)) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self.pack(self.mav.command_long_encode(target[0], target[1], command, 0, *p))

    def parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        msgs = self.mav.parse_buffer(data) or []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]


def test_encode_is_mavlink2_with_our_ids_and_parses_elsewhere() -> None:
    codec = Codec(1, 100)
    data = codec.encode(heartbeat())
    assert data[0] == 0xFD
    (msg,) = Peer().parse(data)
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 100)
    assert (msg.type, msg.autopilot) == (30, 8)
    other = Peer().parse(codec.encode(heartbeat(), source=(7, 101)))[0]
    assert (other.get_srcSystem(), other.get_srcComponent()) == (7, 101)
    assert codec.stats.encoded == 2


def test_sequence_numbers_increment() -> None:
    codec = Codec(1, 100)
    seqs = [Peer().parse(codec.encode(heartbeat()))[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_round_trip_through_our_own_decoder_keeps_nan() -> None:
    a, b = Codec(255, 190), Codec(1, 100)
    params = (1.5, 0.5, 0.1, math.nan, math.nan, math.nan, math.nan)
    frame = a.encode(command_long(target_system=1, target_component=100, command=2004, params=params))
    (msg,) = b.feed(frame)
    assert msg.get_type() == "COMMAND_LONG"
    assert msg.param1 == 1.5  # type: ignore[attr-defined]
    assert math.isnan(msg.param4)  # type: ignore[attr-defined]


def test_partial_frames_split_across_feeds() -> None:
    peer, codec = Peer(), Codec(1, 100)
    stream = peer.heartbeat() + peer.command(512, 259) + peer.heartbeat()
    got = []
    for i in range(len(stream)):
        got += codec.feed(stream[i:i + 1])
    assert [m.get_type() for m in got] == ["HEARTBEAT", "COMMAND_LONG", "HEARTBEAT"]
    assert codec.pending_bytes == 0
    assert codec.stats.garbage_bytes == 0
    assert codec.stats.decoded == 3


def test_garbage_between_frames_is_skipped_and_counted() -> None:
    peer, codec = Peer(), Codec(1, 100)
    junk = b"\x00\x01hello world\x7f" * 3
    got = codec.feed(junk + peer.heartbeat() + junk + peer.heartbeat() + junk)
    assert len(got) == 2
    assert codec.stats.garbage_bytes == 3 * len(junk)


def test_bad_crc_is_dropped_and_the_next_frame_survives() -> None:
    peer, codec = Peer(), Codec(1, 100)
    bad = bytearray(peer.heartbeat())
    bad[12] ^= 0xFF  # corrupt a payload byte
    got = codec.feed(bytes(bad) + peer.heartbeat())
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert codec.stats.bad_crc >= 1
    assert codec.stats.garbage_bytes >= 1


def test_truncated_frame_does_not_swallow_the_following_frames() -> None:
    peer, codec = Peer(), Codec(1, 100)
    first = peer.command(2005, 0.4, 0.4, 0.6, 0.6)
    truncated = first[: len(first) // 2]
    frames = [peer.heartbeat() for _ in range(4)]
    got = codec.feed(peer.heartbeat() + truncated + b"".join(frames))
    got += codec.feed(b"".join(peer.heartbeat() for _ in range(2)))
    assert sum(m.get_type() == "HEARTBEAT" for m in got) == 7
    assert codec.stats.bad_crc >= 1


def test_unknown_incompat_flags_resync() -> None:
    peer, codec = Peer(), Codec(1, 100)
    hb = bytearray(peer.heartbeat())
    hb[2] = 0x80
    got = codec.feed(bytes(hb) + peer.heartbeat())
    assert len(got) == 1
    assert codec.stats.bad_header == 1


def test_mavlink1_frames_decode_and_are_counted() -> None:
    peer, codec = Peer(), Codec(1, 100)
    v1 = peer.mav.heartbeat_encode(2, 3, 0, 0, 4).pack(peer.mav, force_mavlink1=True)
    (msg,) = codec.feed(v1)
    assert msg.get_type() == "HEARTBEAT"
    assert codec.stats.mavlink1 == 1


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_random_bytes_never_raise(chunks: list[bytes]) -> None:
    codec = Codec(1, 100)
    for chunk in chunks:
        codec.feed(chunk)
    assert codec.pending_bytes < 280 + 13
    assert codec.stats.bytes_in == sum(map(len, chunks))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200), st.binary(max_size=200))
def test_random_bytes_around_a_valid_frame_never_raise(pre: bytes, post: bytes) -> None:
    codec = Codec(1, 100)
    got = codec.feed(pre + Peer().heartbeat() + post) + codec.feed(Peer().heartbeat() * 3)
    assert len(got) <= 5


@pytest.mark.parametrize(("sysid", "compid"), [(0, 100), (256, 100), (1, -1), (1, 256)])
def test_bad_identity_rejected(sysid: int, compid: int) -> None:
    with pytest.raises(ValueError, match="id must be"):
        Codec(sysid, compid)


# ------------------------------------------------------------------------------------ signing


def signed_codec(**kw: object) -> Codec:
    return Codec(1, 100, signing=SigningConfig(KEY, link_id=1, initial_timestamp=T0, **kw))  # type: ignore[arg-type]


def test_signing_key_is_not_in_repr() -> None:
    cfg = SigningConfig(KEY)
    assert KEY.hex() not in repr(cfg)
    assert repr(KEY) not in repr(cfg)


def test_signing_config_validation() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short")
    with pytest.raises(ValueError, match="link_id"):
        SigningConfig(KEY, link_id=300)


def test_signed_peer_accepted_and_our_output_is_signed() -> None:
    codec, peer = signed_codec(), Peer(key=KEY)
    (msg,) = codec.feed(peer.heartbeat())
    assert msg.get_signed()
    out = codec.encode(heartbeat())
    assert out[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    checker = Peer(key=KEY)
    (back,) = checker.parse(out)
    assert back.get_signed()


def test_unsigned_refused_and_counted() -> None:
    codec = signed_codec()
    assert codec.feed(Peer().heartbeat() + Peer().command(2010)) == []
    assert codec.stats.unsigned_refused == 2
    assert codec.stats.decoded == 0


def test_wrong_key_refused() -> None:
    codec = signed_codec()
    assert codec.feed(Peer(key=bytes(32)).heartbeat()) == []
    assert codec.stats.bad_signature == 1


def test_replay_refused_and_forgery_cannot_lock_out_the_sender() -> None:
    codec, peer = signed_codec(), Peer(key=KEY)
    frame = peer.heartbeat()
    assert len(codec.feed(frame)) == 1
    assert codec.feed(frame) == []  # same timestamp again: replay
    assert codec.stats.bad_signature == 1
    # a forged frame with a far-future timestamp (but no valid signature) must not poison the stream
    forger = Peer(sysid=255, compid=190, key=bytes(32), timestamp=T0 + 10**9)
    forger.mav.signing.link_id = 3
    assert codec.feed(forger.heartbeat()) == []
    assert len(codec.feed(peer.heartbeat())) == 1


def test_stale_new_stream_refused() -> None:
    codec = signed_codec()
    old = Peer(key=KEY, timestamp=T0 - 120 * 100_000)  # two minutes behind us
    assert codec.feed(old.heartbeat()) == []
    assert codec.stats.bad_signature == 1


def test_allow_unsigned_ids() -> None:
    codec = signed_codec(allow_unsigned_msg_ids=frozenset({0}))
    assert len(codec.feed(Peer().heartbeat())) == 1
    assert codec.feed(Peer().command(2010)) == []


def test_datagram_mode_never_holds_bytes_back() -> None:
    peer, codec = Peer(), Codec(1, 100)
    spurious = b"\xfe\xff"  # a MAVLink 1 start byte claiming a 263-byte frame
    got = codec.feed(spurious + peer.heartbeat() + peer.heartbeat()[:7], datagram=True)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert codec.pending_bytes == 0
    assert codec.stats.truncated >= 2
