"""Decoding the configuration: TOML parsing, validation, error messages naming the dotted key,
dotted CLI overrides (:func:`apply_overrides`) and the effective configuration as TOML
(:func:`dump_toml`)."""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgspec
import tomli_w

from flightsvc.config.runtime import metrics_endpoint, mqtt_config, video_config
from flightsvc.config.schema import _INFO, _SECTIONS, REMOVED_KEYS, Config, TrackerConfig
from flightsvc.errors import ConfigError

__all__ = ["apply_overrides", "dump_toml", "load_config", "parse_config"]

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
    cfg = msgspec.structs.replace(cfg, tracker=TrackerConfig(name=t.name, options=options))
    mqtt_config(cfg)
    metrics_endpoint(cfg)
    video_config(cfg)
    return cfg


def parse_config(text: str, *, source: str | None = None, base_dir: Path | None = None) -> Config:
    """Parse TOML text (``source``, when given, names it in every error; relative paths join
    ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"invalid TOML: {exc}", source=source) from None
    try:
        return _decode(data, base_dir)
    except ConfigError as exc:
        raise (exc.from_source(source) if source else exc) from None


def load_config(path: str | Path | None = None) -> Config:
    """The configuration in ``path`` (``None``: defaults, no file needed)."""
    if path is None:
        return _validate(Config())
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("config", f"cannot read it: {exc.strerror or exc}", source=str(p)) from None
    except UnicodeDecodeError:
        raise ConfigError("config", "not UTF-8 text", source=str(p)) from None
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
    "tracker.options.dcf.interp": "0.02"}`` (a tracker option's key as in a spec: ``group.name``, or
    a flat key of before). Strings are converted to the field's type
    (``""``/``"none"`` unsets an optional field, ``"auto"`` the flavour); other values must already
    have the right type. A new ``tracker.name`` (a name or ``NAME:key=value,...``) replaces the
    tracker options too."""
    from flightsvc.trackers import TrackerOptionError, merge_options, tracker_options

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
            data["tracker"]["options"] = merge_options(data["tracker"]["options"], typed)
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
    option the tracker runs with, as commented ``[tracker.options.GROUP]`` tables
    (:func:`flightsvc.trackers.effective_tracker_options`)."""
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
            lines.append(f"# effective options of tracker {name!r} (preset and [tracker.options.*]):"
                         if effective else f"# tracker {name!r} takes no options")
            shown = tomli_w.dumps({"tracker": {"options": effective}}) if effective else ""
            lines += [f"#   {line}" if line else "#" for line in shown.rstrip("\n").splitlines()]
        tables = {k: v for k, v in values.items() if isinstance(v, dict) and v}
        if tables:
            lines += ["", *tomli_w.dumps({sec: tables}).rstrip("\n").splitlines()]
        chunks.append("\n".join(lines))
    return "\n\n".join(chunks) + "\n"
