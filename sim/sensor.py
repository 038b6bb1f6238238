"""Frame-camera model: exposure, shot/read noise, clipping, gamma, 8-bit output, auto-exposure.

Linear model per pixel (radiance ``R`` in scene units, mid-grey = 0.18):

* electrons ``e = R * (exposure_time_us / reference_exposure_us) * full_well_e`` (a radiance of 1
  at the reference exposure fills the well), shot noise ``N(0, sqrt(e))`` (Gaussian
  approximation of Poisson), clipped at the full well, plus read noise ``N(0, read_noise_e)``;
* normalised signal ``x = gain * e / full_well_e`` clipped to [0, 1] (so both the well and the
  ADC saturate: bright regions lose texture at 255, dark ones drown in noise and quantisation);
* display encoding ``x ** (1 / gamma)`` and 8-bit quantisation.

The total *exposure factor* ``E = exposure_time / reference * gain`` is what the lagging
auto-exposure (:func:`next_exposure_factor`) controls: ``log E`` moves towards the value that
puts the mean linear signal at ``ae_target`` by a fraction ``1 - exp(-1 / tau_frames)`` per
frame; the split of ``E`` into time and gain keeps the configured gain (time changes).

RGB output is OpenCV BGR. IR mode: single channel, optical blur, fixed-pattern noise (a per-pixel
gain and offset plus column stripes, drawn once per sensor) and gamma 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.types import Modality

__all__ = ["Capture", "FrameSensor", "SensorConfig", "next_exposure_factor"]

F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Frame-sensor parameters (times in µs, charges in electrons)."""

    exposure_time_us: float = 10_000.0
    gain: float = 1.0
    reference_exposure_us: float = 10_000.0
    full_well_e: float = 10_000.0
    read_noise_e: float = 4.0
    gamma: float = 2.2
    auto_exposure: bool = False
    ae_target: float = 0.18
    ae_time_constant_frames: float = 3.0
    ae_min_factor: float = 1e-3
    ae_max_factor: float = 64.0
    ir_blur_sigma_px: float = 1.0
    ir_fpn_gain_std: float = 0.02
    ir_fpn_offset_std: float = 0.004
    ir_fpn_column_std: float = 0.003
    ir_gamma: float = 1.0
    ir_level: float = 0.45
    """IR auto-level: radiance 0.27 (the background) maps to about this normalised signal."""

    def __post_init__(self) -> None:
        positive = (self.exposure_time_us, self.gain, self.reference_exposure_us,
                    self.full_well_e, self.gamma, self.ae_target, self.ae_time_constant_frames)
        if not all(v > 0 and math.isfinite(v) for v in positive):
            raise ValueError(f"SensorConfig needs positive parameters, got {self}")
        if self.read_noise_e < 0:
            raise ValueError("read_noise_e must be >= 0")

    @property
    def exposure_factor(self) -> float:
        """Initial ``E`` = exposure time / reference exposure * gain."""
        return self.exposure_time_us / self.reference_exposure_us * self.gain


@dataclass(frozen=True, slots=True, eq=False)
class Capture:
    """One captured frame and the mean linear signal the auto-exposure meters on."""

    image: U8
    mean_linear: float
    exposure_factor: float


def next_exposure_factor(config: SensorConfig, factor: float, mean_linear: float) -> float:
    """First-order lagging auto-exposure step in log space (identity when AE is off)."""
    if not config.auto_exposure:
        return factor
    alpha = 1.0 - math.exp(-1.0 / config.ae_time_constant_frames)
    ratio = config.ae_target / max(mean_linear, 1e-4)
    new = factor * ratio**alpha
    return float(min(max(new, config.ae_min_factor), config.ae_max_factor))


