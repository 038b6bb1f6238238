"""flightsvc.mqtt: the pure JSON schema, and the publisher against a real Mosquitto on loopback."""

from __future__ import annotations

import asyncio
import enum
import json
import logging
import math
import random
import time
import tracemalloc
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
from mosquitto import MosquittoBroker, make_test_certificates

from flightsvc.mqtt import (
    MAX_COMMAND_BYTES,
    SCHEMA_VERSION,
    CommandError,
    MqttConfig,
    MqttPublisher,
    MqttStats,
    StopCommand,
    TrackCommand,
    decode_command,
    encode_health,
    encode_track,
    parse_command,
    parse_mqtt_url,
)
from mav_bridge.camera import GeoStatusInput
from perception.types import BoxNorm, BoxPx, TrackResult, TrackState

W, H = 640, 480


def _strict_json(payload: bytes) -> Any:
    def no_constants(name: str) -> None:
        raise AssertionError(f"payload contains {name}")

    return json.loads(payload, parse_constant=no_constants)


def _result(t_us: int = 1_000_000, box: BoxPx | None = None, score: float = 0.75,
            state: TrackState = TrackState.TRACKING) -> TrackResult:
    return TrackResult(t_us=t_us, box=box, score=score, state=state)


# ------------------------------------------------------------------------------------------------
# pure schema


def test_encode_track_matches_the_documented_schema() -> None:
    geo = GeoStatusInput(t_us=5, lat_deg=47.5, lon_deg=8.25, alt_amsl_m=512.0, h_acc_m=2.5)
    payload = encode_track(_result(box=BoxPx(64.0, 48.0, 32.0, 24.0)), W, H, geo)
    assert _strict_json(payload) == {
        "v": 1, "t_us": 1_000_000, "state": "tracking", "score": 0.75,
        "box_px": [64.0, 48.0, 32.0, 24.0],
        "box_norm": [0.1, 0.1, 0.05, 0.05],
        "geo": {"lat_deg": 47.5, "lon_deg": 8.25, "alt_m": 512.0, "h_acc_m": 2.5},
    }
    assert SCHEMA_VERSION == 1
    assert b" " not in payload  # compact


def test_encode_track_without_target_and_with_nan_gives_nulls() -> None:
    geo = GeoStatusInput(t_us=5, lat_deg=-33.0, lon_deg=151.0, alt_amsl_m=20.0)  # h_acc NaN
    payload = encode_track(_result(t_us=7, score=math.nan, state=TrackState.LOST), W, H, geo)
    assert b"NaN" not in payload
    assert _strict_json(payload) == {
        "v": 1, "t_us": 7, "state": "lost", "score": None, "box_px": None, "box_norm": None,
        "geo": {"lat_deg": -33.0, "lon_deg": 151.0, "alt_m": 20.0, "h_acc_m": None},
    }
    assert _strict_json(encode_track(_result(), W, H))["geo"] is None


def test_encode_track_clips_a_box_past_the_image_edge() -> None:
    # the target leaving the view: the tracker's box reaches 16 px past the right edge (W = 640)
    t = _strict_json(encode_track(_result(box=BoxPx(W - 16.0, 48.0, 32.0, 24.0)), W, H))
    assert t["box_px"] == [W - 16.0, 48.0, 16.0, 24.0]
    assert all(0.0 <= v <= 1.0 for v in t["box_norm"])
    assert t["box_norm"][0] + t["box_norm"][2] == pytest.approx(1.0)
    wholly_out = _strict_json(encode_track(_result(box=BoxPx(W + 5.0, 48.0, 32.0, 24.0)), W, H))
    assert wholly_out["box_px"] is None and wholly_out["box_norm"] is None


def test_encode_track_rejects_a_bad_image_size() -> None:
    with pytest.raises(ValueError, match="image size"):
        encode_track(_result(box=BoxPx(1, 1, 1, 1)), 0, H)


class _Link(enum.Enum):
    UP = "up"


