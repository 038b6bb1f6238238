"""Tracker options: one nested, typed, validated structure, the same from the CLI and from TOML.

The groups (:data:`GROUPS`) and what they set:

* ``dcf``, ``net``, ``fusion``, ``box``: the :class:`~perception.tracking.fusion.FusionConfig`
  fields, grouped by :data:`~perception.tracking.fusion_config.OPTION_GROUPS` (declared there,
  beside the fields; a field's name in its group drops the group's prefix: ``box_refine`` →
  ``box.refine``). Types, ranges and choices are the fields' own.
* ``longterm``: the long-term layer (:class:`~perception.tracking.longterm.LongTermTracker`):
  ``enabled`` (off unless set true, :data:`LONGTERM_BY_DEFAULT`) and the
  :class:`~perception.tracking.longterm.LongTermConfig` settings worth changing
  (:data:`LONGTERM_OPTIONS`), with their ranges declared here.

Defaults are never restated: the fusion groups' come from ``FusionConfig`` (under the tracker's
preset), the ``longterm`` group's from ``LongTermConfig()`` (``enabled`` excepted:
:data:`LONGTERM_BY_DEFAULT`).

Spellings, all decoded by :func:`decode_options` into one ``group.name → value`` map:

* dotted keys ``dcf.interp`` (``--tracker fusion:dcf.interp=0.02,box.refine=false``);
* tables ``{"dcf": {"interp": 0.02}}`` (TOML ``[tracker.options.dcf]`` ``interp = 0.02``);
* the flat keys of before the nesting, still accepted: a ``FusionConfig`` field name (``interp``,
  ``box_refine``) and ``longterm = false`` (``longterm.enabled``). ``fusion`` given a value rather
  than a table is the field ``fusion.fusion``.

Two spellings of one option in the same mapping are an error, as are unknown keys, values of the
wrong type (CLI strings are converted to the option's type, TOML values must have it) and values
out of range; :class:`TrackerOptionError` names the key as given (dotted when nested), the value
and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import types
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal, get_args, get_origin, get_type_hints

import msgspec

from perception.tracking.fusion_config import (
    OPTION_GROUPS,
    FusionConfig,
    OptionError,
    Range,
    check_option,
    check_value,
    group_name,
)

if TYPE_CHECKING:
    from perception.tracking.longterm import LongTermConfig
    from perception.tracking.longterm.verifier import SimilarityThresholds

__all__ = [
    "DEFAULT_VERIFIER",
    "GROUPS",
    "LONGTERM_OPTIONS",
    "Option",
    "TrackerOptionError",
    "VerifierKind",
    "decode_options",
    "flat_spec_items",
    "fusion_settings",
    "longterm_config",
    "longterm_values",
    "longterm_verifier",
    "merge_options",
    "nest",
    "options_table",
]

GROUPS: tuple[str, ...] = (*OPTION_GROUPS, "longterm")
"""The option groups, in the order they are shown."""

_Count = Annotated[int, Range(1, 10_000)]
_Similarity = Annotated[float, Range(-1.0, 1.0)]
VerifierKind = Literal["net", "ncc"]
"""The long-term layer's verifiers: ``net`` the learned one (``NetVerifier`` with the shipped
weights), ``ncc`` the classical one (``NCCVerifier``)."""
LONGTERM_OPTIONS: Mapping[str, tuple[tuple[str, ...], Any]] = types.MappingProxyType({
    "enabled": ((), bool),
    "verifier": ((), VerifierKind),
    "cme": (("cme",), bool),
    "reposition": (("reposition",), bool),
    "reposition_px": (("reposition_px",), Annotated[float, Range(0.0, 1000.0)]),
    "veto_local": (("veto_local",), bool),
    "patience": (("switcher", "patience"), _Count),
    "coast_frames": (("coast_frames",), Annotated[int, Range(0, 10_000)]),
    "low_similarity": (("switcher", "min_similarity"), _Similarity),
    "agree": (("switcher", "agree"), bool),
    "unsure_score": (("switcher", "unsure_score"), Annotated[float, Range(0.0, 1.0)]),
    "unsure_psr": (("switcher", "unsure_psr"), Annotated[float, Range(0.0, 1000.0)]),
    "unsure_both": (("switcher", "unsure_both"), bool),
    "learn_similarity": (("gate", "min_similarity"), _Similarity),
    "accept_similarity": (("accept_similarity",), _Similarity),
    "redetect_interval": (("redetect_interval",), _Count),
    "resume_frames": (("resume_frames",), Annotated[int, Range(0, 10_000)]),
    "use_events": (("use_events",), bool),
})
"""``longterm`` option → (its attribute path in ``LongTermConfig``; ``()``: ``enabled`` and
``verifier``, the registry's own) and its type with its range. ``patience`` is
``switcher.patience`` (seed C's N = 5 low-confidence frames before re-detection);
``low_similarity`` (a local box below it makes a low frame), ``learn_similarity`` (the update
gate's) and ``accept_similarity`` (seed C's ``t^S``) are in the verifier's units (NCC: -1..1, the
net: 0..1) and default to the chosen verifier's own (``SimilarityThresholds``), as does ``agree``
(a low similarity counts only when the local tracker is unsure too: its score below
``unsure_score`` or its PSR below ``unsure_psr``; with ``unsure_both`` both);
``redetect_interval`` frames between re-detection passes while
searching, ``resume_frames`` sure local frames that end a search without re-detection (0:
off), ``coast_frames`` low frames reported COASTING before LOST; ``cme``, ``reposition``
(``reposition_px``: least box-edge motion, pixels) and ``veto_local`` switch camera-motion
estimation, moving the local tracker's search by it and vetoing its model update on low frames
(``LongTermConfig`` docstrings)."""


class TrackerOptionError(ValueError):
    """A bad tracker spec: an unknown name or option, a value of the wrong type or out of range.
    ``key`` names the option as given (``dcf.interp``, ``interp``; ``None``: the name or the
    spec's syntax)."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True, slots=True)
class Option:
    """One option: ``group.name``, its type (with its :class:`Range` or ``Literal``), and where it
    goes: the ``FusionConfig`` field, or the ``LongTermConfig`` attribute path (``()``: the
    layer's ``enabled`` switch)."""

    group: str
    name: str
    hint: Any
    field: str | None = None
    path: tuple[str, ...] = ()

    @property
    def key(self) -> str:
        return f"{self.group}.{self.name}"


@functools.cache
def options_table() -> Mapping[str, Mapping[str, Option]]:
    """Group → name → :class:`Option`, every option of every group."""
    hints = get_type_hints(FusionConfig, include_extras=True)
    table: dict[str, Mapping[str, Option]] = {
        group: types.MappingProxyType({
            group_name(group, f): Option(group, group_name(group, f), hints[f], field=f) for f in fields})
        for group, fields in OPTION_GROUPS.items()}
    table["longterm"] = types.MappingProxyType({
        name: Option("longterm", name, hint, path=path) for name, (path, hint) in LONGTERM_OPTIONS.items()})
    return types.MappingProxyType(table)


@functools.cache
def _legacy() -> Mapping[str, Option]:
    """Flat key of before the groups → its option."""
    table = options_table()
    flat = {opt.field: opt for group in OPTION_GROUPS for opt in table[group].values() if opt.field}
    return types.MappingProxyType({**flat, "longterm": table["longterm"]["enabled"]})


def _all_keys() -> str:
    return ", ".join(f"{g}.*" for g in GROUPS)


def _lookup(tracker: str, spelled: str, group: str, name: str) -> Option:
    table = options_table()
    if group not in table:
        raise TrackerOptionError(f"{tracker}: unknown option {spelled!r}; the options are grouped: "
                                 f"{_all_keys()} (e.g. dcf.interp, box.refine, longterm.enabled)", spelled)
    if name not in table[group]:
        raise TrackerOptionError(f"{tracker}: unknown option {spelled!r}; {group} options: "
                                 f"{', '.join(table[group])}", spelled)
    return table[group][name]


def _spellings(tracker: str, options: Mapping[str, object]) -> Iterator[tuple[str, Option, object]]:
    """``(key as given, option, value)`` for each item of ``options`` (module docstring)."""
    for key, value in options.items():
        if not isinstance(key, str) or not key:
            raise TrackerOptionError(f"{tracker}: bad option key {key!r}", str(key))
        if isinstance(value, Mapping):
            if "." in key:
                raise TrackerOptionError(f"{tracker}: option {key!r} is not a group", key)
            for name, inner in value.items():
                spelled = f"{key}.{name}"
                if isinstance(inner, Mapping):
                    raise TrackerOptionError(f"{tracker}: {spelled!r} is not a group "
                                             f"(options nest one level: {key}.NAME = VALUE)", spelled)
                yield spelled, _lookup(tracker, spelled, key, str(name)), inner
        elif "." in key:
            group, _, name = key.partition(".")
            yield key, _lookup(tracker, key, group, name), value
        elif key in _legacy():
            yield key, _legacy()[key], value
        elif key in GROUPS:
            raise TrackerOptionError(f"{tracker}: {key!r} is a group of options: give {key}.NAME=VALUE "
                                     f"(TOML: a [tracker.options.{key}] table)", key)
        else:
            _lookup(tracker, key, key, "")


def _plain(hint: Any) -> Any:
    """The type without its ``Annotated`` extras."""
    return get_args(hint)[0] if get_origin(hint) is Annotated else hint


def _expected(hint: Any) -> str:
    tp = _plain(hint)
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(map(repr, get_args(tp)))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def _typed(tracker: str, spelled: str, opt: Option, value: object, strings: bool) -> object:
    """``value`` as the option's type, checked against its range or choices."""
    try:
        typed = msgspec.convert(value, type=_plain(opt.hint), strict=not (strings and isinstance(value, str)))
    except msgspec.ValidationError:
        raise TrackerOptionError(f"{tracker}: {spelled}={value!r} is not {_expected(opt.hint)}",
                                 spelled) from None
    try:
        if opt.field is not None:
            check_option(opt.field, typed, label=spelled)
        else:
            check_value(spelled, opt.hint, typed)
    except OptionError as exc:
        raise TrackerOptionError(f"{tracker}: {exc}", spelled) from None
    return typed


def decode_options(tracker: str, options: Mapping[str, object], *,
                   strings: bool = False) -> dict[str, tuple[str, object]]:
    """``options`` in any spelling (module docstring) → ``{"group.name": (key as given, typed
    value)}``; ``strings``: string values are converted to the option's type (CLI), else values
    must have it (TOML: strict, but an integer is a fine number). ``tracker`` starts every error
    message."""
    out: dict[str, tuple[str, object]] = {}
    for spelled, opt, value in _spellings(tracker, options):
        if opt.key in out:
            raise TrackerOptionError(f"{tracker}: {out[opt.key][0]!r} and {spelled!r} both set option "
                                     f"{opt.key}; give it once", spelled)
        out[opt.key] = (spelled, _typed(tracker, spelled, opt, value, strings))
    return out


def nest(values: Mapping[str, object]) -> dict[str, dict[str, object]]:
    """``{"group.name": value}`` → ``{group: {name: value}}``, groups and names in table order."""
    table = options_table()
    out: dict[str, dict[str, object]] = {}
    for group in GROUPS:
        inner = {name: values[f"{group}.{name}"] for name in table[group] if f"{group}.{name}" in values}
        if inner:
            out[group] = inner
    return out


def merge_options(base: Mapping[str, object], over: Mapping[str, object]) -> dict[str, object]:
    """Nested options ``over`` laid over ``base`` (per option: a group's table is merged)."""
    out: dict[str, object] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in base.items()}
    for key, value in over.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, dict):
            old.update(value)
        else:
            out[key] = dict(value) if isinstance(value, Mapping) else value
    return out


