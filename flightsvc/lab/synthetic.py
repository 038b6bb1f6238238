"""Live synthetic camera: renders the sim scene from a given gimbal attitude and captures a frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mav_bridge import GimbalState
from mav_bridge.geo import quat_to_euler_zyx
from perception.types import Frame
from sim import FrameSensor, GimbalAttitude, Scene, SceneSpec, SensorConfig, next_exposure_factor
from sim.scene import TargetVisibility, spec_rng

__all__ = ["SyntheticCamera", "SyntheticShot", "gimbal_attitude_from_state"]


@dataclass(frozen=True, slots=True, eq=False)
class SyntheticShot:
    """One captured frame with the scene's ground truth for the same instant and view."""

    frame: Frame
    truth: TargetVisibility
    gimbal: GimbalAttitude
    target_offset_ned_m: tuple[float, float, float]
    """Target (its drawn top surface) minus the vehicle position, NED metres."""


def gimbal_attitude_from_state(state: GimbalState) -> GimbalAttitude:
    """GIMBAL_DEVICE_ATTITUDE_STATUS quaternion (Z-Y-X, roll/pitch from the horizon) → sim attitude."""
    roll, pitch, yaw = quat_to_euler_zyx(state.q_wxyz)
    return GimbalAttitude(pitch, yaw, roll, yaw_in_earth_frame=state.yaw_in_earth_frame)


class SyntheticCamera:
    """The frame camera of the synthetic scene; not thread-safe (one capture at a time)."""

    def __init__(self, spec: SceneSpec, sensor: SensorConfig | None = None) -> None:
        self.spec = spec
        self.scene = Scene(spec)
        self._cfg = sensor if sensor is not None else SensorConfig(auto_exposure=spec.auto_exposure)
        self._sensor = FrameSensor(self._cfg, spec.modality, spec.width_px, spec.height_px,
                                   spec_rng(spec, "sensor_fpn"))
        self._noise = spec_rng(spec, "sensor_noise")
        self._exposure = self._cfg.exposure_factor

    @property
    def width(self) -> int:
        return self.spec.width_px

    @property
    def height(self) -> int:
        return self.spec.height_px

    def capture(self, t_us: int, gimbal: GimbalAttitude | None = None) -> SyntheticShot:
        """Render at scene time ``t_us``; ``gimbal`` ``None`` = the scene's own gimbal program."""
        return self.capture_with_luminance(t_us, gimbal)[0]

    def capture_with_luminance(self, t_us: int, gimbal: GimbalAttitude | None = None,
                               ) -> tuple[SyntheticShot, npt.NDArray[np.float32]]:
        """:meth:`capture` and the scene luminance the event camera sees at the same instant and
        view (rendered anyway: the event simulator need not render it again)."""
        att = gimbal if gimbal is not None else self.scene.gimbal_at(t_us)
        view = self.scene.render(t_us, att)
        cap = self._sensor.capture(view.radiance, self._exposure, self._noise)
        self._exposure = next_exposure_factor(self._cfg, self._exposure, cap.mean_linear)
        offset = view.truth.target_ned_m - self.scene.vehicle_pose_at(t_us).position_ned_m
        shot = SyntheticShot(Frame(t_us, cap.image, self.spec.modality), view.truth, att,
                             (float(offset[0]), float(offset[1]), float(offset[2])))
        return shot, view.luminance
