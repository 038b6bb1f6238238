"""A DSST-style 1-D correlation filter over box sizes (Danelljan et al., BMVC 2014; fDSST, TPAMI 2017).

The fusion tracker's translation filter finds *where* the target is; this filter finds *how big*
it is, from the image alone, with no knowledge of what the target looks like in the simulator
(the box net's weakness, issue 15). Per step:

1. **Samples**: the box at the current centre times each of ``L`` level factors ``(fx, fy)``
   (scale: ``step^n``, ``n = -(L-1)/2 … (L-1)/2``; aspect: ``ratio^(±n/2)`` at constant area) is
   resampled to one fixed model size (area ``model_area`` px, the first box's aspect), each level
   gives one feature vector: gradient-orientation histograms on ``cell`` px cells, normalised by
   the gradient energy of the 3x3 neighbouring cells and clipped (HOG-like, as fHOG), plus the
   cell's standardised mean intensity. A Hann window over the levels weighs them (DSST).
2. **Response**: ``y = IFFT_n( Σ_d A_d · Z_d / (B + λ) )`` with ``A = G·conj(F)`` and
   ``B = Σ_d |F_d|²`` (a multi-channel MOSSE over the level axis), ``G`` the FFT of a Gaussian over
   the levels (``sigma = sigma_factor·sqrt(L)`` levels). The peak, refined by a parabola through
   its neighbours, is the size change; :class:`ScaleEstimate` also carries the peak's margin over
   the unchanged size, the evidence for a change.
3. **Learning** (eq. of DSST, linear interpolation with ``lr``) from samples at the new size.

Pure numpy + OpenCV on one gray image (a frame, or an event-count image on events-only input).
One step takes one sample set (the learning reuses the estimate's samples, shifted by the chosen
level): about 1.5 ms at 33 levels of a 512 px model on this VM, which doubled the fusion tracker's
median update on the real train split (2.4 → 4.8 ms, session 12).

Measured in session 12 (docs/TRACKER.md): it follows scale on textured targets but not on targets
of a few pixels (thermal drones) or a pedestrian walking away, so it is an option
(``scale.method=filter``), not the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.events import EventPacket, count_frame
from perception.tracking.hog import cell_features

__all__ = ["Gray", "ScaleEstimate", "ScaleFilter", "SizeFilters", "aspect_factors", "filter_image",
           "level_features", "scale_factors"]

_EPS = 1e-6
Gray = npt.NDArray[np.float32]
"""A gray float image (frame or event-count image)."""


def scale_factors(levels: int, step: float) -> npt.NDArray[np.float64]:
    """``(levels, 2)`` per-axis factors of a symmetric scale pyramid ``step^n`` (odd ``levels``)."""
    n = np.arange(levels) - levels // 2
    s = float(step) ** n
    return np.stack([s, s], axis=1)


def aspect_factors(levels: int, ratio: float) -> npt.NDArray[np.float64]:
    """``(levels, 2)`` factors that change the aspect ``w/h`` by ``ratio^n`` at constant area."""
    n = np.arange(levels) - levels // 2
    a = float(ratio) ** (n / 2.0)
    return np.stack([a, 1.0 / a], axis=1)


@dataclass(frozen=True, slots=True)
class ScaleEstimate:
    """One response of the filter: the per-axis size factor and the evidence for it."""

    fx: float
    fy: float
    level: float
    """Fractional index of the peak, ``0`` = the unchanged size (negative: smaller/narrower)."""
    margin: float
    """``(peak - response at the unchanged size) / peak`` (0 when the peak is the unchanged size;
    near 0 when the response is flat, i.e. no evidence either way)."""


def _model_size(w: float, h: float, area: int, cell: int) -> tuple[int, int]:
    """Sample size (pixels, multiples of ``cell``, ≥ 2 cells per side) of about ``area`` px with
    the aspect of ``w x h``."""
    k = math.sqrt(area / max(w * h, _EPS))
    mw = max(2, round(w * k / cell)) * cell
    mh = max(2, round(h * k / cell)) * cell
    return mw, mh


def _hann(n: int) -> npt.NDArray[np.float64]:
    if n == 1:
        return np.ones(1)
    return 0.5 - 0.5 * np.cos(2.0 * math.pi * (np.arange(n) + 1) / (n + 1))


def level_features(stack: npt.NDArray[np.float32], cell: int) -> npt.NDArray[np.float64]:
    """HOG-like features (:func:`perception.tracking.hog.cell_features`) of each ``(H, W)``
    sample in ``stack`` (``(L, H, W)`` gray float) → ``(L, D)``."""
    return cell_features(stack, cell).reshape(len(stack), -1)


class ScaleFilter:
    """The 1-D level filter (module docstring) over the level factors ``factors`` (``(L, 2)``,
    odd ``L``, the unchanged size in the middle)."""

    def __init__(self, factors: npt.NDArray[np.float64], *, lr: float = 0.025, lam: float = 0.01,
                 sigma_factor: float = 0.25, model_area: int = 512, cell: int = 4) -> None:
        levels = len(factors)
        if levels % 2 == 0 or factors.shape != (levels, 2):
            raise ValueError(f"factors must be (L, 2) with odd L, got {factors.shape}")
        self.factors = np.asarray(factors, dtype=np.float64)
        self.lr, self.lam, self.cell, self.model_area = lr, lam, cell, model_area
        sigma = sigma_factor * math.sqrt(levels)
        n = np.arange(levels) - levels // 2
        label = np.exp(-0.5 * n.astype(np.float64) ** 2 / sigma ** 2)
        self._gf = np.fft.fft(label)  # peak at the middle level: the unchanged size
        self._window = _hann(levels)[:, None]
        self._size: tuple[int, int] | None = None
        self._num: npt.NDArray[np.complex128] | None = None
        self._den: npt.NDArray[np.float64] | None = None
        self._last: npt.NDArray[np.float64] | None = None
        """The features of the last sample set (before the level window)."""

    @property
    def ready(self) -> bool:
        return self._num is not None

    def reset(self) -> None:
        """Forget the filter (a new track)."""
        self._num = self._den = self._last = None

    def samples(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> npt.NDArray[np.float32]:
        """``(L, H, W)`` resampled boxes ``(w·fx, h·fy)`` around ``(cx, cy)`` at the model size.

        Where the smallest level still shrinks the image, the region of the largest level is first
        area-averaged to the smallest level's resolution (so no level aliases by more than the
        factors' spread); each level is then a bilinear warp of that patch (replicated border)."""
        assert self._size is not None
        mw, mh = self._size
        fmin, fmax = self.factors.min(axis=0), self.factors.max(axis=0)
        kx, ky = min(1.0, mw / (w * fmin[0])), min(1.0, mh / (h * fmin[1]))
        src, ucx, ucy = gray, cx, cy
        if kx < 1.0 or ky < 1.0:
            rw, rh = math.ceil(w * fmax[0]) + 2, math.ceil(h * fmax[1]) + 2
            # patch (j, i) = image (cx - (rw - 1) / 2 + j, ...)
            patch = cv2.getRectSubPix(gray, (rw, rh), (cx, cy))
            size = (max(2, round(rw * kx)), max(2, round(rh * ky)))
            src = np.asarray(cv2.resize(patch, size, interpolation=cv2.INTER_AREA), np.float32)
            kx, ky = src.shape[1] / rw, src.shape[0] / rh
            ucx, ucy = rw / 2.0 * kx - 0.5, rh / 2.0 * ky - 0.5  # the centre in ``src``
        else:
            kx = ky = 1.0
        out = np.empty((len(self.factors), mh, mw), dtype=np.float32)
        for i, (fx, fy) in enumerate(self.factors):
            ax, ay = mw / (w * fx * kx), mh / (h * fy * ky)
            m = np.array([[ax, 0.0, (mw - 1) / 2.0 - ax * ucx], [0.0, ay, (mh - 1) / 2.0 - ay * ucy]])
            out[i] = cv2.warpAffine(src, m, (mw, mh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out

    def _spectrum(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> npt.NDArray[np.complex128]:
        self._last = level_features(self.samples(gray, cx, cy, w, h), self.cell)
        spectrum: npt.NDArray[np.complex128] = np.fft.fft(self._last * self._window, axis=0)
        return spectrum

    def initialize(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> None:
        """Start a track: the model size from the box, the filter from its samples."""
        self._size = _model_size(w, h, self.model_area, self.cell)
        self._num = None
        self.learn(gray, cx, cy, w, h)

    def learn(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> None:
        """Blend the samples around the (new) box into the filter (the first call sets it)."""
        self._blend(self._spectrum(gray, cx, cy, w, h))

    def learn_shifted(self, level: float) -> None:
        """Learn from the last :meth:`estimate`'s samples as if taken at the size it chose:
        level ``j`` at the new size is level ``j + level`` at the old one (rounded to whole
        levels, the end levels repeated), which saves a second sample set per step."""
        if self._last is None:
            raise RuntimeError("ScaleFilter.learn_shifted() before a sample set")
        n = len(self._last)
        index = np.clip(np.arange(n) + round(level), 0, n - 1)
        self._blend(np.fft.fft(self._last[index] * self._window, axis=0))

    def _blend(self, f: npt.NDArray[np.complex128]) -> None:
        num = self._gf[:, None] * np.conj(f)
        den = (f.real ** 2 + f.imag ** 2).sum(axis=1)
        if self._num is None or self._den is None:
            self._num, self._den = num, den
        else:
            self._num = (1.0 - self.lr) * self._num + self.lr * num
            self._den = (1.0 - self.lr) * self._den + self.lr * den

    def response(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> npt.NDArray[np.float64]:
        """The filter's response over the levels (index ``L // 2`` = unchanged size)."""
        if self._num is None or self._den is None:
            raise RuntimeError("ScaleFilter.response() before initialize()")
        z = self._spectrum(gray, cx, cy, w, h)
        resp: npt.NDArray[np.float64] = np.fft.ifft((self._num * z).sum(axis=1) / (self._den + self.lam)).real
        return resp

    def estimate(self, gray: Gray, cx: float, cy: float, w: float, h: float) -> ScaleEstimate:
        """The size change the response peak says (parabolic sub-level refinement; module docstring)."""
        resp = self.response(gray, cx, cy, w, h)
        levels = len(resp)
        centre = levels // 2
        i = int(np.argmax(resp))
        offset = 0.0
        if 0 < i < levels - 1:
            a, b, c = resp[i - 1], resp[i], resp[i + 1]
            denom = a - 2.0 * b + c
            if denom < 0.0:
                offset = float(np.clip(0.5 * (a - c) / denom, -0.5, 0.5))
        pos = i + offset
        # Interpolate the factors in log space at the fractional level.
        logs = np.log(self.factors)
        lo = math.floor(pos)
        hi = min(lo + 1, levels - 1)
        t = pos - lo
        fx, fy = np.exp((1.0 - t) * logs[lo] + t * logs[hi])
        peak = float(resp[i])
        margin = 0.0 if peak <= 0.0 else float((peak - resp[centre]) / peak)
        return ScaleEstimate(fx=float(fx), fy=float(fy), level=pos - centre, margin=margin)


def filter_image(image: npt.NDArray[np.uint8] | None, events: EventPacket | None) -> Gray | None:
    """The gray float image the size filters read: the frame (BGR converted), else the packet's
    event-count image (ON + OFF per pixel, square-root compressed, lightly blurred so that a sparse
    edge still gives gradients); ``None`` when there is neither."""
    if image is not None:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        return gray.astype(np.float32)
    if events is None:
        return None
    counts = count_frame(events.events, events.width, events.height).sum(axis=0).astype(np.float32)
    return np.asarray(cv2.GaussianBlur(np.sqrt(counts) * 64.0, (0, 0), 1.0), np.float32)


class SizeFilters:
    """The fusion tracker's size estimate with ``scale_method="filter"``: a :class:`ScaleFilter`
    over ``levels`` scales, then (``aspect_levels > 1``) one over the aspect ratio at the new
    scale. A change is taken only when its peak's margin over the unchanged size is at least
    ``min_margin``; each filter learns at the size it chose."""

    def __init__(self, levels: int, ratio: float, aspect_levels: int, aspect_ratio: float, *,
                 lr: float, min_margin: float) -> None:
        self.filters = [ScaleFilter(scale_factors(levels, ratio), lr=lr)]
        if aspect_levels > 1:
            self.filters.append(ScaleFilter(aspect_factors(aspect_levels, aspect_ratio), lr=lr))
        self.min_margin = min_margin

    def initialize(self, image: npt.NDArray[np.uint8] | None, events: EventPacket | None,
                   box: tuple[float, float, float, float]) -> None:
        """Start the filters on the box ``(cx, cy, w, h)``; without any input they stay unready."""
        gray = filter_image(image, events)
        for f in self.filters:
            if gray is None:
                f.reset()
            else:
                f.initialize(gray, *box)

    def update(self, image: npt.NDArray[np.uint8] | None, events: EventPacket | None,
               box: tuple[float, float, float, float]) -> tuple[float, float]:
        """The per-axis size factors for the box ``(cx, cy, w, h)`` (centre already moved), each
        filter learning at its choice; ``(1, 1)`` without input. A filter that has not seen an
        input yet starts on this one."""
        gray = filter_image(image, events)
        if gray is None:
            return 1.0, 1.0
        cx, cy, w, h = box
        fx = fy = 1.0
        for f in self.filters:
            if not f.ready:
                f.initialize(gray, cx, cy, w * fx, h * fy)
                continue
            est = f.estimate(gray, cx, cy, w * fx, h * fy)
            level = est.level if est.margin >= self.min_margin else 0.0
            if level:
                fx, fy = fx * est.fx, fy * est.fy
            f.learn_shifted(level)
        return fx, fy
