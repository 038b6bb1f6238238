"""Tracker registry: names used on the command line → constructors behind the Tracker contract.

The fusion entries (``fusion`` = ``combined`` with response-level fusion, ``fusion-star`` =
``combined*`` (eq. 18, feature fusion), ``frames``, ``events``) track with the shipped trained
weights (``perception/tracking/weights/fusion_v2.npz``,
read here — the ``flightsvc`` side does the file I/O, :mod:`perception.tracking.weights` only
parses bytes). If that file is missing they fall back to the random init with a warning; a
present but corrupt file is an error. ``fusion``, ``fusion-star`` and ``frames`` also refine the
reported box (size, aspect and centre) with the shipped box net (``weights/boxnet_v1.npz``,
:mod:`perception.tracking.box_net`; without it they report the DCF's box, with a warning;
``box_refine=false`` turns it off). The ``*-random`` entries are the same feature net with its
seeded random init and no box net, kept for the trained-vs-random comparison.

Options (``--tracker NAME:key=value,...`` or the config's ``[tracker.options]`` table) are
:class:`~perception.tracking.fusion.FusionConfig` fields but ``mode`` (the name's), laid over the
preset (:data:`PRESETS`) and decoded by one function, :func:`tracker_config` (msgspec checks the
types, the dataclass the ranges and choices declared on its fields). Every error names the option,
the value and what is allowed (``fusion: box_authority=-1 is out of range [0, 1]``).
:func:`effective_tracker_options` gives all settings a spec runs with (``flightsvc config show``).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import re
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING, Any, Literal, get_args, get_origin, get_type_hints

import msgspec

from perception.tracking import Tracker

if TYPE_CHECKING:
    from perception.tracking.box_net import BoxNet
    from perception.tracking.fusion import FusionConfig, TrackerMode
    from perception.tracking.fusion_net import FusionNet

__all__ = [
    "PRESETS",
    "SHIPPED_BOX_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "TRACKERS",
    "TrackerOptionError",
    "TrackerPreset",
    "effective_tracker_options",
    "format_tracker_spec",
    "make_tracker",
    "parse_tracker_spec",
    "preset_config",
    "shipped_box_net",
    "shipped_net",
    "tracker_config",
    "tracker_options",
]

log = logging.getLogger("flightsvc.trackers")

SHIPPED_WEIGHTS = "fusion_v2.npz"
"""File name of the trained weights inside the ``perception.tracking`` package's ``weights/`` dir."""
SHIPPED_BOX_WEIGHTS = "boxnet_v1.npz"
"""File name of the trained box net in the same directory."""


@functools.cache
def _shipped_bytes(name: str, fallback: str) -> bytes | None:
    ref = resources.files("perception.tracking").joinpath("weights", name)
    if not ref.is_file():
        log.warning("trained weights %s not found: %s", name, fallback)
        return None
    return ref.read_bytes()


def shipped_net() -> FusionNet | None:
    """A fresh copy of the shipped trained net (eval mode), or ``None`` when no file is shipped."""
    from perception.tracking.weights import loads_weights

    data = _shipped_bytes(SHIPPED_WEIGHTS, "using the random init")
    return None if data is None else loads_weights(data).net


def shipped_box_net() -> BoxNet | None:
    """A fresh copy of the shipped box net (eval mode), or ``None`` when no file is shipped."""
    from perception.tracking.box_net import BoxNet
    from perception.tracking.weights import loads_weights

    data = _shipped_bytes(SHIPPED_BOX_WEIGHTS, "reporting the DCF's box")
    return None if data is None else loads_weights(data, BoxNet).net



