"""Tracker registry: names used on the command line → constructors behind the Tracker contract.

The fusion entries (``fusion`` = ``combined`` with response-level fusion, ``fusion-star`` =
``combined*`` (eq. 18, feature fusion), ``frames``, ``events``) track with the shipped trained
weights (``perception/tracking/weights/fusion_v2.npz``,
read here — the ``flightsvc`` side does the file I/O, :mod:`perception.tracking.weights` only
parses bytes). If that file is missing they fall back to the random init with a warning; a
present but corrupt file is an error. ``fusion``, ``fusion-star`` and ``frames`` also refine the
reported box (size, aspect and centre) with the shipped box net (``weights/boxnet_v1.npz``,
:mod:`perception.tracking.box_net`; without it they report the DCF's box, with a warning;
``box.refine=false`` turns it off). The ``*-random`` entries are the same feature net with its
seeded random init and no box net, kept for the trained-vs-random comparison. With
``longterm.enabled=true`` a fusion entry runs inside the long-term layer
(:class:`~perception.tracking.longterm.LongTermTracker`: LOST with no box while the target is
gone, REDETECTED when found again); off by default until it stops costing accuracy where nothing
is lost (:data:`~flightsvc.trackers.options.LONGTERM_BY_DEFAULT`). ``csrt``, ``kcf`` and ``kcf-paper`` are
OpenCV's trackers alone (named baselines; ``kcf-paper`` without OpenCV's failure test, as
published: :mod:`perception.tracking.opencv`).

Options (``--tracker NAME:group.key=value,...`` or the config's ``[tracker.options.GROUP]``
tables) are nested by group, ``dcf``, ``net``, ``fusion``, ``box`` (the
:class:`~perception.tracking.fusion.FusionConfig` fields but ``mode``, which the name sets) and
``longterm``, laid over the preset (:data:`PRESETS`) and decoded by one function for both
(:mod:`flightsvc.trackers.options`, which also takes the flat keys of before, e.g. ``interp``).
Every error names the option, the value and what is allowed (``fusion: box.authority=-1 is out
of range [0, 1]``). :func:`effective_tracker_options` gives all settings a spec runs with, nested
(``flightsvc config show``).
"""

from __future__ import annotations

import functools
import logging
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING, Literal

from flightsvc.trackers.options import (
    DEFAULT_VERIFIER,
    GROUPS,
    TrackerOptionError,
    VerifierKind,
    decode_options,
    flat_spec_items,
    fusion_settings,
    longterm_config,
    longterm_values,
    longterm_verifier,
    merge_options,
    nest,
    options_table,
)
from perception.tracking import Tracker

if TYPE_CHECKING:
    from perception.tracking.box_net import BoxNet
    from perception.tracking.fusion import FusionConfig, TrackerMode
    from perception.tracking.fusion_net import FusionNet
    from perception.tracking.longterm import LongTermConfig