def test_encode_health_is_json_safe() -> None:
    health = {
        "fps": 29.5, "latency_ms": math.nan, "inf": math.inf, "link": _Link.UP,
        "tracker": TrackState.COASTING,
        "drops": np.int64(3), "p99": np.float32(0.5), "hist": np.array([1, 2]), "pair": (1, math.nan),
        "nested": {"ok": True, "none": None, "deep": [{"x": -math.inf}]}, "name": "uav1",
    }
    assert _strict_json(encode_health(health, t_us=123)) == {
        "v": 1, "t_us": 123, "fps": 29.5, "latency_ms": None, "inf": None, "link": "up",
        "tracker": "coasting", "drops": 3, "p99": 0.5, "hist": [1, 2], "pair": [1, None],
        "nested": {"ok": True, "none": None, "deep": [{"x": None}]}, "name": "uav1",
    }
    with pytest.raises(ValueError, match="reserved"):
        encode_health({"v": 2}, t_us=0)
    with pytest.raises(TypeError, match=r"health\.bad"):
        encode_health({"bad": object()}, t_us=0)
    with pytest.raises(TypeError, match="not a string"):
        encode_health({"d": {1: 2}}, t_us=0)


def test_decode_command_valid() -> None:
    assert decode_command(b'{"cmd":"track","box_norm":[0.25,0.5,0.25,0.125]}') == \
        TrackCommand(BoxNorm(0.25, 0.5, 0.25, 0.125))
    assert decode_command('{"v": 1, "cmd": "track", "box_norm": [0, 0, 1, 1]}') == \
        TrackCommand(BoxNorm(0.0, 0.0, 1.0, 1.0))
    assert decode_command(b'{"cmd": "stop"}') == StopCommand()
    assert decode_command(bytearray(b'{"v":1,"cmd":"stop"}')) == StopCommand()
    cmd = parse_command(b'{"cmd":"track","box_norm":[0.1,0.1,0.2,0.2]}')
    with pytest.raises(AttributeError):
        cmd.box_norm = BoxNorm(0, 0, 1, 1)  # type: ignore[misc, union-attr]  # frozen


@pytest.mark.parametrize(("payload", "reason"), [
    (b"", "not JSON"),
    (b"{cmd: stop}", "not JSON"),
    (b'["stop"]', "JSON object"),
    (b'{"cmd":"land"}', "unknown cmd"),
    (b'{"cmd":null}', "unknown cmd"),
    (b'{"box_norm":[0,0,1,1]}', "unknown cmd"),
    (b'{"cmd":"stop","force":true}', "unknown keys"),
    (b'{"cmd":"stop","cmd":"track"}', "duplicate key"),
    (b'{"v":2,"cmd":"stop"}', "schema version"),
    (b'{"v":true,"cmd":"stop"}', "schema version"),
    (b'{"cmd":"track"}', "needs box_norm"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,0.2]}', "4 numbers"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,0.2,"0.2"]}', "4 numbers"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,true,0.2]}', "4 numbers"),
    (b'{"cmd":"track","box_norm":{"x":0}}', "4 numbers"),
    (b'{"cmd":"track","box_norm":[NaN,0.1,0.2,0.2]}', "non-finite"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,Infinity,0.2]}', "non-finite"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,1e400,0.2]}', "finite"),
    (b'{"cmd":"track","box_norm":[0.1,0.1,0,0.2]}', "inside"),
    (b'{"cmd":"track","box_norm":[0.9,0.1,0.2,0.2]}', "inside"),
    (b'{"cmd":"track","box_norm":[-0.1,0.1,0.2,0.2]}', "inside"),
    (b"\xff\xfe{}", "UTF-8"),
    (b"[" * 3000, "nested too deeply"),
    (b'{"cmd":"stop","pad":"' + b"x" * MAX_COMMAND_BYTES + b'"}', "bytes"),
])
def test_decode_command_rejects(payload: bytes, reason: str, caplog: pytest.LogCaptureFixture) -> None:
    with pytest.raises(CommandError, match=reason):
        parse_command(payload)
    with caplog.at_level(logging.WARNING, logger="flightsvc.mqtt"):
        assert decode_command(payload) is None
    assert "rejected command" in caplog.text


