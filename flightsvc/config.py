"""The service configuration: one TOML file parsed once into frozen dataclasses.

Sections and defaults (a missing file section or key takes its default; no file at all gives
:class:`Config()`, which runs the synthetic closed loop against the mock autopilot)::

    [mavlink]   url = "udpout://127.0.0.1:14550", flavour = "auto" | "ardupilot" | "px4" |
                "mount_legacy", sysid (1..255, default: learned), compid = 100 (100..105),
                signing_key_file (path), allow_sysids = [] (empty: any)
    [source]    driver = "synthetic", [source.options] (passed to the driver as keywords)
    [tracker]   name = "csrt"
    [gimbal]    rate_hz = 25.0, kp = 4.0, ki = 1.5, kd = 0.1, max_integral_rate_rad_s = 0.8,
                max_rate_deg_s = 50.0, release_after_lost_s = 3.0
    [mqtt]      url ("mqtt://host:1883" | "mqtts://host:8883"; default: MQTT off),
                vehicle = "drone1", username, password, tls = false, ca_file
    [record]    dir (default: not recording), events_flush_interval_ms = 200.0
    [log]       json = false, level = "INFO"
    [health]    interval_s = 1.0 (health snapshot period: MQTT ``.../health``, logs)
    [metrics]   listen ("HOST:PORT", e.g. "127.0.0.1:9108": Prometheus text on
                ``http://HOST:PORT/metrics``; default: no endpoint)

Relative paths in a file are relative to the file's directory. Every field can be overridden by
its dotted key (:func:`apply_overrides`, e.g. from ``--set mavlink.url=...``); CLI strings are
converted to the field's type. Any unknown key, wrong type or out-of-range value raises
:class:`~flightsvc.errors.ConfigError` naming the full dotted key. :func:`dump_toml` prints the
effective configuration (``flightsvc config show``); it parses back to an equal ``Config``.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import tomllib
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union, get_args, get_origin, get_type_hints

from flightsvc.errors import ConfigError
from mav_bridge.gimbal import GimbalFlavour

if TYPE_CHECKING:
    from flightsvc.component import ComponentConfig

__all__ = [
    "Config",
    "ConfigError",
    "GimbalConfig",
    "HealthConfig",
    "LogConfig",
    "MavlinkConfig",
    "MetricsConfig",
    "MqttConfig",
    "RecordConfig",
    "SourceConfig",
    "TrackerConfig",
    "apply_overrides",
    "component_config",
    "dump_toml",
    "load_config",
    "parse_config",
]

OptionValue = str | int | float | bool | list[Any] | dict[str, Any]

_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    url: str = "udpout://127.0.0.1:14550"
    flavour: GimbalFlavour | None = None
    """``None`` (TOML ``"auto"``): from the autopilot's heartbeat."""
    sysid: int | None = None
    """``None``: learned from the autopilot's heartbeat."""
    compid: int = 100
    signing_key_file: Path | None = None
    allow_sysids: tuple[int, ...] = ()
    """Only commands from these system ids are obeyed; empty: any."""


@dataclass(frozen=True, slots=True)
class SourceConfig:
    driver: str = "synthetic"
    options: Mapping[str, OptionValue] = field(default_factory=lambda: types.MappingProxyType({}))
    """Keyword options of the driver (read-only mapping)."""


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    name: str = "csrt"


@dataclass(frozen=True, slots=True)
class GimbalConfig:
    rate_hz: float = 25.0
    kp: float = 4.0
    """Proportional gain, rad/s per rad of angle error."""
    ki: float = 1.5
    kd: float = 0.1
    max_integral_rate_rad_s: float = 0.8
    max_rate_deg_s: float = 50.0
    release_after_lost_s: float = 3.0


@dataclass(frozen=True, slots=True)
class MqttConfig:
    url: str | None = None
    """``None``: no MQTT."""
    vehicle: str = "drone1"
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    ca_file: Path | None = None


@dataclass(frozen=True, slots=True)
class RecordConfig:
    dir: Path | None = None
    """``None``: not recording."""
    events_flush_interval_ms: float = 200.0


@dataclass(frozen=True, slots=True)
class LogConfig:
    json: bool = False
    level: str = "INFO"


