"""The service configuration: one TOML file decoded once (msgspec) into frozen, typed structs.

Sections and keys (a missing section or key takes its default; no file at all gives
:class:`Config()`, which runs the synthetic closed loop against the mock autopilot)::

    [mavlink]   url = "udpout://127.0.0.1:14550", flavour = "auto" | "ardupilot" | "px4" |
                "mount_legacy", sysid (1..255, default: learned), compid = 100 (100..105),
                signing_key_file (path), allow_sysids = [] (empty: any)
    [source]    driver = "synthetic", [source.options] (passed to the driver as keywords)
    [tracker]   name = "fusion" (a registry name, or NAME:key=value,...),
                [tracker.options] (typed tracker options, :mod:`flightsvc.trackers`)
    [gimbal]    rate_hz = 25.0 (20..50), kp = 4.0, ki = 1.5, kd = 0.1, max_integral_rate_rad_s = 0.8,
                max_rate_deg_s = 50.0, release_after_lost_s = 3.0
    [mqtt]      url ("mqtt://host:1883" | "mqtts://host:8883" (TLS); default: MQTT off),
                vehicle = "drone1", username, password, ca_file (mqtts only)
    [record]    dir (default: not recording)
    [log]       json = false, level = "INFO"
    [health]    interval_s = 1.0 (health snapshot period: MQTT ``.../health``, logs)
    [metrics]   listen ("HOST:PORT", e.g. "127.0.0.1:9108": Prometheus text on
                ``http://HOST:PORT/metrics``; default: no endpoint)

The defaults are the consumers' own (:class:`~flightsvc.service.ComponentConfig`, the MQTT
client's :class:`~flightsvc.mqtt.MqttConfig`), read from them, not repeated here; the tracker
default is ``fusion`` (the project's best measured tracker). Types and ranges are declared on the
structs (``msgspec.Meta``) and checked by msgspec on decoding, strictly (no string for a number,
no bool for an integer, no float for an integer, non-finite numbers refused); what a range cannot
say (URLs, driver and tracker names, tracker options) is checked by the consumer's own parser.

Relative paths in a file are relative to the file's directory. Every field can be overridden by
its dotted key (:func:`apply_overrides`, e.g. from ``--set mavlink.url=...``); CLI strings are
converted to the field's type. Any unknown or removed key, wrong type or out-of-range value
raises :class:`~flightsvc.errors.ConfigError` naming the full dotted key, the value and what is
allowed. :func:`dump_toml` prints the effective configuration (``flightsvc config show``), with
the tracker's effective options as comments; it parses back to an equal ``Config``.
:func:`component_config`, :func:`mqtt_config`, :func:`metrics_endpoint` and :func:`log_settings`
build what the consumers take.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tomllib
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import tomli_w

from flightsvc.errors import ConfigError
from flightsvc.mqtt import MqttConfig as MqttClientConfig
from flightsvc.service import DEFAULT_TRACKER, ComponentConfig
from flightsvc.stats import MetricsEndpoint
from mav_bridge.gimbal import GimbalFlavour

__all__ = [
    "REMOVED_KEYS",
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
    "log_settings",
    "metrics_endpoint",
    "mqtt_config",
    "parse_config",
]

_COMPONENT = ComponentConfig()
"""The component's defaults: the source of this file's ``[mavlink]``, ``[gimbal]``, ``[health]``."""
_MQTT = MqttClientConfig()


def _default_url() -> str:
    if _COMPONENT.mavlink_url is None:  # pragma: no cover - ComponentConfig's default has a link
        raise RuntimeError("ComponentConfig has no default MAVLink URL")
    return _COMPONENT.mavlink_url


SysId = Annotated[int, msgspec.Meta(ge=1, le=255)]
NonNegative = Annotated[float, msgspec.Meta(ge=0)]
Positive = Annotated[float, msgspec.Meta(gt=0)]
LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"]

REMOVED_KEYS: Mapping[str, str] = types.MappingProxyType({
    "mqtt.tls": "TLS follows the URL scheme: mqtts://HOST[:PORT] (default port 8883) is TLS, "
                "mqtt://HOST[:PORT] is plain",
    "record.events_flush_interval_ms": "it never reached the recorder, which flushes events every "
                                       "200 ms (flightsvc.recording.Recorder)",
})
"""Keys older files may still have: ``dotted key → what replaced it``; any of them is an error."""


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A TOML table: unknown keys are errors."""


