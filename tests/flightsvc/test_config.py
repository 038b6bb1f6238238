"""Service configuration: defaults, file, CLI overrides, errors naming keys, dump round trip."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path

import pytest

from flightsvc.config import (
    REMOVED_KEYS,
    Config,
    ConfigError,
    apply_overrides,
    component_config,
    dump_toml,
    load_config,
    log_settings,
    metrics_endpoint,
    mqtt_config,
    parse_config,
)
from flightsvc.mqtt import MqttConfig as MqttClientConfig
from flightsvc.service import ComponentConfig
from flightsvc.trackers import make_tracker, preset_config
from mav_bridge.gimbal import GimbalConfig, GimbalFlavour
from perception.tracking.fusion import FusionTracker
from perception.tracking.longterm import LongTermTracker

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
    assert cfg.tracker.name == "fusion" and dict(cfg.tracker.options) == {}  # the best measured tracker
    with pytest.raises(AttributeError):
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
    ("[mavlink]\nsysid = 300", "mavlink.sysid", r"300 is out of range \[1, 255\]"),
    ("[mavlink]\ncompid = 99", "mavlink.compid", r"99 is out of range \[100, 105\]"),
    ("[mavlink]\nallow_sysids = [1, 0]", "mavlink.allow_sysids[1]", r"0 is out of range \[1, 255\]"),
    ("[mavlink]\nsysid = 7.0", "mavlink.sysid", "expected an integer, got float 7.0"),
    ("[mavlink]\nurl = 'http://x'", "mavlink.url", "udpin"),
    ("[mavlink]\nflavour = 'inav'", "mavlink.flavour", "expected 'auto' or one of"),
    ("[mavlink]\nallow_sysids = [1, 'a']", "mavlink.allow_sysids[1]", "expected an integer"),
    ("[gimbal]\nrate_hz = true", "gimbal.rate_hz", "expected a number, got boolean True"),
    ("[gimbal]\nkp = -1.0", "gimbal.kp", r"-1.0 is out of range \[0, inf\)"),
    ("[gimbal]\nkd = inf", "gimbal.kd", "must be finite, got inf"),
    ("[gimbal]\nki = nan", "gimbal.ki", r"nan is out of range \[0, inf\)"),
    ("[gimbal]\nrate_hz = 10", "gimbal.rate_hz", r"10 is out of range \[20, 50\]"),
    ("[gimbal]\nmax_rate_deg_s = 0", "gimbal.max_rate_deg_s", r"0 is out of range \(0, inf\)"),
    ("[health]\ninterval_s = -1", "health.interval_s", r"-1 is out of range \(0, inf\)"),
    ("[record]\ndir = 3", "record.dir", "expected a path"),
    ("[source]\ndriver = 'nosuch'", "source.driver", "unknown driver 'nosuch'"),
    ("[source]\noptions = 3", "source.options", "expected a table"),
    ("[tracker]\nname = 'sift'", "tracker.name", "unknown tracker 'sift'"),
    ("[tracker]\nname = 'fusion:interp=2'", "tracker.name", r"fusion: interp=2 is out of range \(0, 1\]"),
    ("[tracker]\nname = 'fusion:interp=0.1'\n[tracker.options]\nmin_psr = 3", "tracker.name", "use one"),
    ("[tracker.options]\nbox_authority = -1", "tracker.options.box_authority",
     r"fusion: box_authority=-1 is out of range \[0, 1\]"),
    ("[tracker.options.box]\nauthority = -1", "tracker.options.box.authority",
     r"fusion: box.authority=-1 is out of range \[0, 1\]"),
    ("[tracker.options.dcf]\ninterp = 0.1\n[tracker.options]\ninterp = 0.2", "tracker.options.interp",
     r"fusion: 'dcf.interp' and 'interp' both set option dcf.interp; give it once"),
    ("[tracker.options.dcf]\nbogus = 1", "tracker.options.dcf.bogus",
     "fusion: unknown option 'dcf.bogus'; dcf options: crop_px, padding"),
    ("[tracker.options.longterm]\nenabled = 1", "tracker.options.longterm.enabled",
     "fusion: longterm.enabled=1 is not true or false"),
    ("[tracker.options.longterm]\npatience = 0", "tracker.options.longterm.patience",
     r"fusion: longterm.patience=0 is out of range \[1, 10000\]"),
    ("[tracker.options.dcf.deeper]\nx = 1", "tracker.options.dcf.deeper", "is not a group"),
    ("[tracker.options]\ndcf = 1", "tracker.options.dcf", "'dcf' is a group of options"),
    ("[tracker.options]\nmin_psr = 'abc'", "tracker.options.min_psr",
     "fusion: min_psr='abc' is not a number"),
    ("[tracker.options]\ncrop_px = 96.0", "tracker.options.crop_px", "crop_px=96.0 is not an integer"),
    ("[tracker.options]\nbogus = 1", "tracker.options.bogus", "fusion: unknown option 'bogus'"),
    ("[tracker]\nname = 'kcf'\n[tracker.options]\ninterp = 0.1", "tracker.options.interp",
     "takes no options"),
    ("[tracker]\nmode = 'frames'", "tracker.mode", r"unknown key \(known in \[tracker\]: name, options\)"),
    ("[mqtt]\nurl = 'tcp://h:1'", "mqtt.url", "expected mqtt://HOST"),
    ("[mqtt]\nurl = 'mqtt://h:70000'", "mqtt.url", "port must be a number 1..65535"),
    ("[mqtt]\nvehicle = 'a/b'", "mqtt.vehicle", "must be one topic level"),
    ("[mqtt]\npassword = 'p'", "mqtt.password", "password given without a username"),
    ("[mqtt]\nurl = 'mqtt://h'\nca_file = 'ca.pem'", "mqtt.ca_file", "needs TLS: an mqtts:// url"),
    ("[log]\nlevel = 'LOUD'", "log.level", "expected one of .*'DEBUG'.*, got string 'LOUD'"),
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


@pytest.mark.parametrize(("text", "key"), [
    ("[mavlink]\nsysid = 0", "mavlink.sysid"),  # a value the schema refuses
    ("[mqtt]\npassword = 'p'", "mqtt.password"),  # a rule across keys
    ("[tracker]\nname = 'nope'", "tracker.name"),  # a consumer's check
    ("[mavlink\n", "config"),  # not TOML
    (b"\xff\xfe", "config"),  # not UTF-8
])
def test_errors_from_a_file_name_the_file_and_the_key(tmp_path: Path, text: str | bytes, key: str) -> None:
    path = tmp_path / "flight.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ConfigError) as ei:
        load_config(path)
    assert ei.value.key == key and ei.value.source == str(path)
    assert str(ei.value).startswith(f"{path}: config {key}: ")
    with pytest.raises(ConfigError) as ei:
        parse_config(path.read_text(errors="replace"))  # text alone: the key only
    assert ei.value.source is None and str(ei.value).startswith(f"config {ei.value.key}: ")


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
    assert comp.gimbal.yaw.kp == 2.0 and abs(comp.gimbal.max_rate_rad_s - 1.5707963) < 1e-6
    assert comp.tracker == "fusion" and comp.flavour is None


@pytest.mark.parametrize(("text", "key", "instead"), [
    ("[mqtt]\nurl = 'mqtts://b:8883'\ntls = true", "mqtt.tls", "mqtts://HOST"),
    ("[record]\nevents_flush_interval_ms = 50.0", "record.events_flush_interval_ms", "200 ms"),
])
def test_removed_keys_say_what_replaced_them(text: str, key: str, instead: str) -> None:
    with pytest.raises(ConfigError, match=f"was removed: .*{instead}") as ei:
        parse_config(text)
    assert ei.value.key == key
    with pytest.raises(ConfigError, match="was removed") as ei:
        apply_overrides(Config(), {key: "1"})
    assert ei.value.key == key
    assert set(REMOVED_KEYS) == {"mqtt.tls", "record.events_flush_interval_ms"}


def _plain(options: object) -> object:
    """Nested read-only mappings as plain dicts (for comparisons)."""
    return {k: _plain(v) for k, v in options.items()} if isinstance(options, Mapping) else options


def test_tracker_options_reach_the_tracker() -> None:
    cfg = parse_config("[tracker]\nname = 'frames-random'\n[tracker.options.dcf]\n"
                       "interp = 0.02\ncrop_px = 96\nmin_psr = 3\n[tracker.options.box]\nrefine = false\n"
                       "[tracker.options.longterm]\nenabled = false\n")
    nested = {"dcf": {"crop_px": 96, "interp": 0.02, "min_psr": 3.0}, "box": {"refine": False},
              "longterm": {"enabled": False}}
    assert _plain(cfg.tracker.options) == nested
    assert isinstance(cfg.tracker.options["dcf"]["min_psr"], float)  # typed by the tracker's option types
    spec = component_config(cfg).tracker
    assert spec == ("frames-random:dcf.crop_px=96,dcf.interp=0.02,dcf.min_psr=3.0,box.refine=false,"
                    "longterm.enabled=false")
    tracker = make_tracker(spec)
    assert isinstance(tracker, FusionTracker)  # the layer off
    c = tracker.config
    assert (c.mode, c.interp, c.crop_px, c.box_refine, c.min_psr) == ("frames", 0.02, 96, False, 3.0)
    # an old file's flat [tracker.options] and its NAME:key=value,... name are the same config
    flat = parse_config("[tracker]\nname = 'frames-random'\n[tracker.options]\n"
                        "interp = 0.02\ncrop_px = 96\nbox_refine = false\nmin_psr = 3\nlongterm = false\n")
    old = parse_config("[tracker]\nname = 'frames-random:interp=0.02,crop_px=96,box_refine=false,min_psr=3,"
                       "longterm=false'")
    assert flat == old == cfg
    # overrides: options typed from CLI strings, nested or flat keys; a new tracker name starts
    # from its own preset
    over = apply_overrides(cfg, {"tracker.options.dcf.interp": "0.05", "tracker.options.box_refine": "true"})
    assert over.tracker.options["dcf"]["interp"] == 0.05 and over.tracker.options["box"]["refine"] is True
    assert over.tracker.options["dcf"]["crop_px"] == 96  # the rest of the group stays
    other = apply_overrides(cfg, {"tracker.name": "fusion:min_psr=5", "tracker.options.interp": "0.03"})
    assert other.tracker.name == "fusion" and _plain(other.tracker.options) == {
        "dcf": {"min_psr": 5.0, "interp": 0.03}}
    assert apply_overrides(cfg, {"tracker.name": "csrt"}).tracker.spec == "csrt"
    for key in ("tracker.options.interp", "tracker.options.dcf.interp"):
        with pytest.raises(ConfigError, match=r"interp=7 is out of range \(0, 1\]") as ei:
            apply_overrides(cfg, {key: "7"})
        assert ei.value.key == key
    with pytest.raises(ConfigError, match=r"unknown option 'dcf\.nope'") as ei:
        apply_overrides(cfg, {"tracker.options.dcf.nope": "1"})
    assert ei.value.key == "tracker.options.dcf.nope"
    # the config's options are read-only, nested tables too
    with pytest.raises(TypeError):
        cfg.tracker.options["dcf"]["interp"] = 0.5  # type: ignore[index]


def _consumers(cfg: Config) -> tuple[object, ...]:
    """Everything ``flightsvc run`` hands on: the component's and MQTT client's settings, the
    tracker's config, the driver's name and options, the recording dir, the metrics endpoint and
    the logging setup."""
    comp = component_config(cfg)
    tracker = make_tracker(comp.tracker)
    local = tracker.local if isinstance(tracker, LongTermTracker) else tracker
    layer = tracker.config if isinstance(tracker, LongTermTracker) else None
    return (comp, mqtt_config(cfg), getattr(local, "config", None), layer, cfg.source.driver,
            dict(cfg.source.options), cfg.record.dir, metrics_endpoint(cfg), log_settings(cfg))


def test_every_key_reaches_a_consumer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Changing any key of any section changes what a consumer gets: no dead keys."""
    monkeypatch.delenv("FLIGHTSVC_MAVLINK_KEY", raising=False)
    key_file = tmp_path / "mav.key"
    key_file.write_text("ab" * 32)
    base = apply_overrides(Config(), {"mqtt.url": "mqtts://broker:8883", "mqtt.username": "ops",
                                      "tracker.name": "fusion-random", "metrics.listen": "127.0.0.1:9100",
                                      "video.width_px": "640", "video.height_px": "480"})
    changes: dict[str, object] = {
        "mavlink.url": "udpin://0.0.0.0:14551", "mavlink.flavour": "px4", "mavlink.sysid": "9",
        "mavlink.compid": "104", "mavlink.signing_key_file": str(key_file), "mavlink.allow_sysids": "1,2",
        "source.driver": "replay", "source.options.fps": "12",
        "tracker.name": "frames-random", "tracker.options.dcf.interp": "0.05",
        "tracker.options.longterm.patience": "7",
        "gimbal.rate_hz": "40", "gimbal.kp": "1", "gimbal.ki": "0.5", "gimbal.kd": "0.2",
        "gimbal.max_integral_rate_rad_s": "0.4", "gimbal.max_rate_deg_s": "30",
        "gimbal.release_after_lost_s": "9",
        "mqtt.url": "mqtts://other:8884", "mqtt.vehicle": "uav2", "mqtt.username": "pilot",
        "mqtt.password": "pw", "mqtt.ca_file": str(tmp_path / "ca.pem"),
        "record.dir": str(tmp_path / "rec"), "log.json": "true", "log.level": "WARNING",
        "health.interval_s": "5", "metrics.listen": "127.0.0.1:9108",
        "video.mode": "serve", "video.uri": "rtsp://cam/main", "video.host": "192.0.2.1",
        "video.port": "5602", "video.width_px": "800", "video.height_px": "600", "video.fit": "crop",
        "video.fps": "15", "video.bitrate_kbps": "500", "video.overlay": "false", "video.name": "cam",
        "video.encoding": "h265", "video.gop_s": "2", "video.preview": "true",
    }
    fields = {f"{sec}.{key}" for sec in Config.__struct_fields__
              for key in getattr(base, sec).__struct_fields__}
    assert fields == {k.split(".options.")[0] + ".options" if ".options." in k else k for k in changes}
    before = _consumers(base)
    for key, value in changes.items():
        after = _consumers(apply_overrides(base, {key: value}))
        assert after != before, f"{key} reaches no consumer"


