"""Service configuration: defaults, file, CLI overrides, errors naming keys, dump round trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from flightsvc.config import (
    Config,
    ConfigError,
    apply_overrides,
    dump_toml,
    load_config,
    parse_config,
)
from mav_bridge.gimbal import GimbalFlavour

FULL = """
[mavlink]
url = "udpin://0.0.0.0:14550"
flavour = "px4"
sysid = 7
compid = 101
signing_key_file = "keys/mav.key"
allow_sysids = [1, 255]

[source]
driver = "opencv"
[source.options]
input = "rtsp://cam/stream"
realtime = true

[tracker]
name = "kcf"

[gimbal]
rate_hz = 40
kp = 3.5

[mqtt]
url = "mqtts://broker.local:8883"
vehicle = "uav-7"
username = "ops"
password = "s3cret"
tls = true

[record]
dir = "/var/flights"

[log]
json = true
level = "DEBUG"

[health]
interval_s = 2.0

[metrics]
listen = "0.0.0.0:9108"
"""


def test_defaults_need_no_file() -> None:
    cfg = load_config(None)
    assert cfg == Config()
    assert cfg.mavlink.url == "udpout://127.0.0.1:14550" and cfg.mavlink.flavour is None
    assert cfg.source.driver == "synthetic" and dict(cfg.source.options) == {}
    assert cfg.mqtt.url is None and cfg.record.dir is None and cfg.metrics.listen is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.mavlink.url = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg.source.options["x"] = 1  # type: ignore[index]


def test_file_values_and_relative_paths(tmp_path: Path) -> None:
    path = tmp_path / "flightsvc.toml"
    path.write_text(FULL)
    cfg = load_config(path)
    assert cfg.mavlink.flavour is GimbalFlavour.PX4 and cfg.mavlink.sysid == 7
    assert cfg.mavlink.allow_sysids == (1, 255)
    assert cfg.mavlink.signing_key_file == tmp_path / "keys" / "mav.key"
    assert cfg.record.dir == Path("/var/flights")
    assert cfg.source.driver == "opencv"
    assert dict(cfg.source.options) == {"input": "rtsp://cam/stream", "realtime": True}
    assert cfg.gimbal.rate_hz == 40.0 and isinstance(cfg.gimbal.rate_hz, float)
    assert cfg.gimbal.ki == 1.5  # untouched key keeps its default
    assert cfg.mqtt.password == "s3cret" and "s3cret" not in repr(cfg)
    assert cfg.log.json is True and cfg.metrics.listen == "0.0.0.0:9108"
    assert cfg.health.interval_s == 2.0


def test_overrides_convert_cli_strings() -> None:
    cfg = apply_overrides(Config(), {
        "mavlink.url": "tcpout://10.0.0.2:5760", "mavlink.flavour": "ardupilot",
        "mavlink.sysid": "3", "mavlink.allow_sysids": "1,2", "gimbal.rate_hz": "30",
        "log.json": "yes", "source.driver": "replay", "source.options.path": "/data/f1",
        "source.options.speed": "2.5", "record.dir": "out/rec", "metrics.listen": "[::1]:9100",
    })
    assert cfg.mavlink.url == "tcpout://10.0.0.2:5760"
    assert cfg.mavlink.flavour is GimbalFlavour.ARDUPILOT and cfg.mavlink.sysid == 3
    assert cfg.mavlink.allow_sysids == (1, 2) and cfg.gimbal.rate_hz == 30.0
    assert cfg.log.json is True and cfg.record.dir == Path("out/rec")
    assert cfg.metrics.listen == "[::1]:9100"
    assert dict(cfg.source.options) == {"path": "/data/f1", "speed": 2.5}
    back = apply_overrides(cfg, {"mavlink.sysid": "none", "mavlink.flavour": "auto"})
    assert back.mavlink.sysid is None and back.mavlink.flavour is None
    assert cfg.mavlink.sysid == 3  # the original is untouched


@pytest.mark.parametrize(("text", "key", "message"), [
    ("[mavlink]\nurll = 'x'", "mavlink.urll", "unknown key"),
    ("[mavlinc]\nurl = 'x'", "mavlinc", "unknown section"),
    ("[mavlink]\nsysid = '7'", "mavlink.sysid", "expected an integer, got string '7'"),
    ("[mavlink]\nsysid = 300", "mavlink.sysid", "must be in 1..255"),
    ("[mavlink]\ncompid = 99", "mavlink.compid", "must be in 100..105"),
    ("[mavlink]\nurl = 'http://x'", "mavlink.url", "udpin"),
    ("[mavlink]\nflavour = 'inav'", "mavlink.flavour", "expected 'auto' or one of"),
    ("[mavlink]\nallow_sysids = [1, 'a']", "mavlink.allow_sysids[1]", "expected an integer"),
    ("[gimbal]\nrate_hz = true", "gimbal.rate_hz", "expected a number, got boolean True"),
    ("[gimbal]\nkp = -1.0", "gimbal.kp", "must be >= 0"),
    ("[source]\ndriver = 'nosuch'", "source.driver", "unknown driver 'nosuch'"),
    ("[source]\noptions = 3", "source.options", "expected a table"),
    ("[tracker]\nname = 'sift'", "tracker.name", "unknown tracker 'sift'"),
    ("[mqtt]\nurl = 'tcp://h:1'", "mqtt.url", "expected mqtt://HOST"),
    ("[mqtt]\nvehicle = 'a/b'", "mqtt.vehicle", "one MQTT topic level"),
    ("[mqtt]\npassword = 'p'", "mqtt.password", "needs mqtt.username"),
    ("[log]\nlevel = 'LOUD'", "log.level", "expected one of DEBUG"),
    ("[metrics]\nlisten = 'host:70000'", "metrics.listen", "port must be a number 1..65535"),
    ("[metrics]\nlisten = '9108'", "metrics.listen", "expected HOST:PORT"),
    ("[health]\nprometheus_port = 9108", "health.prometheus_port", "unknown key"),
    ("mavlink = 3", "mavlink", "expected a table"),
    ("[mavlink\n", "config", "invalid TOML"),
])
def test_errors_name_the_key(text: str, key: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as ei:
        parse_config(text)
    assert ei.value.key == key
    assert str(ei.value).startswith(f"config {key}: ")


def test_override_errors_name_the_key(tmp_path: Path) -> None:
    for overrides, key in (({"gimbal.rate_hz": "fast"}, "gimbal.rate_hz"),
                           ({"log.json": "maybe"}, "log.json"),
                           ({"mavlink.nope": "1"}, "mavlink.nope"),
                           ({"nope.x": "1"}, "nope.x"),
                           ({"mavlink.sysid": 2.5}, "mavlink.sysid")):
        with pytest.raises(ConfigError) as ei:
            apply_overrides(Config(), overrides)
        assert ei.value.key == key
    with pytest.raises(ConfigError, match="cannot read") as ei:
        load_config(tmp_path / "missing.toml")
    assert ei.value.key == "config"


def test_dump_round_trips_and_hides_the_password(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(FULL)
    cfg = apply_overrides(load_config(path), {"source.options.label": 'quote " and ünïcode',
                                              "source.options.sizes": "[1, 2]"})
    assert parse_config(dump_toml(cfg, show_secrets=True)) == cfg
    shown = dump_toml(cfg)
    assert "s3cret" not in shown and "# password = <hidden>" in shown
    assert parse_config(dump_toml(Config())) == Config()


def test_component_config_takes_the_values() -> None:
    from flightsvc.config import component_config

    cfg = apply_overrides(Config(), {"mavlink.compid": "102", "mavlink.allow_sysids": "4",
                                     "gimbal.kp": "2.0", "gimbal.max_rate_deg_s": "90"})
    comp = component_config(cfg)
    assert comp.component_id == 102 and comp.allowed_system_ids == frozenset({4})
    assert comp.gains.kp == 2.0 and abs(comp.max_rate_rad_s - 1.5707963) < 1e-6
    assert comp.tracker == "csrt" and comp.flavour is None