def flat_spec_items(options: Mapping[str, object]) -> Iterator[tuple[str, object]]:
    """``(dotted key, value)`` of nested options (flat keys pass as they are), for a spec string."""
    for key, value in options.items():
        if isinstance(value, Mapping):
            yield from ((f"{key}.{name}", inner) for name, inner in value.items())
        else:
            yield key, value


def fusion_settings(values: Mapping[str, tuple[str, object]]) -> dict[str, object]:
    """The ``FusionConfig`` fields ``values`` (from :func:`decode_options`) set."""
    table = options_table()
    out: dict[str, object] = {}
    for key, (_, value) in values.items():
        group, _, name = key.partition(".")
        field = table[group][name].field
        if field is not None:
            out[field] = value
    return out


LONGTERM_BY_DEFAULT = False
"""Whether the fusion trackers run inside the long-term layer when ``longterm.enabled`` is not
given. Off: with the classical NCC verifier the layer declared visible low-contrast targets lost
and cut hdr-dev success AUC from 0.517 to 0.303 (session 8; docs/NOTES.md), against the long-term
issue's rule that nothing may get worse where nothing is lost. ``longterm.enabled=true`` turns it
on (the ``longterm-dev``/``-check`` suites, the service's LOST/REDETECTED handling)."""


DEFAULT_VERIFIER: VerifierKind = "net"
"""The verifier of the long-term layer when ``longterm.verifier`` is not given: the learned one.
On ``longterm-dev`` the layer with it scores success AUC 0.412 against 0.277 with NCC (absence
60 % vs 46.5 %, false re-acquisitions 18 vs 23); docs/NOTES.md, session 9."""