@dataclass(frozen=True, slots=True)
class HealthConfig:
    interval_s: float = 1.0


@dataclass(frozen=True, slots=True)
class MetricsConfig:
    listen: str | None = None
    """``HOST:PORT`` of the Prometheus endpoint (``flightsvc.stats.parse_metrics_endpoint``);
    ``None``: none."""


@dataclass(frozen=True, slots=True)
class Config:
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    gimbal: GimbalConfig = field(default_factory=GimbalConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    log: LogConfig = field(default_factory=LogConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)


_SECTIONS: dict[str, type[Any]] = get_type_hints(Config)


def _hints(cls: type[Any]) -> dict[str, Any]:
    return get_type_hints(cls)


# ------------------------------------------------------------------------------ type conversion


def _optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _type_name(tp: Any) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
             Path: "a path (string)"}
    if tp in names:
        return names[tp]
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    return str(tp)


def _describe(value: object) -> str:
    kind = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(value), type(value).__name__)
    return f"{kind} {value!r}"


_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def _from_string(key: str, tp: Any, text: str) -> object:
    """A CLI string converted to ``tp`` (the field's type without ``| None``)."""
    s = text.strip()
    try:
        if tp is bool and s.lower() in _TRUE + _FALSE:
            return s.lower() in _TRUE
        if tp is bool:
            raise ConfigError(key, f"expected true or false, got {text!r}")
        if tp is int:
            return int(s)
        if tp is float:
            return float(s)
        if get_origin(tp) is tuple:
            return [int(p) for p in s.split(",") if p.strip()]
    except ValueError:
        raise ConfigError(key, f"expected {_type_name(tp)}, got {text!r}") from None
    return s


def _convert(key: str, tp: Any, value: object) -> object:  # noqa: PLR0911
    """A TOML (or Python) value checked and converted to the field's type."""
    inner, optional = _optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(key, f"expected {_type_name(inner)}, got nothing")
    if inner is GimbalFlavour:
        if isinstance(value, GimbalFlavour):
            return value
        if isinstance(value, str):
            if value.lower() == "auto":
                return None
            try:
                return GimbalFlavour(value.lower())
            except ValueError:
                pass
        choices = ", ".join(repr(m.value) for m in GimbalFlavour)
        raise ConfigError(key, f"expected 'auto' or one of {choices}, got {_describe(value)}")
    if inner is bool:
        if isinstance(value, bool):
            return value
    elif inner is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif inner is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(float(value)):
                raise ConfigError(key, f"must be finite, got {value!r}")
            return float(value)
    elif inner is str:
        if isinstance(value, str):
            return value
    elif inner is Path:
        if isinstance(value, str | Path):
            if not str(value):
                raise ConfigError(key, "empty path")
            return Path(value)
    elif get_origin(inner) is tuple:
        if isinstance(value, list | tuple):
            out = []
            for i, v in enumerate(value):
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ConfigError(f"{key}[{i}]", f"expected an integer, got {_describe(v)}")
                out.append(v)
            return tuple(out)
        raise ConfigError(key, f"expected an array of integers, got {_describe(value)}")
    raise ConfigError(key, f"expected {_type_name(inner)}, got {_describe(value)}")


# ------------------------------------------------------------------------------ validation


def _check_range(key: str, value: float | None, lo: float, hi: float) -> None:
    if value is not None and not lo <= value <= hi:
        raise ConfigError(key, f"must be in {lo:g}..{hi:g}, got {value!r}")


