"""Online search-region enhancement (seed A, sections 2.1-2.2, run where it pays).

Per frame, :class:`RegionEnhancer` takes the tracker's search region (the last box times
``context`` per axis) and

1. scores the region's visibility in the current frame and in the frames of the window (the last
   ``window`` frames, seed A: ~7 frames ≈ 350 ms) at the same pixels;
2. runs seed A's selection (:func:`~perception.enhance.visibility.select_pairs`, P and eta) over the
   window; the current frame is enhanced only when it is an objective and its normalised visibility
   (over the window's best) is below ``low_visibility`` — most frames cost only step 1;
3. maps key points from the chosen reference frame to the current one (``keypoints``: ``events``,
   Harris corners of event frames between the two; ``random`` and ``rgb``, seed A's ablation guides),
   warps the reference crop onto the current one (:mod:`perception.enhance.align`);
4. repairs the crop (``method``: ``classical`` or ``unet``) and writes it back into a copy of the
   frame (a BGR frame gets the repaired gray in all three channels: the trackers read gray).

When the whole window is badly exposed (a slow dusk, a long tunnel: no frame in it is better), the
region is toned (:func:`~perception.enhance.classical.match_histogram`, no alignment) to the
*anchor*, the last view of the region whose visibility was at least ``anchor_renew`` times the
anchor's (the first frame of the track to begin with), if the current one is below
``low_visibility`` of it. This is an extension of seed A, whose window always held a good frame.

The window keeps references to the observations (frames and event packets are not copied).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.enhance.align import Aligned, align_reference, keypoint_map
from perception.enhance.classical import classical_enhance, match_histogram
from perception.enhance.keypoints import KeyPoints, event_harris, random_events, rgb_harris
from perception.enhance.unet import EnhanceNet
from perception.enhance.visibility import Region, crop_gray, select_pairs, visibility
from perception.tracking.fusion_config import EnhanceMethod, KeypointGuide
from perception.types import BoxPx, Frame, Observation

__all__ = ["EnhanceConfig", "Enhancement", "RegionEnhancer", "WindowPair", "net_input", "paste_luma"]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class EnhanceConfig:
    """Settings of :class:`RegionEnhancer` (module docstring)."""

    method: EnhanceMethod = "classical"
    keypoints: KeypointGuide = "events"
    window: int = 7
    low_visibility: float = 0.5
    eta: float = 0.1
    max_iterations: int = 10
    context: float = 3.5
    min_region_px: int = 32
    groups_per_frame: int = 2
    radius_px: float = 6.0
    sigma_px: float = 2.0
    anchor_renew: float = 0.8
    anchor: bool = False
    """Tone the region to the anchor when the window holds no good frame (module docstring)."""
    min_keypoints: int = 3
    align_scale: float = 2.0
    align_min_px: int = 64
    event_scale: int = 2
    """Event frames of alignment regions of at least ``event_scale_from_px`` px (the larger side)
    are binned into ``event_scale``² px cells (:func:`event_harris`'s ``scale``)."""
    event_scale_from_px: int = 128
    quick_skip: float = 0.8
    """A frame whose region's visibility is at least this fraction of the best the window's frames
    had at their own regions (when each was the current frame) needs no repair: the window's
    crops at the current region are scored only otherwise (``inf``: always score them). Above
    ``low_visibility``, so that a region which moved does not hide a degraded frame."""

    def __post_init__(self) -> None:
        if self.window < 2 or self.max_iterations < 1 or self.groups_per_frame < 1 or self.min_region_px < 8 \
                or self.event_scale < 1 or not self.quick_skip > 0:
            raise ValueError(f"bad enhancement settings {self}")
        if not (0.0 < self.low_visibility <= 1.0 and 0.0 <= self.eta < 1.0 and self.context > 0
                and self.radius_px > 0 and self.sigma_px > 0):
            raise ValueError(f"bad enhancement settings {self}")


@dataclass(frozen=True, slots=True, eq=False)
class Enhancement:
    """What one enhanced frame got: the region, the reference's time, the key points used, the
    crop before and after (gray [0, 1]), normalised visibility before, and the time it took."""

    region: Region
    reference_t_us: int
    keypoints: int
    before: F32
    after: F32
    visibility: float
    ms: float


@dataclass(frozen=True, slots=True, eq=False)
class WindowPair:
    """A degraded search region and its reference from the window, aligned: what the repair gets."""

    region: Region
    current: F32
    aligned: Aligned
    keypoints: KeyPoints
    reference_t_us: int
    visibility: float
    """The current region's visibility over the window's best."""


@dataclass(frozen=True, slots=True, eq=False)
class _Seen:
    t_us: int
    image: npt.NDArray[np.uint8]
    events: npt.NDArray[np.void] | None
    visibility: float | None
    """The visibility of its search region when it was the current frame (``None``: not scored)."""


def net_input(objective: F32, aligned: Aligned, kp: KeyPoints, size_px: int) -> torch.Tensor:
    """The U-Net's ``(1, 4, S, S)`` input for one crop (resized to ``size_px``)."""
    h, w = objective.shape
    kmap = keypoint_map(kp, (h, w))
    planes = [objective, aligned.image, aligned.valid, kmap]
    if (h, w) != (size_px, size_px):
        interp = cv2.INTER_AREA if h > size_px else cv2.INTER_LINEAR
        planes = [np.asarray(cv2.resize(p, (size_px, size_px), interpolation=interp), np.float32)
                  for p in planes]
    return torch.from_numpy(np.stack(planes)[None].astype(np.float32))


class RegionEnhancer:
    """Stateful per-track enhancer (module docstring); :meth:`reset` at each new track."""

    def __init__(self, config: EnhanceConfig | None = None, net: EnhanceNet | None = None) -> None:
        self.config = config if config is not None else EnhanceConfig()
        if self.config.method == "unet" and net is None:
            raise ValueError("the unet enhancement needs a net (the shipped weights)")
        self.net = net
        self._seen: collections.deque[_Seen] = collections.deque(maxlen=self.config.window)
        self.last: Enhancement | None = None
        """The last enhancement made (``None`` until one is)."""
        self.enhanced_frames = 0
        self._anchor: tuple[int, float, F32] | None = None
        """(time, visibility, crop) of the last good view of the search region."""

    def reset(self) -> None:
        self._seen.clear()
        self.last = None
        self.enhanced_frames = 0
        self._anchor = None

    def region(self, box: BoxPx, width: int, height: int) -> Region:
        c = self.config
        return Region.around(box.cx, box.cy, box.w * c.context, box.h * c.context, width, height,
                             c.min_region_px)

    def __call__(self, obs: Observation, box: BoxPx | None) -> Observation:
        """``obs`` with its search region repaired when it needs it (else ``obs`` itself); the
        observation joins the window either way (unrepaired)."""
        frame = obs.frame
        if frame is None:
            return obs
        scored: list[float] = []
        try:
            if box is None or self.config.method == "off":
                return obs
            return self._enhance(obs, frame, box, scored)
        finally:
            self.observe(obs, scored[0] if scored else None)

    def observe(self, obs: Observation, visibility: float | None = None) -> None:
        """Add ``obs`` to the window (frames only) without repairing anything; ``visibility``: its
        search region's, if scored."""
        if obs.frame is not None:
            events = None if obs.events is None else obs.events.events
            self._seen.append(_Seen(obs.t_us, obs.frame.image, events, visibility))

    def window_pair(self, obs: Observation, box: BoxPx) -> WindowPair | None:
        """The reference the window would repair ``obs``'s search region from, aligned (steps 1-3),
        or ``None`` when the region needs no repair from the window; changes nothing."""
        if obs.frame is None:
            return None
        region = self.region(box, obs.frame.width, obs.frame.height)
        current = crop_gray(obs.frame.image, region)
        return self._window_pair(obs, region, current, visibility(current, self.config.sigma_px))

    def _window_pair(self, obs: Observation, region: Region, current: F32, v_now: float) -> WindowPair | None:
        cfg = self.config
        if not self._seen:
            return None
        known = [s.visibility for s in self._seen if s.visibility is not None]
        if len(known) == len(self._seen) and v_now >= cfg.quick_skip * max(known):
            return None
        crops = [crop_gray(s.image, region) for s in self._seen]
        scores = [visibility(c, cfg.sigma_px) for c in crops] + [v_now]
        best = max(scores)
        if best <= 0 or v_now / best >= cfg.low_visibility:
            return None
        pairs = select_pairs(scores, max_iterations=cfg.max_iterations, eta=cfg.eta)
        ref_index = next((p.reference for p in pairs if p.objective == len(scores) - 1), None)
        if ref_index is None:
            return None
        ref = self._seen[ref_index]
        kp = self._keypoints(obs, region, ref, ref_index)
        if len(kp) < cfg.min_keypoints:
            return None  # no motion to align by: a reference at the wrong place does harm
        return WindowPair(region, current, align_reference(crops[ref_index], kp), kp, ref.t_us, v_now / best)

    def _enhance(self, obs: Observation, frame: Frame, box: BoxPx, scored: list[float]) -> Observation:
        """``obs`` repaired (or itself); the region's visibility is appended to ``scored``."""
        start = time.perf_counter()
        cfg = self.config
        region = self.region(box, frame.width, frame.height)
        current = crop_gray(frame.image, region)
        v_now = visibility(current, cfg.sigma_px)
        scored.append(v_now)
        anchor = self._anchor
        if anchor is None or v_now >= cfg.anchor_renew * anchor[1]:
            self._anchor = (obs.t_us, v_now, current)
        pair = self._window_pair(obs, region, current, v_now)
        if pair is not None:
            after, ref_t, rel = self._repair(pair), pair.reference_t_us, pair.visibility
            n_kp = len(pair.keypoints)
        elif cfg.anchor and anchor is not None and anchor[1] > 0 and v_now / anchor[1] < cfg.low_visibility:
            # the whole window is badly exposed (a slow dusk, a long tunnel): tone only, to the
            # last good view of this region (not aligned: its time may be long ago)
            after, ref_t, n_kp, rel = match_histogram(current, anchor[2]), anchor[0], 0, v_now / anchor[1]
        else:
            return obs
        self.last = Enhancement(region, ref_t, n_kp, current, after, rel, (time.perf_counter() - start) * 1e3)
        self.enhanced_frames += 1
        return replace(obs, frame=replace(frame, image=paste_luma(frame.image, region, after)))

    def _keypoints(self, obs: Observation, region: Region, ref: _Seen, ref_index: int) -> KeyPoints:
        """Key points in ``region``'s coordinates, found over the larger alignment region around it
        (``align_scale`` times it, at least ``align_min_px``: a small target's region holds too few
        corners to fit a motion to; points outside ``region`` still constrain the fit)."""
        cfg = self.config
        frame = obs.frame
        assert frame is not None
        cx, cy = region.x0 + region.w / 2.0, region.y0 + region.h / 2.0
        side_w = max(region.w * cfg.align_scale, cfg.align_min_px)
        side_h = max(region.h * cfg.align_scale, cfg.align_min_px)
        area = Region.around(cx, cy, side_w, side_h, frame.width, frame.height, cfg.min_region_px)
        if cfg.keypoints == "rgb":
            kp = rgb_harris(crop_gray(ref.image, area), crop_gray(frame.image, area), radius=cfg.radius_px)
        else:
            chunks = [s.events for s in list(self._seen)[ref_index + 1:] if s.events is not None]
            if obs.events is not None:
                chunks.append(obs.events.events)
            if not chunks:
                return KeyPoints.empty()
            if cfg.keypoints == "random":
                kp = random_events(chunks, area, ref.t_us, obs.t_us, seed=obs.t_us & 0xFFFF)
            else:
                frames_apart = len(self._seen) - ref_index  # frame intervals from the reference to now
                groups = max(2, cfg.groups_per_frame * frames_apart)
                scale = cfg.event_scale if max(area.w, area.h) >= cfg.event_scale_from_px else 1
                kp = event_harris(chunks, area, ref.t_us, obs.t_us, groups=groups, radius=cfg.radius_px,
                                  scale=scale)
        shift = np.array([region.x0 - area.x0, region.y0 - area.y0], np.float32)
        return KeyPoints(kp.ref - shift, kp.obj - shift)

    def _repair(self, pair: WindowPair) -> F32:
        if self.config.method == "classical" or self.net is None:
            return classical_enhance(pair.current, pair.aligned)
        size = self.net.config.size_px
        with torch.inference_mode():
            out = self.net(net_input(pair.current, pair.aligned, pair.keypoints, size))[0, 0].numpy()
        h, w = pair.current.shape
        if (h, w) != (size, size):
            out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
        return np.asarray(np.clip(out, 0.0, 1.0), np.float32)


def paste_luma(image: npt.NDArray[np.uint8], region: Region, crop: F32) -> npt.NDArray[np.uint8]:
    """``image`` with ``region`` given the repaired gray ``crop`` (0..1): a colour frame keeps its
    chroma there (the luma Y of YCrCb replaced, Cr/Cb kept), so a tracker on colour still sees it."""
    out = image.copy()
    u8 = np.clip(crop * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if out.ndim == 2:
        out[region.slices] = u8
        return out
    ycc = cv2.cvtColor(np.ascontiguousarray(out[region.slices]), cv2.COLOR_BGR2YCrCb)
    ycc[..., 0] = u8
    out[region.slices] = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)
    return out