def longterm_verifier(values: Mapping[str, tuple[str, object]]) -> VerifierKind:
    """The ``longterm.verifier`` in ``values`` (:data:`DEFAULT_VERIFIER` when not given)."""
    kind = values.get("longterm.verifier", ("", DEFAULT_VERIFIER))[1]
    return "ncc" if kind == "ncc" else "net"


def verifier_thresholds(kind: VerifierKind) -> SimilarityThresholds:
    """The similarity thresholds verifier ``kind`` declares (its class's ``thresholds``)."""
    if kind == "ncc":
        from perception.tracking.longterm.verifier import NCCVerifier

        return NCCVerifier.thresholds
    from perception.tracking.longterm.verifier_net import NetVerifier

    return NetVerifier.thresholds


def longterm_config(tracker: str, values: Mapping[str, tuple[str, object]]) -> LongTermConfig | None:
    """The layer's settings from the ``longterm`` options in ``values`` over ``LongTermConfig()``
    with the chosen verifier's similarity thresholds (:func:`longterm_verifier`); ``None`` unless
    ``longterm.enabled`` is true (:data:`LONGTERM_BY_DEFAULT` when not given)."""
    from perception.tracking.longterm import LongTermConfig

    table = options_table()["longterm"]
    changes: dict[tuple[str, ...], object] = {}
    given: list[str] = []
    for key, (spelled, value) in values.items():
        group, _, name = key.partition(".")
        if group == "longterm" and table[name].path:
            changes[table[name].path] = value
            given.append(spelled)
    try:
        base = LongTermConfig().with_thresholds(verifier_thresholds(longterm_verifier(values)))
        config: LongTermConfig = _replace_paths(base, changes)
    except ValueError as exc:  # a rule across options, e.g. coast_frames below switcher.patience
        at = given[-1] if given else None
        raise TrackerOptionError(f"{tracker}: {_option_names(str(exc))}", at) from None
    # checked even when off, so a bad setting is found before anyone turns the layer on
    return config if values.get("longterm.enabled", ("", LONGTERM_BY_DEFAULT))[1] is True else None