def _check_positive(key: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(key, f"must be > 0, got {value!r}")


def _validate(cfg: Config) -> None:
    from mav_bridge.link import parse_link_url

    m = cfg.mavlink
    try:
        parse_link_url(m.url)
    except ValueError as exc:
        raise ConfigError("mavlink.url", str(exc)) from None
    _check_range("mavlink.sysid", m.sysid, 1, 255)
    _check_range("mavlink.compid", m.compid, 100, 105)
    for i, sysid in enumerate(m.allow_sysids):
        _check_range(f"mavlink.allow_sysids[{i}]", sysid, 1, 255)
    if not cfg.source.driver:
        raise ConfigError("source.driver", "empty driver name")
    from flightsvc.drivers.registry import driver_names

    known = driver_names()
    if cfg.source.driver not in known:
        raise ConfigError("source.driver", f"unknown driver {cfg.source.driver!r} "
                                           f"(installed: {', '.join(known)})")
    from flightsvc.trackers import parse_tracker_spec

    try:
        parse_tracker_spec(cfg.tracker.name)
    except ValueError as exc:
        raise ConfigError("tracker.name", str(exc)) from None
    g = cfg.gimbal
    _check_range("gimbal.rate_hz", g.rate_hz, 1.0, 200.0)
    for name in ("kp", "ki", "kd", "max_integral_rate_rad_s"):
        if getattr(g, name) < 0:
            raise ConfigError(f"gimbal.{name}", f"must be >= 0, got {getattr(g, name)!r}")
    _check_positive("gimbal.max_rate_deg_s", g.max_rate_deg_s)
    _check_positive("gimbal.release_after_lost_s", g.release_after_lost_s)
    q = cfg.mqtt
    if q.url is not None:
        scheme, sep, rest = q.url.partition("://")
        host, _, port = rest.partition(":")
        if not sep or scheme not in ("mqtt", "mqtts") or not host or (port and not port.isdigit()):
            raise ConfigError("mqtt.url", f"expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT], "
                                          f"got {q.url!r}")
        _check_range("mqtt.url", int(port) if port else None, 1, 65535)
    if not q.vehicle or any(c in q.vehicle for c in "/+#") or q.vehicle.strip() != q.vehicle:
        raise ConfigError("mqtt.vehicle", f"must be one MQTT topic level (no '/', '+', '#', "
                                          f"surrounding spaces), got {q.vehicle!r}")
    if q.password is not None and q.username is None:
        raise ConfigError("mqtt.password", "a password needs mqtt.username")
    if cfg.record.events_flush_interval_ms < 0:
        raise ConfigError("record.events_flush_interval_ms", "must be >= 0")
    if cfg.log.level not in _LOG_LEVELS:
        raise ConfigError("log.level", f"expected one of {', '.join(_LOG_LEVELS)}, "
                                       f"got {cfg.log.level!r}")
    _check_positive("health.interval_s", cfg.health.interval_s)
    if cfg.metrics.listen is not None:
        from flightsvc.stats import parse_metrics_endpoint

        try:
            parse_metrics_endpoint(cfg.metrics.listen)
        except ValueError as exc:
            raise ConfigError("metrics.listen", str(exc)) from None


# ------------------------------------------------------------------------------ building


def _build(data: Mapping[str, Any], base_dir: Path | None = None) -> Config:
    sections: dict[str, Any] = {}
    for sec_name, sec_value in data.items():
        if sec_name not in _SECTIONS:
            raise ConfigError(sec_name, f"unknown section (known: {', '.join(_SECTIONS)})")
        if not isinstance(sec_value, Mapping):
            raise ConfigError(sec_name, f"expected a table, got {_describe(sec_value)}")
        cls = _SECTIONS[sec_name]
        hints = _hints(cls)
        values: dict[str, Any] = {}
        for key, raw in sec_value.items():
            dotted = f"{sec_name}.{key}"
            if key not in hints:
                raise ConfigError(dotted, f"unknown key (known in [{sec_name}]: "
                                          f"{', '.join(hints)})")
            if cls is SourceConfig and key == "options":
                if not isinstance(raw, Mapping):
                    raise ConfigError(dotted, f"expected a table, got {_describe(raw)}")
                values[key] = types.MappingProxyType(dict(raw))
                continue
            value = _convert(dotted, hints[key], raw)
            if isinstance(value, Path) and base_dir is not None and not value.is_absolute():
                value = base_dir / value
            values[key] = value
        sections[sec_name] = cls(**values)
    cfg = Config(**sections)
    _validate(cfg)
    return cfg


def parse_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> Config:
    """Parse TOML text (``source`` names it in errors; relative paths join ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"{source}: invalid TOML: {exc}") from None
    return _build(data, base_dir)


def load_config(path: str | Path | None = None) -> Config:
    """The configuration in ``path`` (``None``: defaults, no file needed)."""
    if path is None:
        cfg = Config()
        _validate(cfg)
        return cfg
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("config", f"cannot read {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError("config", f"{p} is not UTF-8 text") from None
    return parse_config(text, source=str(p), base_dir=p.parent)


def _as_data(cfg: Config) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for sec in dataclasses.fields(cfg):
        section = getattr(cfg, sec.name)
        out[sec.name] = {f.name: getattr(section, f.name) for f in dataclasses.fields(section)}
    return out


def apply_overrides(config: Config, overrides: Mapping[str, object]) -> Config:
    """A new ``Config`` with dotted keys replaced: ``{"mavlink.url": "udpin://...",
    "gimbal.rate_hz": "30", "source.options.input": "/dev/video2"}``. Strings are converted to
    the field's type (``""``/``"none"`` unsets an optional field, ``"auto"`` the flavour);
    other values must already have the right type."""
    data = _as_data(config)
    for dotted, given in overrides.items():
        value = given
        parts = dotted.split(".")
        sec_name = parts[0]
        if sec_name not in _SECTIONS:
            raise ConfigError(dotted, f"unknown section {sec_name!r} (known: "
                                      f"{', '.join(_SECTIONS)})")
        hints = _hints(_SECTIONS[sec_name])
        if sec_name == "source" and len(parts) >= 3 and parts[1] == "options":
            options = dict(data["source"]["options"])
            options[".".join(parts[2:])] = _option_value(value)
            data["source"]["options"] = options
            continue
        if len(parts) != 2 or parts[1] not in hints:
            raise ConfigError(dotted, f"unknown key (known in [{sec_name}]: {', '.join(hints)})")
        key = parts[1]
        tp = hints[key]
        if isinstance(value, str) and tp is not str:
            inner, optional = _optional(tp)
            if optional and value.strip().lower() in ("", "none", "null"):
                value = None
            elif inner is not GimbalFlavour and inner is not str:
                value = _from_string(dotted, inner, value)
        data[sec_name][key] = value
    return _build(data)


def _option_value(value: object) -> object:
    if not isinstance(value, str):
        return value
    try:
        return tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return value


# ------------------------------------------------------------------------------ dumping


def _toml_value(value: object) -> str:  # noqa: PLR0911
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, enum.Enum):
        return _toml_value(value.value)
    if isinstance(value, str | Path):
        return json.dumps(str(value), ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _toml_key(key: str) -> str:
    bare = key and all(c.isalnum() or c in "-_" for c in key) and key.isascii()
    return key if bare else json.dumps(key)


def dump_toml(config: Config, *, show_secrets: bool = False) -> str:
    """The effective configuration as TOML; unset optional fields appear as comments and the
    MQTT password as ``# password = <hidden>`` unless ``show_secrets``."""
    lines: list[str] = []
    for sec_name, values in _as_data(config).items():
        if lines:
            lines.append("")
        lines.append(f"[{sec_name}]")
        options: Mapping[str, Any] | None = None
        for key, value in values.items():
            if sec_name == "source" and key == "options":
                options = value
                continue
            if sec_name == "mqtt" and key == "password" and value is not None and not show_secrets:
                lines.append(f"# {key} = <hidden>")
            elif value is None:
                lines.append(f'# {key} = {"auto" if key == "flavour" else "(unset)"}')
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        if options is not None:
            lines.append("")
            lines.append("[source.options]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in options.items())
    return "\n".join(lines) + "\n"


def component_config(config: Config) -> ComponentConfig:
    """The runnable component's settings from ``config`` (reads the signing key file, if any)."""
    from flightsvc.component import ComponentConfig
    from flightsvc.signing import load_signing_key
    from mav_bridge.gimbal import PidGains

    m, g = config.mavlink, config.gimbal
    return ComponentConfig(
        mavlink_url=m.url, flavour=m.flavour, component_id=m.compid, system_id=m.sysid,
        tracker=config.tracker.name, gimbal_rate_hz=g.rate_hz,
        gains=PidGains(kp=g.kp, ki=g.ki, kd=g.kd, max_integral_rate_rad_s=g.max_integral_rate_rad_s),
        signing_key=load_signing_key(m.signing_key_file),
        allowed_system_ids=frozenset(m.allow_sysids) if m.allow_sysids else None,
        release_after_lost_s=g.release_after_lost_s, max_rate_rad_s=math.radians(g.max_rate_deg_s),
        health_interval_s=config.health.interval_s,
    )
