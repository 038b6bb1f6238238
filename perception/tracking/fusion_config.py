"""Settings of the fusion tracker (:class:`~perception.tracking.fusion.FusionTracker`).

:class:`FusionConfig` holds every default with its measured reason; each numeric field declares
its allowed values on its type (:class:`Range`), the others their choices by a ``Literal``, and
construction checks them all, raising :class:`OptionError` that names the field.
:data:`OPTION_GROUPS` sorts the fields into the groups users set them by (``dcf.interp``,
``box.refine``: :mod:`flightsvc.trackers`); :func:`check_option` is the one check of a field's value,
used by construction and by the registry (which names the option by its dotted key).
"""

from __future__ import annotations

import functools
import math
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

from perception.events import DEFAULT_NUM_BINS
from perception.tracking.dcf import DEFAULT_LAMBDA

__all__ = [
    "OPTION_GROUPS",
    "EnhanceMethod",
    "FusionConfig",
    "KeypointGuide",
    "OptionError",
    "Range",
    "TrackerMode",
    "check_option",
    "check_value",
    "group_name",
]

TrackerMode = Literal["frames", "events", "combined", "combined*"]
EnhanceMethod = Literal["off", "classical", "unet"]
"""The search-region enhancements (:mod:`perception.enhance`)."""
KeypointGuide = Literal["events", "random", "rgb"]
"""The key-point guides of the enhancement (seed A's ablation)."""


class OptionError(ValueError):
    """A tracker setting out of its range or choices; ``key`` names the field."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


def _num(value: float) -> str:
    """``2`` for 2.0 (as written in a spec), else the shortest exact form."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return repr(value)


