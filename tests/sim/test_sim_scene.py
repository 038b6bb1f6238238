"""Synthetic scene: camera geometry, illumination programs, sensor model and ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.types import Modality
from pinhole import Intrinsics
from sim import (
    MID_GREY,
    FrameSensor,
    GimbalAttitude,
    Illumination,
    IlluminationProgram,
    IlluminationSpec,
    Scene,
    SceneSpec,
    SensorConfig,
    TargetKind,
    VehiclePose,
    VibrationSpec,
    next_exposure_factor,
    posed_camera,
)

# ------------------------------------------------------------------------------- camera

INTR = Intrinsics.from_fov(320, 240, math.radians(60.0))
VEHICLE = VehiclePose(-30.0, 5.0, -40.0, yaw_rad=0.3, pitch_rad=0.05, roll_rad=-0.02)
GIMBAL = GimbalAttitude(pitch_rad=-math.radians(50.0), yaw_rad=-0.2)


def test_intrinsics_from_hfov() -> None:
    assert INTR.hfov_rad == pytest.approx(math.radians(60.0))
    assert (INTR.cx, INTR.cy) == (159.5, 119.5)


def test_project_then_ray_hits_same_ground_point() -> None:
    cam = posed_camera(INTR, VEHICLE, GIMBAL)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [319, 239], size=(50, 2))
    ground = cam.intersect_plane(uv[:, 0], uv[:, 1])
    assert np.all(np.isfinite(ground))
    np.testing.assert_allclose(ground[:, 2], 0.0, atol=1e-9)
    back = cam.project(ground)
    np.testing.assert_allclose(back, uv, atol=1e-7)
    # and the other way round: ground point -> pixel -> ray -> ground point
    pts = np.column_stack([ground[:, 0], ground[:, 1], np.zeros(50)])
    px = cam.project(pts)
    hit = cam.intersect_plane(px[:, 0], px[:, 1])
    assert np.max(np.linalg.norm(hit - pts, axis=1)) <= 1e-6
    rays = cam.pixel_ray(px[:, 0], px[:, 1])
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)


def test_ground_homography_matches_project() -> None:
    cam = posed_camera(INTR, VEHICLE, GIMBAL)
    rng = np.random.default_rng(1)
    centre = cam.intersect_plane(160.0, 120.0)
    ne = centre[:2] + rng.uniform(-10, 10, size=(30, 2))
    h = cam.ground_homography()
    q = h @ np.column_stack([ne, np.ones(30)]).T
    uv_h = (q[:2] / q[2]).T
    uv_p = cam.project(np.column_stack([ne, np.zeros(30)]))
    np.testing.assert_allclose(uv_h, uv_p, atol=1e-8)
    back = cam.ground_homography_inverse() @ np.column_stack([uv_p, np.ones(30)]).T
    np.testing.assert_allclose((back[:2] / back[2]).T, ne, atol=1e-8)


def test_gimbal_pitch_down_moves_ground_point_up_in_image() -> None:
    cam0 = posed_camera(INTR, VEHICLE, GIMBAL)
    p = cam0.intersect_plane(160.0, 120.0)
    steeper = GimbalAttitude(GIMBAL.pitch_rad - 0.05, GIMBAL.yaw_rad)
    uv1 = posed_camera(INTR, VEHICLE, steeper).project(p)
    assert uv1[1] < 120.0 - 5.0  # looking further down: the point moves up (smaller v)
    assert abs(uv1[0] - 160.0) < 2.0
    right = GimbalAttitude(GIMBAL.pitch_rad, GIMBAL.yaw_rad + 0.05)
    uv2 = posed_camera(INTR, VEHICLE, right).project(p)
    assert uv2[0] < 160.0 - 5.0  # panning right: the point moves left


def test_nadir_camera_axes() -> None:
    cam = posed_camera(INTR, VehiclePose(0, 0, -10.0), GimbalAttitude(-math.pi / 2))
    np.testing.assert_allclose(cam.optical_axis_ned, [0, 0, 1], atol=1e-12)
    # north (ahead of the vehicle) is at the top of the image for a nadir view, east right
    uv = cam.project(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert uv[0, 1] < INTR.cy
    assert uv[1, 0] > INTR.cx
    assert np.all(np.isnan(cam.project(np.array([0.0, 0.0, -20.0]))))  # behind


def test_earth_frame_yaw_ignores_vehicle_heading() -> None:
    a = posed_camera(INTR, VehiclePose(0, 0, -10, yaw_rad=1.0),
                     GimbalAttitude(-0.5, 0.2, yaw_in_earth_frame=True))
    b = posed_camera(INTR, VehiclePose(0, 0, -10, yaw_rad=-2.0),
                     GimbalAttitude(-0.5, 0.2, yaw_in_earth_frame=True))
    np.testing.assert_allclose(a.rotation_ned_from_cam, b.rotation_ned_from_cam)


# ------------------------------------------------------------------------- illumination


def _mean_trend(spec: IlluminationSpec, n: int = 11) -> np.ndarray:
    rng = np.random.default_rng(3)
    base = np.full((24, 32), MID_GREY, np.float32) + rng.uniform(-0.05, 0.05, (24, 32)).astype(
        np.float32)
    ill = Illumination(spec, 32, 24, 0, 1_000_000, np.random.default_rng(0))
    return np.array([ill.apply(base, round(1e6 * k / (n - 1))).mean() for k in range(n)])


def test_luminance_linear_is_monotone_and_linear() -> None:
    m = _mean_trend(IlluminationSpec(IlluminationProgram.LUMINANCE_LINEAR, 0.02, 1.0))
    assert np.all(np.diff(m) > 0)
    np.testing.assert_allclose(np.diff(m, 2), 0.0, atol=1e-5)
    assert m[0] < 0.01  # really dark: HDR low end


def test_luminance_quadratic_is_monotone_and_convex_in_time() -> None:
    m = _mean_trend(IlluminationSpec(IlluminationProgram.LUMINANCE_QUADRATIC, 1.0, 0.01))
    assert np.all(np.diff(m) < 0)
    assert np.all(np.diff(m, 2) < 0)  # g0 + (g1 - g0) s^2 with g1 < g0: accelerating fall
    assert m[5] == pytest.approx(m[0] + (m[-1] - m[0]) / 4, rel=1e-4)


def test_luminance_exponential_is_linear_in_log() -> None:
    m = _mean_trend(IlluminationSpec(IlluminationProgram.LUMINANCE_EXPONENTIAL, 0.01, 30.0))
    assert np.all(np.diff(m) > 0)
    np.testing.assert_allclose(np.diff(np.log(m), 2), 0.0, atol=1e-5)
    assert m[-1] > 3.0  # bright HDR end


def test_contrast_linear_changes_std_linearly() -> None:
    spec = IlluminationSpec(IlluminationProgram.CONTRAST_LINEAR, contrast_start=1.0,
                            contrast_end=0.3)
    base = np.linspace(0.08, 0.28, 100, dtype=np.float32).reshape(10, 10)
    ill = Illumination(spec, 10, 10, 0, 1_000_000, np.random.default_rng(0))
    stds = np.array([ill.apply(base, k * 100_000).std() for k in range(11)])
    assert np.all(np.diff(stds) < 0)
    np.testing.assert_allclose(stds / stds[0], np.linspace(1.0, 0.3, 11), rtol=1e-4)


def test_local_programs_are_hdr_and_vary_in_space() -> None:
    glare = Illumination(IlluminationSpec(IlluminationProgram.GLARE), 64, 48, 0, 10**6,
                         np.random.default_rng(0))
    out = glare.apply(np.full((48, 64), MID_GREY, np.float32), 500_000)
    assert out.max() > 10.0
    assert np.median(out) < 2.0
    tunnel = Illumination(IlluminationSpec(IlluminationProgram.TUNNEL), 64, 48, 0, 10**6,
                          np.random.default_rng(0))
    t_out = tunnel.apply(np.full((48, 64), MID_GREY, np.float32), 500_000)
    assert t_out.min() < 0.005
    assert t_out.max() == pytest.approx(MID_GREY, rel=1e-3)
    flick = Illumination(IlluminationSpec(IlluminationProgram.FLICKER), 8, 8, 0, 10**6,
                         np.random.default_rng(0))
    g = [flick.global_gain(t) for t in range(0, 10_000, 500)]  # one 100 Hz period
    assert max(g) - min(g) > 0.2  # 1 +- 0.12 by default


# ------------------------------------------------------------------------------- sensor


def _texture(scale: float) -> np.ndarray:
    rng = np.random.default_rng(5)
    return (scale * MID_GREY * rng.uniform(0.5, 1.5, size=(64, 64))).astype(np.float32)


def test_dark_scene_loses_texture_and_bright_saturates() -> None:
    sensor = FrameSensor(SensorConfig(), Modality.GRAY, 64, 64, np.random.default_rng(0))
    normal = sensor.capture(_texture(1.0), 1.0, np.random.default_rng(1)).image
    dark = sensor.capture(_texture(0.01), 1.0, np.random.default_rng(1)).image
    bright = sensor.capture(_texture(40.0), 1.0, np.random.default_rng(1)).image
    assert 80 < normal.mean() < 160
    assert dark.mean() < 30
    assert dark.std() < 0.5 * normal.std()
    assert np.all(bright == 255)


def test_sensor_noise_is_seeded() -> None:
    sensor = FrameSensor(SensorConfig(), Modality.RGB, 64, 64, np.random.default_rng(0))
    rad = np.repeat(_texture(1.0)[..., None], 3, axis=2)
    a = sensor.capture(rad, 1.0, np.random.default_rng(7)).image
    b = sensor.capture(rad, 1.0, np.random.default_rng(7)).image
    c = sensor.capture(rad, 1.0, np.random.default_rng(8)).image
    assert a.shape == (64, 64, 3)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


def test_auto_exposure_converges_with_lag() -> None:
    cfg = SensorConfig(auto_exposure=True, ae_time_constant_frames=3.0)
    sensor = FrameSensor(cfg, Modality.GRAY, 64, 64, np.random.default_rng(0))
    rad = _texture(0.05)
    rng = np.random.default_rng(2)
    e, means = 1.0, []
    for _ in range(30):
        cap = sensor.capture(rad, e, rng)
        means.append(cap.mean_linear)
        e = next_exposure_factor(cfg, e, cap.mean_linear)
    assert means[1] < 0.1  # lagging: not corrected after one frame
    assert means[-1] == pytest.approx(cfg.ae_target, rel=0.1)


def test_ir_fixed_pattern_noise_and_blur() -> None:
    rng = np.random.default_rng(0)
    sensor = FrameSensor(SensorConfig(), Modality.IR, 64, 64, rng)
    flat = np.full((64, 64), 0.27, np.float32)
    a = sensor.capture(flat, 1.0, np.random.default_rng(1)).image.astype(float)
    b = sensor.capture(flat, 1.0, np.random.default_rng(2)).image.astype(float)
    assert np.corrcoef((a - a.mean()).ravel(), (b - b.mean()).ravel())[0, 1] > 0.3  # fixed
    hot = flat.copy()
    hot[30:34, 30:34] = 0.7
    img = sensor.capture(hot, 1.0, np.random.default_rng(1)).image
    assert img[31:33, 31:33].mean() > img.mean() + 60


# ------------------------------------------------------------------------- ground truth


def _small(name: str, seed: int, **kw: object) -> SceneSpec:
    return SceneSpec(name=name, seed=seed, width_px=160, height_px=120, n_frames=60,
                     **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def car_scene() -> Scene:
    return Scene(_small("gt-car", 21, target=TargetKind.CAR))


def test_box_contains_projected_centre(car_scene: Scene) -> None:
    n_visible = 0
    for t in range(0, car_scene.spec.duration_us, 200_000):
        v = car_scene.visibility_at(t)
        if v.box is None:
            continue
        n_visible += 1
        assert v.centre_px is not None
        u, vv = v.centre_px
        b = v.box
        assert b.x - 0.5 <= u <= b.x + b.w + 0.5
        assert b.y - 0.5 <= vv <= b.y + b.h + 0.5
        assert 4 <= b.w <= 40 and 4 <= b.h <= 40
        assert b.x >= 0 and b.y >= 0 and b.x + b.w <= 160 and b.y + b.h <= 120
        cam = car_scene.camera_at(t)
        np.testing.assert_allclose(cam.project(v.target_ned_m), v.centre_px)
    assert n_visible >= 8


def test_radiance_is_hdr_float_and_renders_target(car_scene: Scene) -> None:
    view = car_scene.render(0)
    assert view.radiance.dtype == np.float32 and view.radiance.shape == (120, 160, 3)
    assert view.luminance.shape == (120, 160)
    assert 0.1 < float(np.median(view.luminance)) < 0.3
    # the gimbal can be set externally (mock gimbal): a different view
    other = car_scene.radiance_at(0, gimbal=GimbalAttitude(-1.2, 0.3))
    assert np.abs(other - view.radiance).mean() > 0.01


def test_occluder_hides_target() -> None:
    scene = Scene(_small("gt-occ", 22, target=TargetKind.CAR, occluders=True))
    vis = [scene.visibility_at(t) for t in range(0, scene.spec.duration_us, 66_666)]
    hidden = [v for v in vis if v.in_view and v.unoccluded_fraction < 0.5]
    assert hidden, "an occluder should hide the in-view target at some time"
    assert all(not v.visible and v.box is None for v in hidden)
    assert any(v.visible for v in vis)


def test_target_leaves_and_reenters_view() -> None:
    scene = Scene(_small("gt-leave", 23, target=TargetKind.CAR, leaves_view=True))
    d = scene.spec.duration_us
    gts = [scene.ground_truth_at(round(f * d)) for f in np.linspace(0.0, 0.98, 25)]
    states = [gt.box is not None for gt in gts]
    assert states[0]
    assert not states[12]  # middle of the yaw excursion
    assert states[-1]
    assert all(gt.visible == (gt.box is not None) for gt in gts)


def test_scene_is_deterministic() -> None:
    a = Scene(_small("det", 5, target=TargetKind.QUADROTOR, vibration=VibrationSpec(0.002)))
    b = Scene(a.spec)
    np.testing.assert_array_equal(a.radiance_at(123_456), b.radiance_at(123_456))
    np.testing.assert_array_equal(a.ground_truth_at(99_000).target_ned_m,
                                  b.ground_truth_at(99_000).target_ned_m)
