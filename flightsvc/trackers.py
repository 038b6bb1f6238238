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
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from importlib import resources
from typing import TYPE_CHECKING

from perception.tracking import Tracker

if TYPE_CHECKING:
    from perception.tracking.box_net import BoxNet
    from perception.tracking.fusion_net import FusionNet

__all__ = [
    "SHIPPED_BOX_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "TRACKERS",
    "make_tracker",
    "parse_tracker_spec",
    "shipped_box_net",
    "shipped_net",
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


def _opencv(kind: str) -> Callable[[], Tracker]:
    def build() -> Tracker:
        from perception.tracking.opencv import OpenCVTracker

        return OpenCVTracker(kind)  # type: ignore[arg-type]

    return build


def _fusion(mode: str, *, trained: bool, **preset: object) -> Callable[..., Tracker]:
    def build(**options: object) -> Tracker:
        from perception.tracking.fusion import FusionConfig, FusionTracker

        config = FusionConfig(mode=mode, **{**preset, **options})  # type: ignore[arg-type]
        if not trained:
            return FusionTracker(config)
        box_net = shipped_box_net() if config.box_refine else None  # the tracker drops it in events mode
        return FusionTracker(config, net=shipped_net(), box_net=box_net)

    return build


TRACKERS: dict[str, Callable[..., Tracker]] = {
    "csrt": _opencv("csrt"),
    "kcf": _opencv("kcf"),
    "fusion": _fusion("combined", trained=True, fusion="responses"),
    "fusion-star": _fusion("combined*", trained=True),
    "frames": _fusion("frames", trained=True),
    "events": _fusion("events", trained=True),
    "fusion-random": _fusion("combined", trained=False, fusion="responses"),
    "fusion-star-random": _fusion("combined*", trained=False),
    "frames-random": _fusion("frames", trained=False),
    "events-random": _fusion("events", trained=False),
}


def _option_value(text: str) -> object:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_tracker_spec(spec: str) -> tuple[str, dict[str, object]]:
    """``NAME`` or ``NAME:key=value,key=value`` (fusion trackers only: ``FusionConfig`` fields,
    e.g. ``fusion-random:fusion=responses,interp=0.02``) → ``(name, options)``.

    Raises ValueError naming the unknown tracker or field, so a typo never runs a default."""
    name, _, rest = spec.partition(":")
    if name not in TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; known: {', '.join(sorted(TRACKERS))}")
    options: dict[str, object] = {}
    if not rest:
        return name, options
    if name in ("csrt", "kcf"):
        raise ValueError(f"tracker {name!r} takes no options (got {rest!r})")
    from dataclasses import fields

    from perception.tracking.fusion import FusionConfig

    known = {f.name for f in fields(FusionConfig)} - {"mode"}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        if not eq or key not in known:
            raise ValueError(f"bad tracker option {item!r} in {spec!r}; options: {', '.join(sorted(known))}")
        options[key] = _option_value(value)
    return name, options


def make_tracker(spec: str) -> Tracker:
    """Build a fresh tracker from a name or ``NAME:key=value,...`` spec (:func:`parse_tracker_spec`);
    bad specs raise ValueError."""
    name, options = parse_tracker_spec(spec)
    try:
        return TRACKERS[name](**options)
    except TypeError as exc:  # a FusionConfig value of the wrong type
        raise ValueError(f"tracker {spec!r}: {exc}") from None