class MavlinkConfig(_Section, frozen=True):
    url: str = _default_url()
    flavour: GimbalFlavour | None = _COMPONENT.flavour
    """``None`` (TOML ``"auto"``): from the autopilot's heartbeat."""
    sysid: SysId | None = _COMPONENT.system_id
    """``None``: learned from the autopilot's heartbeat."""
    compid: Annotated[int, msgspec.Meta(ge=100, le=105)] = _COMPONENT.component_id
    signing_key_file: Path | None = None
    allow_sysids: tuple[SysId, ...] = ()
    """Only commands from these system ids are obeyed; empty: any."""


def _read_only(options: Mapping[str, Any]) -> Mapping[str, Any]:
    return options if isinstance(options, types.MappingProxyType) else types.MappingProxyType(dict(options))


class SourceConfig(_Section, frozen=True):
    driver: str = "synthetic"
    options: Mapping[str, Any] = {}
    """Keyword options of the driver (read-only mapping)."""

    def __post_init__(self) -> None:
        msgspec.structs.force_setattr(self, "options", _read_only(self.options))


class TrackerConfig(_Section, frozen=True):
    name: str = DEFAULT_TRACKER
    """A :data:`flightsvc.trackers.PRESETS` name; in a file also ``NAME:key=value,...``."""
    options: Mapping[str, Any] = {}
    """Options over the preset, typed (:func:`flightsvc.trackers.tracker_options`; read-only)."""

    def __post_init__(self) -> None:
        msgspec.structs.force_setattr(self, "options", _read_only(self.options))

    @property
    def spec(self) -> str:
        """``NAME`` or ``NAME:key=value,...``: what :func:`flightsvc.trackers.make_tracker` takes."""
        from flightsvc.trackers import format_tracker_spec

        return format_tracker_spec(self.name, self.options)


class GimbalConfig(_Section, frozen=True):
    rate_hz: Annotated[float, msgspec.Meta(ge=20, le=50)] = _COMPONENT.gimbal_rate_hz
    """Setpoint stream rate; 20..50 Hz is what :class:`mav_bridge.gimbal.GimbalConfig` accepts."""
    kp: NonNegative = _COMPONENT.gains.kp
    """Proportional gain, rad/s per rad of angle error."""
    ki: NonNegative = _COMPONENT.gains.ki
    kd: NonNegative = _COMPONENT.gains.kd
    max_integral_rate_rad_s: NonNegative = _COMPONENT.gains.max_integral_rate_rad_s
    max_rate_deg_s: Positive = math.degrees(_COMPONENT.max_rate_rad_s)
    release_after_lost_s: Positive = _COMPONENT.release_after_lost_s


class MqttConfig(_Section, frozen=True):
    url: str | None = None
    """``None``: no MQTT. ``mqtts://`` is TLS."""
    vehicle: str = _MQTT.vehicle
    username: str | None = _MQTT.username
    password: str | None = _MQTT.password
    ca_file: Path | None = _MQTT.ca_file
    """CA bundle of a TLS (``mqtts://``) broker; ``None``: the system's trusted CAs."""

    def __repr__(self) -> str:
        shown = {f: getattr(self, f) for f in self.__struct_fields__ if f != "password"}
        hidden = ", password=<hidden>" if self.password is not None else ""
        return f"MqttConfig({', '.join(f'{k}={v!r}' for k, v in shown.items())}{hidden})"


class RecordConfig(_Section, frozen=True):
    dir: Path | None = None
    """``None``: not recording."""


class LogConfig(_Section, frozen=True):
    json: bool = False
    """Logs as JSON lines (as ``--log-json``)."""
    level: LogLevel = "INFO"

    @property
    def levelno(self) -> int:
        return int(logging.getLevelName(self.level))


class HealthConfig(_Section, frozen=True):
    interval_s: Positive = _COMPONENT.health_interval_s


class MetricsConfig(_Section, frozen=True):
    listen: str | None = None
    """``HOST:PORT`` of the Prometheus endpoint (``flightsvc.stats.parse_metrics_endpoint``);
    ``None``: none."""