def _option_names(message: str) -> str:
    """A ``LongTermConfig`` message with its attribute paths written as the options' keys
    (``switcher.patience`` → ``longterm.patience``)."""
    named = sorted(((".".join(path), name) for name, (path, _) in LONGTERM_OPTIONS.items() if path),
                   key=lambda pair: -len(pair[0]))
    for path, name in named:
        message = re.sub(rf"(?<![\w.]){re.escape(path)}\b", f"longterm.{name}", message)
    return message


def _replace_paths(config: Any, changes: Mapping[tuple[str, ...], object]) -> Any:
    """``config`` (nested frozen dataclasses) with the attribute at each path replaced."""
    heads: dict[str, dict[tuple[str, ...], object]] = {}
    for path, value in changes.items():
        heads.setdefault(path[0], {})[path[1:]] = value
    kw = {head: (rest[()] if () in rest else _replace_paths(getattr(config, head), rest))
          for head, rest in heads.items()}
    return dataclasses.replace(config, **kw) if kw else config


def longterm_values(config: LongTermConfig | None, verifier: VerifierKind) -> dict[str, object]:
    """Every ``longterm`` option of ``config`` with ``verifier`` (``None``: the layer off, with the
    defaults of that verifier shown)."""
    from perception.tracking.longterm import LongTermConfig

    shown = config if config is not None else LongTermConfig().with_thresholds(verifier_thresholds(verifier))
    out: dict[str, object] = {}
    for name, (path, _) in LONGTERM_OPTIONS.items():
        value: Any = verifier if name == "verifier" else config is not None
        if path:
            value = shown
            for part in path:
                value = getattr(value, part)
        out[name] = value
    return out
