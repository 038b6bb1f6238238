"""The online enhancer, the tracker behind it and the U-Net."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from perception.enhance import EnhanceConfig, EnhancedTracker, RegionEnhancer
from perception.enhance.unet import (
    EnhanceNet,
    EnhanceNetConfig,
    dumps_enhancer,
    enhancement_loss,
    loads_enhancer,
)
from perception.netfile import NetFileError
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState
from tests.fake_trackers import EchoTracker

W, H = 160, 120
BOX = BoxPx(60.0, 40.0, 30.0, 24.0)


def _scene(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.uniform(0.25, 0.75, size=(H // 8, W // 8)).astype(np.float32)
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_NEAREST)


def _obs(k: int, gain: float, rgb: bool = False) -> Observation:
    """Frame ``k`` of the static scene with ``gain`` times the light (display gamma 2.2)."""
    img = np.clip((_scene() ** 2.2 * gain) ** (1 / 2.2) * 255.0, 0, 255).astype(np.uint8)
    if rgb:
        return Observation(k * 33_000, Frame(k * 33_000, cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), Modality.RGB))
    return Observation(k * 33_000, Frame(k * 33_000, img, Modality.GRAY))


class _Seeing(EchoTracker):
    """Records the frames it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[np.ndarray] = []

    def update(self, obs: Observation) -> TrackResult:
        assert obs.frame is not None
        self.seen.append(obs.frame.image)
        return super().update(obs)


@pytest.mark.parametrize("rgb", [False, True])
def test_only_the_dark_frame_is_repaired_and_only_inside_the_search_region(rgb: bool) -> None:
    enh = RegionEnhancer(EnhanceConfig(method="classical", keypoints="rgb"))
    for k in range(4):
        obs = _obs(k, 1.0, rgb)
        assert enh(obs, BOX) is obs  # well exposed: passed through untouched
    dark = _obs(4, 0.02, rgb)
    out = enh(dark, BOX)
    assert out is not dark and out.frame is not None and dark.frame is not None
    region = enh.region(BOX, W, H)
    ys, xs = region.slices
    outside = np.ones((H, W), bool)
    outside[ys, xs] = False
    assert np.array_equal(out.frame.image[outside], dark.frame.image[outside])
    truth = (_scene() * 255.0)[ys, xs]
    gray = out.frame.image[..., 0] if rgb else out.frame.image
    before = np.abs(dark.frame.image[..., 0] if rgb else dark.frame.image)[ys, xs].astype(float)
    assert np.abs(gray[ys, xs] - truth).mean() < 0.25 * np.abs(before - truth).mean()
    assert enh.last is not None and enh.last.region == region and enh.last.visibility < 0.5
    assert enh.enhanced_frames == 1


def test_nothing_is_repaired_without_a_box_a_window_or_a_better_reference() -> None:
    enh = RegionEnhancer(EnhanceConfig(method="classical"))
    first = _obs(0, 0.02)
    assert enh(first, BOX) is first  # empty window: no reference
    assert enh(_obs(1, 0.02), None) is not None
    all_dark = [enh(_obs(k, 0.02), BOX) for k in range(2, 6)]
    assert enh.enhanced_frames == 0 and all(o.frame is not None for o in all_dark)
    off = RegionEnhancer(EnhanceConfig(method="off"))
    for k in range(3):
        off(_obs(k, 1.0), BOX)
    dark = _obs(3, 0.02)
    assert off(dark, BOX) is dark


def test_enhanced_tracker_feeds_the_repaired_frame_and_reports_its_time() -> None:
    inner = _Seeing()
    tracker = EnhancedTracker(inner, RegionEnhancer(EnhanceConfig(method="classical", keypoints="rgb")))
    tracker.initialize(_obs(0, 1.0), BOX)
    for k in range(1, 4):
        tracker.update(_obs(k, 1.0))
    dark = _obs(4, 0.02)
    result = tracker.update(dark)
    assert result.state is TrackState.TRACKING and result.box == BOX
    assert dark.frame is not None and not np.array_equal(inner.seen[-1], dark.frame.image)
    assert "enhance" in tracker.last_phase_ms and tracker.last_phase_ms["enhance"] >= 0
    tracker.initialize(_obs(5, 1.0), BOX)  # a new track forgets the old window
    assert tracker.enhancer.enhanced_frames == 0


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="bad enhancement settings"):
        EnhanceConfig(window=1)
    with pytest.raises(ValueError, match="bad enhancement settings"):
        EnhanceConfig(low_visibility=0.0)
    with pytest.raises(ValueError, match="needs a net"):
        RegionEnhancer(EnhanceConfig(method="unet"))


def test_unet_starts_as_the_identity_and_its_loss_trains() -> None:
    torch.manual_seed(0)
    net = EnhanceNet(EnhanceNetConfig(channels=(4, 8, 8), size_px=32), seed=3)
    x = torch.rand(2, 4, 32, 32)
    assert torch.allclose(net(x), x[:, :1])
    with pytest.raises(ValueError, match="EnhanceNet takes"):
        net(torch.rand(1, 3, 32, 32))
    # objective dark, reference bright at the key points: the loss pulls the output up there
    obj = torch.rand(4, 1, 32, 32) * 0.1
    ref = obj * 8.0
    kp = (torch.rand(4, 1, 32, 32) > 0.9).float()
    batch = torch.cat([obj, ref, torch.ones_like(obj), kp], dim=1)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = float(enhancement_loss(net(batch), batch).detach())
    for _ in range(60):
        opt.zero_grad()
        loss = enhancement_loss(net(batch), batch)
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.5 * first


def test_weights_round_trip_and_refuse_damage() -> None:
    net = EnhanceNet(EnhanceNetConfig(channels=(4, 8, 8), size_px=32), seed=1)
    data = dumps_enhancer(net, {"command": "test"})
    back = loads_enhancer(data)
    assert back.provenance == {"command": "test"} and back.net.config == net.config
    x = torch.rand(1, 4, 32, 32)
    assert torch.equal(back.net(x), net.eval()(x))
    with pytest.raises(NetFileError):
        loads_enhancer(data[: len(data) // 2])
    with pytest.raises(NetFileError):
        loads_enhancer(b"")


def test_without_events_only_the_rgb_guide_can_align_and_nothing_else_is_repaired() -> None:
    for guide, repaired in (("events", 0), ("random", 0), ("rgb", 1)):
        enh = RegionEnhancer(dataclasses.replace(EnhanceConfig(method="classical"), keypoints=guide))
        for k in range(3):
            enh(_obs(k, 1.0), BOX)
        dark = _obs(3, 0.02)  # no events: no motion to align the reference by
        out = enh(dark, BOX)
        assert enh.enhanced_frames == repaired, guide
        assert (out is dark) == (repaired == 0)
