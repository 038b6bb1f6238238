"""The runnable camera component on real sockets: bad bytes on the link, and the two CLIs together."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.io.sequence import open_sequence
from flightsvc.lab.synthetic import gimbal_attitude_from_state
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.service import ComponentConfig, FlightService
from mav_bridge import GimbalState


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_gimbal_state_round_trip() -> None:
    state = GimbalState.from_euler(0.0, -0.9, 0.4, t_us=0)
    att = gimbal_attitude_from_state(state)
    assert att.pitch_rad == pytest.approx(-0.9)
    assert att.yaw_rad == pytest.approx(0.4)
    assert not att.yaw_in_earth_frame
    earth = gimbal_attitude_from_state(GimbalState.from_euler(0.0, -0.5, 1.0, t_us=0,
                                                              yaw_in_earth_frame=True))
    assert earth.yaw_in_earth_frame


async def _garbage_then_discovery(port: int) -> list[str]:
    app = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{port}", system_id=1),
                        SyntheticSource(width=160, height=120))
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs.robust_parsing = True
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    loop = asyncio.get_running_loop()
    received: list[str] = []
    async with app:  # returns once the first frame is in and the link is open
        request = mavlink2.MAVLink_command_long_message(1, 100, 512, 0, 259, 0, 0, 0, 0, 0, 0)
        good = request.pack(gcs)
        for junk in (b"\xfd" * 40, os.urandom(300), good[: len(good) // 2], b"\x00", good[:-1] + b"\x01"):
            sock.sendto(junk, ("127.0.0.1", port))
        sock.sendto(good, ("127.0.0.1", port))
        async with asyncio.timeout(3.0):
            while "CAMERA_INFORMATION" not in received:
                data = await loop.sock_recv(sock, 2048)
                received.extend(msg.get_type() for msg in gcs.parse_buffer(data) or [])
        assert app.started
        assert app.codec.stats.garbage_bytes + app.codec.stats.bad_crc > 0
    sock.close()
    return received


def test_garbage_on_the_link_does_not_stop_the_component() -> None:
    received = asyncio.run(_garbage_then_discovery(_free_udp_port()))
    assert "COMMAND_ACK" in received
    assert "CAMERA_INFORMATION" in received


@pytest.mark.slow
def test_run_and_mock_autopilot_clis_talk(tmp_path: Path) -> None:
    port = _free_udp_port()
    exe = [sys.executable, "-m", "flightsvc"]
    mock = subprocess.Popen(
        [*exe, "mock-autopilot", "--flavour", "px4", "--link", f"udpin://127.0.0.1:{port}",
         "--gcs", "--duration", "8"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # Start the component only once the mock is listening: its own start-up (imports) can
        # take longer than any fixed sleep on a loaded machine, and a component that starts
        # first sends its heartbeats to a closed port (this test was flaky with a 1 s sleep).
        assert mock.stdout is not None
        seen = ""
        while "sim.mock_autopilot" not in seen:  # the runner logs once its socket is bound
            line = mock.stdout.readline()
            assert line, f"mock autopilot exited before listening: {seen}"
            seen += line
        run = subprocess.run(
            [*exe, "run", "--source", "synthetic", "--mavlink", f"udpout://127.0.0.1:{port}",
             "--duration", "3"], capture_output=True, text=True, timeout=60, check=False)
        assert run.returncode == 0, run.stderr
        out, _ = mock.communicate(timeout=30)
    finally:
        mock.kill()
    assert mock.returncode == 0, out
    assert "CAMERA_INFORMATION=1" in out
    assert "GIMBAL_DEVICE_ATTITUDE_STATUS" in out


def test_run_rejects_bad_arguments() -> None:
    exe = [sys.executable, "-m", "flightsvc"]
    bad_url = subprocess.run([*exe, "run", "--mavlink", "http://x:1", "--duration", "1"],
                             capture_output=True, text=True, timeout=60, check=False)
    assert bad_url.returncode != 0
    assert "config mavlink" in bad_url.stderr
    assert "Traceback" not in bad_url.stderr


def test_signing_key_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hashlib

    from flightsvc.errors import ConfigError
    from flightsvc.signing import SIGNING_KEY_ENV, load_signing_key

    monkeypatch.delenv(SIGNING_KEY_ENV, raising=False)
    assert load_signing_key() is None
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    assert load_signing_key(tmp_path / "raw.key") == raw
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    assert load_signing_key(tmp_path / "hex.key") == raw
    monkeypatch.setenv(SIGNING_KEY_ENV, "correct horse battery staple")
    assert load_signing_key() == hashlib.sha256(b"correct horse battery staple").digest()
    with pytest.raises(ConfigError, match="signing_key_file") as info:
        load_signing_key(tmp_path / "missing.key")
    assert raw.hex() not in str(info.value)


async def _signed_discovery(port: int, key: bytes) -> tuple[list[str], list[str], int]:
    app = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{port}", system_id=1,
                                        signing_key=key),
                        SyntheticSource(width=160, height=120))
    loop = asyncio.get_running_loop()

    def gcs(signed: bool) -> mavlink2.MAVLink:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        if signed:
            mav.signing.secret_key = key
            mav.signing.link_id = 1
            mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
            mav.signing.sign_outgoing = True
        return mav

    async def ask(mav: mavlink2.MAVLink) -> list[str]:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        got: list[str] = []
        try:
            req = mavlink2.MAVLink_command_long_message(1, 100, 512, 0, 259, 0, 0, 0, 0, 0, 0)
            sock.sendto(req.pack(mav), ("127.0.0.1", port))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    while "CAMERA_INFORMATION" not in got:
                        data = await loop.sock_recv(sock, 2048)
                        got.extend(m.get_type() for m in mav.parse_buffer(data) or [])
        finally:
            sock.close()
        return got

    async with app:
        unsigned = await ask(gcs(signed=False))
        signed = await ask(gcs(signed=True))
        refused = app.codec.stats.unsigned_refused
    return unsigned, signed, refused


def test_signing_refuses_unsigned_commands() -> None:
    unsigned, signed, refused = asyncio.run(_signed_discovery(_free_udp_port(), bytes(range(32))))
    assert "COMMAND_ACK" not in unsigned
    assert refused >= 1
    assert "COMMAND_ACK" in signed
    assert "CAMERA_INFORMATION" in signed


def _start_run(record: Path) -> subprocess.Popen[str]:
    port = _free_udp_port()  # nobody listens: the component runs on its own
    return subprocess.Popen(
        [sys.executable, "-m", "flightsvc", "run", "--mavlink", f"udpout://127.0.0.1:{port}",
         "--record", str(record), "--duration", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_frames(record: Path, n: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ts = record / "timestamps.txt"
        if ts.exists() and len(ts.read_text().splitlines()) >= n:
            return
        time.sleep(0.1)
    raise AssertionError(f"no {n} frames recorded in {timeout_s} s")


@pytest.mark.slow
def test_sigterm_shuts_down_cleanly_with_a_readable_recording(tmp_path: Path) -> None:
    import signal

    proc = _start_run(tmp_path / "rec")
    try:
        _wait_for_frames(tmp_path / "rec", 10)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert elapsed < 2.0 + 1.0  # 2 s budget, plus interpreter teardown slack on a loaded machine
    seq = open_sequence(tmp_path / "rec")
    assert len(seq) >= 10
    assert sum(1 for _ in seq.frames()) == len(seq)


@pytest.mark.slow
def test_kill_9_leaves_a_recording_readable_to_the_last_flush(tmp_path: Path) -> None:
    import signal

    from flightsvc.recording import repair_recording

    proc = _start_run(tmp_path / "rec")
    try:
        _wait_for_frames(tmp_path / "rec", 10)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
    finally:
        proc.kill()
    repair_recording(tmp_path / "rec")  # trims a frame written without its timestamp, if any
    seq = open_sequence(tmp_path / "rec")
    assert len(seq) >= 10
    assert sum(1 for _ in seq.frames()) == len(seq)


def test_the_signing_key_never_leaves_the_service(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  caplog: pytest.LogCaptureFixture) -> None:
    """#18 security: the key is not in logs, the recording, ``config show`` or error messages."""
    from flightsvc.cli import main
    from flightsvc.signing import load_signing_key

    raw = bytes(range(101, 133))
    key_file = tmp_path / "mav.key"
    key_file.write_text(raw.hex() + "\n")
    key = load_signing_key(key_file)
    assert key == raw
    needles = [raw.hex(), raw.hex().upper(), repr(raw), str(list(raw))]

    async def fly() -> None:
        app = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{_free_udp_port()}",
                                            system_id=1, signing_key=key, tracker="csrt"),
                            SyntheticSource(width=160, height=120), record_dir=tmp_path / "rec")
        await app.run(duration_s=1.5)
        assert raw.hex() not in repr(app.config)

    with caplog.at_level("DEBUG"):
        asyncio.run(fly())
        assert main(["config", "show", "--signing-key-file", str(key_file)]) == 0
        # a run that fails after the key was read (no such recording): its error names no key
        assert main(["run", "--signing-key-file", str(key_file), "--source", "replay",
                     "--input", str(tmp_path / "no-such-recording"), "--duration", "0.1"]) == 2
    out = capsys.readouterr()
    texts = {"logs": caplog.text, "stdout": out.out, "stderr": out.err}
    for path in (tmp_path / "rec").rglob("*"):
        if path.is_file() and path.suffix != ".png":
            texts[str(path)] = path.read_bytes().decode("latin-1")
    for where, text in texts.items():
        for needle in needles:
            assert needle not in text, f"the signing key is in {where}"
        assert raw not in text.encode("latin-1"), f"the raw key bytes are in {where}"
    assert len(texts) > 5  # meta.json, timestamps, tracks, telemetry.tlog, ... were searched
