"""The MAVLink fuzz harnesses, bounded and seeded: the seed corpus, hypothesis-drawn inputs, the
pinned findings, and one short atheris run of the three targets together (``-runs=N -seed=1``).
The ten-minute campaign is ``flightsvc fuzz mavlink --seconds 600`` (README, Development)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.lab.fuzz._frames import ByteReader, build_frame, patch, payload_size, repair_frames
from flightsvc.lab.fuzz.campaign import TARGET_NAMES, parse_libfuzzer, run_target
from flightsvc.lab.fuzz.mavlink import KEY, TARGETS, InvariantViolation, codec_target, seed_corpus
from mav_bridge import Codec, SigningConfig

CORPUS = seed_corpus()
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])

#: Inputs the fuzzers found (before the fixes in mav_bridge): a HEARTBEAT from sysid 0 adopted as our
#: identity (the camera's and the gimbal's, then every message we send fails to encode), and a
#: MOUNT_LEGACY setpoint seeded from a gimbal attitude of 90 deg pitch outside the (-90, 30) range.
FINDINGS = {
    "camera-sysid0": ("camera", bytes.fromhex(
        "c6b766cb9b3d74132a88b5a2da82a704991925521486654a4f6d7c3fdbee11e07378399dbd287e4776d10a48"
        "d8edcdaef6e23baca47da420a0cc8d8c6332a31d40970d795a82f7d052a5d05d2851006d85bdce6611188a6b"
        "0a09c1102b7f357ec529162a5637e79f85f094df9bc9130cade2fe38863576")),
    "gimbal-legacy-pitch": ("gimbal", bytes.fromhex(
        "bff6cae2a843b25d8da27b02549d91149dfe0946d8ff5e8b045a2a530e463250029c07c1ffc748d45e334df1"
        "1b3ee1161f2be521bf61f87c9c67c4d6fdcb428b847b6226ba07ddff1a7984f02ed50e9c4e51c17239e48c5e"
        "72d99b6e91bd38bdd9d63512687f5bcb5fcae0a0e1d4dee56187930d5250f512e59d61b37f27")),
}


def test_targets_and_names_agree() -> None:
    assert tuple(TARGETS) == TARGET_NAMES == tuple(CORPUS)
    assert all(len(seeds) >= 5 for seeds in CORPUS.values())


@pytest.mark.parametrize("target", TARGET_NAMES)
def test_seed_corpus_keeps_every_invariant(target: str) -> None:
    for data in CORPUS[target]:
        TARGETS[target](data)


@pytest.mark.parametrize("name", sorted(FINDINGS))
def test_pinned_findings_stay_fixed(name: str) -> None:
    target, data = FINDINGS[name]
    TARGETS[target](data)


@FUZZ
@given(st.binary(max_size=700))
def test_codec_on_arbitrary_bytes(data: bytes) -> None:
    codec_target(data)


@FUZZ
@given(st.sampled_from(TARGET_NAMES), st.data())
def test_mutated_seeds(target: str, data: st.DataObject) -> None:
    seed = bytearray(data.draw(st.sampled_from(CORPUS[target])))
    for _ in range(data.draw(st.integers(1, 6))):
        pos = data.draw(st.integers(0, len(seed)))
        kind = data.draw(st.integers(0, 2))
        if kind == 0 and pos < len(seed):
            seed[pos] = data.draw(st.integers(0, 255))
        elif kind == 1:
            del seed[pos:pos + data.draw(st.integers(1, 16))]
        else:
            seed[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
    TARGETS[target](bytes(seed))


@FUZZ
@given(st.sampled_from(("camera", "gimbal")), st.binary(max_size=600))
def test_programs_from_arbitrary_bytes(target: str, data: bytes) -> None:
    TARGETS[target](data)


# --- the harness's own building blocks -------------------------------------------------------------

def test_built_frames_are_what_pymavlink_parses() -> None:
    payload = bytearray(payload_size(76))
    patch(payload, 76, "command", 2005)
    patch(payload, 76, "param1", 0.25)
    patch(payload, 76, "target_component", 100)
    for v1 in (False, True):
        frame = build_frame(76, bytes(payload), src=(255, 190), seq=7, v1=v1)
        parser = mavlink2.MAVLink(None, 0, 0)
        (msg,) = parser.parse_buffer(frame)
        assert (msg.command, msg.param1, msg.target_component, msg.get_seq()) == (2005, 0.25, 100, 7)
        assert (frame[0] == 0xFE) == v1
    codec = Codec(1, 100, signing=SigningConfig(KEY, initial_timestamp=10))
    good = build_frame(0, bytes(9), src=(1, 1), signing=(KEY, 0, 20))
    bad = build_frame(0, bytes(9), src=(1, 1), signing=(KEY, 0, 30), corrupt_signature=True)
    assert len(codec.feed(good)) == 1 and codec.feed(bad) == []
    assert codec.stats.bad_signature == 1
    broken = bytearray(good)
    broken[12] ^= 0xFF  # payload byte: CRC and signature now wrong
    assert Codec(1, 100).feed(bytes(broken)) == []
    assert len(Codec(1, 100).feed(repair_frames(bytes(broken), KEY))) == 1


def test_byte_reader_never_runs_out() -> None:
    r = ByteReader(b"\x01\x02")
    assert (r.u8(), r.u16(), r.u32(), r.remaining) == (1, 2, 0, 0)
    assert math.isnan(ByteReader(b"").f32())  # selector 0: the first special value, NaN


def test_a_broken_invariant_is_reported() -> None:
    from flightsvc.lab.fuzz._mav_checks import check_accounting

    codec = Codec(1, 100)
    frame = build_frame(0, bytes(9), src=(1, 1))
    (msg,) = codec.feed(frame + b"\x00junk")
    check_accounting(codec, len(frame) + 5, [msg], datagram=False)
    with pytest.raises(InvariantViolation, match="decoded 1 != 0"):
        check_accounting(codec, len(frame) + 5, [], datagram=False)
    with pytest.raises(InvariantViolation, match="bytes_in"):
        check_accounting(codec, len(frame), [msg], datagram=False)


def test_parse_libfuzzer_output() -> None:
    text = ("#2\tINITED cov: 10 ft: 12 corp: 3/40b exec/s: 0 rss: 60Mb\n"
            "#512\tpulse  cov: 40 ft: 90 corp: 9/1Kb lim: 40 exec/s: 256 rss: 61Mb\n"
            "#1000\tDONE   cov: 44 ft: 101 corp: 11/2Kb lim: 60 exec/s: 333 rss: 61Mb\n"
            "Done 1000 runs in 3 second(s)\n")
    assert parse_libfuzzer(text) == {"executions": 1000, "coverage": 44, "features": 101,
                                     "corpus_size": 11, "exec_per_s": 1000 / 3}


# --- atheris, bounded -----------------------------------------------------------------------------

@pytest.mark.skipif(importlib.util.find_spec("atheris") is None, reason="atheris is not installed")
def test_atheris_bounded_run(tmp_path: Path) -> None:
    """The three targets in one atheris process (one start-up): 1000 seeded runs."""
    result = run_target("mixed", tmp_path / "corpus", tmp_path / "crashes", runs=1000, seed=1)
    assert result.ok, result.log
    assert result.executions == 1000
    assert result.coverage > 300 and result.features > result.coverage
