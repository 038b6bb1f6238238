"""The closed-loop synthetic scenario: one scene and a mock-autopilot configuration that agree.

The scene renders from whatever gimbal attitude the autopilot reports, so the mock's vehicle must
hover where the scene's camera is (same heading and height), and its gimbal must start pointing
near the target but not at it: the target starts ``offset_norm`` of the image width off-centre.
"""

from __future__ import annotations

import dataclasses
import math

from perception.types import Modality
from sim import Scene, SceneSpec, TrajectoryKind, TrajectorySpec
from sim.mock_autopilot import Flavour, MockAutopilotConfig, VehicleMotion

__all__ = ["COMMAND_TIME_S", "closed_loop_mock_config", "closed_loop_spec", "initial_yaw_offset_rad"]

COMMAND_TIME_S = 1.5
"""Scene time at which the ground station is expected to send the track command."""


def closed_loop_spec(*, seed: int = 7, duration_s: float = 60.0, fps: float = 20.0,
                     width: int = 320, height: int = 240, speed_m_s: float = 4.0) -> SceneSpec:
    """A car driving an ellipse at ``speed_m_s`` in normal light, gimbal driven from outside.

    The vehicle hovers (it does not follow the car); the ellipse keeps the car within tracking
    range of the hovering camera for as long as the flight lasts.
    """
    return SceneSpec(
        name="closed-loop", seed=seed, modality=Modality.RGB, width_px=width, height_px=height,
        fps=fps, n_frames=max(2, round(duration_s * fps)), gimbal_follow=False,
        trajectory=TrajectorySpec(kind=TrajectoryKind.ELLIPSE, speed_m_s=speed_m_s),
        altitude_m=40.0, gimbal_pitch_rad=-math.radians(55.0),
    )


def initial_yaw_offset_rad(spec: SceneSpec, offset_norm: float, pitch_rad: float) -> float:
    """Extra gimbal yaw that moves what was centred ``offset_norm`` of the width left of centre.

    Yaw turns about the vertical, so at a depression ``pitch_rad`` an image-horizontal angle ``a``
    needs about ``a / cos(pitch)`` of yaw.
    """
    angle = math.atan(2.0 * offset_norm * math.tan(spec.hfov_rad / 2.0))
    return angle / max(math.cos(pitch_rad), 0.2)


def closed_loop_mock_config(spec: SceneSpec, flavour: Flavour, *, gcs: bool = True,
                            offset_norm: float = 0.33,
                            aim_time_s: float = COMMAND_TIME_S) -> MockAutopilotConfig:
    """Mock autopilot hovering at the scene camera's place; its gimbal starts pointing so that the
    target is ``offset_norm`` of the image width left of centre at scene time ``aim_time_s``."""
    scene = Scene(spec)
    pose = scene.vehicle_pose_at(0)
    on_target = Scene(dataclasses.replace(spec, gimbal_follow=True)).gimbal_at(round(aim_time_s * 1e6))
    base = MockAutopilotConfig.for_flavour(flavour, gcs=gcs)
    if base.vehicle is None or base.gimbal is None:
        raise ValueError("the closed-loop scenario needs the mock's vehicle and gimbal roles")
    vehicle = dataclasses.replace(
        base.vehicle, altitude_m=-pose.down_m,
        motion=VehicleMotion(yaw_deg=math.degrees(pose.yaw_rad)),
        attitude_interval_us=50_000, global_position_interval_us=100_000,
    )
    gimbal = dataclasses.replace(
        base.gimbal, initial_pitch_deg=math.degrees(on_target.pitch_rad),
        initial_yaw_deg=math.degrees(
            on_target.yaw_rad + initial_yaw_offset_rad(spec, offset_norm, on_target.pitch_rad)),
        attitude_status_interval_us=20_000,
    )
    return dataclasses.replace(base, vehicle=vehicle, gimbal=gimbal)
