"""Re-detection candidates: template matching over the frame, the shape filter, event blobs."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest
from lt_synth import background, blocky, paste

from perception.boxes import iou
from perception.tracking.longterm.redetect import (
    Candidate,
    RedetectConfig,
    ShapeLimits,
    Template,
    event_candidates,
    filter_shape,
    nms,
    shape_ok,
    template_candidates,
    working_scale,
)
from perception.types import BoxPx

W, H = 640, 480
CFG = RedetectConfig()


def _cluttered(seed: int) -> np.ndarray:
    """Clutter plus a few distractor blocky patches of other textures."""
    img = background(W, H, seed)
    for k, (x, y) in enumerate([(50, 60), (400, 90), (120, 350), (500, 380)]):
        img = paste(img, blocky(32, seed + 50 + k), x, y)
    return img


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_template_found_at_known_location(seed: int) -> None:
    tex = blocky(32, seed + 10)
    img = paste(_cluttered(seed), tex, 300, 220)
    cands = template_candidates(img, [Template(tex)], CFG)
    assert 1 <= len(cands) <= CFG.top_k
    assert cands[0].source == "template"
    assert iou(cands[0].box, BoxPx(300.0, 220.0, 32.0, 32.0)) >= 0.5
    assert cands[0].score > 0.8
    assert all(a.score >= b.score for a, b in itertools.pairwise(cands))
    assert all(math.isfinite(c.score) and -1.0 <= c.score <= 1.0 for c in cands)


def test_scaled_template_found() -> None:
    tex = blocky(32, 21)
    bigger = np.asarray(cv2.resize(tex, (40, 40), interpolation=cv2.INTER_NEAREST), dtype=np.uint8)
    img = paste(_cluttered(4), bigger, 150, 180)
    best = template_candidates(img, [Template(tex)], CFG)[0]
    assert iou(best.box, BoxPx(150.0, 180.0, 40.0, 40.0)) >= 0.5


def test_absent_template_scores_low() -> None:
    tex = blocky(32, 99)
    cands = template_candidates(_cluttered(5), [Template(tex)], CFG)
    assert cands
    assert max(c.score for c in cands) < 0.6


def test_context_template_gives_target_box() -> None:
    """A tiny target cut with context: the candidate box is the target part of the match."""
    img = background(W, H, seed=6)
    tex = blocky(6, 7, block=2)
    img = paste(img, tex, 333, 111)
    crop = np.ascontiguousarray(img[108:120, 330:342])  # 12x12 context around the 6x6 target
    cands = template_candidates(img, [Template(crop, (0.5, 0.5))], CFG)
    assert iou(cands[0].box, BoxPx(333.0, 111.0, 6.0, 6.0)) >= 0.5


def test_working_scale_keeps_small_templates_resolved() -> None:
    assert working_scale(W, H, [Template(np.zeros((32, 32), np.uint8))], CFG) == 0.5
    assert working_scale(W, H, [Template(np.zeros((10, 12), np.uint8))], CFG) == pytest.approx(0.8)
    assert working_scale(W, H, [Template(np.zeros((4, 4), np.uint8))], CFG) == 1.0
    assert working_scale(200, 100, [Template(np.zeros((32, 32), np.uint8))], CFG) == 1.0


def test_no_or_oversized_templates_give_nothing() -> None:
    img = background(64, 48, seed=1)
    assert template_candidates(img, [], CFG) == ()
    exact = template_candidates(img, [Template(blocky(80, 3)[:60])], CFG)  # 0.8x is 64x48: one place
    assert [c.box for c in exact] == [BoxPx(0.0, 0.0, 64.0, 48.0)]
    assert template_candidates(img, [Template(blocky(90, 3)[:70])], CFG) == ()
    assert template_candidates(img, [Template(np.full((8, 8), 77, np.uint8))], CFG) == ()  # flat
    flat = np.zeros((H, W), np.uint8)
    cands = template_candidates(flat, [Template(blocky(16, 1))], CFG)
    assert all(math.isfinite(c.score) for c in cands)


def test_shape_filter_rejects_wrong_sizes() -> None:
    ref = BoxPx(0.0, 0.0, 20.0, 10.0)
    limits = ShapeLimits()
    keep = [BoxPx(5.0, 5.0, 20.0, 10.0), BoxPx(0.0, 0.0, 39.0, 19.0), BoxPx(0.0, 0.0, 11.0, 5.5)]
    drop = [BoxPx(0.0, 0.0, 60.0, 30.0),   # area x9
            BoxPx(0.0, 0.0, 6.0, 3.0),     # area x0.09
            BoxPx(0.0, 0.0, 10.0, 20.0),   # aspect x0.25
            BoxPx(0.0, 0.0, 40.0, 5.0),    # aspect x4
            BoxPx(0.0, 0.0, 0.0, 10.0)]    # empty
    cands = [Candidate(b, 0.9, "template") for b in keep + drop]
    assert [c.box for c in filter_shape(cands, ref, limits)] == keep
    assert not shape_ok(ref, BoxPx(0.0, 0.0, 0.0, 0.0), limits)
    tight = ShapeLimits(area_lo=0.9, area_hi=1.1, aspect_lo=0.9, aspect_hi=1.1)
    assert [c.box for c in filter_shape(cands, ref, tight)] == keep[:1]


@pytest.mark.parametrize("bad", [
    {"area_lo": 0.0}, {"area_lo": 1.5}, {"area_hi": 0.5}, {"aspect_hi": math.inf}, {"aspect_lo": math.nan},
])
def test_shape_limits_validation(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="limits need"):
        ShapeLimits(**bad)


def test_redetect_config_validation() -> None:
    with pytest.raises(ValueError, match="scales"):
        RedetectConfig(scales=())
    with pytest.raises(ValueError, match="top_k"):
        RedetectConfig(top_k=0)
    with pytest.raises(ValueError, match="nms_iou"):
        RedetectConfig(nms_iou=1.5)


def test_nms_keeps_best_of_overlapping() -> None:
    a = Candidate(BoxPx(0.0, 0.0, 10.0, 10.0), 0.9, "template")
    b = Candidate(BoxPx(1.0, 1.0, 10.0, 10.0), 0.95, "template")
    c = Candidate(BoxPx(50.0, 50.0, 10.0, 10.0), 0.5, "events")
    assert nms([a, b, c], 0.3, 5) == (b, c)
    assert nms([a, b, c], 0.3, 1) == (b,)
    assert nms([a, b, c], 1.0, 5) == (b, a, c)


def test_event_candidates_find_activity_blobs() -> None:
    rng = np.random.default_rng(0)
    counts = (rng.random((H, W)) < 0.001).astype(np.int32)  # sparse noise, single events
    counts[100:110, 200:214] += rng.integers(1, 6, (10, 14))  # a drone's events
    counts[300:304, 50:54] += 3                                 # a smaller blob
    cands = event_candidates(counts, 5, min_count=2)
    assert len(cands) == 2 and all(c.source == "events" for c in cands)
    assert iou(cands[0].box, BoxPx(200.0, 100.0, 14.0, 10.0)) >= 0.7
    assert iou(cands[1].box, BoxPx(50.0, 300.0, 4.0, 4.0)) >= 0.9
    assert cands[0].score > cands[1].score > 0.0 and sum(c.score for c in cands) <= 1.0
    assert event_candidates(np.zeros((H, W), np.int32)) == ()
    assert event_candidates(np.full((4, 4), np.nan)) == ()
    with pytest.raises(ValueError, match="HxW"):
        event_candidates(np.zeros((2, 4, 4)))