def test_config_validates_and_hides_the_password() -> None:
    cfg = MqttConfig(username="ops", password="s3cret", vehicle="cam-0")
    assert "s3cret" not in repr(cfg)
    assert (cfg.track_topic, cfg.health_topic, cfg.cmd_topic) == \
        ("flightsvc/cam-0/track", "flightsvc/cam-0/health", "flightsvc/cam-0/cmd")
    assert (cfg.qos_track, cfg.qos_health, cfg.qos_cmd) == (0, 0, 1)
    for bad in [{"vehicle": "a/b"}, {"vehicle": "+"}, {"vehicle": "#"}, {"vehicle": ""}, {"vehicle": " v"},
                {"port": 0}, {"qos_cmd": 3},
                {"password": "x"}, {"ca_file": Path("ca.pem")}, {"tls": True, "cert_file": Path("c")},
                {"queue_size": 0}, {"backoff_min_s": 2.0, "backoff_max_s": 1.0},
                {"timeout_s": math.nan}, {"host": ""}]:
        with pytest.raises(ValueError, match="mqtt"):
            MqttConfig(**bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(("url", "host", "port", "tls"), [
    ("mqtt://127.0.0.1:1883", "127.0.0.1", 1883, False),
    ("mqtt://broker.local:18830", "broker.local", 18830, False),
    ("mqtts://broker.example.com:8883", "broker.example.com", 8883, True),
    ("mqtt://localhost", "localhost", 1883, False),
    ("mqtts://localhost/", "localhost", 8883, True),
    ("mqtt://[::1]:1883", "::1", 1883, False),
])
def test_parse_mqtt_url(url: str, host: str, port: int, tls: bool) -> None:
    base = MqttConfig(vehicle="v7", username="u", password="p")
    cfg = parse_mqtt_url(url, base)
    assert (cfg.host, cfg.port, cfg.tls, cfg.vehicle, cfg.username) == (host, port, tls, "v7", "u")


@pytest.mark.parametrize("url", [
    "tcp://127.0.0.1:1883", "mqtt:127.0.0.1:1883", "mqtt://", "mqtt://:1883", "mqtt://host:",
    "mqtt://host:0", "mqtt://host:70000", "mqtt://host:port", "mqtt://user:pw@host:1883",
    "mqtt://host:1883/topic", "mqtt://host:1883?x=1", "mqtt://host:1883#f", " mqtt://host:1883",
    "mqtt://ho st:1883", "mqtt://bad_host!:1883", "mqtt://[zz]:1883", "udpout://127.0.0.1:14550",
])
def test_parse_mqtt_url_rejects(url: str) -> None:
    with pytest.raises(ValueError, match="bad MQTT URL"):
        parse_mqtt_url(url)


# ------------------------------------------------------------------------------------------------
# against a real broker

TEST_TIMEOUT_S = 8.0


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    with MosquittoBroker(tmp_path) as running:
        yield running


def _cfg(broker: MosquittoBroker, **kw: Any) -> MqttConfig:
    fields: dict[str, Any] = {"port": broker.port, "vehicle": "t1", "backoff_min_s": 0.05,
                              "backoff_max_s": 0.25, "timeout_s": 2.0, "queue_size": 16}
    fields.update(kw)
    return MqttConfig(**fields)


def _run(coro_fn: Callable[[], Awaitable[None]], *, debug: bool = False) -> None:
    async def bounded() -> None:
        async with asyncio.timeout(TEST_TIMEOUT_S):
            await coro_fn()

    asyncio.run(bounded(), debug=debug)


def _publisher(cfg: MqttConfig, **kw: Any) -> MqttPublisher:
    return MqttPublisher(cfg, rng=random.Random(5), **kw)


@asynccontextmanager
async def _subscriber(broker: MosquittoBroker, topic: str) -> AsyncIterator[aiomqtt.Client]:
    async with aiomqtt.Client(broker.host, broker.port, timeout=2.0) as client:
        await client.subscribe(topic, qos=1)
        yield client


async def _receive(client: aiomqtt.Client, topic: str, n: int = 1, timeout_s: float = 3.0) -> list[Any]:
    out: list[Any] = []
    async with asyncio.timeout(timeout_s):
        async for message in client.messages:
            if message.topic.matches(topic):
                assert isinstance(message.payload, bytes)
                out.append(_strict_json(message.payload))
                if len(out) >= n:
                    break
    return out


async def _receive_t_us(client: aiomqtt.Client, topic: str, t_us: int, timeout_s: float = 3.0) -> bool:
    """Track messages until the one stamped ``t_us`` (earlier, drained ones are skipped)."""
    async with asyncio.timeout(timeout_s):
        while True:
            (message,) = await _receive(client, topic, timeout_s=timeout_s)
            if message["t_us"] == t_us:
                return True


async def _until(predicate: Callable[[], bool], timeout_s: float = 3.0) -> None:
    """Poll a stats predicate (the counters have no event to wait on), bounded."""
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110
            await asyncio.sleep(0.01)


def test_track_and_health_messages_arrive_with_the_schema(broker: MosquittoBroker) -> None:
    cfg = _cfg(broker, health_period_s=0.05)
    health_calls = 0

    def health() -> dict[str, object]:
        nonlocal health_calls
        health_calls += 1
        if health_calls == 2:
            raise RuntimeError("health source bug")
        return {"fps": 30.0, "latency_ms": math.nan, "tracker": TrackState.TRACKING}

    async def body() -> None:
        async with _subscriber(broker, "flightsvc/t1/#") as sub, _publisher(cfg, health_source=health) as pub:
            async with asyncio.timeout(3):
                await pub.wait_connected()
            geo = GeoStatusInput(t_us=1, lat_deg=47.0, lon_deg=8.0, alt_amsl_m=400.0, h_acc_m=4.0)
            pub.publish_track(_result(t_us=42, box=BoxPx(320, 240, 64, 48)), W, H, geo)
            pub.publish_track(_result(t_us=43, state=TrackState.LOST, score=0.0), W, H)
            first, second = await _receive(sub, cfg.track_topic, n=2)
            assert first == {"v": 1, "t_us": 42, "state": "tracking", "score": 0.75,
                             "box_px": [320.0, 240.0, 64.0, 48.0], "box_norm": [0.5, 0.5, 0.1, 0.1],
                             "geo": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0, "h_acc_m": 4.0}}
            assert second["t_us"] == 43 and second["box_px"] is None and second["box_norm"] is None
            (beat,) = await _receive(sub, cfg.health_topic)
            assert beat["v"] == 1 and isinstance(beat["t_us"], int)
            assert {k: beat[k] for k in ("fps", "latency_ms", "tracker")} == \
                {"fps": 30.0, "latency_ms": None, "tracker": "tracking"}
            await _until(lambda: pub.stats.health_errors == 1)
            stats = pub.stats
            assert stats.connected and stats.connects == 1 and stats.published >= 3 and stats.dropped == 0

    _run(body)


