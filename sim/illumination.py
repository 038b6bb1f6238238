"""HDR illumination programs: radiance as a function of time and pixel.

The scene radiance is linear (a mid-grey surface under the nominal sun is ``0.18``) and really
high dynamic range: the dark ends of the programs reach ~0.001-0.01, glare ~10-100.

Seed A's protocol (Event-Assisted Object Tracking on High-Speed Drones in Harsh Illumination,
Sec. 3) says only: *"We let the luminance vary linearly, quadratically, or exponentially across
the frames, and the image contrast undergoes a linear change with different slopes."* It gives
no equations, so the parametrisation is ours. With ``s = clip((t - t_start) / duration, 0, 1)``
the normalised time and ``g0 = gain_start``, ``g1 = gain_end``:

* ``LUMINANCE_LINEAR``:      ``g(s) = g0 + (g1 - g0) * s``
* ``LUMINANCE_QUADRATIC``:   ``g(s) = g0 + (g1 - g0) * s**2``
* ``LUMINANCE_EXPONENTIAL``: ``g(s) = g0 * (g1 / g0) ** s``  (linear in log luminance)
* ``CONTRAST_LINEAR``:       ``c(s) = c0 + (c1 - c0) * s`` applied about the mid-grey pivot
  ``P = 0.18``: ``L' = max(P + c(s) * (L - P), 0.02 * L)``, then the luminance gain ``g(s)``
  (linear between ``gain_start`` and ``gain_end``; leave both 1 for contrast alone).

Radiance out = ``g(s) * contrast(L) * M(t, x, y) + glare(t, x, y)``, where ``M`` is a spatial
multiplier of the local programs:

* ``TUNNEL``: a dark band (``tunnel_gain``, default 0.01) with soft edges sweeping across the
  image once (entering/leaving a tunnel or a bridge's shadow).
* ``SHADOW_BANDS``: periodic soft shadow stripes (``shadow_gain``) drifting across the image.
* ``GLARE``: a moving sun-glare blob: a Gaussian core (peak ``glare_peak``) plus a wide
  ``1/(1 + r^2)`` bloom; added on top of the reflected radiance.
* ``FLICKER``: mains flicker ``1 + depth * sin(2 pi f t)`` (default 100 Hz, the double of a
  50 Hz mains, depth 0.12), which 30 fps frames alias into a 10 Hz beat. Deeper flicker makes
  every pixel fire every half period (depth 0.35 gave ~150 M events in 4 s at 346x260).
* ``PULSE``: the global gain swings in log between ``gain_start`` and ``gain_end`` at
  ``pulse_hz`` (``g = g0 * (g1 / g0) ** (0.5 - 0.5 cos(2 pi f t))``): auto-exposure hunting, or
  a sun that keeps going in and out of fast clouds.
* ``CLOUD_SHADOWS``: soft, blotchy cloud shadows (seeded low-frequency noise thresholded at
  about half cover, gain ``shadow_gain`` in the shade) drifting across the image along
  ``direction_rad``, one image width over the run.
* ``NORMAL``: constant, ``M = 1``.

``PULSE`` and ``CLOUD_SHADOWS`` are used by the ``hdr-shift`` suite only: light programs no
training or tuning suite has.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = [
    "MID_GREY",
    "Illumination",
    "IlluminationProgram",
    "IlluminationSpec",
    "contrast_factor",
    "luminance_gain",
]

MID_GREY = 0.18
"""Linear radiance of a mid-grey surface under the nominal illumination."""

F32 = npt.NDArray[np.float32]


class IlluminationProgram(enum.StrEnum):
    NORMAL = "normal"
    LUMINANCE_LINEAR = "luminance_linear"
    LUMINANCE_QUADRATIC = "luminance_quadratic"
    LUMINANCE_EXPONENTIAL = "luminance_exponential"
    CONTRAST_LINEAR = "contrast_linear"
    TUNNEL = "tunnel"
    SHADOW_BANDS = "shadow_bands"
    GLARE = "glare"
    FLICKER = "flicker"
    PULSE = "pulse"
    CLOUD_SHADOWS = "cloud_shadows"


@dataclass(frozen=True, slots=True)
class IlluminationSpec:
    """One illumination program and its parameters (dimensionless gains, seconds, hertz)."""

    program: IlluminationProgram = IlluminationProgram.NORMAL
    gain_start: float = 1.0
    gain_end: float = 1.0
    contrast_start: float = 1.0
    contrast_end: float = 1.0
    tunnel_gain: float = 0.01
    tunnel_width_norm: float = 0.45
    shadow_gain: float = 0.08
    shadow_period_norm: float = 0.5
    glare_peak: float = 60.0
    glare_radius_norm: float = 0.06
    flicker_hz: float = 100.0
    flicker_depth: float = 0.12
    direction_rad: float = 0.0
    pulse_hz: float = 0.6

    def __post_init__(self) -> None:
        gains = (self.gain_start, self.gain_end, self.tunnel_gain, self.shadow_gain)
        if not all(g > 0 and math.isfinite(g) for g in gains):
            raise ValueError(f"gains must be positive and finite, got {self}")
        if not 0.0 <= self.flicker_depth < 1.0:
            raise ValueError("flicker_depth must be in [0, 1)")


def luminance_gain(spec: IlluminationSpec, s: float) -> float:
    """The global luminance gain ``g(s)`` at normalised time ``s`` in [0, 1] (see module doc)."""
    s = min(max(s, 0.0), 1.0)
    g0, g1 = spec.gain_start, spec.gain_end
    match spec.program:
        case IlluminationProgram.LUMINANCE_QUADRATIC:
            return g0 + (g1 - g0) * s * s
        case IlluminationProgram.LUMINANCE_EXPONENTIAL:
            return float(g0 * (g1 / g0) ** s)
        case IlluminationProgram.LUMINANCE_LINEAR | IlluminationProgram.CONTRAST_LINEAR:
            return g0 + (g1 - g0) * s
        case _:
            return 1.0


def contrast_factor(spec: IlluminationSpec, s: float) -> float:
    """Contrast ``c(s)`` (1 = unchanged) for ``CONTRAST_LINEAR``; 1 for the other programs."""
    if spec.program is not IlluminationProgram.CONTRAST_LINEAR:
        return 1.0
    s = min(max(s, 0.0), 1.0)
    return spec.contrast_start + (spec.contrast_end - spec.contrast_start) * s


def _smoothstep(x: F32) -> F32:
    x = np.clip(x, 0.0, 1.0)
    # numpy >= 2.4's stubs type float32-array arithmetic with Python floats as Any; the value is
    # float32 at run time (NEP 50), and the annotation states it.
    y: F32 = (x * x * (3.0 - 2.0 * x)).astype(np.float32)
    return y


def _cloud_field(rng: np.random.Generator, width_px: int, height_px: int) -> F32:
    """Cloud cover in [0, 1] on a canvas twice the image per axis: blurred noise at a few image
    fractions, thresholded softly at its median (about half the sky in shade)."""
    w, h = 2 * width_px, 2 * height_px
    coarse = rng.random((max(2, h // 48), max(2, w // 48))).astype(np.float32)
    fine = rng.random((max(2, h // 12), max(2, w // 12))).astype(np.float32)
    field = (cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
             + 0.35 * cv2.resize(fine, (w, h), interpolation=cv2.INTER_CUBIC))
    field = cv2.GaussianBlur(field, (0, 0), max(width_px, height_px) / 40.0)
    med, spread = float(np.median(field)), float(field.std()) + 1e-6
    return _smoothstep(((field - med) / (0.6 * spread) * 0.5 + 0.5).astype(np.float32))


class Illumination:
    """Applies an :class:`IlluminationSpec` to radiance images of one sensor size.

    Holds only immutable precomputed pixel grids; ``apply`` never writes to its input.
    """

    def __init__(
        self, spec: IlluminationSpec, width_px: int, height_px: int,
        t_start_us: int, duration_us: int, rng: np.random.Generator,
    ) -> None:
        if duration_us <= 0:
            raise ValueError("duration_us must be positive")
        self.spec = spec
        self.width_px = width_px
        self.height_px = height_px
        self.t_start_us = t_start_us
        self.duration_us = duration_us
        scale = float(max(width_px, height_px))
        yy, xx = np.mgrid[0:height_px, 0:width_px].astype(np.float32)
        self._xn = (xx / scale).astype(np.float32)
        self._yn = (yy / scale).astype(np.float32)
        c, s = math.cos(spec.direction_rad), math.sin(spec.direction_rad)
        # coordinate along the sweep direction, 0..~1.3 across the image
        self._along = (c * self._xn + s * self._yn).astype(np.float32)
        self._along_min = float(self._along.min())
        self._along_max = float(self._along.max())
        self._phase = float(rng.uniform(0.0, 2.0 * math.pi))
        # glare path: from one seeded point to another
        self._glare_p0 = rng.uniform([0.2, 0.15], [0.5, 0.45])
        self._glare_p1 = rng.uniform([0.5, 0.3], [0.8, 0.6])
        self._clouds: F32 | None = None
        if spec.program is IlluminationProgram.CLOUD_SHADOWS:  # drawn last: others keep their draws
            self._clouds = _cloud_field(rng, width_px, height_px)

    def normalised_time(self, t_us: int) -> float:
        return min(max((t_us - self.t_start_us) / self.duration_us, 0.0), 1.0)

    def global_gain(self, t_us: int) -> float:
        """The spatially constant factor at ``t_us`` (luminance programs and flicker)."""
        s = self.normalised_time(t_us)
        g = luminance_gain(self.spec, s)
        if self.spec.program is IlluminationProgram.PULSE:
            k = 0.5 - 0.5 * math.cos(2.0 * math.pi * self.spec.pulse_hz * t_us * 1e-6 + self._phase)
            g = self.spec.gain_start * (self.spec.gain_end / self.spec.gain_start) ** k
        if self.spec.program is IlluminationProgram.FLICKER:
            g *= 1.0 + self.spec.flicker_depth * math.sin(
                2.0 * math.pi * self.spec.flicker_hz * t_us * 1e-6 + self._phase)
        return g

    def spatial_multiplier(self, t_us: int) -> F32 | None:
        """``M(t, x, y)`` (HxW float32) for the local programs, ``None`` where it is 1."""
        sp = self.spec
        s = self.normalised_time(t_us)
        if sp.program is IlluminationProgram.TUNNEL:
            span = self._along_max - self._along_min
            w = sp.tunnel_width_norm * span
            centre = self._along_min - w + s * (span + 2.0 * w)
            edge = 0.08 * span
            d = np.abs(self._along - centre) - w / 2.0
            inside = 1.0 - _smoothstep((d + edge / 2.0) / edge)
            return (1.0 + (sp.tunnel_gain - 1.0) * inside).astype(np.float32)
        if sp.program is IlluminationProgram.CLOUD_SHADOWS and self._clouds is not None:
            c, sn = math.cos(sp.direction_rad), math.sin(sp.direction_rad)
            dx, dy = s * self.width_px * c, s * self.height_px * sn
            m = np.array([[1.0, 0.0, -dx - self.width_px / 2.0],
                          [0.0, 1.0, -dy - self.height_px / 2.0]])
            shade = cv2.warpAffine(self._clouds, m, (self.width_px, self.height_px),
                                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            return (1.0 + (sp.shadow_gain - 1.0) * shade).astype(np.float32)
        if sp.program is IlluminationProgram.SHADOW_BANDS:
            ph = 2.0 * math.pi * (self._along / sp.shadow_period_norm - 1.5 * s) + self._phase
            band = _smoothstep((np.sin(ph).astype(np.float32) - 0.1) * 4.0)
            return (1.0 + (sp.shadow_gain - 1.0) * band).astype(np.float32)
        return None

    def glare(self, t_us: int) -> F32 | None:
        """Additive glare radiance (HxW float32) or ``None``."""
        if self.spec.program is not IlluminationProgram.GLARE:
            return None
        s = self.normalised_time(t_us)
        cx, cy = self._glare_p0 + (self._glare_p1 - self._glare_p0) * s
        r2 = (self._xn - cx) ** 2 + (self._yn - cy) ** 2
        rad = self.spec.glare_radius_norm
        core = np.exp(-r2 / (2.0 * rad * rad))
        bloom = 1.0 / (1.0 + r2 / (3.0 * rad) ** 2)
        pulse = 0.8 + 0.2 * math.sin(2.0 * math.pi * 1.3 * t_us * 1e-6 + self._phase)
        out: F32 = (self.spec.glare_peak * pulse * (core + 0.05 * bloom)).astype(np.float32)
        return out

    def apply(self, radiance: F32, t_us: int) -> F32:
        """Illuminated radiance for a reflectance-like ``HxW`` or ``HxWx3`` image (new array)."""
        s = self.normalised_time(t_us)
        c = contrast_factor(self.spec, s)
        out = radiance.astype(np.float32, copy=True)
        if c != 1.0:
            out = np.maximum(MID_GREY + c * (out - MID_GREY), 0.02 * out).astype(np.float32)
        out *= np.float32(self.global_gain(t_us))
        m = self.spatial_multiplier(t_us)
        if m is not None:
            out *= m[..., None] if out.ndim == 3 else m
        g = self.glare(t_us)
        if g is not None:
            out += g[..., None] if out.ndim == 3 else g
        return out
