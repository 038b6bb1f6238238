"""Pinhole camera on a gimballed multirotor: frames, poses, projection and the ground homography.

Frames and units (everything here is pure and frozen):

* **World**: local NED, metres. ``x`` north, ``y`` east, ``z`` down; the ground is the plane
  ``z = 0`` (heights above ground are negative ``z``).
* **Vehicle body**: FRD (forward, right, down), attitude as aerospace Z-Y-X Euler angles
  ``yaw_rad`` (from north towards east), ``pitch_rad`` (nose up positive), ``roll_rad``
  (right wing down positive): ``R_ned_from_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* **Gimbal**: an ideal 3-axis stabilised gimbal, as reported by MAVLink's
  GIMBAL_DEVICE_ATTITUDE_STATUS: ``pitch_rad`` and ``roll_rad`` are relative to the horizon
  (earth frame; pitch ``-pi/2`` looks straight down), ``yaw_rad`` is relative to the vehicle
  heading unless ``yaw_in_earth_frame`` is set, then it is from north. The vehicle's own pitch
  and roll therefore do not move the view (they are stabilised away); what is left of them is
  modelled as :class:`Vibration` jitter added to the camera attitude.
* **Camera optical frame**: OpenCV, ``x`` right, ``y`` down, ``z`` along the optical axis. At
  zero gimbal angles the optical axis is the gimbal's forward axis.
* **Pixels**: ``(u, v)`` = (column, row), origin top-left, integer values at pixel centres
  (OpenCV's convention), so the principal point of a centred camera is ``((W-1)/2, (H-1)/2)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pinhole import Intrinsics

__all__ = [
    "GimbalAttitude",
    "GimbalProgram",
    "PosedCamera",
    "VehiclePose",
    "Vibration",
    "euler_zyx_to_matrix",
    "posed_camera",
    "rotation_ned_from_cam",
]

FloatArray = npt.NDArray[np.float64]

_R_FRD_FROM_CAM: FloatArray = np.array(
    [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float64,
)
"""Camera optical axes expressed in the gimbal's FRD axes (z_cam = forward, x_cam = right)."""


def _frozen(a: npt.ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("expected finite values")
    arr.setflags(write=False)
    return arr


def euler_zyx_to_matrix(yaw_rad: float, pitch_rad: float, roll_rad: float) -> FloatArray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)``: rotates FRD body vectors into NED."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    out: FloatArray = rz @ ry @ rx
    return out


@dataclass(frozen=True, slots=True)
class VehiclePose:
    """Vehicle position (local NED, m) and body attitude (Z-Y-X Euler, rad)."""

    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    @property
    def position_ned_m(self) -> FloatArray:
        return np.array([self.north_m, self.east_m, self.down_m], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class GimbalAttitude:
    """Stabilised gimbal attitude: pitch/roll from the horizon, yaw from the heading (or north)."""

    pitch_rad: float
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    yaw_in_earth_frame: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.pitch_rad, self.yaw_rad, self.roll_rad)):
            raise ValueError(f"GimbalAttitude needs finite angles, got {self}")