class TrackerOptionError(ValueError):
    """A bad tracker spec: an unknown name or option, a value of the wrong type or out of range.
    ``key`` names the option (``None``: the name or the spec's syntax)."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True, slots=True)
class TrackerPreset:
    """One registry entry: an OpenCV tracker (``opencv``), or the fusion tracker in ``mode`` with
    ``settings`` laid over the :class:`~perception.tracking.fusion.FusionConfig` defaults, with the
    shipped trained nets (``trained``) or the seeded random init and no box net."""

    opencv: Literal["csrt", "kcf"] | None = None
    mode: TrackerMode = "combined"
    trained: bool = False
    settings: Mapping[str, object] = field(default_factory=lambda: types.MappingProxyType({}))


def _fusion_preset(mode: TrackerMode, *, trained: bool, **settings: object) -> TrackerPreset:
    return TrackerPreset(mode=mode, trained=trained, settings=types.MappingProxyType(settings))


PRESETS: Mapping[str, TrackerPreset] = types.MappingProxyType({
    "csrt": TrackerPreset(opencv="csrt"),
    "kcf": TrackerPreset(opencv="kcf"),
    "fusion": _fusion_preset("combined", trained=True, fusion="responses"),
    "fusion-star": _fusion_preset("combined*", trained=True),
    "frames": _fusion_preset("frames", trained=True),
    "events": _fusion_preset("events", trained=True),
    "fusion-random": _fusion_preset("combined", trained=False, fusion="responses"),
    "fusion-star-random": _fusion_preset("combined*", trained=False),
    "frames-random": _fusion_preset("frames", trained=False),
    "events-random": _fusion_preset("events", trained=False),
})
"""The tracker names of ``--tracker`` / ``[tracker] name``."""

_FIXED = frozenset({"mode"})
"""FusionConfig fields the tracker's name sets (not options)."""


def _preset(name: str) -> TrackerPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise TrackerOptionError(f"unknown tracker {name!r}; known: {', '.join(sorted(PRESETS))}") from None


@functools.cache
def _option_types() -> Mapping[str, Any]:
    """Option name → its type (``FusionConfig``'s fields but ``mode``)."""
    from perception.tracking.fusion import FusionConfig

    hints = get_type_hints(FusionConfig)
    return types.MappingProxyType({k: v for k, v in hints.items() if k not in _FIXED})


def _expected(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(map(repr, get_args(tp)))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _option_error(name: str, exc: msgspec.ValidationError, data: Mapping[str, object]) -> TrackerOptionError:
    from perception.tracking.fusion import OptionError

    if isinstance(exc.__cause__, OptionError):  # a range or rule of FusionConfig.__post_init__
        return TrackerOptionError(f"{name}: {exc.__cause__}", exc.__cause__.key)
    at = re.fullmatch(r".* - at `\$\.(\w+)`", str(exc))
    if at and at[1] in _option_types():
        key = at[1]
        expected = _expected(_option_types()[key])
        return TrackerOptionError(f"{name}: {key}={data[key]!r} is not {expected}", key)
    return TrackerOptionError(f"{name}: {exc}")


def tracker_config(name: str, options: Mapping[str, object] | None = None, *,
                   strings: bool = False) -> FusionConfig:
    """The :class:`~perception.tracking.fusion.FusionConfig` of fusion tracker ``name``: its preset
    with ``options`` laid over it, decoded and validated in one step (types by msgspec, ranges and
    choices by the dataclass). The one decoder of both the ``--tracker NAME:key=value`` strings
    (``strings=True``: ``"0.02"``, ``"96"``, ``"false"`` are converted to the field's type) and the
    TOML ``[tracker.options]`` table (typed values, strict: no bool for a number, no float for an
    integer). Raises :class:`TrackerOptionError` naming the option, the value and what is allowed."""
    from perception.tracking.fusion import FusionConfig

    preset = _preset(name)
    if preset.opencv is not None:
        raise TrackerOptionError(f"tracker {name!r} is an OpenCV tracker and has no fusion settings")
    options = options or {}
    known = _option_types()
    for key in options:
        if key not in known:
            raise TrackerOptionError(f"{name}: unknown option {key!r}; options: {', '.join(sorted(known))}",
                                     key)
    data = {**preset.settings, **options, "mode": preset.mode}
    try:
        return msgspec.convert(data, type=FusionConfig, strict=not strings)
    except msgspec.ValidationError as exc:
        raise _option_error(name, exc, data) from None


def tracker_options(name: str, options: Mapping[str, object], *, strings: bool = False) -> dict[str, object]:
    """``options`` of tracker ``name`` validated (:func:`tracker_config`) and converted to their
    types: the same keys, typed values. OpenCV trackers take none."""
    if not options:
        _preset(name)
        return {}
    if _preset(name).opencv is not None:
        given = ",".join(f"{k}={v}" for k, v in options.items())
        raise TrackerOptionError(f"tracker {name!r} takes no options (got {given!r})", next(iter(options)))
    config = tracker_config(name, options, strings=strings)
    return {key: getattr(config, key) for key in options}


def parse_tracker_spec(spec: str) -> tuple[str, dict[str, object]]:
    """``NAME`` or ``NAME:key=value,key=value`` (fusion trackers only: ``FusionConfig`` fields but
    ``mode``, e.g. ``fusion-random:fusion=responses,interp=0.02``) → ``(name, typed options)``.

    Raises :class:`TrackerOptionError` (a ValueError) naming the unknown tracker or option, or the
    option with its bad value and the allowed range, so a typo never runs a default."""
    name, _, rest = spec.partition(":")
    preset = _preset(name)
    if not rest:
        return name, {}
    if preset.opencv is not None:
        raise TrackerOptionError(f"tracker {name!r} takes no options (got {rest!r})")
    raw: dict[str, object] = {}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise TrackerOptionError(f"bad tracker option {item!r} in {spec!r}: expected key=value")
        raw[key.strip()] = value.strip()
    return name, tracker_options(name, raw, strings=True)


def _spec_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value) if isinstance(value, float) else str(value)
    if any(c in text for c in ",=:") or text != text.strip():
        raise TrackerOptionError(f"tracker option value {value!r} cannot be written in a spec")
    return text