@dataclass(frozen=True, slots=True)
class Range:
    """Allowed values of a numeric field, declared on its type: ``Annotated[float, Range(0, 1)]``
    (closed ends unless ``lo_open``/``hi_open``; an infinite end is always open, so NaN and inf are
    never in a range). :class:`FusionConfig` checks it on construction."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, value: object) -> bool:
        if not isinstance(value, int | float) or isinstance(value, bool):
            return False
        above = value > self.lo if self._lo_open else value >= self.lo
        below = value < self.hi if self._hi_open else value <= self.hi
        return above and below

    @property
    def _lo_open(self) -> bool:
        return self.lo_open or math.isinf(self.lo)

    @property
    def _hi_open(self) -> bool:
        return self.hi_open or math.isinf(self.hi)

    def __str__(self) -> str:
        return (f"{'(' if self._lo_open else '['}{_num(self.lo)}, "
                f"{_num(self.hi)}{')' if self._hi_open else ']'}")


_Check = Callable[[str, Any], None]


def _range_check(allowed: Range) -> _Check:
    def check(name: str, value: Any) -> None:
        if value not in allowed:
            numeric = isinstance(value, int | float) and not isinstance(value, bool)
            shown = _num(value) if numeric else repr(value)
            raise OptionError(name, f"{name}={shown} is out of range {allowed}")

    return check


def _choice_check(choices: tuple[object, ...]) -> _Check:
    def check(name: str, value: Any) -> None:
        if value not in choices:
            raise OptionError(name, f"{name}={value!r} is not one of {', '.join(map(repr, choices))}")

    return check


def _hint_checks(hint: Any) -> list[_Check]:
    """The checks a type declares: its :class:`Range` extras and its ``Literal`` choices."""
    extras = getattr(hint, "__metadata__", ())
    checks = [_range_check(r) for r in extras if isinstance(r, Range)]
    if get_origin(hint) is Literal:
        checks.append(_choice_check(get_args(hint)))
    return checks


def check_value(label: str, hint: Any, value: object) -> None:
    """``value`` against the range or choices declared on ``hint`` (``Annotated[float, Range(..)]``
    or a ``Literal``); raises :class:`OptionError` naming ``label``, e.g. ``dcf.interp=2 is out of
    range (0, 1]``. Types are not checked here (the decoder's job)."""
    for check in _hint_checks(hint):
        check(label, value)


def _multiple_of_8(name: str, value: Any) -> None:
    if value % 8:
        raise OptionError(name, f"{name}={value} must be a multiple of 8")


def _odd(name: str, value: Any) -> None:
    if value % 2 == 0:
        raise OptionError(name, f"{name}={value} must be odd (symmetric pyramid)")


_RULES: dict[str, _Check] = {"crop_px": _multiple_of_8, "num_scales": _odd, "scale_levels": _odd,
                             "scale_aspect_levels": _odd}
"""Rules of one field beyond its range."""


@functools.cache
def _field_checks() -> Mapping[str, list[_Check]]:
    """Field of :class:`FusionConfig` → its checks (range or choices, then its rule)."""
    hints = get_type_hints(FusionConfig, include_extras=True)
    return types.MappingProxyType({name: _hint_checks(hint) + ([_RULES[name]] if name in _RULES else [])
                                   for name, hint in hints.items()})


def check_option(field: str, value: object, label: str | None = None) -> None:
    """``value`` of :class:`FusionConfig` field ``field`` against its declared range or choices and
    its rule (``crop_px`` a multiple of 8, ``num_scales`` odd); raises :class:`OptionError` with
    ``key = field`` and a message naming ``label`` (default: the field), its value and what is
    allowed. The same check as construction's."""
    for check in _field_checks()[field]:
        try:
            check(label or field, value)
        except OptionError as exc:
            raise OptionError(field, str(exc)) from None


@dataclass(frozen=True, slots=True)
class FusionConfig:
    """All tracker defaults in one place (TRACKING.md §1.1 / §7, ED-DCFNet §2.8).

    Each numeric field's allowed values are declared on its type (:class:`Range`), the choices of
    the others by their ``Literal``; construction checks them all (and the rules that involve more
    than a range) and raises :class:`OptionError` naming the field, its value and what is allowed.
    ``flightsvc.trackers`` decodes ``--tracker NAME:key=value`` and ``[tracker.options]`` into it.
    """

    mode: TrackerMode = "combined"
    frame_weight: Annotated[float, Range(0.0, 1.0)] = 0.3
    """``p`` of eq. 18, used by ``combined*`` only (the paper's 0.3 at B = 5)."""
    crop_px: Annotated[int, Range(8, 1024)] = 64
    """Search patch side in pixels; features are ``crop/2`` square.

    64 (features 32²) is the default because it meets the one-core budget in eager torch with
    margin (measured ~3.7 ms p50 / ~5 ms p99 ``combined`` vs ~5.0 / ~7-10 ms at 96, see
    ``flightsvc/lab/bench_tracker.py``; TRACKING.md §8 reached ~3 ms at 96 only with ONNX Runtime).
    96 or 128 are one setting away; pick by measured accuracy on ``hdr-dev``.
    """
    padding: Annotated[float, Range(0.0, 10.0)] = 2.0
    """Window = target·(1 + padding) per axis (DCFNet)."""
    min_window_px: Annotated[float, Range(0.0, math.inf)] = 0.0
    """Smallest window side in image pixels (0: none). A 5 px drone with padding 2 gets a 15 px
    window: it can move at most a few pixels between frames before it leaves the search region,
    and its events are a handful of pixels. A floor on the window keeps a search range and
    context around small targets (the target then covers less of the crop)."""
    sigma_factor: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.1
    """Label sigma = crop/(1 + padding)·sigma_factor crop pixels (DCFNet/UDT), in feature cells ÷ stride."""
    lam: Annotated[float, Range(0.0, 1.0, lo_open=True)] = DEFAULT_LAMBDA
    """DCF ridge regularisation (eq. 10's lambda)."""
    interp: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.014
    """Model learning rate (ED-DCFNet's effective 0.014; DCFNet 0.01)."""
    num_scales: Annotated[int, Range(1, 15)] = 3
    """Levels of the scale pyramid (odd: symmetric around the current size)."""
    scale_step: Annotated[float, Range(1.0, 2.0)] = 1.0275
    scale_penalty: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.9925
    scale_interval: Annotated[int, Range(1, math.inf)] = 3
    """A scale step every this many updates (plus the full pyramid after a low-confidence step).

    With ``alternate`` and 3 levels each direction is tried every ``2·scale_interval`` updates, so
    the size can follow up to ``(scale_step - 1)/(2·scale_interval)`` ≈ 0.46 %/update (``full``
    every 5: 0.55 %/update) before it lags."""
    aspect_step: Annotated[float, Range(1.0, 4.0)] = 1.0
    """Aspect-ratio search (1: off): two more search levels, ``(sqrt(a), 1/sqrt(a))`` and
    ``(1/sqrt(a), sqrt(a))`` times the window at constant area, visited on scale steps after the
    scale levels (``alternate``) or with them (``full``), with the side levels' penalty. A turning
    car's box goes from 33x14 to 19x20 px; the plain pyramid keeps the first box's aspect."""
    scale_schedule: Literal["full", "alternate"] = "alternate"
    """``full``: the whole pyramid on each scale step (p99 = a 3-crop step). ``alternate``: the centre
    plus one side level, cycling down/up, so two consecutive scale steps cover the symmetric pyramid
    and no step runs more than 2 crops through the net (:mod:`perception.tracking.fusion` docstring)."""
    min_peak: Annotated[float, Range(0.0, math.inf)] = 0.15
    """Below this response peak the step is COASTING (no move, no model update)."""
    min_psr: Annotated[float, Range(0.0, math.inf)] = 4.0
    """Below this PSR the step is COASTING."""
    update_ratio: Annotated[float, Range(0.0, 1.0, hi_open=True)] = 0.7
    """Response fusion only: high-confidence update per branch (after Wang et al., LMCF, CVPR 2017).
    A branch's model learns from a step only when that branch's response peak is at least
    ``update_ratio`` times its mean peak over the steps it learnt from, so an occluder or a
    fading input does not slowly replace the target's model while the other branch carries the
    track. 0 disables it. Not applied to a single response (``frames``/``events`` modes,
    feature fusion): gating the only model there cost AUC on hdr-val. 0.7 (LMCF's ratio for the
    response maximum): hdr-val fusion 0.386 vs 0.371 without (docs/TRACKER.md, session 3)."""
    ir_events: bool = False
    """Fuse the events with thermal-IR frames (combined modes). Off: with IR frames the tracker uses
    the frame branch only. An event camera is a visible-band sensor; next to a thermal camera it
    sees another scene (a quad that is hot in IR can be camouflaged against leaves in visible
    light), and its branch pulled the fused track off on the thermal hdr-val sequences with
    clutter or occlusion (ir-quad-leaves, ir-car-occ): hdr-val ``fusion`` 0.385 → 0.406 with it
    off (+0.021 ± 0.012, better on 4, worse on none; docs/TRACKER.md, session 4). Frames of other
    modalities are unaffected."""
    fusion: Literal["features", "responses"] = "features"
    """``features``: one DCF on the summed spectra (eq. 17/18). ``responses``: one DCF per branch,
    responses averaged with weights ``max(PSR - 1, 0)`` of each branch's best crop, so a branch
    that sees nothing (a black frame, no events) does not drown the other. Measured on hdr-dev
    with the random init: 0.362 mean AUC against 0.250 for ``features`` (docs/TRACKER.md)."""
    box_refine: bool = True
    """Refine the reported box with the box net, when the tracker is given one
    (:mod:`perception.tracking.fusion` docstring, step 6). ``False`` reports the DCF's box."""
    box_rate: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.6
    """Fraction of the box net's predicted correction (log size per axis, centre) applied per
    refinement."""
    box_max_step: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.1
    """Largest change of the log size factor in one refinement (per axis)."""
    box_max_shift: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.05
    """Largest change of the centre offset in one refinement (per axis, in units of the box)."""
    box_centre_authority: Annotated[float, Range(0.0, 1.0)] = 0.2
    """Bound on ``|reported centre - DCF centre|`` per axis, in units of the reported box. hdr-val
    AUC gain over the size refinement alone / real clips (0.612 with size only): 0.1: +0.032 ±
    0.006 / 0.620; 0.15: +0.041 ± 0.008 / 0.615; 0.25: +0.049 ± 0.010 / 0.609; 0.2 is the largest
    that costs nothing on the real clips (0.612; docs/TRACKER.md, session 5)."""
    box_authority: Annotated[float, Range(0.0, 1.0)] = 0.1
    """Bound on the size correction ``|o_w + o_h| / 2`` (``o`` = log(reported / DCF) per axis; up
    to session 5 it bounded each axis): the net, trained on simulated boxes
    only, may scale the box by at most ``exp(±0.1)`` ≈ ±10 % from what the DCF says. More authority
    gains more on the simulated hdr-val but loses on real footage (the Anti-UAV boxes are drawn
    looser than the drone's blob, and the net has never seen a real street). Shipped box net,
    hdr-val AUC gain / real clips (OTB Crossing + 4 Anti-UAV, 0.612 without the net), refining on
    every update at rate 0.3: 0.1: +0.016 ± 0.004 / 0.612; 0.2: +0.022 ± 0.006 / 0.588; 0.3:
    +0.025 ± 0.008 / 0.560; unbounded: +0.029 ± 0.013 / 0.524 (docs/TRACKER.md, session 5). 0.1 is
    the largest that costs nothing on the real clips; with the shipped schedule (scale-search
    updates, rate 0.6) it gives +0.015 ± 0.004 on hdr-val and 0.612 on the real clips."""
    box_aspect_authority: Annotated[float, Range(0.0, 1.0)] = 0.5
    """Bound on the aspect correction ``|a|``, ``a = (o_w - o_h) / 2`` (half the log change of
    ``w/h`` against the DCF's box; ``box_authority`` bounds the size part ``(o_w + o_h) / 2``).
    The DCF's pyramid keeps the first box's aspect, and a turning car's box does not (hdr-val
    val2-01: median log error of w -0.59, h +0.44). hdr-val AUC gain over the session-5 box
    (per-axis ±0.1) / real clips: 0.1: +0.006 ± 0.002 / 0.630; 0.3: +0.025 ± 0.007 / 0.620;
    0.5: +0.032 ± 0.011 / 0.613; 0.7: +0.033 ± 0.011 / — without the shape probe
    (``box_aspect_gain``), which keeps 0.5 at +0.032 ± 0.011 / 0.629 (docs/TRACKER.md, session 6)."""
    box_aspect_probe: Annotated[float, Range(0.0, 1.0)] = 0.2
    """Aspect perturbation (half log units, ±) of the two extra box-net crops that measure how
    strongly the net corrects an aspect error at the current box (0: no probe, every aspect
    prediction is applied)."""
    box_aspect_gain: Annotated[float, Range(0.0, math.inf)] = 0.3
    """Least measured correction per unit aspect error (``(a(-probe) - a(+probe)) / (2·probe)``
    from the probe crops) for the net's aspect estimate to be applied; below it the aspect holds.
    A net that sees the target's outline corrects most of an error (the simulated cars: median
    0.6-0.95; the Anti-UAV drones 0.5-0.8); one that does not barely reacts (OTB Crossing, a
    street-level pedestrian the net never saw: median 0.21, and without the probe its box widened
    to log aspect +0.7 against the truth's +0.2, AUC 0.65 → 0.58)."""
    scale_method: Literal["pyramid", "filter"] = "pyramid"
    """How the box size is estimated. ``pyramid``: the DCF searches ``num_scales`` window sizes
    through the net (DCFNet). ``filter``: a DSST-style 1-D correlation filter over
    ``scale_levels`` sizes on HOG-like features of the image (frames, or an event-count image on
    events-only input; :mod:`perception.tracking.scale_filter`) sets the size after each
    confident translation step, and the DCF searches one window. Session 12, no box net, AUC
    pyramid / filter: real train 0.434 / 0.458, real check 0.482 / 0.489, Anti-UAV + OTB Crossing
    0.611 / 0.427 (tiny thermal drones, a pedestrian walking away: the box runs away), hdr-val
    0.399 / 0.369: the pyramid stays the default (docs/TRACKER.md)."""
    scale_levels: Annotated[int, Range(3, 65)] = 33
    """Levels of the scale filter (odd; DSST's 33)."""
    scale_ratio: Annotated[float, Range(1.0, 1.5, lo_open=True)] = 1.02
    """Size ratio between neighbouring levels of the scale filter (DSST's 1.02)."""
    scale_lr: Annotated[float, Range(0.0, 1.0, lo_open=True)] = 0.025
    """Learning rate of the scale filter (DSST's 0.025)."""
    scale_aspect_levels: Annotated[int, Range(1, 65)] = 1
    """Levels of a second 1-D filter over the aspect ratio at constant area (odd; 1: off)."""
    scale_aspect_ratio: Annotated[float, Range(1.0, 1.5, lo_open=True)] = 1.04
    """Aspect ratio ``w/h`` between neighbouring levels of the aspect filter."""
    scale_min_margin: Annotated[float, Range(0.0, 1.0)] = 0.0
    """Evidence needed to change the size or aspect: the filter's peak must exceed its response at
    the unchanged size by this fraction of the peak (0: always follow the peak, as DSST)."""
    frame_features: Literal["net", "hog", "both"] = "net"
    """What the frame branch's DCF correlates. ``net``: the feature net's frame branch (ED-DCFNet
    eq. 7/18). ``hog``: hand-made HOG-like cell features (:mod:`perception.tracking.hog`, 9
    orientation bins + mean intensity, the features KCF/DSST/CSRT use) of a
    ``feature side · hog_cell`` px crop of the same window; nothing learned, nothing fitted to the
    simulator. ``both``: the two stacked along the channels, the HOG ones times ``hog_weight``.
    Feature fusion adds the event branch to the net's channels and passes the HOG ones through
    (:func:`~perception.tracking.fusion_box.fused_spectrum`)."""
    hog_weight: Annotated[float, Range(0.0, math.inf)] = 5.0
    """Factor on the HOG channels in ``both`` (5: their energy per cell about the random net's on the
    real train split's first frames, ~0.36 against 8-20)."""
    colour_weight: Annotated[float, Range(0.0, math.inf)] = 0.0
    """Chroma channels for colour frames (0: none): the a*, b* of CIE Lab averaged over 2x2 px
    cells of a ``2·feature side`` px crop, less their mean over the crop, divided by 16 (chroma
    units) and times this, appended to the frame features (KCF/CSRT track on colour too; a gray
    or thermal frame gets none). The presets ``fusion`` and ``frames`` use 2
    (``flightsvc.trackers``)."""
    hog_cell: Annotated[int, Range(1, 16)] = 4
    """Cell side in crop pixels of the ``hog`` frame features (the crop is the feature side times
    this)."""
    num_bins: Annotated[int, Range(1, 64)] = DEFAULT_NUM_BINS
    """Time bins of the event voxel (ED-DCFNet eq. 1, B); must match the net's."""
    seed: Annotated[int, Range(0, 2**63 - 1)] = 0
    """Seed of the random init when no trained net is given."""
    enhance_method: EnhanceMethod = "off"
    """Search-region enhancement in front of the tracker (seed A, :mod:`perception.enhance`; the
    registry wraps the tracker in an ``EnhancedTracker``): ``off``, ``classical`` (no weights) or
    ``unet`` (the shipped enhancement net)."""
    enhance_keypoints: KeypointGuide = "events"
    """How key points are mapped from the reference to the degraded frame: ``events`` (Harris
    corners of event frames, seed A), ``random`` (random events, no motion) or ``rgb`` (Harris
    corners of the frames themselves): seed A's ablation."""
    enhance_low_visibility: Annotated[float, Range(0.01, 1.0)] = 0.5
    """A search region is repaired only when its visibility is below this fraction of the best in
    the window."""
    enhance_window: Annotated[int, Range(2, 60)] = 7
    """Frames the reference is chosen from (seed A: ~7 frames ≈ 350 ms)."""

    def __post_init__(self) -> None:
        """Every field against the range or choices declared on its type (:class:`Range`,
        ``Literal``) and its rule (:func:`check_option`); raises :class:`OptionError`."""
        for name in _field_checks():
            check_option(name, getattr(self, name))


OPTION_GROUPS: Mapping[str, tuple[str, ...]] = types.MappingProxyType({
    "dcf": ("crop_px", "padding", "min_window_px", "sigma_factor", "lam", "interp", "num_scales",
            "scale_step", "scale_penalty", "scale_interval", "aspect_step", "scale_schedule",
            "min_peak", "min_psr"),
    "net": ("num_bins", "seed", "frame_features", "hog_cell", "hog_weight", "colour_weight"),
    "fusion": ("frame_weight", "fusion", "ir_events", "update_ratio"),
    "box": ("box_refine", "box_rate", "box_max_step", "box_max_shift", "box_centre_authority",
            "box_authority", "box_aspect_authority", "box_aspect_probe", "box_aspect_gain"),
    "scale": ("scale_method", "scale_levels", "scale_ratio", "scale_lr", "scale_aspect_levels",
              "scale_aspect_ratio", "scale_min_margin"),
    "enhance": ("enhance_method", "enhance_keypoints", "enhance_low_visibility", "enhance_window"),
})
"""Group → the :class:`FusionConfig` fields set through it (every field but ``mode``, which the
tracker's name sets, in exactly one group): ``dcf`` the correlation filter (crop, window, label,
learning rate, scale and aspect search, the COASTING gates), ``net`` the feature net (voxel bins,
seed of the random init), ``fusion`` how the branches combine (eq. 18 weight, feature or response
fusion, events next to thermal IR, the per-branch update gate of response fusion), ``box`` the box
net's refinement, ``scale`` the size estimate (the DCF's pyramid or a DSST-style scale filter),
``enhance`` the search-region enhancement in front of the tracker (seed A; the
registry wraps the tracker). A field's name in its group drops the group's prefix (:func:`group_name`:
``box_refine`` → ``box.refine``)."""


def group_name(group: str, field: str) -> str:
    """The name of ``field`` inside ``group`` (``box``, ``box_rate`` → ``rate``)."""
    return field.removeprefix(group + "_")