__all__ = [
    "GROUPS",
    "PRESETS",
    "SHIPPED_BOX_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "TRACKERS",
    "TrackerOptionError",
    "TrackerPreset",
    "TrackerSettings",
    "effective_tracker_options",
    "format_tracker_spec",
    "make_tracker",
    "merge_options",
    "parse_tracker_spec",
    "preset_config",
    "shipped_box_net",
    "shipped_net",
    "tracker_config",
    "tracker_options",
    "tracker_settings",
    "with_enhance",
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


@dataclass(frozen=True, slots=True)
class TrackerPreset:
    """One registry entry: an OpenCV tracker (``opencv``), or the fusion tracker in ``mode`` with
    ``settings`` (``FusionConfig`` fields) laid over the
    :class:`~perception.tracking.fusion.FusionConfig` defaults, with the shipped trained nets
    (``trained``) or the seeded random init and no box net."""

    opencv: Literal["csrt", "kcf", "kcf-paper"] | None = None
    mode: TrackerMode = "combined"
    trained: bool = False
    settings: Mapping[str, object] = field(default_factory=lambda: types.MappingProxyType({}))


def _fusion_preset(mode: TrackerMode, *, trained: bool, **settings: object) -> TrackerPreset:
    return TrackerPreset(mode=mode, trained=trained, settings=types.MappingProxyType(settings))


_BOX = types.MappingProxyType({"box_refine": False})
"""The trained presets report the DCF's box: the box net (trained on the simulator) lowers success
on real video (session 12: real check split -0.046 +- 0.013, lower on 6 of 6; real train split
-0.085 +- 0.029), while it raises it on simulated targets it never saw (hdr-shift +0.069 +-
0.020); issue 15 keeps it only if it raises both. ``box.refine=true`` brings it back."""

_COLOUR = types.MappingProxyType({"colour_weight": 2.0})
"""Chroma channels beside the frame features where the frames have colour (session 13, chosen on
the real train split and hdr-val: real train SRE-5 success +0.070 +- 0.036, hdr-val +0.016 +-
0.011; weights 1, 3, 4 gave +0.039, +0.048, +0.034 on real train). Not in ``fusion-star`` (or
``events``): not measured there (feature fusion would pass the chroma channels through, see
:func:`~perception.tracking.fusion_box.fused_spectrum`)."""

PRESETS: Mapping[str, TrackerPreset] = types.MappingProxyType({
    "csrt": TrackerPreset(opencv="csrt"),
    "kcf": TrackerPreset(opencv="kcf"),
    "kcf-paper": TrackerPreset(opencv="kcf-paper"),
    "fusion": _fusion_preset("combined", trained=True, fusion="responses", **_BOX, **_COLOUR),
    "fusion-star": _fusion_preset("combined*", trained=True, **_BOX),
    "frames": _fusion_preset("frames", trained=True, **_BOX, **_COLOUR),
    "events": _fusion_preset("events", trained=True, **_BOX),
    "fusion-random": _fusion_preset("combined", trained=False, fusion="responses", **_COLOUR),
    "fusion-star-random": _fusion_preset("combined*", trained=False),
    "frames-random": _fusion_preset("frames", trained=False, **_COLOUR),
    "events-random": _fusion_preset("events", trained=False),
})
"""The tracker names of ``--tracker`` / ``[tracker] name``."""


@dataclass(frozen=True, slots=True)
class TrackerSettings:
    """What a fusion tracker runs with: its ``FusionConfig``, the long-term layer's settings
    (``None``: the layer off) and the layer's verifier."""

    fusion: FusionConfig
    longterm: LongTermConfig | None
    verifier: VerifierKind = DEFAULT_VERIFIER


def _preset(name: str) -> TrackerPreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise TrackerOptionError(f"unknown tracker {name!r}; known: {', '.join(sorted(PRESETS))}") from None


def _no_options(name: str, options: Mapping[str, object]) -> None:
    if options:
        given = ",".join(f"{k}={v}" for k, v in flat_spec_items(options))
        raise TrackerOptionError(f"tracker {name!r} takes no options (got {given!r})", next(iter(options)))


def tracker_settings(name: str, options: Mapping[str, object] | None = None, *,
                     strings: bool = False) -> TrackerSettings:
    """The settings of fusion tracker ``name``: its preset with ``options`` (nested, dotted or
    flat keys: :mod:`flightsvc.trackers.options`) laid over it, decoded and validated in one step.
    The one decoder of both the ``--tracker NAME:key=value`` strings (``strings=True``: ``"0.02"``,
    ``"96"``, ``"false"`` are converted to the option's type) and the TOML ``[tracker.options]``
    tables (typed values, strict: no bool for a number, no float for an integer). Raises
    :class:`TrackerOptionError` naming the option, the value and what is allowed."""
    from perception.tracking.fusion import FusionConfig

    preset = _preset(name)
    if preset.opencv is not None:
        raise TrackerOptionError(f"tracker {name!r} is an OpenCV tracker and has no fusion settings")
    values = decode_options(name, options or {}, strings=strings)
    config = FusionConfig(**{**preset.settings, **fusion_settings(values), "mode": preset.mode})  # type: ignore[arg-type]
    return TrackerSettings(config, longterm_config(name, values), longterm_verifier(values))


def tracker_config(name: str, options: Mapping[str, object] | None = None, *,
                   strings: bool = False) -> FusionConfig:
    """The :class:`~perception.tracking.fusion.FusionConfig` of :func:`tracker_settings`."""
    return tracker_settings(name, options, strings=strings).fusion


def tracker_options(name: str, options: Mapping[str, object], *,
                    strings: bool = False) -> dict[str, dict[str, object]]:
    """``options`` of tracker ``name`` validated (:func:`tracker_settings`) and in their one form:
    nested by group, typed (``{"interp": "0.02"}`` → ``{"dcf": {"interp": 0.02}}``). OpenCV
    trackers take none."""
    if not options:
        _preset(name)
        return {}
    if _preset(name).opencv is not None:
        _no_options(name, options)
    tracker_settings(name, options, strings=strings)  # the rules across options
    return nest({key: value for key, (_, value) in decode_options(name, options, strings=strings).items()})


def parse_tracker_spec(spec: str) -> tuple[str, dict[str, dict[str, object]]]:
    """``NAME`` or ``NAME:key=value,key=value`` (fusion trackers only; keys ``group.name`` or the
    flat keys of before, e.g. ``fusion:dcf.interp=0.02,box.refine=false,longterm.enabled=false``)
    → ``(name, nested typed options)``.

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
        key = key.strip()
        if not eq or not key:
            raise TrackerOptionError(f"bad tracker option {item!r} in {spec!r}: expected key=value")
        if key in raw:
            raise TrackerOptionError(f"{name}: option {key!r} given twice in {spec!r}", key)
        raw[key] = value.strip()
    return name, tracker_options(name, raw, strings=True)


def _spec_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value) if isinstance(value, float) else str(value)
    if any(c in text for c in ",=:") or text != text.strip():
        raise TrackerOptionError(f"tracker option value {value!r} cannot be written in a spec")
    return text


def format_tracker_spec(name: str, options: Mapping[str, object] | None = None) -> str:
    """The spec string of ``name`` with ``options`` (nested options as dotted keys: the inverse
    of :func:`parse_tracker_spec`)."""
    if not options:
        return name
    return name + ":" + ",".join(f"{k}={_spec_value(v)}" for k, v in flat_spec_items(options))


def _given(spec: str, options: Mapping[str, object] | None) -> tuple[str, dict[str, object]]:
    """The name of ``spec`` and its options with ``options`` laid over them (nested, typed)."""
    name, given = parse_tracker_spec(spec)
    return name, merge_options(given, tracker_options(name, options or {}))


def effective_tracker_options(spec: str, options: Mapping[str, object] | None = None,
                              ) -> dict[str, dict[str, object]]:
    """Every option the tracker of ``spec`` (plus ``options``) runs with, nested by group
    (:data:`GROUPS`): the preset, the spec's options and ``options`` over the ``FusionConfig`` and
    ``LongTermConfig`` defaults. ``{}`` for the OpenCV trackers (they take none). Valid options
    again (:func:`tracker_settings` of them is the same)."""
    name, given = _given(spec, options)
    if PRESETS[name].opencv is not None:
        return {}
    settings = tracker_settings(name, given)
    table = options_table()
    out = {group: {name_: getattr(settings.fusion, opt.field) for name_, opt in table[group].items()
                   if opt.field is not None}
           for group in GROUPS if group != "longterm"}
    out["longterm"] = longterm_values(settings.longterm, settings.verifier)
    return out


def with_enhance(spec: str, method: str | None) -> str:
    """``spec`` with ``enhance.method=method`` unless it sets one itself (``None``: ``spec`` as
    is). OpenCV trackers take no enhancement and are returned unchanged (the baselines stay the
    baselines)."""
    name, given = parse_tracker_spec(spec)
    if method is None or PRESETS[name].opencv is not None:
        return spec
    enhance = given.get("enhance", {})
    if isinstance(enhance, dict) and "method" in enhance:
        return spec
    return format_tracker_spec(name, merge_options(given, {"enhance": {"method": method}}))


def preset_config(name: str) -> FusionConfig:
    """The ``FusionConfig`` a fusion tracker ``name`` runs with when given no options."""
    return tracker_config(name)


def make_tracker(spec: str, options: Mapping[str, object] | None = None) -> Tracker:
    """A fresh tracker from a name or ``NAME:key=value,...`` spec (:func:`parse_tracker_spec`),
    with ``options`` (typed values, e.g. a TOML table) laid over the spec's; bad specs raise
    :class:`TrackerOptionError` (a ValueError). A fusion tracker comes inside the long-term layer
    when ``longterm.enabled`` is true."""
    name, given = _given(spec, options)
    preset = PRESETS[name]
    if preset.opencv is not None:
        from perception.tracking.opencv import OpenCVTracker

        return OpenCVTracker(preset.opencv)
    from perception.tracking.fusion import FusionTracker

    settings = tracker_settings(name, given)
    config = settings.fusion
    if not preset.trained:
        local = FusionTracker(config)
    else:
        box_net = shipped_box_net() if config.box_refine else None  # the tracker drops it in events mode
        local = FusionTracker(config, net=shipped_net(), box_net=box_net)
    tracker = local if settings.longterm is None else _long_term(
        local, name, given, settings.longterm, settings.verifier)
    return tracker if config.enhance_method == "off" else _enhanced(tracker, config)


def _enhanced(tracker: Tracker, config: FusionConfig) -> Tracker:
    """``tracker`` behind the search-region enhancement of ``config`` (the long-term layer, when on,
    sees the repaired frames too). ``unet`` without the shipped weights is an error: a tracker
    that silently ran without the repair it was asked for would mislead every measurement."""
    from perception.enhance import EnhanceConfig, EnhancedTracker, RegionEnhancer

    net = None
    if config.enhance_method == "unet":
        net = shipped_enhancer()
        if net is None:
            raise TrackerOptionError(f"enhance.method=unet needs {SHIPPED_ENHANCER_WEIGHTS} "
                                     "(make it with `flightsvc train enhancer`)", "enhance.method")
    enhance = EnhanceConfig(method=config.enhance_method, keypoints=config.enhance_keypoints,
                            low_visibility=config.enhance_low_visibility, window=config.enhance_window)
    return EnhancedTracker(tracker, RegionEnhancer(enhance, net))


def _long_term(local: Tracker, name: str, given: dict[str, object], config: LongTermConfig,
               verifier: VerifierKind) -> Tracker:
    """``local`` inside the long-term layer with the chosen verifier. Without the shipped verifier
    weights (a warning) the layer falls back to the NCC verifier with its own thresholds (the
    thresholds given in the options still win)."""
    from perception.tracking.longterm import LongTermTracker, NCCVerifier

    net = shipped_verifier() if verifier == "net" else None
    if net is not None:
        from perception.tracking.longterm.verifier_net import NetVerifier

        return LongTermTracker(local, config, NetVerifier(net))
    if verifier == "net":
        fallback = tracker_settings(name, merge_options(given, {"longterm": {"verifier": "ncc"}})).longterm
        config = fallback if fallback is not None else config
    return LongTermTracker(local, config, NCCVerifier())


TRACKERS: Mapping[str, Callable[..., Tracker]] = types.MappingProxyType({
    name: functools.partial(lambda n, **options: make_tracker(n, options), name) for name in PRESETS})
"""Name → constructor taking the options as keywords (``TRACKERS["fusion"](dcf={"interp": 0.02})``,
or a flat key: ``interp=0.02``)."""


# The long-term layer's learned verifier (``flightsvc train verifier``); self-contained on purpose.
if TYPE_CHECKING:
    from perception.enhance.unet import EnhanceNet
    from perception.tracking.longterm.verifier_net import VerifierNet

SHIPPED_VERIFIER_WEIGHTS = "verifier_v1.npz"
"""File name of the trained verifier net (:mod:`perception.tracking.longterm.verifier_net`) in the
same ``weights/`` directory."""
SHIPPED_ENHANCER_WEIGHTS = "enhancer_v1.npz"
"""File name of the trained enhancement U-Net (:mod:`perception.enhance.unet`, ``flightsvc train
enhancer``) in the same ``weights/`` directory."""


def shipped_enhancer() -> EnhanceNet | None:
    """A fresh copy of the shipped enhancement U-Net (eval mode), or ``None`` when none is shipped."""
    from perception.enhance.unet import loads_enhancer

    data = _shipped_bytes(SHIPPED_ENHANCER_WEIGHTS, "enhance.method=unet is unavailable")
    return None if data is None else loads_enhancer(data).net


def shipped_verifier() -> VerifierNet | None:
    """A fresh copy of the shipped verifier net (eval mode; wrap it in a ``NetVerifier``), or ``None``
    when no file is shipped (the layer keeps its NCC verifier)."""
    from perception.tracking.longterm.verifier_net import loads_verifier

    data = _shipped_bytes(SHIPPED_VERIFIER_WEIGHTS, "the long-term layer keeps the NCC verifier")
    return None if data is None else loads_verifier(data).net
