"""The DSST-style size filters (:mod:`perception.tracking.scale_filter`) alone and in the fusion tracker."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from perception.events import EventPacket, make_events
from perception.tracking.fusion import FusionConfig, FusionTracker, OptionError
from perception.tracking.scale_filter import (
    ScaleFilter,
    SizeFilters,
    aspect_factors,
    filter_image,
    level_features,
    scale_factors,
)
from perception.types import BoxPx, Frame, Modality, Observation

W, H = 320, 240


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 3)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 2)
    return bg, tex


def _render(bg: np.ndarray, tex: np.ndarray, w: float, h: float) -> tuple[np.ndarray, BoxPx]:
    """The texture resized to ``w x h`` pasted in the middle of the background."""
    wi, hi = round(w), round(h)
    img = bg.copy()
    x, y = W // 2 - wi // 2, H // 2 - hi // 2
    img[y:y + hi, x:x + wi] = cv2.resize(tex, (wi, hi), interpolation=cv2.INTER_AREA)
    return img, BoxPx(x, y, wi, hi)


def test_factors_are_symmetric_around_the_unchanged_size() -> None:
    s = scale_factors(5, 1.1)
    assert s[2].tolist() == [1.0, 1.0]
    assert s[0] == pytest.approx([1.1 ** -2] * 2) and s[4] == pytest.approx([1.1 ** 2] * 2)
    a = aspect_factors(5, 1.21)
    assert np.prod(a, axis=1) == pytest.approx(np.ones(5))  # constant area
    assert a[4, 0] / a[4, 1] == pytest.approx(1.21 ** 2)
    with pytest.raises(ValueError, match="odd"):
        ScaleFilter(scale_factors(4, 1.02))


def test_features_do_not_depend_on_the_contrast_alone() -> None:
    """HOG-like cells are normalised locally: doubling the contrast leaves the histograms as they
    are and the standardised cell means nearly so."""
    rng = np.random.default_rng(1)
    stack = rng.uniform(0, 100, (3, 16, 24)).astype(np.float32)
    f1, f2 = level_features(stack, 4), level_features(stack * 2.0, 4)
    hog = 4 * 6 * 9
    assert f1.shape == (3, hog + 4 * 6)
    assert np.abs(f1[:, :hog] - f2[:, :hog]).max() < 1e-4
    assert np.corrcoef(f1[:, hog:].ravel(), f2[:, hog:].ravel())[0, 1] > 0.999


@pytest.mark.parametrize("change", [0.96, 1.0, 1.08])
def test_filter_measures_a_size_change_in_one_step(change: float) -> None:
    bg, tex = _scene()
    img0, box = _render(bg, tex, 50, 50)
    f = ScaleFilter(scale_factors(33, 1.02))
    f.initialize(img0, box.cx, box.cy, box.w, box.h)
    img1, _ = _render(bg, tex, 50 * change, 50 * change)
    est = f.estimate(img1, box.cx, box.cy, box.w, box.h)
    assert est.fx == pytest.approx(change, abs=0.02) and est.fy == pytest.approx(est.fx)
    if change == 1.0:
        assert abs(est.level) < 0.25 and est.margin < 0.01
    else:
        assert est.margin > 0.05


def test_aspect_filter_follows_a_shape_change() -> None:
    """A square target turning into 61x41 px (constant area, 1 % of aspect a frame): the aspect
    filter behind the scale filter follows it; the scale filter alone keeps the square."""
    bg, tex = _scene(2)
    img, box = _render(bg, tex, 50, 50)
    ends = {}
    for aspect_levels in (1, 17):
        sizes = SizeFilters(33, 1.02, aspect_levels, 1.04, lr=0.025, min_margin=0.0)
        sizes.initialize(img.astype(np.uint8), None, (box.cx, box.cy, box.w, box.h))
        w, h = box.w, box.h
        for k in range(1, 41):
            a = 1.01 ** k
            frame, truth = _render(bg, tex, 50 * math.sqrt(a), 50 / math.sqrt(a))
            fx, fy = sizes.update(frame.astype(np.uint8), None, (truth.cx, truth.cy, w, h))
            w, h = w * fx, h * fy
        ends[aspect_levels] = w / h
    assert ends[17] == pytest.approx(truth.w / truth.h, rel=0.05)
    assert ends[1] == pytest.approx(1.0, abs=0.02)


def test_size_filters_follow_a_growing_target_and_learn_at_their_choice() -> None:
    """A target growing 1 % a frame for 40 frames: the chained estimates (each learning at the
    size it chose, from the shifted samples) end within 5 % of the truth."""
    bg, tex = _scene(3)
    img, box = _render(bg, tex, 60, 40)
    sizes = SizeFilters(33, 1.02, 1, 1.04, lr=0.025, min_margin=0.0)
    sizes.initialize(img.astype(np.uint8), None, (box.cx, box.cy, box.w, box.h))
    w, h = box.w, box.h
    for k in range(1, 41):
        img, truth = _render(bg, tex, 60 * 1.01 ** k, 40 * 1.01 ** k)
        fx, fy = sizes.update(img.astype(np.uint8), None, (truth.cx, truth.cy, w, h))
        w, h = w * fx, h * fy
    assert w / truth.w == pytest.approx(1.0, abs=0.05)
    assert h / truth.h == pytest.approx(1.0, abs=0.05)


def test_margin_gate_holds_the_size_without_evidence() -> None:
    """On a featureless frame the response is flat: with a margin required the size holds."""
    flat = np.full((H, W), 128, np.uint8)
    sizes = SizeFilters(33, 1.02, 17, 1.04, lr=0.025, min_margin=0.2)
    sizes.initialize(flat, None, (160.0, 120.0, 40.0, 30.0))
    assert sizes.update(flat, None, (160.0, 120.0, 40.0, 30.0)) == (1.0, 1.0)
    no_input = SizeFilters(33, 1.02, 1, 1.04, lr=0.025, min_margin=0.0)
    assert no_input.update(None, None, (1, 1, 1, 1)) == (1.0, 1.0)


def test_event_count_image_feeds_the_filters_on_events_only_input() -> None:
    ev = make_events([0, 1, 2], [5, 5, 9], [3, 3, 7], [1, -1, 1])
    img = filter_image(None, EventPacket(ev, 16, 12, 0, 10))
    assert img is not None and img.shape == (12, 16) and img.dtype == np.float32
    assert img[3, 5] > img[7, 9] > img[0, 15]  # two events beat one beat none
    assert filter_image(None, None) is None
    with pytest.raises(RuntimeError, match="before"):
        ScaleFilter(scale_factors(3, 1.02)).learn_shifted(0.0)


def test_fusion_tracker_with_the_scale_filter_follows_a_growing_target() -> None:
    """``scale.method=filter``: the DCF searches one window and the filter sets the size; on a
    textured target growing from 30 to 45 px the box follows where the fixed window would not."""
    bg, tex = _scene(5)
    frames = []
    for k in range(60):
        s = 1.5 ** (k / 59)
        img, box = _render(bg, tex, 30 * s, 24 * s)
        t = k * 33_333
        frames.append((Observation(t, Frame(t, img.astype(np.uint8), Modality.GRAY), None), box))
    tracker = FusionTracker(FusionConfig(mode="frames", scale_method="filter", box_refine=False))
    tracker.initialize(frames[0][0], frames[0][1])
    for obs, _ in frames[1:]:
        out = tracker.update(obs)
    truth = frames[-1][1]
    assert out.box.w / truth.w == pytest.approx(1.0, abs=0.1)
    assert out.box.h / truth.h == pytest.approx(1.0, abs=0.1)


def test_scale_options_are_checked() -> None:
    with pytest.raises(OptionError, match="scale_levels=32 must be odd"):
        FusionConfig(scale_levels=32)
    with pytest.raises(OptionError, match="scale_method"):
        FusionConfig(scale_method="dsst")  # type: ignore[arg-type]