class FrameSensor:
    """A frame sensor of one size and modality; holds only its (immutable) fixed-pattern noise."""

    def __init__(
        self, config: SensorConfig, modality: Modality, width_px: int, height_px: int,
        rng: np.random.Generator,
    ) -> None:
        self.config = config
        self.modality = modality
        self.width_px = width_px
        self.height_px = height_px
        shape = (height_px, width_px)
        if modality is Modality.IR:
            col = rng.normal(0.0, config.ir_fpn_column_std, size=(1, width_px))
            self._fpn_gain = (1.0 + rng.normal(0.0, config.ir_fpn_gain_std, size=shape)
                              ).astype(np.float32)
            self._fpn_offset = (rng.normal(0.0, config.ir_fpn_offset_std, size=shape) + col
                                ).astype(np.float32)
        else:
            self._fpn_gain = np.ones(shape, np.float32)
            self._fpn_offset = np.zeros(shape, np.float32)
        self._fpn_gain.setflags(write=False)
        self._fpn_offset.setflags(write=False)

    def ideal(self, radiance: F32, exposure_factor: float) -> U8:
        """The noise-free capture of ``radiance`` with factor ``E``: no shot, read or fixed-pattern
        noise, the same clipping, gamma and 8 bits (IR: the same blur and auto-level). The
        "well-exposed rendering" that enhanced frames are compared with."""
        cfg = self.config
        rad = np.maximum(np.asarray(radiance, dtype=np.float32), 0.0)
        if self.modality is Modality.IR:
            rad = np.asarray(cv2.GaussianBlur(rad, (0, 0), cfg.ir_blur_sigma_px), np.float32)
            rad = np.maximum(0.5 + (rad - 0.27) * 1.66, 0.0) * np.float32(cfg.ir_level / 0.5)
        x = np.clip(rad * np.float32(exposure_factor), 0.0, 1.0)
        gamma = cfg.ir_gamma if self.modality is Modality.IR else cfg.gamma
        if gamma != 1.0:
            x = np.power(x, np.float32(1.0 / gamma))
        return np.asarray(np.rint(x * np.float32(255.0)), np.uint8)

    def capture(self, radiance: F32, exposure_factor: float, rng: np.random.Generator) -> Capture:
        """Expose ``radiance`` (HxW, or HxWx3 BGR for RGB) with factor ``E``; noise from ``rng``."""
        cfg = self.config
        rad = np.asarray(radiance, dtype=np.float32)
        expect = (self.height_px, self.width_px)
        if rad.shape[:2] != expect:
            raise ValueError(f"radiance shape {rad.shape} does not match sensor {expect}")
        if self.modality is Modality.RGB and (rad.ndim != 3 or rad.shape[2] != 3):
            raise ValueError("RGB sensor needs HxWx3 BGR radiance")
        if self.modality is not Modality.RGB and rad.ndim != 2:
            raise ValueError("gray/IR sensor needs HxW radiance")
        if self.modality is Modality.IR:
            rad = np.asarray(cv2.GaussianBlur(rad, (0, 0), cfg.ir_blur_sigma_px), np.float32)
            rad = rad * self._fpn_gain + self._fpn_offset
            # thermal cameras auto-level: 0.27 background -> ir_level, scale x1.66 around it
            rad = np.maximum(0.5 + (rad - 0.27) * 1.66, 0.0) * np.float32(cfg.ir_level / 0.5)
        fw = np.float32(cfg.full_well_e)
        t_ratio = exposure_factor / cfg.gain
        e = np.maximum(rad, 0.0) * np.float32(t_ratio) * fw
        noise = rng.standard_normal(size=e.shape, dtype=np.float32)
        e = e + np.sqrt(e) * noise
        np.minimum(e, fw, out=e)
        e += np.float32(cfg.read_noise_e) * rng.standard_normal(size=e.shape, dtype=np.float32)
        x = np.clip(e * np.float32(cfg.gain / cfg.full_well_e), 0.0, 1.0)
        mean_linear = float(x.mean())
        gamma = cfg.ir_gamma if self.modality is Modality.IR else cfg.gamma
        if gamma != 1.0:
            x = np.power(x, np.float32(1.0 / gamma))
        img = np.rint(x * np.float32(255.0)).astype(np.uint8)
        return Capture(img, mean_linear, exposure_factor)