def test_commands_arrive_typed_and_bad_ones_are_counted(broker: MosquittoBroker) -> None:
    cfg = _cfg(broker)

    async def body() -> None:
        async with _subscriber(broker, "unused/#") as gcs:
            # a retained command left on the broker is stale by the time anyone subscribes
            await gcs.publish(cfg.cmd_topic, b'{"cmd":"stop"}', qos=1, retain=True)
            async with _publisher(cfg) as pub:
                async with asyncio.timeout(3):
                    await pub.wait_connected()
                await _until(lambda: pub.stats.bad_commands == 1)
                await gcs.publish(cfg.cmd_topic, b"", qos=1, retain=True)  # clear it
                await gcs.publish(cfg.cmd_topic, b'{"cmd":"land"}', qos=1)
                await gcs.publish(cfg.cmd_topic, b"not json", qos=1)
                await gcs.publish(cfg.cmd_topic, b'{"cmd":"track","box_norm":[0.4,0.4,0.2,0.1]}', qos=1)
                await gcs.publish(cfg.cmd_topic, b'{"cmd":"stop"}', qos=1)
                async with asyncio.timeout(3):
                    assert await pub.next_command() == TrackCommand(BoxNorm(0.4, 0.4, 0.2, 0.1))
                    commands = pub.commands()
                    assert await anext(commands) == StopCommand()
                    await commands.aclose()
                assert pub.get_command_nowait() is None
                stats = pub.stats
                # retained + land + not json; the empty retained-clear arrives live and is bad too
                assert stats.commands == 2 and stats.bad_commands == 4
                assert stats.commands_dropped == 0

    _run(body)