class Config(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    mavlink: MavlinkConfig = msgspec.field(default_factory=MavlinkConfig)
    source: SourceConfig = msgspec.field(default_factory=SourceConfig)
    tracker: TrackerConfig = msgspec.field(default_factory=TrackerConfig)
    gimbal: GimbalConfig = msgspec.field(default_factory=GimbalConfig)
    mqtt: MqttConfig = msgspec.field(default_factory=MqttConfig)
    record: RecordConfig = msgspec.field(default_factory=RecordConfig)
    log: LogConfig = msgspec.field(default_factory=LogConfig)
    health: HealthConfig = msgspec.field(default_factory=HealthConfig)
    metrics: MetricsConfig = msgspec.field(default_factory=MetricsConfig)


_INFO = msgspec.inspect.type_info(Config)
if not isinstance(_INFO, msgspec.inspect.StructType):  # pragma: no cover - Config is a Struct
    raise TypeError(_INFO)
_SECTIONS: dict[str, msgspec.inspect.StructType] = {
    f.name: f.type for f in _INFO.fields if isinstance(f.type, msgspec.inspect.StructType)}


# ------------------------------------------------------------------------------ decoding


def _dec_hook(tp: type, obj: object) -> object:
    if tp is Path:
        if isinstance(obj, str | Path) and str(obj):
            return Path(obj)
        raise ValueError(f"expected a path (string), got {_describe(obj)}")
    raise NotImplementedError(tp)


def _enc_hook(obj: object) -> object:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return dict(obj)
    raise NotImplementedError(type(obj))


def _describe(value: object) -> str:
    kind = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(value), type(value).__name__)
    return f"{kind} {value!r}"


def _num(value: float) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _inner(tp: msgspec.inspect.Type) -> msgspec.inspect.Type:
    """``tp`` without ``| None``."""
    if isinstance(tp, msgspec.inspect.UnionType):
        rest = [t for t in tp.types if not isinstance(t, msgspec.inspect.NoneType)]
        if len(rest) == 1:
            return rest[0]
    return tp


def _type_at(parts: list[str | int]) -> msgspec.inspect.Type | None:
    tp: msgspec.inspect.Type | None = _INFO
    for part in parts:
        tp = _inner(tp) if tp is not None else None
        if isinstance(tp, msgspec.inspect.StructType):
            tp = next((f.type for f in tp.fields if f.name == part), None)
        elif isinstance(tp, msgspec.inspect.VarTupleType | msgspec.inspect.ListType):
            tp = tp.item_type
        else:
            return None
    return _inner(tp) if tp is not None else None


def _value_at(data: object, parts: list[str | int]) -> object:
    for part in parts:
        if isinstance(part, int) and isinstance(data, list | tuple) and part < len(data):
            data = data[part]
        elif isinstance(part, str) and isinstance(data, Mapping):
            data = data.get(part)
        else:
            return None
    return data


def _range(tp: msgspec.inspect.IntType | msgspec.inspect.FloatType) -> str:
    lo = f"[{_num(tp.ge)}" if tp.ge is not None else f"({_num(tp.gt)}" if tp.gt is not None else "(-inf"
    hi = f"{_num(tp.le)}]" if tp.le is not None else f"{_num(tp.lt)})" if tp.lt is not None else "inf)"
    return f"{lo}, {hi}"


def _expected(tp: msgspec.inspect.Type | None) -> str:
    if isinstance(tp, msgspec.inspect.EnumType):
        return "'auto' or one of " + ", ".join(repr(m.value) for m in tp.cls)
    if isinstance(tp, msgspec.inspect.LiteralType):
        return "one of " + ", ".join(map(repr, tp.values))
    names: dict[type[Any], str] = {
        msgspec.inspect.BoolType: "true or false", msgspec.inspect.IntType: "an integer",
        msgspec.inspect.FloatType: "a number", msgspec.inspect.StrType: "a string",
        msgspec.inspect.VarTupleType: "an array of integers", msgspec.inspect.DictType: "a table",
        msgspec.inspect.StructType: "a table", msgspec.inspect.CustomType: "a path (string)"}
    return names.get(type(tp), str(tp))


_AT = re.compile(r"(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?", re.DOTALL)


