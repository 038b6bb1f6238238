"""Image quality against a truth image: PSNR and SSIM (Wang et al. 2004, Gaussian window)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]


def psnr(image: F32, truth: F32, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB of ``image`` against ``truth`` (same shape; capped at 100)."""
    if image.shape != truth.shape:
        raise ValueError(f"psnr of {image.shape} against {truth.shape}")
    mse = float(np.mean((np.asarray(image, np.float64) - np.asarray(truth, np.float64)) ** 2))
    return 100.0 if mse <= 1e-10 * peak**2 else 10.0 * math.log10(peak**2 / mse)


def ssim(image: F32, truth: F32, peak: float = 1.0, sigma: float = 1.5) -> float:
    """Mean structural similarity (the standard constants ``K1 = 0.01``, ``K2 = 0.03``, a Gaussian
    window of ``sigma`` = 1.5 px) of two gray images in ``[0, peak]``."""
    if image.shape != truth.shape or image.ndim != 2:
        raise ValueError(f"ssim needs two gray images of one shape, got {image.shape} and {truth.shape}")
    a = np.asarray(image, np.float64)
    b = np.asarray(truth, np.float64)
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2

    def blur(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return np.asarray(cv2.GaussianBlur(x, (0, 0), sigma, borderType=cv2.BORDER_REFLECT), np.float64)

    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a**2
    var_b = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
    return float(s.mean())
