"""The component with MQTT and recording on: a real Mosquitto, the mock autopilot, real sockets."""

from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
from mosquitto import MosquittoBroker

from flightsvc.component import ComponentConfig, FlightService
from flightsvc.drivers.synthetic import SyntheticSource
from flightsvc.drivers.tlog import read_tlog
from flightsvc.io.sequence import open_sequence
from flightsvc.mqtt import MqttConfig, parse_mqtt_url
from flightsvc.recording import read_tracks
from flightsvc.scenario import closed_loop_mock_config, closed_loop_spec
from sim.mock_autopilot import Flavour, MockAutopilot, MockAutopilotRunner


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _flight(broker: MosquittoBroker, record_dir: Path) -> dict[str, Any]:
    spec = closed_loop_spec()
    mock = MockAutopilot(closed_loop_mock_config(spec, Flavour.ARDUPILOT, gcs=False))
    port = _free_udp_port()
    mqtt_cfg = parse_mqtt_url(broker.url, MqttConfig(vehicle="t1", backoff_min_s=0.05,
                                                     backoff_max_s=0.3))
    app = FlightService(ComponentConfig(mavlink_url=f"udpout://127.0.0.1:{port}"),
                        SyntheticSource(spec=spec), mqtt=mqtt_cfg, record_dir=record_dir)
    tracks: list[dict[str, Any]] = []
    health: list[dict[str, Any]] = []
    out: dict[str, Any] = {}
    async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{port}") as runner:
        flight = asyncio.create_task(app.run(duration_s=12.0))
        try:
            async with aiomqtt.Client("127.0.0.1", broker.port) as gcs:
                await gcs.subscribe("flightsvc/t1/#")

                async def listen() -> None:
                    async for msg in gcs.messages:
                        doc = json.loads(msg.payload)  # type: ignore[arg-type]
                        (tracks if msg.topic.matches("flightsvc/t1/track") else health).append(doc)

                listener = asyncio.create_task(listen())
                await runner.wait_until(lambda: bool(app.records) and app.records[-1].t_us > 1.5e6
                                        and app.records[-1].truth_box is not None, 8.0)
                x, y, w, h = app.records[-1].truth_box  # type: ignore[misc]
                W, H = spec.width_px, spec.height_px
                await gcs.publish("flightsvc/t1/cmd", json.dumps(
                    {"cmd": "track", "box_norm": [x / W, y / H, w / W, h / H]}), qos=1)
                await asyncio.sleep(3.0)
                listener.cancel()
            out["tracks_before_kill"] = list(tracks)
            broker.kill()
            frames_at_kill = len(app.records)
            await asyncio.sleep(2.0)
            out["frames_while_down"] = len(app.records) - frames_at_kill
            out["status_while_down"] = mock.recorder.count("CAMERA_TRACKING_IMAGE_STATUS")
            broker.start()
            async with aiomqtt.Client("127.0.0.1", broker.port) as gcs2:
                await gcs2.subscribe("flightsvc/t1/track")
                async with asyncio.timeout(5.0):
                    async for msg in gcs2.messages:
                        out["after_restart"] = json.loads(msg.payload)  # type: ignore[arg-type]
                        break
            await flight
        finally:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
    out["health"] = health
    out["records"] = len(app.records)
    return out


@pytest.mark.slow
def test_mqtt_tracks_broker_outage_and_recording(tmp_path: Path) -> None:
    (tmp_path / "broker").mkdir()
    with MosquittoBroker(tmp_path / "broker") as broker:
        out = asyncio.run(_flight(broker, tmp_path / "rec"))
    tracks = out["tracks_before_kill"]
    assert len(tracks) > 20
    active = [t for t in tracks if t["state"] == "tracking"]
    assert active, tracks[-3:]
    t = active[-1]
    assert t["v"] == 1
    assert set(t) == {"v", "t_us", "state", "score", "box_px", "box_norm", "geo"}
    assert len(t["box_px"]) == 4
    assert all(0.0 <= v <= 1.0 for v in t["box_norm"])
    assert t["geo"] is not None
    assert set(t["geo"]) == {"lat_deg", "lon_deg", "alt_m", "h_acc_m"}
    assert out["health"]
    assert out["health"][-1]["v"] == 1
    # broker down: tracking and MAVLink carry on, publishing resumes once it is back
    assert out["frames_while_down"] >= 20
    assert out["after_restart"]["state"] == "tracking"
    # the recording is readable and holds frames, tracker output and the MAVLink traffic
    seq = open_sequence(tmp_path / "rec")
    assert abs(len(seq) - out["records"]) <= 2
    rec = read_tracks(tmp_path / "rec")
    assert len(rec.boxes) == len(seq)
    assert np.isfinite(rec.boxes[-1]).all()
    tlog = list(read_tlog(tmp_path / "rec" / "telemetry.tlog"))
    assert len(tlog) > 100
    assert all(r.data[:1] == b"\xfd" for r in tlog)