def format_tracker_spec(name: str, options: Mapping[str, object] | None = None) -> str:
    """The spec string of ``name`` with ``options`` (inverse of :func:`parse_tracker_spec`)."""
    if not options:
        return name
    return name + ":" + ",".join(f"{k}={_spec_value(v)}" for k, v in options.items())


def effective_tracker_options(spec: str, options: Mapping[str, object] | None = None) -> dict[str, object]:
    """Every option the tracker of ``spec`` (plus ``options``, typed) runs with, as a plain dict:
    the preset, the spec's options and ``options`` over the ``FusionConfig`` defaults (``mode`` is
    the name's, not an option, and is left out). ``{}`` for the OpenCV trackers (they take none)."""
    name, given = parse_tracker_spec(spec)
    given.update(tracker_options(name, options or {}))
    if PRESETS[name].opencv is not None:
        return {}
    config = tracker_config(name, given)
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name not in _FIXED}


def preset_config(name: str) -> FusionConfig:
    """The ``FusionConfig`` a fusion tracker ``name`` runs with when given no options."""
    return tracker_config(name)


def make_tracker(spec: str, options: Mapping[str, object] | None = None) -> Tracker:
    """A fresh tracker from a name or ``NAME:key=value,...`` spec (:func:`parse_tracker_spec`),
    with ``options`` (typed values, e.g. a TOML table) laid over the spec's; bad specs raise
    :class:`TrackerOptionError` (a ValueError)."""
    name, given = parse_tracker_spec(spec)
    given.update(tracker_options(name, options or {}))
    preset = PRESETS[name]
    if preset.opencv is not None:
        from perception.tracking.opencv import OpenCVTracker

        return OpenCVTracker(preset.opencv)
    from perception.tracking.fusion import FusionTracker

    config = tracker_config(name, given)
    if not preset.trained:
        return FusionTracker(config)
    box_net = shipped_box_net() if config.box_refine else None  # the tracker drops it in events mode
    return FusionTracker(config, net=shipped_net(), box_net=box_net)


TRACKERS: Mapping[str, Callable[..., Tracker]] = types.MappingProxyType({
    name: functools.partial(lambda n, **options: make_tracker(n, options), name) for name in PRESETS})
"""Name → constructor taking the options as keywords (``TRACKERS["fusion"](interp=0.02)``)."""