def rotation_ned_from_cam(
    vehicle: VehiclePose, gimbal: GimbalAttitude,
    jitter_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> FloatArray:
    """Camera-to-NED rotation for a stabilised gimbal; ``jitter_rad`` = (yaw, pitch, roll) added."""
    yaw = gimbal.yaw_rad if gimbal.yaw_in_earth_frame else vehicle.yaw_rad + gimbal.yaw_rad
    r_gimbal = euler_zyx_to_matrix(
        yaw + jitter_rad[0], gimbal.pitch_rad + jitter_rad[1], gimbal.roll_rad + jitter_rad[2],
    )
    return r_gimbal @ _R_FRD_FROM_CAM


@dataclass(frozen=True, slots=True, eq=False)
class PosedCamera:
    """A posed pinhole camera: intrinsics, ``R_ned_from_cam`` and the optical centre (NED, m)."""

    intrinsics: Intrinsics
    rotation_ned_from_cam: FloatArray
    position_ned_m: FloatArray

    def __post_init__(self) -> None:
        r = _frozen(self.rotation_ned_from_cam, (3, 3))
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-9):
            raise ValueError("rotation_ned_from_cam must be orthonormal")
        object.__setattr__(self, "rotation_ned_from_cam", r)
        object.__setattr__(self, "position_ned_m", _frozen(self.position_ned_m, (3,)))

    @property
    def optical_axis_ned(self) -> FloatArray:
        """Unit vector of the optical axis in NED."""
        return self.rotation_ned_from_cam[:, 2].copy()

    def project(self, points_ned_m: npt.ArrayLike) -> FloatArray:
        """NED points ``(..., 3)`` (m) to pixels ``(..., 2)``; NaN for points not in front."""
        p = np.asarray(points_ned_m, dtype=np.float64)
        cam = (p - self.position_ned_m) @ self.rotation_ned_from_cam  # = R^T (p - C)
        z = cam[..., 2]
        ok = z > 1e-9
        zs = np.where(ok, z, 1.0)
        k = self.intrinsics
        u = k.fx * cam[..., 0] / zs + k.cx
        v = k.fy * cam[..., 1] / zs + k.cy
        out = np.stack([u, v], axis=-1)
        out[~ok] = np.nan
        return out

    def pixel_ray(self, u_px: npt.ArrayLike, v_px: npt.ArrayLike) -> FloatArray:
        """Unit ray(s) in NED through pixel(s) ``(u, v)``; shape ``(..., 3)``."""
        u = np.asarray(u_px, dtype=np.float64)
        v = np.asarray(v_px, dtype=np.float64)
        k = self.intrinsics
        d_cam = np.stack(
            [(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(np.broadcast(u, v).shape)],
            axis=-1,
        )
        d = d_cam @ self.rotation_ned_from_cam.T
        out: FloatArray = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return out

    def intersect_plane(
        self, u_px: npt.ArrayLike, v_px: npt.ArrayLike, plane_down_m: float = 0.0,
    ) -> FloatArray:
        """Where the pixel ray(s) hit the horizontal plane ``z = plane_down_m``; NaN if never."""
        d = self.pixel_ray(u_px, v_px)
        c = self.position_ned_m
        dz = d[..., 2]
        ok = (dz * (plane_down_m - c[2]) > 0) & (np.abs(dz) > 1e-12)
        s = np.where(ok, (plane_down_m - c[2]) / np.where(ok, dz, 1.0), np.nan)
        return c + s[..., None] * d

    def plane_homography(self, plane_down_m: float = 0.0) -> FloatArray:
        """3x3 ``H`` with ``[u, v, 1] ~ H @ [north_m, east_m, 1]`` for points on ``z = plane_down_m``."""
        r_cam_from_ned = self.rotation_ned_from_cam.T
        c = self.position_ned_m
        m = np.column_stack([
            r_cam_from_ned[:, 0], r_cam_from_ned[:, 1],
            r_cam_from_ned @ (np.array([0.0, 0.0, plane_down_m]) - c),
        ])
        h = self.intrinsics.matrix @ m
        return h / h[2, 2] if abs(h[2, 2]) > 1e-12 else h

    def ground_homography(self) -> FloatArray:
        """Ground plane (``z = 0``; ``[north_m, east_m, 1]``) to pixels."""
        return self.plane_homography(0.0)

    def ground_homography_inverse(self) -> FloatArray:
        """Pixels to the ground plane: ``[north_m, east_m, 1] ~ H_inv @ [u, v, 1]``."""
        return np.asarray(np.linalg.inv(self.ground_homography()), dtype=np.float64)


def posed_camera(
    intrinsics: Intrinsics, vehicle: VehiclePose, gimbal: GimbalAttitude,
    jitter_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
    camera_offset_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> PosedCamera:
    """Pose the camera: optical centre at the vehicle position plus a body-frame lever arm."""
    r_body = euler_zyx_to_matrix(vehicle.yaw_rad, vehicle.pitch_rad, vehicle.roll_rad)
    centre = vehicle.position_ned_m + r_body @ np.asarray(camera_offset_body_m, dtype=np.float64)
    return PosedCamera(intrinsics, rotation_ned_from_cam(vehicle, gimbal, jitter_rad), centre)


@dataclass(frozen=True, slots=True, eq=False)
class Vibration:
    """Residual high-frequency attitude jitter: a seeded sum of sinusoids per axis (rad).

    ``frequencies_hz`` / ``phases_rad`` / ``amplitudes_rad`` have shape ``(3, K)`` for the
    (yaw, pitch, roll) axes. Deterministic in ``t``; build it once with :meth:`random`.
    """

    frequencies_hz: FloatArray
    phases_rad: FloatArray
    amplitudes_rad: FloatArray

    @classmethod
    def none(cls) -> Vibration:
        z = np.zeros((3, 1))
        return cls(z, z, z)

    @classmethod
    def random(
        cls, rng: np.random.Generator, amplitude_rad: float,
        min_freq_hz: float = 8.0, max_freq_hz: float = 40.0, n_components: int = 3,
    ) -> Vibration:
        """RMS jitter of about ``amplitude_rad`` per axis from ``n_components`` sinusoids."""
        f = rng.uniform(min_freq_hz, max_freq_hz, size=(3, n_components))
        ph = rng.uniform(0.0, 2.0 * math.pi, size=(3, n_components))
        w = rng.uniform(0.5, 1.0, size=(3, n_components))
        w = w / np.sqrt((w**2).sum(axis=1, keepdims=True) / 2.0)  # RMS of sum = amplitude
        return cls(f, ph, amplitude_rad * w)

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(yaw, pitch, roll) jitter at time ``t_s``."""
        v = (self.amplitudes_rad * np.sin(2.0 * math.pi * self.frequencies_hz * t_s
                                          + self.phases_rad)).sum(axis=1)
        return (float(v[0]), float(v[1]), float(v[2]))


GimbalProgram = Callable[[int], GimbalAttitude]
"""A gimbal attitude as a function of time (µs)."""
