"""Camera-motion estimation: known affines recovered, flat frames refused, the reference buffer."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from lt_synth import background

from perception.tracking.longterm.motion import (
    CameraMotion,
    MotionConfig,
    ReferenceBuffer,
    estimate_motion,
    prepare_frame,
    warp_box,
)
from perception.types import BoxPx

W, H = 640, 480
CFG = MotionConfig()


def _warp(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return np.asarray(cv2.warpAffine(image, matrix, (W, H), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REFLECT), dtype=np.uint8)


def _similarity(angle_deg: float, scale: float, shift: tuple[float, float]) -> np.ndarray:
    m = np.array(cv2.getRotationMatrix2D((W / 2.0, H / 2.0), angle_deg, scale), dtype=np.float64)
    m[:, 2] += np.array(shift, dtype=np.float64)
    return m


def _max_point_error(motion: CameraMotion, truth: np.ndarray) -> float:
    xs, ys = np.meshgrid(np.linspace(40, W - 40, 7), np.linspace(40, H - 40, 5))
    pts = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    return float(np.abs(motion.matrix @ pts - truth @ pts).max())


@pytest.mark.parametrize(("angle", "scale", "shift"), [
    (0.0, 1.0, (7.0, -5.0)),
    (2.0, 1.0, (0.0, 0.0)),
    (-1.5, 1.04, (6.0, 4.0)),
    (0.0, 0.95, (-12.0, 3.0)),
    (0.5, 1.0, (30.0, -20.0)),  # a hard shake: 36 px
])
def test_recovers_known_affine(angle: float, scale: float, shift: tuple[float, float]) -> None:
    ref = background(W, H, seed=3)
    truth = _similarity(angle, scale, shift)
    motion = estimate_motion(prepare_frame(ref, CFG), prepare_frame(_warp(ref, truth), CFG), CFG)
    assert motion.ok
    assert motion.inlier_ratio > 0.7 and motion.inliers >= CFG.min_inliers
    assert all(math.isfinite(v) for v in motion.affine)
    assert _max_point_error(motion, truth) < 0.6  # full-resolution pixels, over the frame
    assert motion.scale == pytest.approx(scale, abs=0.005)


def test_identity_between_equal_frames() -> None:
    ref = prepare_frame(background(W, H, seed=4), CFG)
    motion = estimate_motion(ref, ref, CFG)
    assert motion.ok
    assert _max_point_error(motion, np.array([[1.0, 0, 0], [0, 1.0, 0]])) < 0.05


@pytest.mark.parametrize("value", [0, 128, 255])
def test_flat_frames_are_not_ok(value: int) -> None:
    flat = np.full((H, W), value, np.uint8)
    textured = background(W, H, seed=5)
    for a, b in ((flat, flat), (textured, flat), (flat, textured)):
        motion = estimate_motion(prepare_frame(a, CFG), prepare_frame(b, CFG), CFG)
        assert not motion.ok
        assert motion.affine == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
        assert math.isfinite(motion.inlier_ratio)


def test_unrelated_frames_are_not_ok() -> None:
    a, b = background(W, H, seed=6), background(W, H, seed=7)
    assert not estimate_motion(prepare_frame(a, CFG), prepare_frame(b, CFG), CFG).ok


def test_size_mismatch_is_not_ok() -> None:
    a = prepare_frame(background(W, H, seed=8), CFG)
    b = prepare_frame(background(320, 240, seed=8), CFG)
    assert not estimate_motion(a, b, CFG).ok


def test_prepare_downscales_and_keeps_small_frames() -> None:
    big = prepare_frame(background(W, H, seed=9), CFG)
    assert big.small.shape == (240, 320) and big.scale_xy == (0.5, 0.5) and big.full_size == (W, H)
    assert 10 <= len(big.corners) <= CFG.max_corners
    small = prepare_frame(background(200, 100, seed=9), CFG)
    assert small.small.shape == (100, 200) and small.scale_xy == (1.0, 1.0)
    with pytest.raises(ValueError, match="uint8 HxW"):
        prepare_frame(np.zeros((4, 4, 3), np.uint8), CFG)


def test_warp_box_moves_centre_and_scales_size() -> None:
    box = BoxPx(100.0, 50.0, 20.0, 10.0)
    shift = CameraMotion((1.0, 0.0, 5.0, 0.0, 1.0, -3.0), 50, 50, 1.0, ok=True)
    assert warp_box(box, shift) == BoxPx(105.0, 47.0, 20.0, 10.0)
    s = 1.1
    zoom = CameraMotion((s, 0.0, 0.0, 0.0, s, 0.0), 50, 50, 1.0, ok=True)
    out = warp_box(box, zoom)
    assert (out.cx, out.cy) == pytest.approx((110.0 * s, 55.0 * s))
    assert (out.w, out.h) == pytest.approx((22.0, 11.0))
    c, sn = math.cos(0.1), math.sin(0.1)
    rot = CameraMotion((c, -sn, 0.0, sn, c, 0.0), 50, 50, 1.0, ok=True)
    assert rot.scale == pytest.approx(1.0)
    assert (warp_box(box, rot).w, warp_box(box, rot).h) == pytest.approx((20.0, 10.0))


def test_reference_buffer_rules() -> None:
    frame = prepare_frame(background(64, 48, seed=1), CFG)
    box = BoxPx(1.0, 1.0, 5.0, 5.0)
    buf = ReferenceBuffer(max_age=10)
    assert buf.reference(0) is None
    buf.push(0, frame, box, reliable=True)
    buf.push(1, frame, box, reliable=False)          # not reliable: not a reference
    buf.push(2, frame, box, reliable=True, redetected=True)  # from re-detection: never a reference
    ref = buf.reference(3)
    assert ref is not None and ref.index == 0
    assert buf.reference(10) is not None and buf.reference(11) is None  # older than 10 frames
    buf.push(12, frame, box, reliable=True)
    assert buf.reference(12) is None  # not before the frame itself
    ref = buf.reference(13)
    assert ref is not None and ref.index == 12
    with pytest.raises(ValueError, match="not after"):
        buf.push(12, frame, box, reliable=True)
    buf.clear()
    assert len(buf) == 0 and buf.reference(13) is None
    with pytest.raises(ValueError, match="max_age"):
        ReferenceBuffer(0)


@pytest.mark.parametrize("bad", [
    {"max_side_px": 8}, {"max_corners": 2}, {"quality": 0.0}, {"lk_window_px": 10},
    {"ransac_px": math.nan}, {"min_inlier_ratio": 1.5}, {"max_scale_change": 0.0},
])
def test_config_validation(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):  # noqa: PT011 - each field has its own message
        MotionConfig(**bad)  # type: ignore[arg-type]
