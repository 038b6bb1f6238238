"""Hand-made HOG-like frame features (``perception.tracking.hog``) and the fusion tracker on them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.tracking.fusion import FusionConfig, FusionTracker, OptionError
from perception.tracking.hog import HOG_CHANNELS, cell_features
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


def test_hand_made_features_need_response_fusion_in_the_combined_modes() -> None:
    with pytest.raises(OptionError, match="fusion=responses"):
        FusionConfig(mode="combined", fusion="features", frame_features="hog")
    FusionConfig(mode="frames", fusion="features", frame_features="hog")  # one branch: no sum
