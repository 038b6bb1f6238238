"""Hand-made HOG-like frame features (``perception.tracking.hog``) and the fusion tracker on them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from perception.tracking.fusion import FusionConfig, FusionTracker
from perception.tracking.fusion_box import frame_branch_input, fused_spectrum
from perception.tracking.hog import HOG_CHANNELS, cell_features
from perception.types import BoxPx, Frame, Modality, Observation
from tests.perception.test_fusion_tracker import _run, _sequence


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def test_an_edge_fills_the_bin_of_its_gradient_direction() -> None:
    img = np.zeros((1, 32, 32), np.float32)
    img[:, :, 16:] = 200.0  # vertical edge: gradient along x, orientation 0
    vert = cell_features(img, 4)
    assert vert.shape == (1, HOG_CHANNELS, 8, 8)
    bins = vert[0, :9, :, 3:5].sum(axis=(1, 2))  # the cells on the edge
    assert int(np.argmax(bins)) == 0
    horiz = cell_features(np.ascontiguousarray(img.transpose(0, 2, 1)), 4)  # gradient along y: 90°
    assert int(np.argmax(horiz[0, :9, 3:5, :].sum(axis=(1, 2)))) == 4
    assert vert[0, :9, :, :2].max() == 0.0  # flat cells: no gradient, no histogram
    assert vert[0, 9, 0, 7] > vert[0, 9, 0, 0]  # the mean channel: bright right, dark left


def test_histograms_do_not_change_with_the_contrast() -> None:
    rng = np.random.default_rng(0)
    stack = rng.uniform(0, 100, (2, 24, 20)).astype(np.float32)
    a, b = cell_features(stack, 4), cell_features(stack * 3.0, 4)
    assert a.shape == (2, HOG_CHANNELS, 6, 5)
    assert np.abs(a[:, :9] - b[:, :9]).max() < 1e-4
    assert a[:, :9].max() <= 0.2 + 1e-9  # clipped as HOG
    with pytest.raises(ValueError, match="cell"):
        cell_features(stack[:, :2, :2], 4)


@pytest.mark.parametrize(("mode", "features"), [("frames", "hog"), ("frames", "both"),
                                                ("combined", "hog"), ("combined", "both")])
def test_tracker_on_hand_made_frame_features_follows_the_target(mode: str, features: str) -> None:
    obs, boxes = _sequence()
    tracker = FusionTracker(FusionConfig(mode=mode, fusion="responses",  # type: ignore[arg-type]
                                         frame_features=features))  # type: ignore[arg-type]
    ious = _run(tracker, obs, boxes)
    assert (ious > 0.5).mean() >= 0.9
    assert tracker.confidence.psr > 5.0


@pytest.mark.parametrize("features", ["hog", "both"])
def test_feature_fusion_passes_the_hand_made_channels_through(features: str) -> None:
    obs, boxes = _sequence()
    tracker = FusionTracker(FusionConfig(mode="combined*", fusion="features",
                                         frame_features=features))  # type: ignore[arg-type]
    assert (_run(tracker, obs, boxes) > 0.5).mean() >= 0.9


def test_fused_spectrum_adds_the_net_channels_and_appends_the_rest() -> None:
    frames, events = torch.randn(2, 5, 4, 3), torch.randn(2, 3, 4, 3)
    fused = fused_spectrum(frames, events, net=True)
    assert torch.equal(fused[:, :3], frames[:, :3] + events)
    assert torch.equal(fused[:, 3:], frames[:, 3:])
    assert torch.equal(fused_spectrum(frames[:, :3], events, net=True), frames[:, :3] + events)
    assert torch.equal(fused_spectrum(frames, events, net=False), torch.cat([events, frames], dim=1))


def _isoluminant_sequence(n: int = 40) -> tuple[list[Observation], list[BoxPx]]:
    """A red/green checker square moving over a gray texture of the same luminance: invisible in
    the gray image the feature net sees, plain in chroma."""
    rng = np.random.default_rng(3)
    h, w, side = 120, 160, 24
    gray = (rng.uniform(100, 140, (h // 8, w // 8))).astype(np.float32)
    bg = cv2.resize(gray, (w, h), interpolation=cv2.INTER_NEAREST)
    red, green = np.array([116, 80, 200.0]), np.array([72, 170, 40.0])  # BGR, luminance ~120
    checker = np.where((np.indices((side, side)).sum(axis=0) // 6 % 2 == 0)[..., None], red, green)
    obs, boxes = [], []
    for k in range(n):
        x, y = 20 + 2 * k, round(40 + 8 * np.sin(k / 8))
        img = np.repeat(bg[..., None], 3, axis=2)
        img[y:y + side, x:x + side] = checker
        obs.append(Observation(k * 33_000, Frame(k * 33_000, img.astype(np.uint8), Modality.RGB), None))
        boxes.append(BoxPx(x, y, side, side))
    return obs, boxes


def test_colour_channels_track_a_target_the_gray_image_does_not_show() -> None:
    obs, boxes = _isoluminant_sequence()
    gray_of_target = cv2.cvtColor(obs[0].frame.image, cv2.COLOR_BGR2GRAY)[40:64, 20:44]
    assert abs(float(gray_of_target.mean()) - 120.0) < 3.0  # really isoluminant
    plain = _run(FusionTracker(FusionConfig(mode="frames")), obs, boxes)
    colour = _run(FusionTracker(FusionConfig(mode="frames", colour_weight=2.0)), obs, boxes)
    assert (colour > 0.5).mean() >= 0.9
    assert colour.mean() > plain.mean() + 0.2
    star = FusionTracker(FusionConfig(mode="combined*", fusion="features", colour_weight=2.0))
    assert (_run(star, obs, boxes) > 0.5).mean() >= 0.9  # no events here: the frame branch's model


def test_colour_channels_only_for_colour_frames() -> None:
    obs, _ = _isoluminant_sequence(n=2)
    cfg = FusionConfig(mode="frames", colour_weight=2.0)
    wins = [(60.0, 60.0, 48.0, 48.0)]
    _, hand = frame_branch_input(obs[0].frame.image, wins, cfg, 16)
    assert hand is not None and hand.shape == (1, 2, 16, 16)
    assert abs(float(hand.mean())) < 1e-4  # less its mean over the crop
    gray = cv2.cvtColor(obs[0].frame.image, cv2.COLOR_BGR2GRAY)
    assert frame_branch_input(gray, wins, cfg, 16)[1] is None