def test_mavlink_gimbal_health_reach_the_component(tmp_path: Path) -> None:
    (tmp_path / "k").write_text("cd" * 32)
    cfg = parse_config("[mavlink]\nurl = 'tcpout://10.0.0.2:5760'\nflavour = 'ArduPilot'\nsysid = 4\n"
                       "compid = 103\nsigning_key_file = 'k'\nallow_sysids = [250]\n"
                       "[gimbal]\nrate_hz = 30\nkp = 2.0\nki = 1.0\nkd = 0.3\nmax_integral_rate_rad_s = 0.5\n"
                       "max_rate_deg_s = 90\nrelease_after_lost_s = 4.5\n[health]\ninterval_s = 0.5\n",
                       base_dir=tmp_path)
    comp = component_config(cfg)
    assert (comp.mavlink_url, comp.flavour, comp.system_id, comp.component_id) == (
        "tcpout://10.0.0.2:5760", GimbalFlavour.ARDUPILOT, 4, 103)
    assert comp.signing_key == bytes.fromhex("cd" * 32) and comp.allowed_system_ids == frozenset({250})
    assert comp.gimbal.rate_hz == 30.0 and comp.release_after_lost_s == 4.5
    g = comp.gimbal.yaw
    assert (g.kp, g.ki, g.kd, g.max_integral_rate_rad_s) == (2.0, 1.0, 0.3, 0.5)
    assert comp.gimbal.pitch == g
    assert g.derivative_tau_s == ComponentConfig().gimbal.yaw.derivative_tau_s
    assert math.isclose(comp.gimbal.max_rate_rad_s, math.radians(90)) and comp.health_interval_s == 0.5


