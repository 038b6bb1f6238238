"""Online ED-DCFNet-style fusion tracker (DCFNet loop, TRACKING.md §1.2, with the §7/§8 fixes).

Per step (``update``):

1. **Scale schedule** (TRACKING.md §8 schedule (b), and its note that the 3-scale frames set
   p99): a symmetric pyramid ``scale_step^[-1, 0, 1]`` (``n // 2`` centring: the reference's
   Python-3 ``n/2`` bug gave asymmetric factors, §1.1) with penalties ``scale_penalty^|k|``.
   Most updates search the centre scale only. Every ``scale_interval``-th update is a scale
   step: with ``scale_schedule="alternate"`` (default) it searches the centre and *one* side
   level, alternating smaller/larger on successive scale steps, so the pyramid stays symmetric
   over time while no update runs more than two crops; ``"full"`` searches all levels at once
   (the DCFNet way, every ``scale_interval``-th update). After a low-confidence step the full
   pyramid is searched. The searched crops go through the net as one batch. Optional
   aspect-ratio levels (``aspect_step``, off by default) join the side levels.
2. **Crops**: window ``target·(1 + padding)`` per axis centred on the target, warped onto a
   ``crop x crop`` patch by ``cv2.warpAffine`` (frames: bilinear, replicated border; voxels:
   :func:`perception.events.voxel_patch`, the same affine map, zeros outside the sensor). The
   voxel (ED-DCFNet eq. 1, B = 5) is built only from the events inside the search windows, with
   the packet window ``[t0_us, t1_us)`` as the time normalisation.
3. **Features** ``F_G``, ``F_V`` (:class:`~perception.tracking.fusion_net.FusionNet`), times the
   cosine window; ``rfft2`` of each branch, summed in the Fourier domain for the fused spectrum
   (eq. 8 / 17 / 18 are linear, so ``FFT(F_G + F_V) = FFT(F_G) + FFT(F_V)``).
4. **Response** (eq. 10) of the mode's model; best scale = argmax of ``max(R)·penalty``;
   sub-pixel parabolic peak; peak value and PSR as the confidence.
5. **Move** by the peak times the window/feature ratio; new size = window/(1 + padding), clipped to
   ``[max(0.2·init, 4), min(image, 5·init)]`` (per axis, with the axes the right way round:
   the reference swapped them, §1.1).
6. **Box refinement** (optional, a :class:`~perception.tracking.box_net.BoxNet` given): the
   reported box is the DCF's box with a per-axis size factor ``exp(o)`` and a centre offset
   ``s`` (in units of the reported box) that the box net moves towards its estimate
   (``box_rate`` of the prediction, at most ``box_max_step`` / ``box_max_shift`` per refinement),
   bounded by ``|o_w + o_h| / 2 ≤ box_authority`` (size), ``|o_w - o_h| / 2 ≤
   box_aspect_authority`` (aspect) and ``|s| ≤ box_centre_authority``. The aspect moves only
   while two probe crops (the box made ``box_aspect_probe`` wider and taller) show that the net
   corrects an aspect error (``box_aspect_gain``), i.e. that it sees the target's outline. It
   runs on the updates that search the scale pyramid (every ``scale_interval``-th, and after a
   low-confidence step), so the sizes are revisited together and the other updates pay nothing
   (~0.9 ms on one core for the three crops and the net).
   The net compares the first frame's crop around the initial box with the current crop around
   the reported box, so it also undoes the DCF's slow drift onto a part of the target (1-3 px on
   the hdr-val cars). The DCF's own window is left alone: feeding the refined size or centre back
   into the search (tried) gained nothing or cost hdr-val AUC.
7. **Model update** (eq. 15, linear interpolation with ``interp``): the best search crop's
   spectrum is re-centred on the new position with the shift theorem and used as the new
   template, so no 4th forward pass is needed (TRACKING.md §5 lever 3). Low-confidence steps do
   not update the model; with response fusion a branch whose peak falls below ``update_ratio``
   times its running mean does not learn either.

Modes: ``frames`` (frame branch only), ``events`` (event branch only), ``combined`` (eq. 17,
``p = 1``) and ``combined*`` (eq. 18, frame skip weighted by ``frame_weight``). The tracker keeps
one model per modality it has seen (plus, with feature fusion, the fused one), so a
``combined`` tracker fed frames-only observations (or events-only ones) falls back to that
branch's model; ``frames`` works on frames-only input and ignores events. With thermal-IR
frames the combined modes use the frames only unless ``FusionConfig.ir_events`` is set (the
event camera sees visible light).

Confidence: ``TrackResult.score`` is the response peak (≈ 1 when the search matches the model,
since the label peak is 1; it can exceed 1 when the search carries more feature energy than the
model, e.g. a burst of events); :attr:`FusionTracker.confidence` also has the PSR, which is
scale-free and the better gate. A step whose peak
or PSR is below the thresholds reports ``TrackState.COASTING``: the box stays where it was and
the model is not updated; otherwise ``TRACKING``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.events import DEFAULT_NUM_BINS, EventPacket, patch_affine, voxel_patch
from perception.tracking.box_net import BoxNet, BoxNetConfig, box_input
from perception.tracking.dcf import (
    DEFAULT_LAMBDA,
    cosine_window,
    dcf_response,
    gaussian_label,
    kernel_energy,
    peak_to_sidelobe,
    response_peak,
)
from perception.tracking.fusion_net import FusionNet, NetConfig, frame_to_input
from perception.types import BoxPx, Modality, Observation, TrackResult, TrackState

__all__ = [
    "Confidence",
    "FusionConfig",
    "FusionTracker",
    "OptionError",
    "Range",
    "TrackerMode",
    "box_crop",
    "crop_frame",
]

TrackerMode = Literal["frames", "events", "combined", "combined*"]
_Branch = Literal["frames", "events", "fused"]
Window = tuple[float, float, float, float]
_MIN_ENERGY = 1e-12
"""Feature energy below which a branch is treated as empty (no template is learnt from it)."""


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


_CHECKS: dict[type, list[tuple[str, _Check]]] = {}


def _field_checks(cls: type) -> list[tuple[str, _Check]]:
    """``(field, check)`` for each field of ``cls`` annotated with a :class:`Range` or a ``Literal``."""
    if cls not in _CHECKS:
        checks: list[tuple[str, _Check]] = []
        for name, hint in get_type_hints(cls, include_extras=True).items():
            extras = getattr(hint, "__metadata__", ())
            checks += [(name, _range_check(r)) for r in extras if isinstance(r, Range)]
            if get_origin(hint) is Literal:
                checks.append((name, _choice_check(get_args(hint))))
        _CHECKS[cls] = checks
    return _CHECKS[cls]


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
    and no step runs more than 2 crops through the net (module docstring)."""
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
    """Refine the reported box with the box net, when the tracker is given one (module
    docstring, step 6). ``False`` reports the DCF's box."""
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
    num_bins: Annotated[int, Range(1, 64)] = DEFAULT_NUM_BINS
    """Time bins of the event voxel (ED-DCFNet eq. 1, B); must match the net's."""
    seed: Annotated[int, Range(0, 2**63 - 1)] = 0
    """Seed of the random init when no trained net is given."""

    def __post_init__(self) -> None:
        """Every field against the range or choices declared on its type (:class:`Range`,
        ``Literal``), then the rules that involve more than a range; raises :class:`OptionError`."""
        for name, check in _field_checks(type(self)):
            check(name, getattr(self, name))
        if self.crop_px % 8:
            raise OptionError("crop_px", f"crop_px={self.crop_px} must be a multiple of 8")
        if self.num_scales % 2 == 0:
            raise OptionError("num_scales", f"num_scales={self.num_scales} must be odd (symmetric pyramid)")


