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
5. **Move** by the peak times the window/feature ratio; new size = window/(1 + padding) (with
   ``scale_method="filter"``: the pyramid is one level and a DSST-style scale filter,
   :mod:`perception.tracking.scale_filter`, sets the size at the new centre), clipped to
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

Hooks for the long-term layer (:mod:`perception.tracking.longterm`), none of which changes a
step when unused: :meth:`FusionTracker.reposition` moves the search window (centre and size) to
a prior box before the next update without touching the model (the layer's camera-motion
compensation, ``Repositionable``); :attr:`FusionTracker.confidence` is each step's peak and PSR
(``ReportsConfidence``); with :attr:`FusionTracker.defer_learning` set, step 7 of an update is
kept pending until :meth:`FusionTracker.settle` applies it or drops it (the layer's gated
updater; a pending step not settled is applied at the start of the next update, so the models
are the same as without deferral unless something vetoes).

The settings are in :mod:`perception.tracking.fusion_config`, the per-track state in
:mod:`perception.tracking.fusion_state`, the crops and box refinement (steps 2 and 6) in
:mod:`perception.tracking.fusion_box` and the model choice and response (step 4) in
:mod:`perception.tracking.fusion_response`; the public names are re-exported here.
"""

from __future__ import annotations

import math
import time

import numpy as np
import numpy.typing as npt
import torch

from perception.events import EventPacket, voxel_patch
from perception.tracking.box_net import BoxNet
from perception.tracking.dcf import (
    cosine_window,
    gaussian_label,
    kernel_energy,
    peak_to_sidelobe,
    response_peak,
)
from perception.tracking.fusion_box import (
    box_crop,
    crop_frame,
    frame_branch_input,
    fused_spectrum,
    refine_box,
)
from perception.tracking.fusion_config import FusionConfig, OptionError, Range, TrackerMode
from perception.tracking.fusion_net import BranchFeatures, FusionNet, NetConfig
from perception.tracking.fusion_response import branch_response, select_branch
from perception.tracking.fusion_state import Branch, BranchModel, Confidence, FusionState, Window
from perception.tracking.scale_filter import SizeFilters
from perception.types import BoxPx, Modality, Observation, TrackResult, TrackState

_Pending = tuple[dict[Branch, torch.Tensor], int, tuple[float, float], dict[Branch, float]]
"""A model update not applied yet: the spectra it learns from, the crop index, the shift (cells)
and the branch peaks to remember (step 7)."""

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

_MIN_ENERGY = 1e-12
"""Feature energy below which a branch is treated as empty (no template is learnt from it)."""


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
        self._centre = half
        """Index of the unchanged size in ``_levels``."""
        self._sizes: SizeFilters | None = None
        if cfg.scale_method == "filter":  # the filter sets the size: the DCF searches one window
            self._levels, self._penalties, self._centre = [(1.0, 1.0)], [1.0], 0
            self._sizes = SizeFilters(cfg.scale_levels, cfg.scale_ratio, cfg.scale_aspect_levels,
                                      cfg.scale_aspect_ratio, lr=cfg.scale_lr,
                                      min_margin=cfg.scale_min_margin)
        elif cfg.aspect_step > 1.0:
            a = math.sqrt(cfg.aspect_step)
            self._levels += [(a, 1.0 / a), (1.0 / a, a)]
            self._penalties += [cfg.scale_penalty] * 2
        self._p = cfg.frame_weight if cfg.mode == "combined*" else 1.0
        self._state: FusionState | None = None
        self.confidence = Confidence(peak=0.0, psr=0.0)
        """The last step's response peak and PSR (``(1, inf)`` after :meth:`initialize`, ``(0, 0)``
        on a step without input)."""
        self.defer_learning = False
        """Keep each update's model update pending until :meth:`settle` (module docstring)."""
        self.last_response: npt.NDArray[np.float32] | None = None
        """The last update's response map at its chosen level (feature cells, peak = the move;
        for diagnosis, e.g. ``flightsvc eval-loss``), ``None`` before one."""
        self._pending: _Pending | None = None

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
    ) -> dict[Branch, torch.Tensor]:
        """Windowed spectra per available branch (and fused) for the given search windows."""
        crop = self.config.crop_px
        frames_t = voxels_t = hand = None
        if image is not None:
            frames_t, hand = frame_branch_input(image, windows, self.config, self._feat)
        if events is not None:
            t0 = time.perf_counter()
            t_range = (events.t0_us, max(events.t0_us, events.t1_us - 1))
            vox = voxel_patch(events.events, events.width, events.height, windows, crop,
                              num_bins=self.config.num_bins, t_range=t_range)
            # No event in any window (e.g. the first frame of a recording, whose packet is empty):
            # the event branch has nothing to match or learn, so it sits this step out; a learned
            # net's biases would otherwise turn the zero grid into a template of nothing.
            voxels_t = torch.from_numpy(vox) if vox.any() else None
            self.last_phase_ms["voxelise"] = (self.last_phase_ms.get("voxelise", 0.0)
                                              + (time.perf_counter() - t0) * 1e3)
        feats = (self.net(frames_t, voxels_t, self._p) if frames_t is not None or voxels_t is not None
                 else BranchFeatures(None, None))
        spectra: dict[Branch, torch.Tensor] = {}
        frame_feats = feats.frames if hand is None else (
            hand if feats.frames is None else torch.cat([feats.frames, hand], dim=1))
        if frame_feats is not None:
            spectra["frames"] = torch.fft.rfft2(frame_feats * self._window)
        if feats.events is not None:
            spectra["events"] = torch.fft.rfft2(feats.events * self._window)
        # Response fusion keeps no fused model, so it needs no fused spectrum either.
        if "frames" in spectra and feats.events is not None and self.config.fusion == "features":
            spectra["fused"] = fused_spectrum(spectra["frames"], spectra["events"],
                                              self.config.frame_features != "hog")
        return spectra

    def _scale_ids(self, st: FusionState) -> list[int]:
        """Which pyramid levels this step searches (the scale schedule, module docstring)."""
        cfg = self.config
        n, centre = len(self._levels), self._centre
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

    def _windows(self, st: FusionState, levels: list[tuple[float, float]]) -> list[Window]:
        pad = 1.0 + self.config.padding
        floor = self.config.min_window_px
        out: list[Window] = []
        for sx, sy in levels:
            ww, wh = max(st.w * pad, floor) * sx, max(st.h * pad, floor) * sy
            out.append((st.cx - ww / 2.0, st.cy - wh / 2.0, ww, wh))
        return out

    def _learn(self, st: FusionState, spectra: dict[Branch, torch.Tensor], index: int,
               shift: tuple[float, float], lr: float) -> None:
        """Linear-interpolation update (eq. 15) of every branch model present in ``spectra``.

        A branch whose features are (numerically) zero is skipped so it cannot become an all-zero
        template; the fused model is then skipped too, so it is never a frames-only template in
        disguise. (An empty event window never gets here: :meth:`_features` drops it.)
        """
        candidates: tuple[Branch, ...] = ("frames", "events")
        names: list[Branch] = [name for name in candidates if name in spectra]
        parts = [spectra[name][index:index + 1] for name in names]  # branches may differ in channels
        if shift != (0.0, 0.0):
            phase = self._phase(-shift[0], -shift[1])
            parts = [part * phase for part in parts]
        if "fused" in spectra:
            parts.append(fused_spectrum(parts[0], parts[1], self.config.frame_features != "hog"))
            names.append("fused")
        empty = False
        for name, zf in zip(names, parts, strict=True):
            energy = kernel_energy(zf)[0]
            if (name == "fused" and empty) or float(energy.sum()) <= _MIN_ENERGY:
                empty = True
                continue
            af = self._yf / (energy + self.config.lam)
            old = st.models.get(name)
            if old is None or lr >= 1.0:
                st.models[name] = BranchModel(zf, af)
            else:
                st.models[name] = BranchModel(torch.lerp(old.zf, zf, lr), torch.lerp(old.alphaf, af, lr))

    def _apply(self, st: FusionState, pending: _Pending) -> None:
        """Step 7 of an update: learn from the step's confident branches, remember their peaks."""
        spectra, index, shift, peaks = pending
        self._learn(st, spectra, index, shift, self.config.interp)
        for b, value in peaks.items():
            if b in spectra:
                st.remember(b, value)

    @property
    def search_window(self) -> Window | None:
        """The window ``(x0, y0, w, h)`` the next update searches at the unchanged size (image
        pixels), ``None`` before :meth:`initialize`."""
        if self._state is None:
            return None
        return self._windows(self._state, [(1.0, 1.0)])[0]

    # ------------------------------------------------------------------ long-term hooks
    def reposition(self, box: BoxPx) -> None:
        """Search around ``box`` (pixels; a *reported* box, e.g. the last one moved by the camera
        motion) on the next update, without relearning: the DCF's box is scaled by the size ratio
        of ``box`` to the last reported box per axis (within the track's size limits) and moved so
        that the reported box, the box net's corrections kept, is ``box`` (the search window
        follows it). The models are not touched. Does nothing before :meth:`initialize` or for an
        empty box."""
        st = self._state
        if st is None or box.w <= 0.0 or box.h <= 0.0:
            return
        now = st.box()
        st.w = min(max(st.w * box.w / now.w, st.min_wh[0]), st.max_wh[0])
        st.h = min(max(st.h * box.h / now.h, st.min_wh[1]), st.max_wh[1])
        w, h = st.w * math.exp(st.box_log[0]), st.h * math.exp(st.box_log[1])
        st.cx = box.cx - st.box_shift[0] * w
        st.cy = box.cy - st.box_shift[1] * h

    def settle(self, learn: bool) -> None:
        """Apply (``learn``) or drop the model update the last update kept pending
        (:attr:`defer_learning`); nothing pending: nothing to do."""
        pending, self._pending = self._pending, None
        if pending is not None and learn and self._state is not None:
            with torch.inference_mode():
                self._apply(self._state, pending)

    # ------------------------------------------------------------------ protocol
    def initialize(self, obs: Observation, box: BoxPx) -> None:
        """Build the models from the box's neighbourhood in ``obs`` (frame and/or events)."""
        image, events = self._inputs(obs)
        if image is None and events is None:
            raise ValueError(f"{self.name}: the init observation has no input this mode uses")
        if box.w <= 0 or box.h <= 0:
            raise ValueError(f"init box must have a positive size, got {box}")
        img_w, img_h = _image_size(image, events)
        self._pending = None
        st = FusionState(
            cx=box.cx, cy=box.cy, w=box.w, h=box.h,
            min_wh=(max(0.2 * box.w, 4.0), max(0.2 * box.h, 4.0)),
            max_wh=(min(float(img_w), 5.0 * box.w), min(float(img_h), 5.0 * box.h)),
        )
        with torch.inference_mode():
            spectra = self._features(image, events, self._windows(st, [(1.0, 1.0)]))
            self._learn(st, spectra, 0, (0.0, 0.0), 1.0)
        if self._sizes is not None:
            self._sizes.initialize(image, events, (st.cx, st.cy, st.w, st.h))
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
        self.settle(True)  # an update left pending and not vetoed
        image, events = self._inputs(obs)
        if image is None and events is None:
            return self._coast(obs, st)
        scale_ids = self._scale_ids(st)
        levels = [self._levels[i] for i in scale_ids]
        windows = self._windows(st, levels)
        with torch.inference_mode():
            spectra = self._features(image, events, windows)
            branch = select_branch(spectra, st.models, cfg.fusion)
            if branch is None:  # no model yet for the inputs present (e.g. no events at init)
                self._learn(st, spectra, scale_ids.index(self._centre), (0.0, 0.0), 1.0)
                return self._coast(obs, st)
            resp, unsure, peaks = branch_response(spectra, st, branch, cfg, self._feat)
            best_vals = resp.flatten(1).amax(dim=1)
            pen = torch.tensor([self._penalties[i] for i in scale_ids], dtype=best_vals.dtype)
            best = int(torch.argmax(best_vals * pen).item())
            peak = response_peak(resp[best])
            self.last_response = resp[best].numpy()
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
            if self._sizes is not None:
                fx, fy = self._sizes.update(image, events, (st.cx, st.cy, st.w, st.h))
            else:
                fx, fy = levels[best]
            st.w = min(max(st.w * fx, st.min_wh[0]), st.max_wh[0])
            st.h = min(max(st.h * fy, st.min_wh[1]), st.max_wh[1])
            # The crop at the chosen scale is the new window, so its features are at the new scale.
            sure = {k: v for k, v in spectra.items() if not unsure or k not in {*unsure, "fused"}}
            if "frames" in sure or "events" in sure:
                pending: _Pending = (sure, best, (peak.dy, peak.dx), peaks)
                if self.defer_learning:
                    self._pending = pending
                else:
                    self._apply(st, pending)
            if len(scale_ids) > 1 or len(self._levels) == 1:  # with the scale search (step 6)
                refine_box(st, image, self.box_net, cfg)
        return self._result(obs, st, TrackState.TRACKING, peak.value)

    def _coast(self, obs: Observation, st: FusionState) -> TrackResult:
        self.confidence = Confidence(peak=0.0, psr=0.0)
        st.low_conf = True
        return self._result(obs, st, TrackState.COASTING, 0.0)

    @staticmethod
    def _result(obs: Observation, st: FusionState, state: TrackState, score: float) -> TrackResult:
        return TrackResult(t_us=obs.t_us, box=st.box(), score=float(score), state=state)