def test_defaults_are_the_consumers() -> None:
    """One source for every default: the config's defaults build the consumers' defaults."""
    comp, default = component_config(Config()), ComponentConfig()
    assert comp.mavlink_url == default.mavlink_url and comp.component_id == default.component_id
    assert comp.gimbal == default.gimbal == GimbalConfig()  # mav_bridge's defaults, untouched
    assert comp.release_after_lost_s == default.release_after_lost_s
    assert comp.health_interval_s == default.health_interval_s
    assert Config().mqtt.vehicle == MqttClientConfig().vehicle
    tracker = make_tracker(comp.tracker)
    assert comp.tracker == "fusion" and isinstance(tracker, FusionTracker)  # the layer is off by default
    assert tracker.config == preset_config("fusion")


def test_mqtt_reaches_the_client(tmp_path: Path) -> None:
    assert mqtt_config(Config()) is None
    cfg = parse_config("[mqtt]\nurl = 'mqtts://broker.local'\nvehicle = 'uav-7'\nusername = 'ops'\n"
                       "password = 's3cret'\nca_file = 'ca.pem'\n", base_dir=tmp_path)
    client = mqtt_config(cfg)
    assert client is not None
    assert (client.host, client.port, client.tls, client.vehicle) == ("broker.local", 8883, True, "uav-7")
    assert (client.username, client.password, client.ca_file) == ("ops", "s3cret", tmp_path / "ca.pem")
    plain = mqtt_config(parse_config("[mqtt]\nurl = 'mqtt://10.0.0.5:1884'"))
    assert plain is not None and (plain.host, plain.port, plain.tls) == ("10.0.0.5", 1884, False)