@dataclass(frozen=True, slots=True)
class Confidence:
    """Confidence of the latest step: DCF response peak and peak-to-sidelobe ratio."""

    peak: float
    psr: float


@dataclass(slots=True)
class _Model:
    zf: torch.Tensor
    alphaf: torch.Tensor


@dataclass(slots=True)
class _State:
    cx: float
    cy: float
    w: float
    h: float
    min_wh: tuple[float, float]
    max_wh: tuple[float, float]
    models: dict[_Branch, _Model] = field(default_factory=dict)
    steps: int = 0
    low_conf: bool = False
    peak_sum: dict[_Branch, float] = field(default_factory=dict)
    peak_n: dict[_Branch, int] = field(default_factory=dict)
    template: npt.NDArray[np.float32] | None = None
    """Gray crop of the first frame around the initial box (box net input), if refining."""
    box_log: tuple[float, float] = (0.0, 0.0)
    """log(reported size / DCF size) per axis (module docstring, step 6)."""
    box_shift: tuple[float, float] = (0.0, 0.0)
    """(reported centre - DCF centre) / reported size per axis (module docstring, step 6)."""

    def box(self) -> BoxPx:
        """The reported box: the DCF's box, refined."""
        w, h = self.w * math.exp(self.box_log[0]), self.h * math.exp(self.box_log[1])
        cx, cy = self.cx + self.box_shift[0] * w, self.cy + self.box_shift[1] * h
        return BoxPx(cx - w / 2.0, cy - h / 2.0, w, h)

    def confident(self, branch: _Branch, peak: float, ratio: float) -> bool:
        """The high-confidence update test (``FusionConfig.update_ratio``) for one branch."""
        n = self.peak_n.get(branch, 0)
        return ratio <= 0.0 or n == 0 or peak >= ratio * self.peak_sum[branch] / n

    def remember(self, branch: _Branch, peak: float) -> None:
        self.peak_sum[branch] = self.peak_sum.get(branch, 0.0) + peak
        self.peak_n[branch] = self.peak_n.get(branch, 0) + 1


