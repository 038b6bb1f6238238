"""The pinhole camera: one intrinsics type for every package (the simulator renders with it,
geolocation and gimbal control un-project with it, recordings store it).

Conventions: pixels, no distortion, the principal point in OpenCV's pixel-centre convention (the
centre of a ``W``-wide image is ``(W - 1) / 2``); camera axes x right, y down, z forward (optical
axis). Pure and dependency-free (numpy only): every other package may import it, it imports none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Intrinsics"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Focal lengths ``fx``/``fy`` and principal point ``cx``/``cy`` in pixels; image size in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy))
                and self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be finite and positive, principal point finite: {self}")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_rad: float, vfov_rad: float | None = None,
                 ) -> Intrinsics:
        """Centred principal point; square pixels unless ``vfov_rad`` is given."""
        if not 0.0 < hfov_rad < math.pi:
            raise ValueError(f"hfov_rad must be in (0, pi), got {hfov_rad}")
        fx = (width / 2.0) / math.tan(hfov_rad / 2.0)
        if vfov_rad is None:
            fy = fx
        elif 0.0 < vfov_rad < math.pi:
            fy = (height / 2.0) / math.tan(vfov_rad / 2.0)
        else:
            raise ValueError(f"vfov_rad must be in (0, pi), got {vfov_rad}")
        return cls(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan(self.height / (2.0 * self.fy))

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 camera matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def ray(self, u_px: float, v_px: float) -> tuple[float, float, float]:
        """The (unnormalised) camera-frame direction ``(x, y, 1)`` through pixel ``(u, v)``."""
        return ((u_px - self.cx) / self.fx, (v_px - self.cy) / self.fy, 1.0)