def test_source_record_metrics_log_reach_their_consumers(tmp_path: Path) -> None:
    from flightsvc.drivers import load_driver

    cfg = parse_config("[source]\ndriver = 'synthetic'\n[source.options]\nwidth = 320\nheight = 240\n"
                       "fps = 12.0\n[record]\ndir = 'rec'\n[metrics]\nlisten = '[::1]:9100'\n"
                       "[log]\njson = true\nlevel = 'WARNING'\n", base_dir=tmp_path)
    source = load_driver(cfg.source.driver, **cfg.source.options)  # what `run` does
    model = source.camera_model()  # type: ignore[attr-defined]
    assert (model.intrinsics.width, model.intrinsics.height, model.fps) == (320, 240, 12.0)
    assert cfg.record.dir == tmp_path / "rec"
    endpoint = metrics_endpoint(cfg)
    assert endpoint is not None and (endpoint.host, endpoint.port) == ("::1", 9100)
    assert log_settings(cfg) == (logging.WARNING, True)
    assert log_settings(cfg, verbose=True) == (logging.DEBUG, True)  # -v wins
    assert log_settings(Config(), json=True) == (logging.INFO, True)  # --log-json too
    assert metrics_endpoint(Config()) is None


def test_dump_shows_the_effective_tracker_options() -> None:
    cfg = parse_config("[tracker]\nname = 'frames'\n[tracker.options]\ninterp = 0.02\n")  # a flat key
    shown = dump_toml(cfg)
    assert "\n[tracker.options.dcf]\ninterp = 0.02\n" in shown  # written nested
    assert "# effective options of tracker 'frames'" in shown
    commented = [line.removeprefix("#   ") for line in shown.splitlines() if line.startswith("#   ")]
    effective = "\n".join(commented)
    for table in ("dcf", "net", "fusion", "box", "scale", "longterm"):
        assert f"[tracker.options.{table}]" in commented
    assert "interp = 0.02" in commented and 'fusion = "features"' in commented and "crop_px = 64" in commented
    assert "refine = false" in commented and "enabled = false" in commented and "patience = 5" in commented
    # the commented block is a valid config, the effective one
    uncommented = parse_config("[tracker]\nname = 'frames'\n" + effective)
    assert make_tracker(uncommented.tracker.spec).config == make_tracker(cfg.tracker.spec).config  # type: ignore[attr-defined]
    assert parse_config(shown) == cfg
    assert "# tracker 'csrt' takes no options" in dump_toml(apply_overrides(cfg, {"tracker.name": "csrt"}))