def test_broker_down_at_start_then_appears(tmp_path: Path) -> None:
    broker = MosquittoBroker(tmp_path)  # not started yet
    cfg = _cfg(broker)

    async def body() -> None:
        async with _publisher(cfg) as pub:
            await _until(lambda: pub.stats.connect_failures >= 2)
            t0 = time.perf_counter()
            for i in range(200):
                pub.publish_track(_result(t_us=i), W, H)
            per_call_s = (time.perf_counter() - t0) / 200
            assert per_call_s < 1e-3, per_call_s  # never waits on the network
            assert not pub.connected and pub.queued == cfg.queue_size
            assert pub.stats.dropped == 200 - cfg.queue_size
            broker.start()
            try:
                async with _subscriber(broker, cfg.track_topic) as sub:
                    async with asyncio.timeout(3):
                        await pub.wait_connected()
                    await _until(lambda: pub.queued == 0)  # the kept (latest) messages drain
                    assert pub.stats.published == cfg.queue_size
                    pub.publish_track(_result(t_us=10_000), W, H)  # and new ones flow
                    assert await _receive_t_us(sub, cfg.track_topic, 10_000)
            finally:
                broker.stop()

    _run(body)


def test_broker_killed_mid_run_reconnects(broker: MosquittoBroker) -> None:
    cfg = _cfg(broker)

    async def body() -> None:
        async with _publisher(cfg) as pub:
            async with _subscriber(broker, cfg.track_topic) as sub:
                async with asyncio.timeout(3):
                    await pub.wait_connected()
                pub.publish_track(_result(t_us=1), W, H)
                assert [m["t_us"] for m in await _receive(sub, cfg.track_topic)] == [1]
            broker.kill()
            await _until(lambda: not pub.connected)
            assert pub.stats.disconnects == 1
            for i in range(100, 100 + 3 * cfg.queue_size):  # the tracker keeps going meanwhile
                pub.publish_track(_result(t_us=i), W, H)
            assert pub.stats.dropped >= 2 * cfg.queue_size and pub.queued == cfg.queue_size
            await asyncio.sleep(0.3)  # a few refused reconnects
            assert pub.stats.connect_failures >= 1
            broker.start()
            async with _subscriber(broker, cfg.track_topic) as sub:
                async with asyncio.timeout(3):
                    await pub.wait_connected()
                await _until(lambda: pub.queued == 0)
                pub.publish_track(_result(t_us=999), W, H)
                assert await _receive_t_us(sub, cfg.track_topic, 999)
            stats = pub.stats
            assert stats.connected and stats.connects == 2 and stats.disconnects == 1

    _run(body)


def test_flood_keeps_memory_bounded(broker: MosquittoBroker) -> None:
    cfg = _cfg(broker, queue_size=32)
    n = 10_000

    async def body() -> None:
        async with _publisher(cfg) as pub:
            async with asyncio.timeout(3):
                await pub.wait_connected()
            result = _result(box=BoxPx(10, 10, 50, 50))
            for _ in range(500):  # warm up (interned strings, caches)
                pub.publish_track(result, W, H)
            tracemalloc.start()
            try:
                before = tracemalloc.get_traced_memory()[0]
                for _ in range(n):  # a tracker gone wild, no await in between
                    pub.publish_track(result, W, H)
                grown = tracemalloc.get_traced_memory()[0] - before
            finally:
                tracemalloc.stop()
            assert pub.queued <= cfg.queue_size
            assert grown < 64 * 1024, grown  # the queue holds ~32 small payloads, not 10 000
            assert pub.stats.dropped >= n
            await _until(lambda: pub.queued == 0)  # and the backlog drains
            assert pub.stats.published >= cfg.queue_size

    _run(body)


def test_leaving_the_context_while_the_broker_hangs_is_bounded(broker: MosquittoBroker) -> None:
    # With the broker stopped (SIGSTOP) writes stop completing, so aiomqtt waits for each publish;
    # a cancel arriving as one completes must still stop the publisher (3.11 wait_for drops it).
    cfg = _cfg(broker, close_timeout_s=1.0)
    result = _result(box=BoxPx(1, 2, 3, 4))

    async def body() -> None:
        for _ in range(3):
            pub = _publisher(cfg)
            try:
                async with pub:
                    async with asyncio.timeout(3):
                        await pub.wait_connected()
                    broker.pause()
                    for i in range(1500):
                        pub.publish_track(result, W, H)
                        if i % 50 == 0:
                            await asyncio.sleep(0.005)
                    t0 = time.monotonic()
                assert time.monotonic() - t0 < cfg.close_timeout_s
            finally:
                broker.resume()
            assert pub._runner is not None and pub._runner.done()

    _run(body, debug=True)  # asyncio debug mode slows callbacks: the race shows up reliably


