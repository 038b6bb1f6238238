"""End to end over loopback: the service, the mock autopilot (both flavours, with its ground
station) and a real Mosquitto started on a free port, all on real sockets.

One flight per flavour: the GCS sends the track rectangle over MAVLink → COMMAND_ACK → tracking
status stream → gimbal setpoints → the target is held in the centre; MQTT track messages with the
documented schema and 1 Hz health; the broker is killed mid-flight (tracking, status and gimbal
commands carry on) and restarted (the service reconnects and publishes again, and obeys
``.../cmd`` stop/track over the new connection); the flight is recorded. Then ``flightsvc demo
--mqtt`` against a live broker and against a closed port.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiomqtt
import cv2
import numpy as np
import pytest
from mosquitto import MosquittoBroker, free_port
from pymavlink.dialects.v20 import common as mav

from flightsvc.cli import main
from flightsvc.drivers.tlog import read_tlog
from flightsvc.io.sequence import open_sequence
from flightsvc.lab.closed_loop import DuringFlight, loop_metrics, run_closed_loop
from flightsvc.lab.synthetic_driver import SyntheticSource
from flightsvc.mqtt import MqttConfig, parse_mqtt_url
from flightsvc.recording import CommandKind, read_commands, read_tracks
from flightsvc.service import FlightService
from perception.types import TrackState
from sim.mock_autopilot import Direction, Flavour, MockAutopilotRunner

VEHICLE = "e2e"
TRACK_KEYS = {"v", "t_us", "state", "score", "box_px", "box_norm", "geo"}
GEO_KEYS = {"lat_deg", "lon_deg", "alt_m", "h_acc_m"}
STATES = {"idle", "tracking", "coasting", "lost", "redetected"}
SETPOINT = {Flavour.ARDUPILOT: "GIMBAL_MANAGER_SET_PITCHYAW",
            Flavour.PX4: "GIMBAL_MANAGER_SET_ATTITUDE"}
STATUS = "CAMERA_TRACKING_IMAGE_STATUS"
HOME = (47.397742, 8.545594)  # the mock's home: where the vehicle hovers

LISTEN_S = 3.0   # broker up, from the ACK to the kill
DOWN_S = 2.0     # broker down: from ~3 s after the command, where the centring is measured
FLIGHT_S = 9.5   # the service's whole run (the command goes out at 1.5 s; `during` ends by ~7 s)


@dataclass
class _Seen:
    """What the ``during`` coroutine saw and counted while the flight went on."""

    tracks: list[dict[str, Any]] = field(default_factory=list)
    health: list[dict[str, Any]] = field(default_factory=list)
    tracks_after_restart: list[dict[str, Any]] = field(default_factory=list)
    down: dict[str, int] = field(default_factory=dict)   # growth while the broker was down
    up: dict[str, int] = field(default_factory=dict)     # growth over as long with the broker up
    up_s: float = 0.0
    down_s: float = 0.0
    connected_while_down: bool = True
    stop_t_us: int = 0     # frames' clock: first frame after the MQTT stop
    retrack_t_us: int = 0  # frames' clock: first frame tracking again after the MQTT track
    idle_after_stop: bool = False


def _counts(svc: FlightService, runner: MockAutopilotRunner, setpoint: str) -> dict[str, int]:
    rec = runner.mock.recorder
    return {"frames": len(svc.records), "status": rec.count(STATUS, Direction.RX),
            "setpoints": rec.count(setpoint, Direction.RX)}


async def _collect(client: aiomqtt.Client, seen: _Seen, seconds: float) -> None:
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(seconds):
            async for msg in client.messages:
                doc = json.loads(msg.payload)
                (seen.tracks if msg.topic.matches(f"flightsvc/{VEHICLE}/track")
                 else seen.health).append(doc)


async def _wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)


def _during(broker: MosquittoBroker, seen: _Seen, flavour: Flavour) -> DuringFlight:
    setpoint = SETPOINT[flavour]

    async def during(svc: FlightService, runner: MockAutopilotRunner, camera: SyntheticSource) -> None:
        # 1. broker up: track messages and health, as a ground station would subscribe
        async with aiomqtt.Client(broker.host, broker.port) as sub:
            await sub.subscribe(f"flightsvc/{VEHICLE}/#")
            t_up, before_up = time.monotonic(), _counts(svc, runner, setpoint)
            await _collect(sub, seen, LISTEN_S)
            after_up = _counts(svc, runner, setpoint)
            seen.up_s = time.monotonic() - t_up
            seen.up = {k: after_up[k] - before_up[k] for k in before_up}
        # 2. broker killed: frames, tracking status and gimbal commands keep flowing
        before = _counts(svc, runner, setpoint)
        t_down = time.monotonic()
        await asyncio.to_thread(broker.kill)
        await asyncio.sleep(DOWN_S)
        after = _counts(svc, runner, setpoint)
        seen.down_s = time.monotonic() - t_down
        seen.down = {k: after[k] - before[k] for k in before}
        stats = svc.mqtt_stats
        seen.connected_while_down = stats is not None and stats.connected
        # 3. broker back on the same port: the service reconnects (jittered backoff) and publishes
        await asyncio.to_thread(broker.start)
        async with aiomqtt.Client(broker.host, broker.port) as sub:
            await sub.subscribe(f"flightsvc/{VEHICLE}/track")
            async with asyncio.timeout(5.0):
                async for msg in sub.messages:
                    seen.tracks_after_restart.append(json.loads(msg.payload))
                    if len(seen.tracks_after_restart) >= 3:
                        break
            # 4. ``.../cmd`` over the new connection (its subscription was renewed): stop, track
            await _wait_for(lambda: (s := svc.mqtt_stats) is not None and s.connected, 3.0,
                            "the service's MQTT reconnection")
            cmd = f"flightsvc/{VEHICLE}/cmd"
            sent_us = svc.records[-1].t_us
            sent_mono_us = time.monotonic_ns() // 1000  # the mock recorder's clock
            await sub.publish(cmd, json.dumps({"cmd": "stop"}), qos=1)
            await _wait_for(lambda: svc.records[-1].t_us > sent_us
                            and svc.records[-1].state is TrackState.IDLE, 3.0, "the MQTT stop")
            seen.stop_t_us = next(r.t_us for r in svc.records
                                  if r.t_us > sent_us and r.state is TrackState.IDLE)
            await _wait_for(lambda: any(
                m.msg.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
                for m in runner.mock.recorder.messages(STATUS, Direction.RX, since_us=sent_mono_us)),
                3.0, "an IDLE tracking status at the GCS")
            seen.idle_after_stop = True
            truth = camera.annotation(svc.records[-1].t_us)
            assert truth is not None
            x, y, w, h = truth.as_tuple()
            W, H = svc.model.width_px, svc.model.height_px
            await sub.publish(cmd, json.dumps({"cmd": "track",
                                               "box_norm": [x / W, y / H, w / W, h / H]}), qos=1)
            await _wait_for(lambda: svc.records[-1].state is TrackState.TRACKING
                            and svc.records[-1].t_us > seen.stop_t_us, 3.0, "the MQTT track")
            seen.retrack_t_us = next(r.t_us for r in svc.records
                                     if r.t_us > seen.stop_t_us and r.state is TrackState.TRACKING)

    return during


def _check_track_message(t: dict[str, Any]) -> None:
    assert set(t) == TRACK_KEYS, t
    assert t["v"] == 1 and type(t["v"]) is int
    assert type(t["t_us"]) is int
    assert t["state"] in STATES
    assert t["score"] is None or type(t["score"]) is float
    if t["box_px"] is None:
        assert t["box_norm"] is None
    else:
        assert len(t["box_px"]) == 4 and all(type(v) is float for v in t["box_px"])
        assert len(t["box_norm"]) == 4 and all(type(v) is float for v in t["box_norm"])
        assert all(0.0 <= v <= 1.0 for v in t["box_norm"]), t
    if t["geo"] is not None:
        geo = t["geo"]
        assert set(geo) == GEO_KEYS
        assert all(type(geo[k]) is float for k in ("lat_deg", "lon_deg", "alt_m"))
        assert geo["h_acc_m"] is None or type(geo["h_acc_m"]) is float
        assert abs(geo["lat_deg"] - HOME[0]) < 0.01 and abs(geo["lon_deg"] - HOME[1]) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_end_to_end_gcs_track_mqtt_broker_outage_recording(flavour: Flavour, tmp_path: Path) -> None:
    (tmp_path / "broker").mkdir()
    seen = _Seen()
    with MosquittoBroker(tmp_path / "broker") as broker:
        cfg = parse_mqtt_url(broker.url, MqttConfig(vehicle=VEHICLE, backoff_min_s=0.05,
                                                    backoff_max_s=0.3))
        result = asyncio.run(run_closed_loop(flavour, duration_s=FLIGHT_S, mqtt=cfg,
                                             record_dir=tmp_path / "rec",
                                             during=_during(broker, seen, flavour)))
    rec = result.recorder
    setpoint = SETPOINT[flavour]

    # 1. the GCS's track rectangle was ACCEPTED
    acks = rec.messages("COMMAND_ACK", Direction.RX, command=mav.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert [a.msg.result for a in acks] == [mav.MAV_RESULT_ACCEPTED]
    assert result.ack_result == mav.MAV_RESULT_ACCEPTED
    ack_us = acks[0].t_us
    # 2. then the 275 stream reports tracking the rectangle (until the MQTT stop)
    status = rec.messages(STATUS, Direction.RX, since_us=ack_us)
    tracking = [m for m in status if m.msg.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE]
    assert len(tracking) >= 8, [m.msg.tracking_status for m in status]
    assert all(m.msg.tracking_mode == mav.CAMERA_TRACKING_MODE_RECTANGLE for m in tracking)
    assert all(0.0 <= v <= 1.0 for m in tracking for v in (m.msg.rec_top_x, m.msg.rec_top_y,
                                                           m.msg.rec_bottom_x, m.msg.rec_bottom_y))
    assert all(m.msg.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
               for m in rec.messages(STATUS, Direction.RX, until_us=ack_us))
    # 3. gimbal setpoints in the flavour's message, none before the command
    sp = rec.messages(setpoint, Direction.RX)
    assert len(sp) > 100
    assert sp[0].t_us >= ack_us
    other = SETPOINT[Flavour.PX4 if flavour is Flavour.ARDUPILOT else Flavour.ARDUPILOT]
    assert rec.count(other, Direction.RX) == 0
    # 4. the true target centre is held within 5 % of the width of the image centre
    held = [r for r in result.records if r.t_us < seen.stop_t_us]
    m = loop_metrics(held, result.command_t_us, result.width, result.height)
    assert m.initial_offset >= 0.25, m
    assert m.settling_frames is not None and m.settling_frames <= 60, m  # 3 s at 20 fps, in frames
    assert m.within_band_after_3s >= 0.9, m
    assert (seen.stop_t_us - result.command_t_us) / 1e6 >= LISTEN_S + DOWN_S  # incl. the outage
    # 5. MQTT track messages: every one in the documented schema, geo once tracking
    assert len(seen.tracks) >= 20
    for t in seen.tracks + seen.tracks_after_restart:
        _check_track_message(t)
    assert all(b["t_us"] > a["t_us"] for a, b in zip(seen.tracks, seen.tracks[1:], strict=False))
    active = [t for t in seen.tracks if t["state"] == "tracking"]
    assert len(active) >= 0.9 * len(seen.tracks)
    assert all(t["geo"] is not None for t in active)
    # health at ~1 Hz
    assert len(seen.health) >= 2
    for h in seen.health:
        assert h["v"] == 1 and type(h["t_us"]) is int
        assert {"state", "frames", "source", "mavlink", "gimbal"} <= set(h)
    gaps = np.diff([h["t_us"] for h in seen.health]) / 1e6
    assert np.all((gaps > 0.7) & (gaps < 1.4)), gaps
    # 6. broker down: frames, tracking status and gimbal commands kept flowing
    assert not seen.connected_while_down
    # at no less than half the rates of the same flight with the broker up (a loaded machine slows
    # both alike; a pipeline that waits on the broker would stall)
    for k in ("frames", "status", "setpoints"):
        assert seen.up[k] > 0 and seen.down[k] > 0, (seen.up, seen.down)
        assert seen.down[k] / seen.down_s >= 0.5 * seen.up[k] / seen.up_s, (k, seen.up, seen.down)
    # ... and publishing resumed after the restart, over a new connection
    assert any(t["state"] == "tracking" for t in seen.tracks_after_restart)
    st = result.mqtt
    assert st is not None
    assert st.connects >= 2 and st.disconnects >= 1 and st.connect_failures >= 1, st
    assert st.commands == 2 and st.bad_commands == 0, st
    # 7. .../cmd: stopped (the GCS saw IDLE), then tracking again from the MQTT box
    assert seen.idle_after_stop
    assert seen.stop_t_us < seen.retrack_t_us
    after = [r.state for r in result.records if r.t_us >= seen.retrack_t_us]
    assert after.count(TrackState.TRACKING) >= 0.8 * len(after), after

    # the recording: frames, tracker output, every command where it took effect, MAVLink traffic
    seq = open_sequence(tmp_path / "rec")
    assert abs(len(seq) - len(result.records)) <= 2
    tracks = read_tracks(tmp_path / "rec")
    assert len(tracks.boxes) == len(seq)
    assert np.isfinite(tracks.boxes[-1]).all()
    commands = read_commands(tmp_path / "rec")
    assert commands is not None
    assert [c.kind for c in commands] == [CommandKind.RECTANGLE, CommandKind.STOP,
                                          CommandKind.RECTANGLE]
    # the GCS drew on the frame at command_t_us; the tracker started on the next one to arrive
    assert 0 < commands[0].t_us - result.command_t_us <= 250_000
    assert [c.t_us for c in commands[1:]] == [seen.stop_t_us, seen.retrack_t_us]
    tlog = list(read_tlog(tmp_path / "rec" / "telemetry.tlog"))
    assert len(tlog) > 100
    assert all(r.data[:1] == b"\xfd" for r in tlog)


# ------------------------------------------------------------------------------------------------
# flightsvc demo --mqtt


def _demo(out: Path, url: str) -> int:
    return main(["demo", "--out", str(out), "--duration", "3.5", "--flight-only", "--mqtt", url,
                 "-q"])


def _check_report(out: Path) -> None:
    for name in ("error_over_time.png", "gimbal_angles.png", "latency_hist.png"):
        path = out / "report" / name
        img = cv2.imread(str(path))
        assert img is not None, path
        assert img.shape[0] > 200 and img.shape[1] > 400
        assert float(img.std()) > 5.0  # something is drawn on it
        assert path.stat().st_size > 10_000
    video = out / "flight.mp4"
    assert video.stat().st_size > 20_000
    cap = cv2.VideoCapture(str(video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames >= 20  # ~1 s before the command and ~2 s after it at 20 fps, less startup


@pytest.mark.slow
def test_demo_publishes_to_mqtt(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "broker").mkdir()
    received: dict[str, list[dict[str, Any]]] = {"track": [], "health": []}

    async def scenario(broker: MosquittoBroker) -> int:
        async with aiomqtt.Client(broker.host, broker.port) as sub:
            await sub.subscribe("flightsvc/drone1/#")
            demo = asyncio.create_task(asyncio.to_thread(_demo, tmp_path / "out", broker.url))

            async def listen() -> None:
                async for msg in sub.messages:
                    received[str(msg.topic).rsplit("/", 1)[1]].append(
                        json.loads(msg.payload))

            listener = asyncio.create_task(listen())
            rc = await demo
            summary = tmp_path / "out" / "report" / "summary.json"
            if rc == 0:  # let the last messages in flight arrive
                published = json.loads(summary.read_text())["mqtt"]["published"]
                with contextlib.suppress(AssertionError):
                    await _wait_for(lambda: sum(map(len, received.values())) >= published, 3.0, "")
            listener.cancel()
            await asyncio.gather(listener, return_exceptions=True)
            return rc

    with MosquittoBroker(tmp_path / "broker") as broker:
        rc = asyncio.run(scenario(broker))
    out = capsys.readouterr().out
    assert rc == 0, out
    assert len(received["track"]) >= 10, out
    assert received["health"], out
    for t in received["track"]:
        _check_track_message(t)
    doc = json.loads((tmp_path / "out" / "report" / "summary.json").read_text())
    published = doc["mqtt"]["published"]
    # nothing lost; the summary's count is taken while the publisher may still send the last
    # message or two of the shutdown, so the broker can have seen slightly more
    total = len(received["track"]) + len(received["health"])
    assert published <= total <= published + 2, (published, total)
    assert f"MQTT: {published} messages published to mqtt://" in out
    # the summary the issue asks for: accuracy, time on target, latencies, message counts
    for text in ("tracking accuracy", "time on target", "latency p50", "ACK result 0",
                 "MAVLink messages in the mock autopilot's log (both ways): HEARTBEAT=",
                 "CAMERA_TRACKING_IMAGE_STATUS="):
        assert text in out, (text, out)
    assert doc["ack_result"] == 0 and math.isfinite(doc["ack_latency_ms"])
    assert 0.0 <= doc["tracking_accuracy"]["precision_20px"] <= 1.0
    _check_report(tmp_path / "out")


@pytest.mark.slow
def test_demo_without_broker_completes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"mqtt://127.0.0.1:{free_port()}"  # nothing listens there
    rc = _demo(tmp_path / "out", url)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert f"MQTT: broker {url} unreachable" in out
    doc = json.loads((tmp_path / "out" / "report" / "summary.json").read_text())
    assert doc["mqtt"]["connects"] == 0 and doc["mqtt"]["connect_failures"] >= 1
    assert doc["ack_result"] == 0  # the flight itself went on as usual
    assert (tmp_path / "out" / "flight.mp4").stat().st_size > 0