def _config_error(exc: msgspec.ValidationError, data: Mapping[str, Any]) -> ConfigError:
    """msgspec's error as a :class:`ConfigError` naming the dotted key, the value and what is allowed."""
    m = _AT.fullmatch(str(exc))
    msg, path = (m["msg"], m["path"] or "") if m else (str(exc), "")
    parts: list[str | int] = [int(index) if index else name
                              for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", path)]
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in parts).lstrip(".")
    if unknown := re.fullmatch(r"Object contains unknown field `(.*)`", msg):
        if not parts:
            return ConfigError(unknown[1], f"unknown section (known: {', '.join(_SECTIONS)})")
        fields = _SECTIONS[str(parts[0])].fields
        return ConfigError(f"{key}.{unknown[1]}", f"unknown key (known in [{key}]: "
                                                  f"{', '.join(f.name for f in fields)})")
    tp, value = _type_at(parts), _value_at(data, parts)
    if re.fullmatch(r"Expected `\w+` [<>]=? .*", msg) and isinstance(
            tp, msgspec.inspect.IntType | msgspec.inspect.FloatType):
        return ConfigError(key, f"{value!r} is out of range {_range(tp)}")
    if msg.startswith(("Expected `", "Invalid enum value")):
        return ConfigError(key or "config", f"expected {_expected(tp)}, got {_describe(value)}")
    return ConfigError(key or "config", msg)


def _prepare(data: Mapping[str, Any]) -> dict[str, Any]:
    """The raw tables with the removed keys refused and the spellings msgspec does not take
    (``flavour = "auto"``, a ``tracker.name`` with options) turned into fields."""
    out = {sec: dict(v) if isinstance(v, Mapping) else v for sec, v in data.items()}
    for dotted, instead in REMOVED_KEYS.items():
        sec, key = dotted.split(".")
        if isinstance(out.get(sec), dict) and key in out[sec]:
            raise ConfigError(dotted, f"was removed: {instead}")
    mav = out.get("mavlink")
    if isinstance(mav, dict) and isinstance(mav.get("flavour"), str):
        mav["flavour"] = None if mav["flavour"].lower() == "auto" else mav["flavour"].lower()
    trk = out.get("tracker")
    if isinstance(trk, dict) and isinstance(trk.get("name"), str) and ":" in trk["name"]:
        from flightsvc.trackers import parse_tracker_spec

        if trk.get("options"):
            raise ConfigError("tracker.name", "options both in the name and in [tracker.options]; use one")
        try:
            trk["name"], trk["options"] = parse_tracker_spec(trk["name"])
        except ValueError as exc:
            raise ConfigError("tracker.name", str(exc)) from None
    return out