def crop_frame(image: npt.NDArray[np.uint8], windows: list[Window], out_size: int) -> npt.NDArray[np.float32]:
    """Bilinear gray crops of ``image`` for each window ``(x0, y0, w, h)`` -> ``(S, 1, out, out)`` float32.

    Same affine map as the voxel crops (:func:`perception.events._voxel.patch_affine`); the border is
    replicated (a black border would add a strong false edge near the image rim). A BGR image is
    cropped first and converted to gray per crop (OpenCV's weights), which is cheaper than
    converting the whole frame.
    """
    out = np.empty((len(windows), 1, out_size, out_size), dtype=np.float32)
    for i, win in enumerate(windows):
        patch = cv2.warpAffine(image, patch_affine(win, out_size), (out_size, out_size),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if patch.ndim == 3:
            patch = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY)
        out[i, 0] = patch
    return out


def box_crop(image: npt.NDArray[np.uint8], box: BoxPx, config: BoxNetConfig) -> npt.NDArray[np.float32]:
    """The box net's gray crop of ``image`` around ``box`` (``config.context`` times the box per
    axis, ``config.crop_px`` square); the tracker and the training data both use it."""
    c = config.context
    win = (box.cx - box.w * c / 2.0, box.cy - box.h * c / 2.0, box.w * c, box.h * c)
    crop: npt.NDArray[np.float32] = crop_frame(image, [win], config.crop_px)[0, 0]
    return crop


def _clip(value: float, lo: float, hi: float) -> float:
    """``value`` limited to ``[lo, max(lo, hi)]``."""
    return min(max(value, lo), max(lo, hi))


def _with_aspect(box: BoxPx, a: float) -> BoxPx:
    """``box`` with its width times ``e^a`` and its height times ``e^-a`` (same centre and area)."""
    w, h = box.w * math.exp(a), box.h * math.exp(-a)
    return BoxPx(box.cx - w / 2.0, box.cy - h / 2.0, w, h)


def _image_size(image: npt.NDArray[np.uint8] | None, events: EventPacket | None) -> tuple[int, int]:
    """``(width, height)`` of the frame, else of the event sensor."""
    if image is not None:
        return int(image.shape[1]), int(image.shape[0])
    if events is not None:
        return events.width, events.height
    raise ValueError("no frame and no events")


