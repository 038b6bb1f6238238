"""The service on every driver: record → replay reproduction, replay/opencv sources through `run`,
recorded telemetry and commands, bad inputs, and backpressure. Real MAVLink bytes over loopback,
real files."""

from __future__ import annotations

import asyncio
import json
import math
import shutil
import socket
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.cli import main
from flightsvc.drivers import TlogRecord
from flightsvc.drivers.tlog import encode_tlog_record
from flightsvc.errors import FileFormatError
from flightsvc.io.sequence import open_sequence, write_sequence
from flightsvc.lab.closed_loop import run_closed_loop
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.recording import (
    CommandKind,
    RecordedCommand,
    read_commands,
    read_geolocation,
    read_tracks,
)
from flightsvc.replay import Playback, ReplayInputs
from flightsvc.service import ComponentConfig, FlightService
from perception.boxes import rect_norm_to_px
from perception.types import BoxPx, Observation, TrackResult, TrackState
from sim import SceneSpec, render_sequence
from sim.mock_autopilot import Flavour


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def sequence_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A canonical 160x120 sequence (car, events, ground truth), 60 frames at 20 fps."""
    sim = render_sequence(SceneSpec(name="svc", seed=5, width_px=160, height_px=120, n_frames=60,
                                    fps=20.0))
    out = tmp_path_factory.mktemp("seq") / "svc"
    write_sequence(out, name="svc", frames=sim.frames, timestamps_us=sim.timestamps_us,
                   modality=sim.modality, fps=sim.fps, groundtruth=sim.boxes, events=sim.events)
    return out


# ------------------------------------------------------------------------------ record → replay


@pytest.mark.slow
@pytest.mark.parametrize(("tracker", "events"), [("csrt", False), ("fusion", True)])
def test_record_then_replay_reproduces_tracks_and_geolocation(tmp_path: Path, tracker: str,
                                                              events: bool) -> None:
    """A closed-loop synthetic flight recorded, then replayed as fast as possible: the replay
    re-issues the recorded track command on its frame and applies the recorded telemetry, so
    every box and every geolocation fix come out bit-equal."""
    rec, out = tmp_path / "rec", tmp_path / "out"
    live = asyncio.run(run_closed_loop(Flavour.ARDUPILOT, duration_s=4.0, tracker=tracker,
                                       events=events, record_dir=rec))
    assert live.ack_result == 0
    assert main(["replay", str(rec), "--out", str(out)]) == 0

    meta = json.loads((rec / "meta.json").read_text())
    assert meta["info"]["tracker"] == tracker and meta["info"]["recording"]["complete"]
    assert (meta["event_sensor"] is not None) == events
    seq = open_sequence(rec)
    assert seq.has_events == events
    if events:
        assert meta["info"]["recording"]["events"] > 1000  # the fusion tracker had live events

    recorded, replayed = read_tracks(rec), read_tracks(out)
    assert len(recorded) == len(seq) == len(replayed) >= 20
    assert np.array_equal(recorded.boxes, replayed.boxes, equal_nan=True)
    assert recorded.states == replayed.states
    tracked = np.isfinite(recorded.boxes).all(axis=1)
    assert tracked.sum() >= 8
    commands = read_commands(rec)
    assert commands is not None and len(commands) == 1
    assert commands[0].kind is CommandKind.RECTANGLE
    assert read_commands(out) == commands
    assert recorded.t_us[int(np.flatnonzero(tracked)[0])] == commands[0].t_us

    # geolocation from the replayed telemetry.tlog: the same fixes, and they match the live run
    live_geo, replay_geo = read_geolocation(rec), read_geolocation(out)
    assert live_geo is not None and replay_geo is not None
    fixes = np.isfinite(live_geo.lat_lon_alt).all(axis=1)
    assert fixes.sum() >= 0.8 * tracked.sum()
    assert np.array_equal(live_geo.lat_lon_alt, replay_geo.lat_lon_alt, equal_nan=True)
    assert np.array_equal(live_geo.state_us, replay_geo.state_us)
    in_memory = [r.geo_lat_lon for r in live.records if r.geo_lat_lon is not None]
    assert len(in_memory) == fixes.sum()
    assert np.allclose(np.array(in_memory), live_geo.lat_lon_alt[fixes, :2])


# ------------------------------------------------------------------------------ sources in `run`


class _Gcs(threading.Thread):
    """A ground station on a blocking socket: sends TRACK_RECTANGLE (retrying until ACKed),
    then listens until stopped."""

    def __init__(self, port: int, corners: tuple[float, float, float, float]) -> None:
        super().__init__(daemon=True)
        self.port, self.corners = port, corners
        self.ack: int | None = None
        self.seen: set[str] = set()
        self.stop = threading.Event()

    def run(self) -> None:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(0.1)
            confirmation = 0
            deadline = time.monotonic() + 20.0
            while not self.stop.is_set() and time.monotonic() < deadline:
                if self.ack is None:
                    cmd = mavlink2.MAVLink_command_long_message(1, 100, 2005, confirmation,
                                                                *self.corners, 0, 0, 0)
                    sock.sendto(cmd.pack(mav), ("127.0.0.1", self.port))
                    confirmation = min(confirmation + 1, 255)
                try:
                    data = sock.recv(4096)
                except (TimeoutError, ConnectionRefusedError):
                    continue
                for msg in mav.parse_buffer(data) or []:
                    self.seen.add(msg.get_type())
                    if msg.get_type() == "COMMAND_ACK" and msg.command == 2005:
                        self.ack = int(msg.result)


def test_run_with_replay_source_tracks_after_a_mavlink_command(sequence_dir: Path,
                                                               tmp_path: Path) -> None:
    seq = open_sequence(sequence_dir)
    x, y, w, h = seq.groundtruth[8]
    corners = (x / seq.width, y / seq.height, (x + w) / seq.width, (y + h) / seq.height)
    port = _free_udp_port()
    gcs = _Gcs(port, corners)
    gcs.start()
    try:
        rc = main(["run", "--source", "replay", "--input", str(sequence_dir), "--mavlink",
                   f"udpin://127.0.0.1:{port}", "--sysid", "1", "--tracker", "csrt",
                   "--record", str(tmp_path / "rec")])
    finally:
        gcs.stop.set()
        gcs.join(5.0)
    assert rc == 0  # the service ended with its source, in real time (3 s)
    assert gcs.ack == 0
    assert "HEARTBEAT" in gcs.seen
    tracks = read_tracks(tmp_path / "rec")
    assert 40 <= len(tracks) <= len(seq)  # paced at the recorded rate: no more frames than there are
    tracking = [s for s in tracks.states if s in (TrackState.TRACKING, TrackState.COASTING)]
    assert len(tracking) >= 15
    commands = read_commands(tmp_path / "rec")
    assert commands is not None and len(commands) == 1
    assert commands[0].box is not None
    assert commands[0].box.as_tuple() == pytest.approx(  # MAVLink params are float32
        rect_norm_to_px(*corners, seq.width, seq.height).as_tuple(), abs=1e-4)
    # the sequence has no calibration: the replay driver's 60 deg pinhole
    assert seq.camera is None
    fx = json.loads((tmp_path / "rec" / "meta.json").read_text())["camera"]["fx"]
    assert fx == pytest.approx(80 / math.tan(math.radians(30)))


def _write_video(path: Path, n: int = 20) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (64, 48))
    assert writer.isOpened()
    for i in range(n):
        img = np.full((48, 64, 3), 40, np.uint8)
        cv2.rectangle(img, (10 + i, 15), (22 + i, 27), (230, 230, 230), -1)
        writer.write(img)
    writer.release()


def test_run_with_opencv_source_on_a_video_file(tmp_path: Path) -> None:
    clip = tmp_path / "clip.avi"
    _write_video(clip)
    rc = main(["run", "--source", "opencv", "--input", str(clip), "--mavlink",
               f"udpout://127.0.0.1:{_free_udp_port()}", "--record", str(tmp_path / "rec"),
               "--option", "realtime=false", "--option", "hfov_deg=90"])
    assert rc == 0
    seq = open_sequence(tmp_path / "rec")
    assert len(seq) == 20 and (seq.width, seq.height) == (64, 48)
    assert seq.timestamps_us[1] == pytest.approx(40_000, abs=1_000)
    assert seq.camera is not None
    assert seq.camera.fx == pytest.approx(32.0)  # 64 px over 90 deg
    assert json.loads((tmp_path / "rec" / "meta.json").read_text())["info"]["source"] == "opencv"


def test_bad_inputs_give_one_clear_error(sequence_dir: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    udp = f"udpout://127.0.0.1:{_free_udp_port()}"
    not_video = tmp_path / "notes.avi"
    not_video.write_text("not a video\n")
    bad_meta = tmp_path / "bad_meta"
    shutil.copytree(sequence_dir, bad_meta)
    (bad_meta / "meta.json").write_text("{")
    bad_png = tmp_path / "bad_png"
    shutil.copytree(sequence_dir, bad_png)
    (bad_png / "frames" / "000003.png").write_bytes(b"not a png")
    cases: list[tuple[list[str], str]] = [
        (["run", "--source", "replay", "--input", str(tmp_path / "missing"), "--mavlink", udp],
         "no such file"),
        (["replay", str(tmp_path / "missing")], "no such file"),
        (["run", "--source", "opencv", "--input", str(not_video), "--mavlink", udp],
         "cannot open file"),
        (["replay", str(bad_meta)], "meta.json"),
        (["replay", str(bad_png), "--out", str(tmp_path / "out")], "000003.png: cannot decode"),
        (["run", "--source", "replay", "--input", str(sequence_dir), "--option", "colour=1"],
         "option 'colour'"),
        (["run", "--source", "nosuch"], "no such driver"),
        (["replay", str(sequence_dir), "--out", str(sequence_dir)], "already holds a recording"),
    ]
    for argv, message in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err, (argv, err)
        assert "Traceback" not in err, err
    # the replay that met the corrupt frame left a readable recording of the frames before it
    assert len(open_sequence(tmp_path / "out")) == 3
    with pytest.raises(SystemExit):
        main(["run", "--size", "640"])


# ------------------------------------------------------------------------------ replay inputs


def _tlog_with_track_command(t_us: int, corners: tuple[float, float, float, float]) -> bytes:
    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(vehicle)  # quadrotor, ardupilot
    cmd = mavlink2.MAVLink_command_long_message(1, 100, 2005, 0, *corners, 0, 0, 0).pack(gcs)
    return encode_tlog_record(0, hb) + encode_tlog_record(t_us, cmd)


def test_replay_takes_commands_from_the_tlog_or_the_groundtruth(sequence_dir: Path,
                                                                tmp_path: Path) -> None:
    seq = open_sequence(sequence_dir)
    # a dataset: the tracker starts on the first ground-truth box, as OPE does
    assert main(["replay", str(sequence_dir), "--tracker", "kcf", "--out", str(tmp_path / "gt")]) == 0
    commands = read_commands(tmp_path / "gt")
    assert commands == (RecordedCommand(int(seq.timestamps_us[0]), CommandKind.RECTANGLE,
                                        BoxPx(*(float(v) for v in seq.groundtruth[0]))),)
    assert np.array_equal(read_tracks(tmp_path / "gt").boxes[0], seq.groundtruth[0])
    # a flight log: the TRACK_RECTANGLE in telemetry.tlog, applied on the frame at its time
    d = tmp_path / "with_tlog"
    shutil.copytree(sequence_dir, d)
    corners = (0.25, 0.25, 0.5, 0.5)
    (d / "telemetry.tlog").write_bytes(_tlog_with_track_command(int(seq.timestamps_us[5]), corners))
    assert main(["replay", str(d), "--tracker", "kcf", "--out", str(tmp_path / "tl")]) == 0
    tracks = read_tracks(tmp_path / "tl")
    assert np.isnan(tracks.boxes[:5]).all()
    assert tuple(tracks.boxes[5]) == pytest.approx(
        rect_norm_to_px(*corners, seq.width, seq.height).as_tuple(), abs=1e-4)
    assert json.loads((tmp_path / "tl" / "meta.json").read_text())["info"]["commands"] == \
        "track commands in telemetry.tlog"


def test_playback_hands_out_each_item_once_in_time_order() -> None:
    stop = RecordedCommand(30, CommandKind.STOP)
    start = RecordedCommand(10, CommandKind.POINT, BoxPx(1.0, 2.0, 3.0, 4.0))
    records = tuple(TlogRecord(t, bytes([t])) for t in (25, 5, 15))
    pb = Playback(ReplayInputs(records, (stop, start), state_times={20: 16}))
    assert pb.state_time(20) == 16 and pb.state_time(21) == 21
    assert [r.t_us for r in pb.telemetry_until(16)] == [5, 15]
    assert pb.commands_until(20) == [start]
    assert pb.telemetry_until(16) == [] and [r.t_us for r in pb.telemetry_until(99)] == [25]
    assert pb.commands_until(99) == [stop]


def test_recorded_command_lines_round_trip(tmp_path: Path) -> None:
    box = BoxPx(0.1 + 0.2, 1 / 3, 29.999999, 1e-7)
    for cmd in (RecordedCommand(5, CommandKind.RECTANGLE, box), RecordedCommand(6, CommandKind.STOP)):
        assert RecordedCommand.parse(cmd.line()) == cmd
    with pytest.raises(ValueError, match="needs"):
        RecordedCommand(1, CommandKind.POINT)
    (tmp_path / "track_commands.txt").write_text("5,stop\n6,jump\n")
    with pytest.raises(FileFormatError, match="line 2"):
        read_commands(tmp_path)
    (tmp_path / "track_commands.txt").write_text("5,stop\n6,rectangle,1.0,2")  # torn last line
    assert read_commands(tmp_path) == (RecordedCommand(5, CommandKind.STOP),)
    assert read_commands(tmp_path / "nothing") is None


# ------------------------------------------------------------------------------ backpressure


class _SlowTracker:
    """Takes 0.3 s per frame (a tracker far slower than the camera)."""

    def __init__(self) -> None:
        self.box = BoxPx(0, 0, 1, 1)

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box

    def update(self, obs: Observation) -> TrackResult:
        time.sleep(0.3)
        return TrackResult(obs.t_us, self.box, 0.9, TrackState.TRACKING)


async def _slow_tracker_flight(port: int) -> dict[str, Any]:
    svc = FlightService(ComponentConfig(mavlink_url=f"udpin://127.0.0.1:{port}", system_id=1),
                        SyntheticSource(width=160, height=120, events=True),
                        tracker_factory=lambda _name: _SlowTracker())
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    out: dict[str, Any] = {"ack_s": [], "heartbeats": 0}
    acks: asyncio.Queue[int] = asyncio.Queue()

    async def listen() -> None:
        while True:
            for msg in mav.parse_buffer(await loop.sock_recv(sock, 4096)) or []:
                if msg.get_type() == "COMMAND_ACK":
                    acks.put_nowait(int(msg.command))
                elif msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 100:
                    out["heartbeats"] += 1

    async def command(cmd: int, *params: float, confirmation: int = 0) -> float:
        t0 = time.monotonic()
        msg = mavlink2.MAVLink_command_long_message(1, 100, cmd, confirmation, *params)
        sock.sendto(msg.pack(mav), ("127.0.0.1", port))
        async with asyncio.timeout(2.0):
            while await acks.get() != cmd:
                pass
        return time.monotonic() - t0

    async with svc:
        listener = asyncio.create_task(listen())
        try:
            await command(2005, 0.4, 0.4, 0.6, 0.6, 0, 0, 0)
            out["heartbeats"] = 0
            t_end = time.monotonic() + 2.5
            i = 0
            while time.monotonic() < t_end:
                out["ack_s"].append(await command(512, 259 + (i % 2) * 16, 0, 0, 0, 0, 0, 0))
                i += 1
                await asyncio.sleep(0.2)
            out["stats"] = svc.source.stats
            out["records"] = len(svc.records)
            out["health"] = svc.last_health
        finally:
            listener.cancel()
            sock.close()
    return out


def test_a_slow_tracker_drops_frames_but_never_delays_heartbeats_or_acks() -> None:
    out = asyncio.run(_slow_tracker_flight(_free_udp_port()))
    assert len(out["ack_s"]) >= 8
    assert max(out["ack_s"]) < 0.15, out["ack_s"]
    assert out["heartbeats"] >= 2          # 1 Hz over 2.5 s
    stats = out["stats"]
    assert stats.frames_dropped >= 15      # the camera went on at 20 fps, latest wins
    assert out["records"] <= 15            # ~3 frames a second got tracked
    assert stats.event_packets_received >= 40
    assert out["health"] is not None and out["health"]["source"]["frames_dropped"] > 0