def test_leaving_the_context_is_bounded(tmp_path: Path) -> None:
    broker = MosquittoBroker(tmp_path)  # never started: the publisher sits in its backoff
    cfg = _cfg(broker, backoff_min_s=5.0, backoff_max_s=5.0, close_timeout_s=1.0)

    async def body() -> None:
        pub = _publisher(cfg)
        async with pub:
            await _until(lambda: pub.stats.connect_failures >= 1)
            t0 = time.monotonic()
        assert time.monotonic() - t0 < cfg.close_timeout_s
        assert pub._runner is not None and pub._runner.done()
        pub.publish_track(_result(), W, H)  # after close: counted, not queued
        assert pub.stats.dropped == 1
        with pytest.raises(RuntimeError, match="only once"):
            await pub.__aenter__()

    _run(body)


def test_wrong_credentials_give_one_clear_error_not_a_retry_storm(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with MosquittoBroker(tmp_path, users={"drone": "s3cret-pw"}) as broker:
        async def main() -> tuple[MqttStats, MqttStats]:
            bad = parse_mqtt_url(broker.url, MqttConfig(username="drone", password="wrong-pw"))
            async with MqttPublisher(bad) as pub:
                await asyncio.sleep(2.5)  # the old exponential backoff retried 4 times in this
                refused = pub.stats
            good = parse_mqtt_url(broker.url, MqttConfig(username="drone", password="s3cret-pw"))
            async with MqttPublisher(good) as pub:
                async with asyncio.timeout(5.0):
                    await pub.wait_connected()
                accepted = pub.stats
            return refused, accepted

        with caplog.at_level(logging.DEBUG, logger="flightsvc.mqtt"):
            refused, accepted = asyncio.run(main())
    assert refused.connects == 0 and refused.connect_failures == 1 and refused.auth_failures == 1
    assert refused.last_error is not None and "Not authorized" in refused.last_error
    errors = [r.getMessage() for r in caplog.records if "refused the login" in r.getMessage()]
    assert len(errors) == 1 and "of user 'drone'" in errors[0] and "mqtt.password" in errors[0]
    assert all("s3cret-pw" not in r.getMessage() and "wrong-pw" not in r.getMessage()
               for r in caplog.records)  # passwords are never logged
    assert accepted.connects == 1 and accepted.auth_failures == 0


# paho (under aiomqtt) leaves the socket of a failed TLS handshake to the garbage collector, which
# closes it with a ResourceWarning: a library wart, not a leak of ours (one per attempt, 30 s apart)
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_tls_with_a_login_and_an_untrusted_certificate(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    ca, cert, key = make_test_certificates(tmp_path / "certs")
    other_ca, _, _ = make_test_certificates(tmp_path / "other")
    with MosquittoBroker(tmp_path, users={"drone": "s3cret-pw"}, tls=(ca, cert, key)) as broker:
        assert broker.url.startswith("mqtts://")

        async def flight(ca_file: Path, wait_s: float) -> MqttStats:
            cfg = parse_mqtt_url(broker.url, MqttConfig(username="drone", password="s3cret-pw",
                                                        tls=True, ca_file=ca_file))
            async with MqttPublisher(cfg) as pub:
                if ca_file == ca:
                    async with asyncio.timeout(wait_s):
                        await pub.wait_connected()
                    pub.publish_track(_result(box=BoxPx(64.0, 48.0, 32.0, 24.0)), W, H)
                    await _until(lambda: pub.stats.published >= 1)
                else:
                    await asyncio.sleep(wait_s)
                return pub.stats

        with caplog.at_level(logging.DEBUG, logger="flightsvc.mqtt"):
            trusted = asyncio.run(flight(ca, 5.0))
            untrusted = asyncio.run(flight(other_ca, 2.5))
    assert trusted.connects == 1 and trusted.published >= 1      # TLS + login: works
    assert untrusted.connects == 0 and untrusted.connect_failures == 1 and untrusted.auth_failures == 1
    errors = [r.getMessage() for r in caplog.records if "is not trusted" in r.getMessage()]
    assert len(errors) == 1 and "mqtt.ca_file" in errors[0]