class FusionTracker:
    """The ED-DCFNet-style tracker behind :class:`~perception.tracking.base.Tracker` (module docstring).

    ``net`` defaults to a randomly initialised :class:`FusionNet` (seed ``config.seed``); pass a
    trained one to track with learned features. A given net is only read, under
    ``torch.inference_mode`` (its train/eval flag is left alone: the net has no dropout or
    batch-norm, so both modes compute the same features). ``box_net`` (optional) refines the
    reported box on frames (module docstring, step 6; off with ``config.box_refine = False`` and in
    ``events`` mode).
    """

    def __init__(self, config: FusionConfig | None = None, net: FusionNet | None = None,
                 box_net: BoxNet | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        cfg = self.config
        if net is None:
            net = FusionNet(NetConfig(num_bins=cfg.num_bins), seed=cfg.seed).eval()
        if net.config.num_bins != cfg.num_bins:
            raise ValueError("net and config disagree on num_bins")
        self.net = net
        self.box_net = box_net if cfg.box_refine and cfg.mode != "events" else None  # it reads frames
        self.name = "fusion-" + cfg.mode.replace("*", "-star")
        self.last_phase_ms: dict[str, float] = {}
        """Where the last update spent its time (``voxelise``: events → voxel patches), ms."""
        stride = self.net.config.stride
        if cfg.crop_px % (4 * stride):
            raise ValueError(f"crop_px {cfg.crop_px} must be a multiple of {4 * stride}")
        self._feat = cfg.crop_px // stride
        sigma = cfg.crop_px / (1.0 + cfg.padding) * cfg.sigma_factor / stride
        self._yf = torch.fft.rfft2(gaussian_label(self._feat, sigma))
        self._window = cosine_window(self._feat)
        self._ky = (-2.0 * math.pi * torch.fft.fftfreq(self._feat, dtype=torch.float64))[:, None]
        self._kx = (-2.0 * math.pi * torch.fft.rfftfreq(self._feat, dtype=torch.float64))[None, :]
        self._ones = torch.ones(self._feat, self._feat // 2 + 1, dtype=torch.float64)
        half = cfg.num_scales // 2
        k = np.arange(cfg.num_scales) - half
        # Search levels (x factor, y factor): the scale pyramid, then the two aspect levels.
        self._levels = [(float(s), float(s)) for s in cfg.scale_step ** k]
        self._penalties = [float(p) for p in cfg.scale_penalty ** np.abs(k)]
        if cfg.aspect_step > 1.0:
            a = math.sqrt(cfg.aspect_step)
            self._levels += [(a, 1.0 / a), (1.0 / a, a)]
            self._penalties += [cfg.scale_penalty] * 2
        self._p = cfg.frame_weight if cfg.mode == "combined*" else 1.0
        self._state: _State | None = None
        self.confidence = Confidence(peak=0.0, psr=0.0)

    def __repr__(self) -> str:
        return f"FusionTracker(mode={self.config.mode!r}, crop_px={self.config.crop_px})"

    # ------------------------------------------------------------------ inputs
    def _inputs(self, obs: Observation) -> tuple[npt.NDArray[np.uint8] | None, EventPacket | None]:
        mode = self.config.mode
        frame = None if mode == "events" else obs.frame
        thermal = frame is not None and frame.modality is Modality.IR and not self.config.ir_events
        events = None if mode == "frames" or thermal else obs.events
        return (None if frame is None else frame.image), events

    def _features(
        self, image: npt.NDArray[np.uint8] | None, events: EventPacket | None, windows: list[Window],
    ) -> dict[_Branch, torch.Tensor]:
        """Windowed spectra per available branch (and fused) for the given search windows."""
        crop = self.config.crop_px
        frames_t = voxels_t = None
        if image is not None:
            frames_t = frame_to_input(torch.from_numpy(crop_frame(image, windows, crop)))
        if events is not None:
            t0 = time.perf_counter()
            t_range = (events.t0_us, max(events.t0_us, events.t1_us - 1))
            vox = voxel_patch(events.events, events.width, events.height, windows, crop,
                              num_bins=self.config.num_bins, t_range=t_range)
            voxels_t = torch.from_numpy(vox)
            self.last_phase_ms["voxelise"] = (self.last_phase_ms.get("voxelise", 0.0)
                                              + (time.perf_counter() - t0) * 1e3)
        feats = self.net(frames_t, voxels_t, self._p)
        spectra: dict[_Branch, torch.Tensor] = {}
        if feats.frames is not None:
            spectra["frames"] = torch.fft.rfft2(feats.frames * self._window)
        if feats.events is not None:
            spectra["events"] = torch.fft.rfft2(feats.events * self._window)
        # Response fusion keeps no fused model, so it needs no fused spectrum either.
        if feats.frames is not None and feats.events is not None and self.config.fusion == "features":
            spectra["fused"] = spectra["frames"] + spectra["events"]
        return spectra

    def _branch(self, available: dict[_Branch, torch.Tensor],
                models: dict[_Branch, _Model]) -> _Branch | None:
        """Which model this step uses: fused when both inputs exist (response fusion: when both
        branch models exist), else the branch present."""
        both = all(b in available and b in models for b in ("frames", "events"))
        if self.config.fusion == "responses" and both:
            return "fused"
        order: tuple[_Branch, ...] = ("fused", "frames", "events")
        for name in order:
            if name in available and name in models:
                return name
        return None

    def _response(self, spectra: dict[_Branch, torch.Tensor], st: _State,
                  branch: _Branch) -> tuple[torch.Tensor, frozenset[_Branch], dict[_Branch, float]]:
        """DCF response ``(S, H, W)`` of the step's model (see ``FusionConfig.fusion``) and the
        branches too unsure to learn from this step (response fusion gates each branch's update
        on its own peak and PSR, so a blacked-out frame cannot overwrite the frame model), with each
        branch's peak (for the ``update_ratio`` statistics; empty for a single response)."""
        models = st.models
        if branch != "fused" or self.config.fusion == "features":
            model = models[branch]
            return dcf_response(spectra[branch], model.zf, model.alphaf, self._feat), frozenset(), {}
        cfg = self.config
        parts: list[tuple[float, torch.Tensor]] = []
        unsure: set[_Branch] = set()
        peaks: dict[_Branch, float] = {}
        names: tuple[_Branch, ...] = ("frames", "events")
        for b in names:
            if b not in models:
                continue
            r = dcf_response(spectra[b], models[b].zf, models[b].alphaf, self._feat)
            top = r[int(r.flatten(1).amax(dim=1).argmax())]
            pk = response_peak(top)
            psr = peak_to_sidelobe(top, pk)
            peaks[b] = pk.value
            sure = pk.value >= cfg.min_peak and psr >= cfg.min_psr
            if not (sure and st.confident(b, pk.value, cfg.update_ratio)):
                unsure.add(b)
            parts.append((max(pk.value, 0.0) * max(psr - 1.0, 0.0), r))
        total = sum(q for q, _ in parts)
        zero = torch.zeros_like(parts[0][1])
        if total <= 0.0:
            return sum((r for _, r in parts), zero) / len(parts), frozenset(unsure), peaks
        return sum((r * (q / total) for q, r in parts), zero), frozenset(unsure), peaks

    def _scale_ids(self, st: _State) -> list[int]:
        """Which pyramid levels this step searches (the scale schedule, module docstring)."""
        cfg = self.config
        centre = cfg.num_scales // 2
        n = len(self._levels)
        if st.low_conf or (cfg.scale_schedule == "full" and st.steps % cfg.scale_interval == 0):
            return list(range(n))
        if cfg.scale_schedule == "alternate" and n > 1 and st.steps % cfg.scale_interval == 0:
            sides = [i for i in range(n) if i != centre]
            # Cycle down, up, (further down, further up, ...), wider, taller over successive scale steps.
            order = sorted(sides, key=lambda i: (i >= cfg.num_scales, abs(i - centre), i))
            side = order[(st.steps // cfg.scale_interval) % len(order)]
            return sorted([centre, side])
        return [centre]

    def _phase(self, dy: float, dx: float) -> torch.Tensor:
        """Shift-theorem factor moving a feature map by ``(dy, dx)`` cells (see :func:`shift_spectrum`)."""
        angle = self._ky * dy + self._kx * dx
        return torch.polar(self._ones, angle).to(torch.complex64)

    def _refine_box(self, st: _State, image: npt.NDArray[np.uint8] | None) -> None:
        """Move the size, aspect and centre corrections towards the box net's estimate (module
        docstring, step 6)."""
        if self.box_net is None or st.template is None or image is None:
            return
        cfg = self.config
        box = st.box()
        probe = cfg.box_aspect_probe
        boxes = [box] + ([_with_aspect(box, -probe), _with_aspect(box, probe)] if probe > 0.0 else [])
        out = self.box_net(box_input(st.template, np.stack([box_crop(image, b, self.box_net.config)
                                                            for b in boxes])))
        dx, dy, dw, dh = out[0].tolist()
        step = cfg.box_max_step
        ow = st.box_log[0] + _clip(cfg.box_rate * dw, -step, step)
        oh = st.box_log[1] + _clip(cfg.box_rate * dh, -step, step)
        size = _clip((ow + oh) / 2.0, -cfg.box_authority, cfg.box_authority)
        aspect = _clip((ow - oh) / 2.0, -cfg.box_aspect_authority, cfg.box_aspect_authority)
        if probe > 0.0:
            at_narrow, at_wide = ((out[1:, 2] - out[1:, 3]) / 2.0).tolist()  # each one's aspect answer
            if (at_narrow - at_wide) / (2.0 * probe) < cfg.box_aspect_gain:  # it does not see the shape
                aspect = (st.box_log[0] - st.box_log[1]) / 2.0
        st.box_log = (_clip(size + aspect, math.log(st.min_wh[0] / st.w), math.log(st.max_wh[0] / st.w)),
                      _clip(size - aspect, math.log(st.min_wh[1] / st.h), math.log(st.max_wh[1] / st.h)))
        c, shift = cfg.box_centre_authority, cfg.box_max_shift
        st.box_shift = (_clip(st.box_shift[0] + _clip(cfg.box_rate * dx, -shift, shift), -c, c),
                        _clip(st.box_shift[1] + _clip(cfg.box_rate * dy, -shift, shift), -c, c))

    def _windows(self, st: _State, levels: list[tuple[float, float]]) -> list[Window]:
        pad = 1.0 + self.config.padding
        floor = self.config.min_window_px
        out: list[Window] = []
        for sx, sy in levels:
            ww, wh = max(st.w * pad, floor) * sx, max(st.h * pad, floor) * sy
            out.append((st.cx - ww / 2.0, st.cy - wh / 2.0, ww, wh))
        return out

    def _learn(self, st: _State, spectra: dict[_Branch, torch.Tensor], index: int,
               shift: tuple[float, float], lr: float) -> None:
        """Linear-interpolation update (eq. 15) of every branch model present in ``spectra``.

        A branch whose features are (numerically) zero, e.g. an empty event window at
        initialisation, is skipped so it cannot become an all-zero template; the fused model is
        then skipped too, so it is never a frames-only template in disguise.
        """
        candidates: tuple[_Branch, ...] = ("frames", "events")
        names: list[_Branch] = [name for name in candidates if name in spectra]
        stacked = torch.cat([spectra[name][index:index + 1] for name in names])
        if shift != (0.0, 0.0):
            stacked = stacked * self._phase(-shift[0], -shift[1])
        if "fused" in spectra:
            stacked = torch.cat([stacked, stacked.sum(dim=0, keepdim=True)])
            names.append("fused")
        energy = kernel_energy(stacked)  # (K, H, W//2+1), one call for all branches
        alphaf = self._yf / (energy + self.config.lam)
        totals = energy.flatten(1).sum(dim=1).tolist()
        empty = False
        for i, name in enumerate(names):
            if (name == "fused" and empty) or totals[i] <= _MIN_ENERGY:
                empty = True
                continue
            zf, af = stacked[i:i + 1], alphaf[i]
            old = st.models.get(name)
            if old is None or lr >= 1.0:
                st.models[name] = _Model(zf, af)
            else:
                st.models[name] = _Model(torch.lerp(old.zf, zf, lr), torch.lerp(old.alphaf, af, lr))

    # ------------------------------------------------------------------ protocol
    def initialize(self, obs: Observation, box: BoxPx) -> None:
        """Build the models from the box's neighbourhood in ``obs`` (frame and/or events)."""
        image, events = self._inputs(obs)
        if image is None and events is None:
            raise ValueError(f"{self.name}: the init observation has no input this mode uses")
        if box.w <= 0 or box.h <= 0:
            raise ValueError(f"init box must have a positive size, got {box}")
        img_w, img_h = _image_size(image, events)
        st = _State(
            cx=box.cx, cy=box.cy, w=box.w, h=box.h,
            min_wh=(max(0.2 * box.w, 4.0), max(0.2 * box.h, 4.0)),
            max_wh=(min(float(img_w), 5.0 * box.w), min(float(img_h), 5.0 * box.h)),
        )
        with torch.inference_mode():
            spectra = self._features(image, events, self._windows(st, [(1.0, 1.0)]))
            self._learn(st, spectra, 0, (0.0, 0.0), 1.0)
        if self.box_net is not None and image is not None:
            st.template = box_crop(image, box, self.box_net.config)
        self._state = st
        self.confidence = Confidence(peak=1.0, psr=math.inf)

    def update(self, obs: Observation) -> TrackResult:
        """Track into ``obs``; see the module docstring for the per-step algorithm."""
        st = self._state
        if st is None:
            raise RuntimeError(f"{self.name}: update() called before initialize()")
        cfg = self.config
        self.last_phase_ms = {}
        image, events = self._inputs(obs)
        if image is None and events is None:
            return self._coast(obs, st)
        scale_ids = self._scale_ids(st)
        levels = [self._levels[i] for i in scale_ids]
        windows = self._windows(st, levels)
        with torch.inference_mode():
            spectra = self._features(image, events, windows)
            branch = self._branch(spectra, st.models)
            if branch is None:  # no model yet for the inputs present (e.g. no events at init)
                self._learn(st, spectra, scale_ids.index(cfg.num_scales // 2), (0.0, 0.0), 1.0)
                return self._coast(obs, st)
            resp, unsure, peaks = self._response(spectra, st, branch)
            best_vals = resp.flatten(1).amax(dim=1)
            pen = torch.tensor([self._penalties[i] for i in scale_ids], dtype=best_vals.dtype)
            best = int(torch.argmax(best_vals * pen).item())
            peak = response_peak(resp[best])
            psr = peak_to_sidelobe(resp[best], peak)
            self.confidence = Confidence(peak=peak.value, psr=psr)
            st.steps += 1
            if peak.value < cfg.min_peak or psr < cfg.min_psr:
                st.low_conf = True
                return self._result(obs, st, TrackState.COASTING, peak.value)
            st.low_conf = False
            _, _, ww, wh = windows[best]
            stride = cfg.crop_px / self._feat
            st.cx += peak.dx * stride * ww / cfg.crop_px
            st.cy += peak.dy * stride * wh / cfg.crop_px
            img_w, img_h = _image_size(image, events)
            st.cx = min(max(st.cx, 0.0), float(img_w))
            st.cy = min(max(st.cy, 0.0), float(img_h))
            st.w = min(max(st.w * levels[best][0], st.min_wh[0]), st.max_wh[0])
            st.h = min(max(st.h * levels[best][1], st.min_wh[1]), st.max_wh[1])
            # The crop at the chosen scale is the new window, so its features are at the new scale.
            sure = {k: v for k, v in spectra.items() if not unsure or k not in {*unsure, "fused"}}
            if "frames" in sure or "events" in sure:
                self._learn(st, sure, best, (peak.dy, peak.dx), cfg.interp)
                for b, value in peaks.items():
                    if b in sure:
                        st.remember(b, value)
            if len(scale_ids) > 1 or len(self._levels) == 1:  # with the scale search (step 6)
                self._refine_box(st, image)
        return self._result(obs, st, TrackState.TRACKING, peak.value)

    def _coast(self, obs: Observation, st: _State) -> TrackResult:
        self.confidence = Confidence(peak=0.0, psr=0.0)
        st.low_conf = True
        return self._result(obs, st, TrackState.COASTING, 0.0)

    @staticmethod
    def _result(obs: Observation, st: _State, state: TrackState, score: float) -> TrackResult:
        return TrackResult(t_us=obs.t_us, box=st.box(), score=float(score), state=state)