def _finite(section: str, struct: msgspec.Struct) -> None:
    for name in struct.__struct_fields__:
        value = getattr(struct, name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{section}.{name}", f"must be finite, got {value!r}")


def _with_base(struct: msgspec.Struct, base_dir: Path) -> msgspec.Struct:
    changes = {n: base_dir / v for n in struct.__struct_fields__
               if isinstance(v := getattr(struct, n), Path) and not v.is_absolute()}
    return msgspec.structs.replace(struct, **changes) if changes else struct


def _decode(data: Mapping[str, Any], base_dir: Path | None = None) -> Config:
    raw = _prepare(data)
    try:
        cfg = msgspec.convert(raw, type=Config, strict=True, dec_hook=_dec_hook)
    except msgspec.ValidationError as exc:
        raise _config_error(exc, raw) from None
    if base_dir is not None:
        cfg = msgspec.structs.replace(cfg, **{s: _with_base(getattr(cfg, s), base_dir) for s in _SECTIONS})
    return _validate(cfg)


def _validate(cfg: Config) -> Config:
    """What the struct types cannot say, checked by the consumers' own parsers; returns ``cfg``
    with the tracker options typed."""
    from flightsvc.drivers.registry import driver_names
    from flightsvc.trackers import TrackerOptionError, tracker_options
    from mav_bridge.link import parse_link_url

    for sec in _SECTIONS:
        _finite(sec, getattr(cfg, sec))
    try:
        parse_link_url(cfg.mavlink.url)
    except ValueError as exc:
        raise ConfigError("mavlink.url", str(exc)) from None
    known = driver_names()
    if cfg.source.driver not in known:
        raise ConfigError("source.driver", f"unknown driver {cfg.source.driver!r} "
                                           f"(installed: {', '.join(known)})")
    t = cfg.tracker
    try:
        options = tracker_options(t.name, t.options)
    except TrackerOptionError as exc:
        raise ConfigError("tracker.name" if exc.key is None else f"tracker.options.{exc.key}",
                          str(exc)) from None
    if options != dict(t.options) or any(type(v) is not type(t.options[k]) for k, v in options.items()):
        cfg = msgspec.structs.replace(cfg, tracker=TrackerConfig(name=t.name, options=options))
    mqtt_config(cfg)
    metrics_endpoint(cfg)
    return cfg


def parse_config(text: str, *, source: str = "<string>", base_dir: Path | None = None) -> Config:
    """Parse TOML text (``source`` names it in errors; relative paths join ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"{source}: invalid TOML: {exc}") from None
    return _decode(data, base_dir)


def load_config(path: str | Path | None = None) -> Config:
    """The configuration in ``path`` (``None``: defaults, no file needed)."""
    if path is None:
        return _validate(Config())
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("config", f"cannot read {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError("config", f"{p} is not UTF-8 text") from None
    return parse_config(text, source=str(p), base_dir=p.parent)


# ------------------------------------------------------------------------------ overrides


_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def _from_string(key: str, field_type: msgspec.inspect.Type, text: str) -> object:
    """A CLI string as the builtin value of the field's type (ranges are checked on decoding)."""
    s = text.strip()
    tp = _inner(field_type)
    if tp is not field_type and s.lower() in ("", "none", "null"):
        return None
    try:
        if isinstance(tp, msgspec.inspect.BoolType) and s.lower() in _TRUE + _FALSE:
            return s.lower() in _TRUE
        if isinstance(tp, msgspec.inspect.BoolType):
            raise ConfigError(key, f"expected {_expected(tp)}, got {text!r}")
        if isinstance(tp, msgspec.inspect.IntType):
            return int(s)
        if isinstance(tp, msgspec.inspect.FloatType):
            return float(s)
        if isinstance(tp, msgspec.inspect.VarTupleType):
            return [int(p) for p in s.split(",") if p.strip()]
    except ValueError:
        raise ConfigError(key, f"expected {_expected(tp)}, got {text!r}") from None
    return text


def _option_value(value: object) -> object:
    if not isinstance(value, str):
        return value
    try:
        return tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return value


def _data(config: Config) -> dict[str, dict[str, Any]]:
    data: dict[str, dict[str, Any]] = msgspec.to_builtins(config, enc_hook=_enc_hook)
    return data


def apply_overrides(config: Config, overrides: Mapping[str, object]) -> Config:
    """A new ``Config`` with dotted keys replaced: ``{"mavlink.url": "udpin://...",
    "gimbal.rate_hz": "30", "source.options.input": "/dev/video2", "tracker.name": "frames",
    "tracker.options.interp": "0.02"}``. Strings are converted to the field's type
    (``""``/``"none"`` unsets an optional field, ``"auto"`` the flavour); other values must already
    have the right type. A new ``tracker.name`` (a name or ``NAME:key=value,...``) replaces the
    tracker options too."""
    from flightsvc.trackers import TrackerOptionError, tracker_options

    data = _data(config)
    for dotted, given in sorted(overrides.items(), key=lambda kv: kv[0] != "tracker.name"):
        parts = dotted.split(".")
        sec = parts[0]
        if sec not in _SECTIONS:
            raise ConfigError(dotted, f"unknown section {sec!r} (known: {', '.join(_SECTIONS)})")
        if dotted in REMOVED_KEYS:
            raise ConfigError(dotted, f"was removed: {REMOVED_KEYS[dotted]}")
        if sec == "source" and len(parts) >= 3 and parts[1] == "options":
            data["source"]["options"][".".join(parts[2:])] = _option_value(given)
            continue
        if sec == "tracker" and len(parts) >= 3 and parts[1] == "options":
            key, name = ".".join(parts[2:]), data["tracker"]["name"]
            try:
                typed = tracker_options(name, {key: given}, strings=isinstance(given, str))
            except TrackerOptionError as exc:
                raise ConfigError(dotted, str(exc)) from None
            data["tracker"]["options"][key] = typed[key]
            continue
        fields = {f.name: f.type for f in _SECTIONS[sec].fields}
        if len(parts) != 2 or parts[1] not in fields:
            raise ConfigError(dotted, f"unknown key (known in [{sec}]: {', '.join(fields)})")
        value = given
        if isinstance(given, str):
            value = _from_string(dotted, fields[parts[1]], given)
        data[sec][parts[1]] = msgspec.to_builtins(value, enc_hook=_enc_hook)
        if dotted == "tracker.name":  # a new tracker: its spec's options, not the old tracker's
            data["tracker"]["options"] = {}
            data["tracker"] = _prepare({"tracker": data["tracker"]})["tracker"]
    return _decode(data)


# ------------------------------------------------------------------------------ dumping


def dump_toml(config: Config, *, show_secrets: bool = False) -> str:
    """The effective configuration as TOML: unset optional fields appear as comments, the MQTT
    password as ``# password = <hidden>`` unless ``show_secrets``, and after ``[tracker]`` every
    option the tracker runs with (:func:`flightsvc.trackers.effective_tracker_options`)."""
    from flightsvc.trackers import effective_tracker_options

    chunks: list[str] = []
    for sec, values in _data(config).items():
        lines = [f"[{sec}]"]
        hide = sec == "mqtt" and values.get("password") is not None and not show_secrets
        plain = {k: v for k, v in values.items()
                 if v is not None and not isinstance(v, dict) and not (hide and k == "password")}
        lines += tomli_w.dumps(plain).splitlines()
        if hide:
            lines.append("# password = <hidden>")
        lines += [f'# {k} = {"auto" if k == "flavour" else "(unset)"}'
                  for k, v in values.items() if v is None]
        if sec == "tracker":
            name = config.tracker.name
            effective = effective_tracker_options(name, config.tracker.options)
            lines.append(f"# effective options of tracker {name!r} (preset and [tracker.options]):"
                         if effective else f"# tracker {name!r} takes no options")
            lines += [f"#   {line}" for line in tomli_w.dumps(effective).splitlines()]
        tables = {k: v for k, v in values.items() if isinstance(v, dict) and v}
        if tables:
            lines += ["", *tomli_w.dumps({sec: tables}).rstrip("\n").splitlines()]
        chunks.append("\n".join(lines))
    return "\n\n".join(chunks) + "\n"


# ------------------------------------------------------------------------------ the consumers


def component_config(config: Config) -> ComponentConfig:
    """The runnable component's settings from ``config`` (reads the signing key file, if any)."""
    from flightsvc.signing import load_signing_key

    m, g = config.mavlink, config.gimbal
    return dataclasses.replace(
        _COMPONENT,
        mavlink_url=m.url, flavour=m.flavour, component_id=m.compid, system_id=m.sysid,
        tracker=config.tracker.spec, gimbal_rate_hz=g.rate_hz,
        gains=dataclasses.replace(_COMPONENT.gains, kp=g.kp, ki=g.ki, kd=g.kd,
                                  max_integral_rate_rad_s=g.max_integral_rate_rad_s),
        signing_key=load_signing_key(m.signing_key_file),
        allowed_system_ids=frozenset(m.allow_sysids) if m.allow_sysids else None,
        release_after_lost_s=g.release_after_lost_s, max_rate_rad_s=math.radians(g.max_rate_deg_s),
        health_interval_s=config.health.interval_s,
    )


def mqtt_config(config: Config) -> MqttClientConfig | None:
    """The MQTT client's settings (``None``: MQTT off); TLS follows the URL scheme."""
    from flightsvc.mqtt import parse_mqtt_url

    q = config.mqtt
    for key, kwargs in (("mqtt.vehicle", {"vehicle": q.vehicle}),
                        ("mqtt.password", {"username": q.username, "password": q.password})):
        try:
            MqttClientConfig(**kwargs)
        except ValueError as exc:
            raise ConfigError(key, str(exc)) from None
    if q.url is None:
        return None
    try:
        client = parse_mqtt_url(q.url, MqttClientConfig(vehicle=q.vehicle, username=q.username,
                                                        password=q.password))
    except ValueError as exc:
        raise ConfigError("mqtt.url", str(exc)) from None
    if q.ca_file is not None:
        if not client.tls:
            raise ConfigError("mqtt.ca_file", f"a CA file needs TLS: an mqtts:// url, got {q.url!r}")
        client = dataclasses.replace(client, ca_file=q.ca_file)
    return client


def metrics_endpoint(config: Config) -> MetricsEndpoint | None:
    """The Prometheus endpoint to serve (``None``: none)."""
    from flightsvc.stats import parse_metrics_endpoint

    if config.metrics.listen is None:
        return None
    try:
        return parse_metrics_endpoint(config.metrics.listen)
    except ValueError as exc:
        raise ConfigError("metrics.listen", str(exc)) from None


def log_settings(config: Config, *, verbose: bool = False, json: bool = False) -> tuple[int, bool]:
    """``(level, as_json)`` for the logging setup: ``[log]`` with the CLI flags over it
    (``--verbose``: DEBUG; ``--log-json``: JSON lines)."""
    return (logging.DEBUG if verbose else config.log.levelno), (json or config.log.json)
